//! Submap alignment estimators on synthetic overlap frames with known transforms and outliers.

#![allow(clippy::expect_used, clippy::unwrap_used)]

use nalgebra::{DVector, Matrix3, Matrix4, Vector3, Vector4};
use sl4_graph::align::{
    OverlapPixel, RansacConfig, ScaleAlignConfig, ScaleSource, k4, ransac_homography,
    scale_only_alignment,
};
use sl4_graph::lie::{LieGroup, SL4};

struct Lcg(u64);
impl Lcg {
    fn uniform(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.uniform()
    }
}

fn intrinsics(f: f64, cx: f64, cy: f64) -> Matrix3<f64> {
    Matrix3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0)
}

fn overlap(n: usize, scale: f64, rng: &mut Lcg) -> Vec<OverlapPixel> {
    (0..n)
        .map(|i| {
            let p_curr = Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(1.0, 4.0),
            );
            let mut p_prev = p_curr * scale * (1.0 + rng.range(-0.01, 0.01));
            let mut conf_prev = rng.range(2.0, 5.0);
            // 20 % unconfident pixels carry garbage depth
            if i % 5 == 0 {
                p_prev *= 7.0;
                conf_prev = 0.5;
            }
            OverlapPixel {
                p_prev,
                p_curr,
                conf_prev,
                conf_curr: rng.range(2.0, 5.0),
            }
        })
        .collect()
}

#[test]
fn scale_only_recovers_scale_and_builds_h() {
    let mut rng = Lcg(1);
    let px = overlap(400, 1.7, &mut rng);
    let kp = intrinsics(500.0, 320.0, 240.0);
    let kc = intrinsics(480.0, 318.0, 242.0);
    let a = scale_only_alignment(&kp, &kc, &px, 1.0, 1.0, None, &ScaleAlignConfig::default())
        .expect("align");
    assert_eq!(a.source, ScaleSource::ConfidentInBoth);
    assert_eq!(a.points_used, 320);
    assert!((a.scale - 1.7).abs() < 0.01, "scale {}", a.scale);
    let raw = k4(&kp).try_inverse().unwrap()
        * k4(&kc)
        * Matrix4::from_diagonal(&Vector4::new(a.scale, a.scale, a.scale, 1.0));
    let expect = SL4::from_matrix(raw).unwrap();
    assert!((a.h.matrix() - expect.matrix()).amax() < 1e-12);
    assert!((a.h.matrix().determinant() - 1.0).abs() < 1e-12);
}

#[test]
fn scale_only_falls_back_in_order() {
    let mut rng = Lcg(2);
    let k = intrinsics(500.0, 320.0, 240.0);
    let cfg = ScaleAlignConfig::default();
    // nobody confident in the current submap -> confident in either
    let mut px = overlap(100, 2.0, &mut rng);
    for p in &mut px {
        p.conf_curr = 0.0;
    }
    let a = scale_only_alignment(&k, &k, &px, 1.0, 1.0, None, &cfg).expect("align");
    assert_eq!(a.source, ScaleSource::ConfidentInEither);
    assert!((a.scale - 2.0).abs() < 0.02);
    // nobody confident at all -> all valid pixels (median still robust to the 20 % garbage)
    for p in &mut px {
        p.conf_prev = 0.0;
    }
    let a = scale_only_alignment(&k, &k, &px, 1.0, 1.0, None, &cfg).expect("align");
    assert_eq!(a.source, ScaleSource::AllValid);
    assert!((a.scale - 2.0).abs() < 0.05);
    // nothing valid -> unit scale
    for p in &mut px {
        p.p_curr = Vector3::new(f64::NAN, 0.0, 0.0);
    }
    let a = scale_only_alignment(&k, &k, &px, 1.0, 1.0, None, &cfg).expect("align");
    assert_eq!(a.source, ScaleSource::UnitScale);
    assert_eq!(a.scale, 1.0);
}

fn dehom(h: &Matrix4<f64>, p: &Vector3<f64>) -> Vector3<f64> {
    let y = h * p.push(1.0);
    y.xyz() / y.w
}

#[test]
fn ransac_homography_recovers_h_with_outliers() {
    let mut rng = Lcg(3);
    let xi = DVector::from_fn(15, |i, _| 0.08 * (((i * 5 + 1) % 7) as f64 - 3.0) / 3.0);
    let truth = SL4::exp(&xi);
    let n = 300;
    let mut src = Vec::new();
    let mut dst = Vec::new();
    let mut outlier = Vec::new();
    for i in 0..n {
        let p = Vector3::new(
            rng.range(-2.0, 2.0),
            rng.range(-2.0, 2.0),
            rng.range(1.0, 5.0),
        );
        let mut q = dehom(truth.matrix(), &p);
        if i % 3 == 0 {
            q += Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            );
            outlier.push(true);
        } else {
            q += Vector3::new(
                rng.range(-1e-3, 1e-3),
                rng.range(-1e-3, 1e-3),
                rng.range(-1e-3, 1e-3),
            );
            outlier.push(false);
        }
        src.push(p);
        dst.push(q);
    }
    let est = ransac_homography(&src, &dst, &RansacConfig::default()).expect("ransac");
    let inliers_true = outlier.iter().filter(|o| !**o).count();
    let wrong = est.inliers.iter().filter(|&&i| outlier[i]).count();
    assert!(
        est.inliers.len() >= inliers_true - 2,
        "{} of {inliers_true}",
        est.inliers.len()
    );
    assert!(wrong <= 3, "{wrong} outliers accepted");
    assert!(est.rms < 2e-3, "rms {}", est.rms);
    assert!((est.h.matrix().determinant() - 1.0).abs() < 1e-9);
    // transfer of fresh points agrees with the truth
    for k in 0..20 {
        let f = k as f64;
        let p = Vector3::new((f * 0.3).sin(), (f * 0.7).cos(), 2.0 + 0.1 * f);
        let e = (dehom(est.h.matrix(), &p) - dehom(truth.matrix(), &p)).norm();
        assert!(e < 5e-3, "transfer error {e}");
    }
}

#[test]
fn ransac_rejects_too_few_matches() {
    let p = vec![Vector3::new(1.0, 2.0, 3.0); 4];
    assert!(ransac_homography(&p, &p, &RansacConfig::default()).is_err());
    assert!(ransac_homography(&p, &p[..3], &RansacConfig::default()).is_err());
}
