//! Back-projection, pixel conventions, projective transforms and outlier removal.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use memory::cloud::{
    CloudParams, backproject_mask, small_clusters, statistical_outliers, transform_point,
};
use memory::{FloatImage, Intrinsics, Mask, MemoryError, PixelCentre};
use nalgebra::{Matrix4, Point3, Vector3};

fn intr(pc: PixelCentre) -> Intrinsics {
    Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: 32.0,
        cy: 24.0,
        width: 64,
        height: 48,
        pixel_centre: pc,
    }
}

fn full_mask() -> Mask {
    let mut m = Mask::new(64, 48, vec![false; 64 * 48]).unwrap();
    for v in 10..38 {
        for u in 10..54 {
            m.data[v * 64 + u] = true;
        }
    }
    m
}

#[test]
fn plane_backprojects_to_its_depth_with_pixel_convention() {
    let depth = FloatImage::new(64, 48, vec![2.0; 64 * 48]).unwrap();
    let p = CloudParams {
        erode_radius: 0,
        ..CloudParams::default()
    };
    for pc in [PixelCentre::Integer, PixelCentre::Half] {
        let k = intr(pc);
        let c = backproject_mask(
            &full_mask(),
            &depth,
            None,
            0.0,
            &k,
            &Matrix4::identity(),
            &p,
        )
        .unwrap();
        assert_eq!(c.world.len(), 44 * 28);
        let min_x = c.camera.iter().map(|q| q.x).fold(f64::INFINITY, f64::min);
        let o = pc.offset();
        assert!(
            (min_x - (10.0 + o - 32.0) * 2.0 / 100.0).abs() < 1e-12,
            "{pc:?}"
        );
        assert!(c.world.iter().all(|q| (q.z - 2.0).abs() < 1e-12));
        // projecting back lands on the same pixel
        let q = k.backproject(17, 30, 2.0);
        assert_eq!(k.project_to_pixel(&q.coords), Some((17, 30)));
    }
}

#[test]
fn erosion_confidence_and_invalid_depth_are_honoured() {
    let mut depth = FloatImage::new(64, 48, vec![2.0; 64 * 48]).unwrap();
    depth.data[20 * 64 + 20] = f32::NAN;
    let conf = FloatImage::new(
        64,
        48,
        (0..64 * 48)
            .map(|i| if (i % 64) < 30 { 0.1 } else { 0.9 })
            .collect(),
    )
    .unwrap();
    let p = CloudParams {
        erode_radius: 2,
        ..CloudParams::default()
    };
    let c = backproject_mask(
        &full_mask(),
        &depth,
        Some(&conf),
        0.5,
        &intr(PixelCentre::Integer),
        &Matrix4::identity(),
        &p,
    )
    .unwrap();
    // eroded: u in 12..52, v in 12..36; confident: u >= 30
    assert_eq!(c.world.len(), (52 - 30) * (36 - 12));
    let bad = Mask::new(32, 48, vec![true; 32 * 48]).unwrap();
    assert!(matches!(
        backproject_mask(
            &bad,
            &depth,
            None,
            0.0,
            &intr(PixelCentre::Integer),
            &Matrix4::identity(),
            &p
        ),
        Err(MemoryError::SizeMismatch { .. })
    ));
    // an empty mask gives an empty cloud, not an error
    let empty = Mask::new(64, 48, vec![false; 64 * 48]).unwrap();
    assert!(
        backproject_mask(
            &empty,
            &depth,
            None,
            0.0,
            &intr(PixelCentre::Integer),
            &Matrix4::identity(),
            &p
        )
        .unwrap()
        .world
        .is_empty()
    );
}

#[test]
fn sl4_transform_is_applied_projectively() {
    // a projective map with non-trivial last row, det normalized to 1
    let mut h: Matrix4<f64> = Matrix4::new(
        1.1, 0.1, 0.0, 0.3, 0.0, 0.9, 0.05, -0.2, 0.02, 0.0, 1.0, 0.1, 0.01, 0.02, 0.0, 1.0,
    );
    let d: f64 = h.determinant();
    h /= d.powf(0.25);
    let p = Point3::new(0.3, -0.2, 2.0);
    let q = transform_point(&h, &p).unwrap();
    let x = h * nalgebra::Vector4::new(p.x, p.y, p.z, 1.0);
    assert!((q - Point3::new(x.x / x.w, x.y / x.w, x.z / x.w)).norm() < 1e-12);
    // a point mapped to infinity is dropped
    let mut sing = Matrix4::identity();
    sing[(3, 2)] = -0.5;
    assert!(transform_point(&sing, &Point3::new(0.0, 0.0, 2.0)).is_none());
    let depth = FloatImage::new(64, 48, vec![2.0; 64 * 48]).unwrap();
    let c = backproject_mask(
        &full_mask(),
        &depth,
        None,
        0.0,
        &intr(PixelCentre::Integer),
        &h,
        &CloudParams::default(),
    )
    .unwrap();
    for (pc, pw) in c.camera.iter().zip(&c.world) {
        assert!((transform_point(&h, pc).unwrap() - pw).norm() < 1e-12);
    }
}

