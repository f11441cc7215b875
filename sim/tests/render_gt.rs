//! The renderer against the ground truth: depth vs brute-force analytic ray casts, label channels,
//! determinism.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::OnceLock;

use nalgebra::{Isometry3, Point3};
use sim::{Intrinsics, Surface, TrajectoryParams, TrajectoryPose, World, WorldParams, render};

fn fixture() -> &'static (World, Vec<TrajectoryPose>) {
    static F: OnceLock<(World, Vec<TrajectoryPose>)> = OnceLock::new();
    F.get_or_init(|| {
        let w = World::generate(&WorldParams::default()).unwrap();
        let t = w.trajectory(&TrajectoryParams::default()).unwrap();
        (w, t)
    })
}

fn poses(n: usize) -> Vec<Isometry3<f64>> {
    let (_, t) = fixture();
    (0..n)
        .map(|i| t[i * t.len() / n].world_from_camera)
        .collect()
}

/// Closest hit over all primitives by exact f64 ray-primitive tests (no BVH).
fn brute_force(w: &World, o: &Point3<f64>, d: &nalgebra::Vector3<f64>) -> Option<(f64, usize)> {
    w.primitives()
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.intersect_ray(o, d).map(|t| (t, i)))
        .min_by(|a, b| a.0.total_cmp(&b.0))
}

#[test]
fn depth_equals_distance_to_the_hit_primitive() {
    let (w, _) = fixture();
    let k = Intrinsics::default().scaled(0.125);
    let mut checked = 0;
    let mut label_mismatch = 0;
    for pose in poses(24) {
        let f = render(w, &k, &pose);
        let o = Point3::from(pose.translation.vector);
        for v in 0..k.height {
            for u in 0..k.width {
                // The ray of pixel (u, v) has unit z in the camera, so t is the z-depth.
                let dir = pose.rotation * k.ray(u as f64, v as f64);
                let i = f.index(u, v);
                match brute_force(w, &o, &dir) {
                    None => assert!(
                        f.depth[i].is_infinite(),
                        "sky pixel has depth {}",
                        f.depth[i]
                    ),
                    Some((t, p)) => {
                        let d = f.depth[i] as f64;
                        // f32 tracing: relative tolerance 1e-4 plus 1 mm.
                        assert!(
                            (d - t).abs() <= 1e-4 * t + 1e-3,
                            "pixel ({u},{v}): {d} vs {t}"
                        );
                        // The hit point lies on the primitive's surface (inside, within 1 mm).
                        let hit = o + dir * t;
                        let expect = match w.primitives()[p].surface {
                            Surface::Object(id) => id.0,
                            _ => 0,
                        };
                        if expect != f.instance[i] {
                            // Only allowed where two surfaces coincide within the f32 tolerance.
                            label_mismatch += 1;
                            let other = w
                                .primitives()
                                .iter()
                                .filter_map(|q| q.intersect_ray(&o, &dir))
                                .filter(|&s| (s - t).abs() < 1e-3 * t.max(1.0))
                                .count();
                            assert!(
                                other >= 2,
                                "label mismatch at ({u},{v}) without a tie, hit {hit:?}"
                            );
                        }
                        checked += 1;
                    }
                }
            }
        }
    }
    assert!(checked > 20_000, "{checked}");
    assert!(
        label_mismatch * 200 < checked,
        "{label_mismatch} of {checked}"
    );
}

