//! The public API as an outside user gets it: typed errors that leave statistics unchanged,
//! the small-sample rules, the sampler's moments, batch fits.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vmf::special::mean_resultant_length_pair;
use vmf::{Vmf, VmfError, VmfPrior, VmfStats, fit_batch, fit_batch_regularized};

#[test]
fn bad_vectors_are_rejected_and_leave_stats_unchanged() {
    let mut s = VmfStats::new(4);
    s.push(&[1.0, 2.0, 0.0, -1.0]).unwrap();
    s.push_weighted(&[0.5, 0.0, 0.0, 1.0], 2.5).unwrap();
    let before = s.clone();
    assert!(matches!(
        s.push(&[1.0, f32::NAN, 0.0, 0.0]),
        Err(VmfError::NonFinite { index: 1, .. })
    ));
    assert!(matches!(
        s.push(&[1.0, 0.0, f32::INFINITY, 0.0]),
        Err(VmfError::NonFinite { index: 2, .. })
    ));
    assert!(matches!(
        s.push(&[f32::NEG_INFINITY, 0.0, 0.0, 0.0]),
        Err(VmfError::NonFinite { index: 0, .. })
    ));
    assert_eq!(s.push(&[0.0; 4]), Err(VmfError::ZeroVector));
    assert_eq!(
        s.push(&[1.0; 3]),
        Err(VmfError::DimensionMismatch {
            expected: 4,
            got: 3
        })
    );
    assert_eq!(
        s.push_weighted(&[1.0; 4], 0.0),
        Err(VmfError::InvalidWeight(0.0))
    );
    assert!(matches!(
        s.push_weighted(&[1.0; 4], f64::NAN),
        Err(VmfError::InvalidWeight(_))
    ));
    assert_eq!(
        s.push_weighted(&[1.0; 4], -1.0),
        Err(VmfError::InvalidWeight(-1.0))
    );
    assert!(matches!(
        s.remove(&[f32::NAN; 4]),
        Err(VmfError::NonFinite { .. })
    ));
    assert!(matches!(
        s.remove_weighted(&[1.0; 4], 100.0),
        Err(VmfError::RemoveTooMuch { .. })
    ));
    assert!(matches!(
        s.merge(&VmfStats::new(5)),
        Err(VmfError::DimensionMismatch {
            expected: 4,
            got: 5
        })
    ));
    assert_eq!(s, before, "a rejected input must not change the statistics");
    let mut empty = VmfStats::new(4);
    assert!(matches!(
        empty.remove(&[1.0; 4]),
        Err(VmfError::RemoveTooMuch { count: 0, .. })
    ));
    assert_eq!(empty, VmfStats::new(4));
}

