//! Oriented boxes: exact intersection volume vs scipy's HalfspaceIntersection + ConvexHull
//! (tests/peers/obb_iou.py) to 1e-6, fit properties.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use memory::obb::{
    BoxFit, OrientedBox, SUPPORT_SLACK, convex_hull_2d, min_area_rectangle, supported_rectangle,
};
use nalgebra::{Point2, Point3, Rotation3, Unit, Vector3};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_box(rng: &mut ChaCha8Rng, spread: f64) -> OrientedBox {
    let axis = Unit::new_normalize(Vector3::new(
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
        rng.random_range(-1.0..1.0),
    ));
    let rot = Rotation3::from_axis_angle(
        &axis,
        rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
    )
    .into_inner();
    OrientedBox {
        center: Point3::new(
            rng.random_range(-spread..spread),
            rng.random_range(-spread..spread),
            rng.random_range(-spread..spread),
        ),
        rotation: rot,
        extents: Vector3::new(
            rng.random_range(0.1..1.5),
            rng.random_range(0.1..1.5),
            rng.random_range(0.1..1.5),
        ),
    }
}

fn box_json(b: &OrientedBox) -> serde_json::Value {
    let r: Vec<f64> = (0..9).map(|i| b.rotation[(i / 3, i % 3)]).collect();
    serde_json::json!({"center": [b.center.x, b.center.y, b.center.z], "rotation": r, "extents": [b.extents.x, b.extents.y, b.extents.z]})
}

#[test]
fn intersection_matches_scipy_halfspace_peer() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut pairs = Vec::new();
    for i in 0..300 {
        let a = random_box(&mut rng, 0.6);
        let b = match i % 10 {
            0 => a, // identical: coincident faces
            1 => OrientedBox {
                extents: a.extents * 0.5,
                ..a
            }, // nested
            2 => OrientedBox {
                center: a.center + a.rotation.column(0) * a.extents.x,
                ..a
            }, // touching face
            3 => OrientedBox {
                center: a.center + a.rotation.column(2) * 0.3 * a.extents.z,
                ..a
            }, // sliding along an axis
            4 => OrientedBox::axis_aligned(a.center, a.extents), // axis-aligned vs rotated
            _ => random_box(&mut rng, 0.6),
        };
        pairs.push((a, b));
    }
    // clearly disjoint
    pairs.push((
        OrientedBox::axis_aligned(Point3::origin(), Vector3::repeat(1.0)),
        OrientedBox::axis_aligned(Point3::new(3.0, 0.0, 0.0), Vector3::repeat(1.0)),
    ));
    let input = serde_json::Value::Array(
        pairs
            .iter()
            .map(|(a, b)| serde_json::json!([box_json(a), box_json(b)]))
            .collect(),
    );
    let out: Vec<serde_json::Value> =
        serde_json::from_str(&common::run_peer("obb_iou.py", &[], &input.to_string())).unwrap();
    let mut worst = 0.0f64;
    for ((a, b), o) in pairs.iter().zip(&out) {
        let peer = o["inter"].as_f64().unwrap();
        let ours = a.intersection_volume(b);
        let err = (ours - peer).abs();
        worst = worst.max(err);
        assert!(
            err <= 1e-6,
            "intersection {ours} vs scipy {peer} for {a:?} {b:?}"
        );
        assert!((a.iou(b) - o["iou"].as_f64().unwrap()).abs() <= 1e-6);
    }
    eprintln!(
        "max |intersection - scipy| over {} pairs: {worst:e}",
        pairs.len()
    );
}