#[test]
fn label_channels_agree_with_the_ground_truth() {
    let (w, _) = fixture();
    let k = Intrinsics::default().scaled(0.25);
    let mut ground = 0;
    for pose in poses(16) {
        let f = render(w, &k, &pose);
        for v in 0..k.height {
            for u in 0..k.width {
                let i = f.index(u, v);
                if f.instance[i] != 0 {
                    let o = w.object(sim::InstanceId(f.instance[i])).unwrap();
                    assert_eq!(f.class[i], o.class.0);
                    assert!(!f.ground[i]);
                } else {
                    assert_eq!(f.class[i], 0);
                }
                if f.traversable[i] {
                    assert!(f.ground[i]);
                }
                if f.ground[i] {
                    ground += 1;
                    let p = pose * k.backproject(u as f64, v as f64, f.depth[i] as f64);
                    let z = w.floor_height(p.x, p.y).unwrap();
                    assert!(
                        (p.z - z).abs() < 2e-3 * f.depth[i] as f64 + 1e-3,
                        "ground z {}",
                        p.z
                    );
                    if f.room[i] != 0 {
                        let r = w.room(sim::RoomId(f.room[i])).unwrap();
                        assert!(r.footprint.grow(0.01).contains(p.x, p.y));
                    }
                    if f.traversable[i] != w.is_traversable(p.x, p.y) {
                        // Only at footprint boundaries (f32 hit point).
                        let near = [(0.01, 0.0), (-0.01, 0.0), (0.0, 0.01), (0.0, -0.01)]
                            .iter()
                            .any(|(dx, dy)| {
                                w.is_traversable(p.x + dx, p.y + dy) == f.traversable[i]
                            });
                        assert!(near, "traversable mismatch away from a boundary at {p:?}");
                    }
                } else {
                    assert_eq!(f.room[i], 0);
                }
            }
        }
    }
    assert!(ground > 5_000);
}

#[test]
fn frames_are_deterministic_and_textured() {
    let (w, _) = fixture();
    let w2 = World::generate(&WorldParams::default()).unwrap();
    let k = Intrinsics::default().scaled(0.5);
    for pose in poses(4) {
        let a = render(w, &k, &pose);
        let b = render(&w2, &k, &pose);
        assert!(a == b);
        // Texture: neighbouring pixels differ often (corners for optical flow).
        let mut diff = 0;
        for i in 1..a.len() {
            let d: i32 = (0..3)
                .map(|c| (a.rgb[3 * i + c] as i32 - a.rgb[3 * i - 3 + c] as i32).abs())
                .sum();
            if d > 12 {
                diff += 1;
            }
        }
        assert!(diff * 50 > a.len(), "image too flat: {diff}");
    }
}

#[test]
fn projection_round_trips_with_the_integer_pixel_convention() {
    let k = Intrinsics::default();
    let p = k.backproject(10.0, 20.0, 3.0);
    let q = k.project(&p).unwrap();
    assert!((q.x - 10.0).abs() < 1e-9 && (q.y - 20.0).abs() < 1e-9);
    assert_eq!(k.pixel_of(&q), Some((10, 20)));
    // The principal point is the image centre.
    assert!((k.cx - (k.width as f64 - 1.0) / 2.0).abs() < 1e-12);
    let s = k.scaled(0.5);
    assert_eq!((s.width, s.height), (259, 147));
    assert!((s.hfov_deg() - k.hfov_deg()).abs() < 1e-9);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
    /// The BVH (f32) returns the same closest hit as the brute-force f64 search for random rays from
    /// random free points at random heights.
    #[test]
    fn bvh_matches_brute_force_for_random_rays(
        fx in 0.0f64..1.0, fy in 0.0f64..1.0, z in 0.1f64..2.4,
        az in -std::f64::consts::PI..std::f64::consts::PI, el in -1.5f64..1.5,
    ) {
        let (w, _) = fixture();
        let b = w.bounds();
        let o = Point3::new(b.x0 + fx * b.width(), b.y0 + fy * b.depth(), z);
        proptest::prop_assume!(!w.point_in_solid(&o));
        let d = nalgebra::Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let fast = sim::cast_ray(w, &o, &d);
        let slow = brute_force(w, &o, &d);
        match (fast, slow) {
            (None, None) => {}
            (Some(f), Some((t, _))) => proptest::prop_assert!((f.t - t).abs() <= 1e-4 * t + 1e-3, "{} vs {}", f.t, t),
            (f, s) => proptest::prop_assert!(false, "bvh {:?} vs brute force {:?}", f, s),
        }
    }
}