#[test]
fn small_samples_have_no_mle_but_a_regularized_fit() {
    let d = 64;
    let view = common::mean_direction(d, 1);
    let prior = VmfPrior::default();
    // empty
    let s = VmfStats::new(d);
    assert_eq!(s.fit(), Err(VmfError::Empty));
    assert_eq!(s.fit_regularized(&prior), Err(VmfError::Empty));
    // one view: R_bar = 1
    let mut s = VmfStats::new(d);
    s.push(&view).unwrap();
    assert!(matches!(s.fit(), Err(VmfError::NoMle { count: 1, .. })));
    let one = s.fit_regularized(&prior).unwrap();
    assert!(one.kappa().is_finite() && one.kappa() > 0.0);
    // A_d(kappa) = 1/2 for one view and one pseudo-view
    assert!((one.mean_resultant_length() - 0.5).abs() < 1e-12);
    // the mean is the view
    let cos: f32 = one.mean().iter().zip(&view).map(|(a, b)| a * b).sum();
    assert!((cos - 1.0).abs() < 1e-6);
    // all identical (scaled copies are the same direction)
    let scaled: Vec<f32> = view.iter().map(|v| v * 3.0).collect();
    s.push(&scaled).unwrap();
    s.push(&view).unwrap();
    assert!(matches!(s.fit(), Err(VmfError::NoMle { count: 3, .. })));
    assert!(s.fit_regularized(&prior).unwrap().kappa() > one.kappa());
    // antipodal views: mean undefined
    let mut s = VmfStats::new(d);
    s.push(&view).unwrap();
    let neg: Vec<f32> = view.iter().map(|v| -v).collect();
    s.push(&neg).unwrap();
    assert!(matches!(s.fit(), Err(VmfError::ZeroResultant)) || s.fit().unwrap().kappa() < 1e-6);
    // ... unless a directional prior says where to look
    let toward = VmfPrior::toward(&view, 0.5, 1.0).unwrap();
    let f = s.fit_regularized(&toward).unwrap();
    let cos: f32 = f.mean().iter().zip(&view).map(|(a, b)| a * b).sum();
    assert!(cos > 0.99, "cos {cos}");
    // bad priors
    assert!(VmfPrior::uniform(0.0).is_err());
    assert!(VmfPrior::uniform(f64::INFINITY).is_err());
    assert!(VmfPrior::toward(&view, 1.0, 1.0).is_err());
    assert!(VmfPrior::toward(&[0.0; 4], 0.1, 1.0).is_err());
    let mut s = VmfStats::new(3);
    s.push(&[1.0, 0.0, 0.0]).unwrap();
    assert!(matches!(
        s.fit_regularized(&toward),
        Err(VmfError::DimensionMismatch { .. })
    ));
}

#[test]
fn fit_from_buffer_checks_its_shape() {
    assert!(matches!(
        Vmf::fit(3, &[1.0; 7]),
        Err(VmfError::RaggedSamples { len: 7, dim: 3 })
    ));
    assert_eq!(Vmf::fit(3, &[]), Err(VmfError::Empty));
    assert_eq!(Vmf::fit(1, &[1.0]), Err(VmfError::InvalidDimension(1)));
    assert!(VmfStats::try_new(1).is_err());
    assert!(matches!(
        Vmf::new(&[1.0, 0.0], -1.0),
        Err(VmfError::InvalidKappa(_))
    ));
    assert!(matches!(
        Vmf::new(&[0.0, 0.0], 1.0),
        Err(VmfError::ZeroVector)
    ));
    let v = Vmf::new(&[3.0, 4.0], 2.0).unwrap();
    assert_eq!(v.mean(), &[0.6, 0.8]);
    assert!(matches!(
        v.log_pdf(&[1.0]),
        Err(VmfError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        v.log_pdf_many(&[1.0; 3]),
        Err(VmfError::RaggedSamples { .. })
    ));
}

#[test]
fn log_pdf_of_the_circle_and_sphere_in_closed_form() {
    // d = 3: C = kappa / (4 pi sinh kappa)
    let v = Vmf::new(&[0.0, 0.0, 1.0], 2.0).unwrap();
    let c = (2.0f64 / (4.0 * std::f64::consts::PI * 2.0f64.sinh())).ln();
    assert!((v.log_normalizer() - c).abs() < 1e-14);
    assert!((v.log_pdf(&[0.0, 0.0, 5.0]).unwrap() - (c + 2.0)).abs() < 1e-14);
    assert!((v.log_pdf(&[1.0, 0.0, 0.0]).unwrap() - c).abs() < 1e-14);
    // kappa = 0: uniform on S^{d-1}
    let u = Vmf::new(&[1.0, 0.0, 0.0, 0.0], 0.0).unwrap();
    let area = 2.0 * std::f64::consts::PI.powi(2); // |S^3| = 2 pi^2
    assert!((u.log_pdf(&[0.3, 0.1, 0.0, 0.2]).unwrap() + area.ln()).abs() < 1e-14);
}

/// The sampler's first two moments along the mean: `E[w] = A_d(kappa)`, `Var[w] = A_d'(kappa)`.
#[test]
fn wood_sampler_moments() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for &d in &[2usize, 3, 16, 1024] {
        for &kappa in &[0.0f64, 1.0, 30.0, 1e3, 1e5] {
            let n = 20_000;
            let mean = common::mean_direction(d, d as u64);
            let v = Vmf::new(&mean, kappa).unwrap();
            let x = v.sample(&mut rng, n);
            assert_eq!(x.len(), n * d);
            let ws: Vec<f64> = x
                .chunks_exact(d)
                .map(|r| {
                    let norm: f64 = r.iter().map(|a| f64::from(*a).powi(2)).sum::<f64>().sqrt();
                    assert!((norm - 1.0).abs() < 1e-5, "sample norm {norm}");
                    r.iter()
                        .zip(v.mean())
                        .map(|(a, b)| f64::from(*a) * f64::from(*b))
                        .sum::<f64>()
                })
                .collect();
            let (a, a1) = if kappa == 0.0 {
                (0.0, 1.0 / d as f64)
            } else {
                let p = mean_resultant_length_pair(d, kappa);
                (
                    p.ratio,
                    p.complement * (2.0 - p.complement) - (d as f64 - 1.0) * p.ratio / kappa,
                )
            };
            let m = ws.iter().sum::<f64>() / n as f64;
            let var = ws.iter().map(|w| (w - m).powi(2)).sum::<f64>() / (n as f64 - 1.0);
            let sd_mean = (a1 / n as f64).sqrt();
            // f32 output rounding adds ~1e-7 to each cosine.
            assert!(
                (m - a).abs() <= 6.0 * sd_mean + 1e-6,
                "d={d} k={kappa}: E[w] {m} vs {a}"
            );
            assert!(
                (var / a1 - 1.0).abs() < 0.15 || (var - a1).abs() < 1e-9,
                "d={d} k={kappa}: Var[w] {var} vs {a1}"
            );
        }
    }
}