#[test]
fn known_volumes() {
    let a = OrientedBox::axis_aligned(Point3::origin(), Vector3::repeat(2.0));
    let b = OrientedBox::axis_aligned(Point3::new(1.0, 1.0, 1.0), Vector3::repeat(2.0));
    assert!((a.intersection_volume(&b) - 1.0).abs() < 1e-12);
    assert!((a.iou(&b) - 1.0 / 15.0).abs() < 1e-12);
    // a cube rotated 45 degrees about z inside a bigger cube: its own volume
    let r =
        Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_4).into_inner();
    let c = OrientedBox {
        center: Point3::origin(),
        rotation: r,
        extents: Vector3::repeat(1.0),
    };
    assert!((a.intersection_volume(&c) - 1.0).abs() < 1e-12);
    // same cube vs unit cube: octagon prism, area 2 (sqrt2 - 1) * ... = 8 (sqrt2-1)/4 per unit height
    let u = OrientedBox::axis_aligned(Point3::origin(), Vector3::repeat(1.0));
    let oct = 2.0 * (2f64.sqrt() - 1.0);
    assert!(
        (u.intersection_volume(&c) - oct).abs() < 1e-12,
        "{}",
        u.intersection_volume(&c)
    );
}

#[test]
fn calipers_find_min_area_rectangle() {
    // rotated rectangle 3 x 1: min area 3
    let t = 0.4f64;
    let pts: Vec<Point2<f64>> = [
        (-1.5, -0.5),
        (1.5, -0.5),
        (1.5, 0.5),
        (-1.5, 0.5),
        (0.0, 0.0),
        (1.0, 0.2),
    ]
    .iter()
    .map(|&(x, y)| Point2::new(t.cos() * x - t.sin() * y, t.sin() * x + t.cos() * y))
    .collect();
    let hull = convex_hull_2d(pts);
    assert_eq!(hull.len(), 4);
    let (_, area) = min_area_rectangle(&hull);
    assert!((area - 3.0).abs() < 1e-9);
}

fn cloud(seed: u64, n: usize) -> Vec<Point3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let b = random_box(&mut rng, 2.0);
    (0..n)
        .map(|_| {
            let l = Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
            );
            b.center + b.rotation * l.component_mul(&b.extents)
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn iou_is_symmetric_bounded_and_one_on_self(seed in 0u64..10_000) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let a = random_box(&mut rng, 0.5);
        let b = random_box(&mut rng, 0.5);
        let ab = a.iou(&b);
        prop_assert!((ab - b.iou(&a)).abs() < 1e-9);
        prop_assert!((0.0..=1.0 + 1e-12).contains(&ab));
        prop_assert!((a.iou(&a) - 1.0).abs() < 1e-9);
        prop_assert!(a.intersection_volume(&b) <= a.volume().min(b.volume()) + 1e-9);
    }

    #[test]
    fn fitted_boxes_contain_points_and_min_volume_is_tighter(seed in 0u64..10_000) {
        let pts = cloud(seed, 200);
        let pca = OrientedBox::fit(&pts, BoxFit::Pca, &Vector3::z()).unwrap();
        let tight = OrientedBox::fit(&pts, BoxFit::MinVolume, &Vector3::z()).unwrap();
        let grown = |b: &OrientedBox| OrientedBox { extents: b.extents.add_scalar(1e-9), ..*b };
        for p in &pts {
            prop_assert!(grown(&pca).contains(p));
            prop_assert!(grown(&tight).contains(p));
        }
        prop_assert!(tight.volume() <= pca.volume() / memory::obb::GRAVITY_PRIOR + 1e-12);
        let upright = OrientedBox::fit_with_vertical(&pts, &Vector3::z()).unwrap();
        prop_assert!(tight.volume() <= upright.volume() + 1e-12);
        prop_assert!((tight.rotation.determinant() - 1.0).abs() < 1e-9);
    }
}

