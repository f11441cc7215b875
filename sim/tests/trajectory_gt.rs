//! The default trajectory: every room visited, every object seen, revisits, no collisions, robot
//! dynamics.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeSet;
use std::sync::OnceLock;

use nalgebra::{Point3, Vector3};
use sim::{
    Intrinsics, SimError, TrajectoryParams, TrajectoryPose, World, WorldParams, instance_at_pixel,
    render,
};

fn fixture() -> &'static (World, Vec<TrajectoryPose>) {
    static F: OnceLock<(World, Vec<TrajectoryPose>)> = OnceLock::new();
    F.get_or_init(|| {
        let w = World::generate(&WorldParams::default()).unwrap();
        let t = w.trajectory(&TrajectoryParams::default()).unwrap();
        (w, t)
    })
}

#[test]
fn every_room_and_the_outdoor_area_is_visited() {
    let (w, t) = fixture();
    let visited: BTreeSet<_> = t.iter().filter_map(|p| p.room).collect();
    for r in w.rooms() {
        assert!(
            visited.contains(&r.id),
            "room {} ({}) not visited",
            r.id.0,
            r.name
        );
    }
}

#[test]
fn robot_height_speed_and_turn_rate_are_realistic() {
    let (_, t) = fixture();
    assert!(t.len() > 500);
    for w in t.windows(2) {
        let dt = w[1].t - w[0].t;
        assert!(dt > 0.0);
        let a = &w[0].world_from_camera;
        let b = &w[1].world_from_camera;
        let v = (b.translation.vector - a.translation.vector).norm() / dt;
        assert!(v <= 1.0 + 1e-9, "speed {v}");
        let ang = a.rotation.angle_to(&b.rotation) / dt;
        assert!(ang <= 1.0 + 1e-9, "turn rate {ang}");
    }
    for p in t {
        let z = p.world_from_camera.translation.vector.z;
        assert!((0.6..=1.2).contains(&z), "height {z}");
        // Optical axis close to horizontal (no roll, small pitch), camera y axis points down-ish.
        let down = p.world_from_camera.rotation * Vector3::y();
        assert!(down.z < -0.9);
    }
}

#[test]
fn no_camera_is_inside_furniture_or_walls() {
    let (w, t) = fixture();
    for p in t {
        let c = Point3::from(p.world_from_camera.translation.vector);
        assert!(
            w.is_traversable(c.x, c.y),
            "camera above non-traversable floor at {c:?}"
        );
        assert!(!w.point_in_solid(&c), "camera inside a solid at {c:?}");
        // A 25 cm disc around the robot is free.
        for k in 0..16 {
            let a = k as f64 * std::f64::consts::TAU / 16.0;
            assert!(w.is_traversable(c.x + 0.25 * a.cos(), c.y + 0.25 * a.sin()));
        }
    }
}

#[test]
fn the_trajectory_revisits_places_with_similar_views() {
    let (_, t) = fixture();
    // Pairs far apart in time (> 30 s), close in space (< 0.5 m) and view direction (< 20 deg).
    let mut pairs = 0;
    let step = 5;
    for i in (0..t.len()).step_by(step) {
        for j in (i..t.len()).step_by(step) {
            if t[j].t - t[i].t < 30.0 {
                continue;
            }
            let a = &t[i].world_from_camera;
            let b = &t[j].world_from_camera;
            let d = (a.translation.vector - b.translation.vector).norm();
            let za = a.rotation * Vector3::z();
            let zb = b.rotation * Vector3::z();
            if d < 0.5 && za.dot(&zb) > 20f64.to_radians().cos() {
                pairs += 1;
            }
        }
    }
    assert!(pairs >= 10, "only {pairs} revisit pairs");
}

#[test]
fn every_ground_truth_object_is_seen_by_some_frame() {
    let (w, t) = fixture();
    let k = Intrinsics::default();
    // Sample points of each object: box centre and the centres of its primitives (and its parts').
    let mut unseen = Vec::new();
    for o in w.objects() {
        let mut targets = vec![o.obb.center];
        let mut stack = vec![o.id];
        let mut family = BTreeSet::new();
        while let Some(id) = stack.pop() {
            family.insert(id.0);
            let ob = w.object(id).unwrap();
            for &p in &ob.primitives {
                let prim = &w.primitives()[p];
                let c = Point3::from(prim.world_from_local.translation.vector);
                targets.push(c);
                // Points just inside the corners of the primitive's box.
                for q in prim.corners() {
                    targets.push(c + (q - c) * 0.8);
                }
            }
            stack.extend(ob.parts.iter().copied());
        }
        let mut seen = false;
        'poses: for p in t.iter().step_by(2) {
            let cam_from_world = p.world_from_camera.inverse();
            for x in &targets {
                let pc = cam_from_world * x;
                let Some(px) = k.project(&pc) else { continue };
                let Some((u, v)) = k.pixel_of(&px) else {
                    continue;
                };
                if family.contains(&instance_at_pixel(w, &k, &p.world_from_camera, u, v)) {
                    seen = true;
                    break 'poses;
                }
            }
        }
        if !seen {
            unseen.push(format!("{} #{}", o.label, o.id.0));
        }
    }
    assert!(unseen.is_empty(), "never seen: {unseen:?}");
    // And in full instance masks: a subsampled trajectory at half resolution shows most instances.
    let kh = k.scaled(0.5);
    let mut ids = BTreeSet::new();
    for p in t.iter().step_by(20) {
        let f = render(w, &kh, &p.world_from_camera);
        ids.extend(f.instance.iter().copied().filter(|&i| i != 0));
    }
    assert!(
        ids.len() * 10 >= w.objects().len() * 9,
        "{} of {}",
        ids.len(),
        w.objects().len()
    );
}

#[test]
fn trajectory_is_deterministic_and_rejects_bad_parameters() {
    let (w, t) = fixture();
    assert_eq!(&w.trajectory(&TrajectoryParams::default()).unwrap(), t);
    let bad = TrajectoryParams {
        speed: -1.0,
        ..TrajectoryParams::default()
    };
    assert!(matches!(
        w.trajectory(&bad),
        Err(SimError::BadParameter { name: "speed", .. })
    ));
    let bad = TrajectoryParams {
        rate_hz: 0.0,
        ..TrajectoryParams::default()
    };
    assert!(w.trajectory(&bad).is_err());
}

#[test]
fn trajectories_exist_for_other_seeds() {
    for seed in 1..6 {
        let w = World::generate(&WorldParams {
            seed,
            ..WorldParams::default()
        })
        .unwrap();
        let t = w.trajectory(&TrajectoryParams::default());
        let t = t.unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let visited: BTreeSet<_> = t.iter().filter_map(|p| p.room).collect();
        assert_eq!(visited.len(), w.rooms().len(), "seed {seed}");
    }
}