#[test]
fn flying_pixels_and_small_clusters_are_removed() {
    // a plane at 2 m with a mask that bleeds onto a far background (10 px column at 6 m) and a few
    // isolated flying pixels between them
    let mut depth = FloatImage::new(64, 48, vec![2.0; 64 * 48]).unwrap();
    for v in 0..48 {
        for u in 0..64 {
            if u >= 52 {
                depth.data[v * 64 + u] = 6.0;
            }
        }
    }
    for (u, v, d) in [(20, 20, 3.5), (25, 30, 4.0), (40, 15, 1.2)] {
        depth.data[v * 64 + u] = d;
    }
    let mut mask = full_mask();
    for v in 10..38 {
        for u in 52..56 {
            mask.data[v * 64 + u] = true;
        }
    }
    let p = CloudParams {
        erode_radius: 0,
        ..CloudParams::default()
    };
    let c = backproject_mask(
        &mask,
        &depth,
        None,
        0.0,
        &intr(PixelCentre::Integer),
        &Matrix4::identity(),
        &p,
    )
    .unwrap();
    assert!(
        c.world.iter().all(|q| (q.z - 2.0).abs() < 1e-9),
        "only the 2 m plane survives"
    );
    assert!(c.world.len() >= 42 * 28 - 3 - 10, "{}", c.world.len());
}

#[test]
fn filters_on_raw_clouds() {
    let mut pts: Vec<Point3<f64>> = (0..400)
        .map(|i| Point3::new((i % 20) as f64 * 0.01, (i / 20) as f64 * 0.01, 0.0))
        .collect();
    pts.push(Point3::new(0.1, 0.1, 0.5));
    let keep = statistical_outliers(&pts, 8, 2.0, 0.02, 0.03);
    assert!(!keep[400] && keep[..400].iter().all(|&k| k));
    // a second cluster of 5 points far away
    for i in 0..5 {
        pts.push(Point3::new(2.0 + 0.01 * i as f64, 0.0, 0.0));
    }
    let keep = small_clusters(&pts, 0.03, 0.1);
    assert!(keep[..400].iter().all(|&k| k) && keep[401..].iter().all(|&k| !k));
    let _ = Vector3::<f64>::zeros();
}

#[test]
fn small_masks_are_eroded_less() {
    // a 7 x 7 px part (what a 5 cm washer covers at 0.7 m with f = 100): a 2 px erosion leaves
    // 9 pixels, below min_points; the rule falls back to 1 px (25 pixels, 51 % of the mask)
    let depth = FloatImage::new(64, 48, vec![2.0; 64 * 48]).unwrap();
    let mut small = Mask::new(64, 48, vec![false; 64 * 48]).unwrap();
    for v in 20..27 {
        for u in 30..37 {
            small.data[v * 64 + u] = true;
        }
    }
    let k = intr(PixelCentre::Integer);
    let run = |m: &Mask, p: &CloudParams| {
        backproject_mask(m, &depth, None, 0.0, &k, &Matrix4::identity(), p)
            .unwrap()
            .world
            .len()
    };
    let p = CloudParams {
        erode_radius: 2,
        ..CloudParams::default()
    };
    assert_eq!(p.min_points, 10);
    assert_eq!(run(&small, &p), 25);
    // the fixed 2 px erosion (keep fraction 0, min_points 1) leaves the 3 x 3 core
    let fixed = CloudParams {
        erode_min_keep: 0.0,
        min_points: 1,
        ..p
    };
    assert_eq!(run(&small, &fixed), 9);
    // a mask too small for any erosion is used whole
    let mut tiny = Mask::new(64, 48, vec![false; 64 * 48]).unwrap();
    for v in 20..24 {
        for u in 30..34 {
            tiny.data[v * 64 + u] = true;
        }
    }
    assert_eq!(run(&tiny, &p), 16);
    // a large mask keeps the full 2 px erosion
    assert_eq!(run(&full_mask(), &p), (54 - 10 - 4) * (38 - 10 - 4));
}