#[test]
fn min_volume_recovers_yawed_box_from_its_corners_and_faces() {
    // points on the surface of a yawed, gravity-aligned 2 x 1 x 0.5 box: PCA may tilt, the tight
    // fit with the world vertical recovers the true volume
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.7).into_inner();
    let b = OrientedBox {
        center: Point3::new(1.0, 2.0, 0.25),
        rotation: r,
        extents: Vector3::new(2.0, 1.0, 0.5),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut pts: Vec<Point3<f64>> = b.corners().to_vec();
    for _ in 0..500 {
        let mut l = Vector3::new(
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
        );
        let k = rng.random_range(0..3usize);
        l[k] = if rng.random_bool(0.5) { 0.5 } else { -0.5 };
        pts.push(b.center + r * l.component_mul(&b.extents));
    }
    let tight = OrientedBox::fit(&pts, BoxFit::MinVolume, &Vector3::z()).unwrap();
    assert!(
        (tight.volume() - b.volume()).abs() < 1e-9,
        "{} vs {}",
        tight.volume(),
        b.volume()
    );
    assert!(tight.iou(&b) > 1.0 - 1e-9);
}

/// Found by the stove query: a PCA box whose top face lies (within rounding) on the GT box's
/// top face, rotated by a tiny angle, was double counted (IoU 1.098).
#[test]
fn regression_nearly_coincident_faces_count_once() {
    let gt = OrientedBox::axis_aligned(Point3::new(0.4, 0.3, 0.45), Vector3::new(0.8, 0.6, 0.9));
    for angle in [0.0, 1e-13, 1e-10, 1e-8, 1e-6] {
        let r = Rotation3::from_euler_angles(angle, -angle, 0.5 * angle).into_inner();
        let est = OrientedBox {
            center: Point3::new(0.3995, 0.233, 0.9 - 0.385),
            rotation: r,
            extents: Vector3::new(0.778, 0.466, 0.77),
        };
        let iou = est.iou(&gt);
        let expect = est.volume() / gt.volume();
        assert!(
            (iou - expect).abs() < 1e-5,
            "angle {angle}: {iou} vs {expect}"
        );
    }
}

#[test]
fn l_shaped_views_get_face_aligned_boxes() {
    // one view of a 1.0 x 0.6 x 2.0 m wardrobe turned by 0.3 rad: its front and side faces, an L
    // in the footprint whose hull is a right triangle; the rectangle along the hypotenuse has
    // the same area as the face-aligned one, and the sides carry the points only for the latter
    let yaw = 0.3f64;
    let (c, s) = (yaw.cos(), yaw.sin());
    let mut pts = Vec::new();
    for i in 0..=40 {
        for k in 0..=20 {
            let z = 2.0 * f64::from(k) / 20.0;
            let a = f64::from(i) / 40.0;
            for (x, y) in [(a, 0.0), (1.0, 0.6 * a)] {
                pts.push(Point3::new(c * x - s * y, s * x + c * y, z));
            }
        }
    }
    let p2: Vec<Point2<f64>> = pts.iter().map(|p| Point2::new(p.x, p.y)).collect();
    let hull = convex_hull_2d(p2.clone());
    let u = supported_rectangle(&hull, &p2, SUPPORT_SLACK);
    let along_face = (u.x * c + u.y * s).abs().max((-u.x * s + u.y * c).abs());
    assert!(along_face > 1.0 - 1e-9, "direction {u:?}");
    let b = OrientedBox::fit(&pts, BoxFit::MinVolume, &Vector3::z()).unwrap();
    let truth = OrientedBox {
        center: Point3::new(c * 0.5 - s * 0.3, s * 0.5 + c * 0.3, 1.0),
        rotation: *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix(),
        extents: Vector3::new(1.0, 0.6, 2.0),
    };
    assert!(b.iou(&truth) > 0.999, "IoU {}", b.iou(&truth));
    // without slack the calipers may take either of the tied rectangles
    let (_, area) = min_area_rectangle(&hull);
    assert!((area - 0.6).abs() < 1e-9);
}

/// Standard normal sample (Box-Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = rng.random_range(f64::EPSILON..1.0);
    let v: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// Points uniform in `truth`, each moved along its ray from `camera` by relative depth noise