#[test]
fn batch_matches_one_by_one_and_keeps_failures_in_place() {
    let d = 32;
    let mut all = Vec::new();
    for i in 0..300u64 {
        let mut s = VmfStats::new(d);
        match i % 5 {
            0 => {}                                              // empty
            1 => s.push(&common::mean_direction(d, i)).unwrap(), // one view: no MLE
            _ => {
                let (_, x) = common::samples(d, 10.0 * i as f64, 8, i);
                for r in x.chunks_exact(d) {
                    s.push(r).unwrap();
                }
            }
        }
        all.push(s);
    }
    let prior = VmfPrior::default();
    let batch = fit_batch(&all);
    let batch_reg = fit_batch_regularized(&all, &prior);
    for (i, s) in all.iter().enumerate() {
        assert_eq!(batch[i], s.fit());
        assert_eq!(batch_reg[i], s.fit_regularized(&prior));
    }
    assert_eq!(batch.iter().filter(|r| r.is_err()).count(), 120);
    assert_eq!(batch_reg.iter().filter(|r| r.is_err()).count(), 60);
}

#[cfg(feature = "serde")]
#[test]
fn serde_round_trip() {
    let (_, x) = common::samples(8, 20.0, 30, 2);
    let s = VmfStats::from_samples(8, &x).unwrap();
    let s2: VmfStats = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
    assert_eq!(s.count(), s2.count());
    for (a, b) in s.resultant().iter().zip(s2.resultant()) {
        approx::assert_relative_eq!(*a, *b, max_relative = 1e-15);
    }
    let f = s.fit().unwrap();
    let f2: Vmf = serde_json::from_str(&serde_json::to_string(&f).unwrap()).unwrap();
    // serde_json's default float parser may be one ulp off for f64.
    assert_eq!(f.mean(), f2.mean());
    approx::assert_relative_eq!(f.kappa(), f2.kappa(), max_relative = 1e-15);
    let p = VmfPrior::toward(f.mean(), 0.5, 2.0).unwrap();
    let p2: VmfPrior = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
    assert_eq!(p.pseudo_count(), p2.pseudo_count());
    assert_eq!(p.direction_weight(), p2.direction_weight());
}