#[test]
fn default_keeps_the_silhouette_and_drops_pixels_off_the_surface() {
    // a 9 x 9 px part at 2 m in front of a wall at 2.5 m; the mask bleeds 1 px onto the wall on
    // its right and one pixel inside mixes both depths (a flying pixel)
    let mut depth = FloatImage::new(64, 48, vec![2.5; 64 * 48]).unwrap();
    let mut mask = Mask::new(64, 48, vec![false; 64 * 48]).unwrap();
    for v in 20..29 {
        for u in 30..40 {
            mask.data[v * 64 + u] = true;
            if u < 39 {
                depth.data[v * 64 + u] = 2.0;
            }
        }
    }
    depth.data[24 * 64 + 38] = 2.25;
    let k = intr(PixelCentre::Integer);
    let p = CloudParams::default();
    assert_eq!(p.erode_radius, 0);
    let c = backproject_mask(&mask, &depth, None, 0.0, &k, &Matrix4::identity(), &p).unwrap();
    // every part pixel but the flying one, none of the wall
    assert_eq!(c.world.len(), 81 - 1);
    assert!(c.world.iter().all(|q| (q.z - 2.0).abs() < 1e-9));
    let (lo, hi) = c
        .world
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, q| {
            (a.0.min(q.x), a.1.max(q.x))
        });
    // the part spans pixel centres 30..=38: 8 px at 2 m / f
    assert!((hi - lo - 8.0 * 2.0 / k.fx).abs() < 1e-9, "{}", hi - lo);
    // a 2 px erosion keeps 5 x 5 of it
    let eroded = CloudParams {
        erode_radius: 2,
        erode_min_keep: 0.0,
        ..p
    };
    let c = backproject_mask(&mask, &depth, None, 0.0, &k, &Matrix4::identity(), &eroded).unwrap();
    assert!(c.world.len() <= 30, "{}", c.world.len());
}

#[test]
fn plane_depth_removes_per_pixel_noise_of_a_slanted_plane() {
    use rand::{RngExt, SeedableRng};
    // a plane slanted in depth (z = 2 + 0.5 x), 1 % uniform-ish noise per pixel
    let k = intr(PixelCentre::Integer);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut clean = vec![f32::NAN; 64 * 48];
    let mut noisy = vec![f32::NAN; 64 * 48];
    for v in 0..48u32 {
        for u in 0..64u32 {
            // ray (a, b, 1): z = 2 + 0.5 x = 2 + 0.5 a z  =>  z = 2 / (1 - 0.5 a)
            let a = (f64::from(u) - k.cx) / k.fx;
            let z = 2.0 / (1.0 - 0.5 * a);
            let i = (v * 64 + u) as usize;
            clean[i] = z as f32;
            let e: f64 = rng.random::<f64>() * 2.0 - 1.0;
            noisy[i] = (z * (1.0 + 0.017 * e)) as f32;
        }
    }
    let mut mask = Mask::new(64, 48, vec![false; 64 * 48]).unwrap();
    for v in 10..38 {
        for u in 10..54 {
            mask.data[v * 64 + u] = true;
        }
    }
    let run = |d: &[f32], p: &CloudParams| {
        let d = FloatImage::new(64, 48, d.to_vec()).unwrap();
        backproject_mask(&mask, &d, None, 0.0, &k, &Matrix4::identity(), p).unwrap()
    };
    // distance of points to the plane z = 2 + 0.5 x
    let err = |c: &memory::cloud::MaskCloud| {
        let e: Vec<f64> = c
            .camera
            .iter()
            .map(|q| (q.z - 2.0 - 0.5 * q.x).abs() / (1.0f64 + 0.25).sqrt())
            .collect();
        (
            e.iter().sum::<f64>() / e.len() as f64,
            e.iter().cloned().fold(0.0, f64::max),
        )
    };
    let p = CloudParams {
        plane_depth: true,
        ..CloudParams::default()
    };
    // exact on the clean plane, including the one-sided windows at the mask's edges
    let (_, max) = err(&run(&clean, &p));
    assert!(max < 1e-5, "{max}");
    let raw = CloudParams::default();
    assert!(!raw.plane_depth);
    let (mean_raw, _) = err(&run(&noisy, &raw));
    let (mean_fit, _) = err(&run(&noisy, &p));
    assert!(mean_fit < 0.5 * mean_raw, "{mean_fit} vs {mean_raw}");
}