/// `sigma` (the sim GFM's noise model), with the covariance that noise gives them.
fn noisy_box_cloud(
    truth: &OrientedBox,
    camera: &Point3<f64>,
    sigma: f64,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> (Vec<Point3<f64>>, nalgebra::Matrix3<f64>) {
    let mut pts = Vec::with_capacity(n);
    let mut moment = nalgebra::Matrix3::zeros();
    for _ in 0..n {
        let l = Vector3::new(
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
        );
        let p = truth.center + truth.rotation * l.component_mul(&truth.extents);
        let q = camera + (p - camera) * (1.0 + sigma * normal(rng));
        moment += (q - camera) * (q - camera).transpose();
        pts.push(q);
    }
    (pts, moment * (sigma * sigma / n as f64))
}

/// A 5.4 x 1 x 5.4 cm washer 2 m in front of the camera, its thin side along the view, under 1 %
/// depth noise (2 cm along the ray), 300 points: the fitted box is more than 9 cm deep on each of
/// 20 draws. Shrunk by the noise it is at most 6 cm deep on each and 3 cm at the median (the
/// spread left is the sampling error of the variance, `N sqrt(2 / n)`, which is of the order of
/// the washer's own `w^2 / 12`), its face within 3 % of 5.4 cm and its centre within 3 mm of the
/// truth. A 1 m cube under the same noise keeps its extents within 1 %, and zero noise leaves a
/// box as it was.
#[test]
fn shrinking_by_the_depth_noise_recovers_a_thin_part() {
    let camera = Point3::new(0.0, 0.0, 0.9);
    let washer = OrientedBox {
        center: Point3::new(0.1, 2.0, 0.9),
        rotation: nalgebra::Matrix3::identity(),
        extents: Vector3::new(0.054, 0.01, 0.054),
    };
    // the noise lies along the view (about world y): the thin axis is the one nearest y
    let thin = |b: &OrientedBox| {
        (0..3)
            .max_by(|&a, &c| {
                let da = b.rotation.column(a).y.abs();
                let dc = b.rotation.column(c).y.abs();
                da.total_cmp(&dc)
            })
            .unwrap()
    };
    let mut depths = Vec::new();
    for seed in 0..20 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (pts, noise) = noisy_box_cloud(&washer, &camera, 0.01, 300, &mut rng);
        let fitted = OrientedBox::fit_with_vertical(&pts, &Vector3::z()).unwrap();
        assert!(
            fitted.extents[thin(&fitted)] > 0.09,
            "seed {seed}: {:?}",
            fitted.extents
        );
        let shrunk = fitted.shrink_by_noise(&pts, &noise);
        let k = thin(&shrunk);
        assert!(
            shrunk.extents[k] <= 0.06,
            "seed {seed}: {:?}",
            shrunk.extents
        );
        depths.push(shrunk.extents[k]);
        for j in (0..3).filter(|&j| j != k) {
            assert!(
                (shrunk.extents[j] / 0.054 - 1.0).abs() < 0.03,
                "seed {seed}: {:?}",
                shrunk.extents
            );
        }
        assert!(
            (shrunk.center - washer.center).norm() < 0.003,
            "seed {seed}: {}",
            shrunk.center
        );
    }
    depths.sort_by(f64::total_cmp);
    assert!(depths[10] <= 0.03, "{depths:?}");
    let cube = OrientedBox {
        center: Point3::new(0.0, 2.0, 0.9),
        rotation: nalgebra::Matrix3::identity(),
        extents: Vector3::repeat(1.0),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (pts, noise) = noisy_box_cloud(&cube, &camera, 0.01, 2000, &mut rng);
    let fitted = OrientedBox::fit(&pts, BoxFit::Pca, &Vector3::z()).unwrap();
    let shrunk = fitted.shrink_by_noise(&pts, &noise);
    for j in 0..3 {
        assert!(
            (shrunk.extents[j] / fitted.extents[j] - 1.0).abs() < 0.01,
            "{:?} -> {:?}",
            fitted.extents,
            shrunk.extents
        );
    }
    assert_eq!(
        fitted.shrink_by_noise(&pts, &nalgebra::Matrix3::zeros()),
        fitted
    );
}