/// The plane depth against a direct reference: for every sampled pixel, the median `m` of the
/// usable depths in its `(2w+1)^2` window (sorted, index `len / 2`), the pixel dropped when
/// `|d - m| > tol m`, else the depth at the window centre of the least-squares plane
/// `1/d = a + b du + c dv` through the window pixels within `tol m` of `m`, solved by SVD. On
/// noisy depth across a step edge with scattered flying pixels (so that the exact shortcuts, the
/// median and the removal of the pixels that fail the test all run), to 1e-6 relative.
#[test]
fn plane_depth_matches_a_direct_least_squares_reference_across_a_step() {
    use nalgebra::{DMatrix, DVector};
    use rand::{RngExt, SeedableRng};
    let k = intr(PixelCentre::Integer);
    let (w, h) = (64usize, 48usize);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let mut depth = vec![f32::NAN; w * h];
    for v in 0..h {
        for u in 0..w {
            // a slanted plane, a 20 % step at u = 30, noise uniform in +-4 % (a window spans
            // about the test's 5 %, so the exact shortcut decides and some pixels fail)
            let base = if u < 30 { 2.0 } else { 2.4 } + 0.004 * u as f64 - 0.003 * v as f64;
            let e: f64 = rng.random::<f64>() * 2.0 - 1.0;
            depth[v * w + u] = (base * (1.0 + 0.04 * e)) as f32;
            // and scattered flying pixels, which the median test drops
            if (v * w + u) % 37 == 0 {
                depth[v * w + u] = 3.0;
            }
        }
    }
    let mask = full_mask();
    let p = CloudParams {
        plane_depth: true,
        depth_edge_window: 4,
        sor_neighbours: 1_000_000, // no outlier removal: every sampled pixel is compared
        ..CloudParams::default()
    };
    let img = FloatImage::new(64, 48, depth.clone()).unwrap();
    let c = backproject_mask(&mask, &img, None, 0.0, &k, &Matrix4::identity(), &p).unwrap();
    let (win, tol) = (4i64, p.depth_edge_tolerance);
    let usable = |u: i64, v: i64| {
        u >= 0 && v >= 0 && u < w as i64 && v < h as i64 && mask.data[v as usize * w + u as usize]
    };
    let mut expected = std::collections::BTreeMap::new();
    let (mut dropped, mut fitted) = (0usize, 0usize);
    for v in 0..h as i64 {
        for u in 0..w as i64 {
            if !usable(u, v) {
                continue;
            }
            let d = f64::from(depth[v as usize * w + u as usize]);
            let mut win_px = Vec::new();
            for dv in -win..=win {
                for du in -win..=win {
                    if usable(u + du, v + dv) {
                        win_px.push((
                            du,
                            dv,
                            f64::from(depth[(v + dv) as usize * w + (u + du) as usize]),
                        ));
                    }
                }
            }
            let mut ds: Vec<f64> = win_px.iter().map(|x| x.2).collect();
            ds.sort_by(f64::total_cmp);
            let m = ds[ds.len() / 2];
            if (d - m).abs() > tol * m {
                dropped += 1;
                continue;
            }
            let rows: Vec<_> = win_px
                .iter()
                .filter(|x| (x.2 - m).abs() <= tol * m)
                .collect();
            let a = DMatrix::from_fn(rows.len(), 3, |i, j| match j {
                0 => 1.0,
                1 => rows[i].0 as f64,
                _ => rows[i].1 as f64,
            });
            let b = DVector::from_iterator(rows.len(), rows.iter().map(|x| 1.0 / x.2));
            let x = a.svd(true, true).solve(&b, 1e-12).unwrap();
            fitted += 1;
            expected.insert((u, v), 1.0 / x[0]);
        }
    }
    assert!(
        dropped > 0 && fitted > 500,
        "{dropped} dropped, {fitted} fitted"
    );
    assert_eq!(c.camera.len(), fitted);
    for q in &c.camera {
        let (u, v) = (
            (q.x / q.z * k.fx + k.cx).round() as i64,
            (q.y / q.z * k.fy + k.cy).round() as i64,
        );
        let e = expected[&(u, v)];
        assert!(((q.z - e) / e).abs() < 1e-6, "({u}, {v}): {} vs {e}", q.z);
    }
}
