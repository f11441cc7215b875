//! Property tests: kappa recovery from sampled data, streaming == batch, merge associativity,
//! remove undoes push, kappa grows with agreement.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use common::samples;
use proptest::prelude::*;
use vmf::special::mean_resultant_length_pair;
use vmf::{Vmf, VmfPrior, VmfStats, fit_batch, solve_kappa};

/// Dimensions of the recovery property (issue 4).
const RECOVERY_DIMS: [usize; 5] = [3, 64, 512, 1024, 1536];
/// Half-width of the sampling band, in standard deviations of `R_bar^2`.
const BAND_SDS: f64 = 6.0;

/// The interval of kappa estimates that `n` samples of vMF(kappa) produce with overwhelming
/// probability. With `A = A_d(kappa)`, `A' = Var(mu^T x)`, the mean resultant vector is
/// `A mu + e`: `e` has variance `A'/n` along `mu` and `(1 - A^2 - A')/n` spread over the other
/// `d - 1` directions, so `E[R_bar^2] = A^2 + (1 - A^2)/n` and
/// `Var[R_bar^2] ~ 4 A^2 A'/n + 2 A'^2/n^2 + 2 (1 - A^2 - A')^2 / ((d - 1) n^2)`.
/// The band is `E +- 6 sd` mapped through `A_d^{-1}`. It includes the MLE's upward bias in
/// high dimensions (which is real, not an error of the fit).
fn kappa_band(d: usize, kappa: f64, n: usize) -> (f64, f64) {
    let pair = mean_resultant_length_pair(d, kappa);
    let a = pair.ratio;
    let one_minus_a2 = pair.complement * (2.0 - pair.complement);
    let a1 = (one_minus_a2 - (d as f64 - 1.0) * a / kappa).max(0.0);
    let nf = n as f64;
    let mean_r2 = a * a + one_minus_a2 / nf;
    let perp = (one_minus_a2 - a1).max(0.0);
    let var_r2 = 4.0 * a * a * a1 / nf
        + 2.0 * a1 * a1 / (nf * nf)
        + 2.0 * perp * perp / ((d as f64 - 1.0) * nf * nf);
    let sd = var_r2.sqrt();
    let r_lo = (mean_r2 - BAND_SDS * sd).max(0.0).sqrt();
    let r_hi = (mean_r2 + BAND_SDS * sd).sqrt().min(1.0 - 1e-12);
    (
        solve_kappa(d, r_lo).expect("band"),
        solve_kappa(d, r_hi).expect("band"),
    )
}

fn stats_of(dim: usize, rows: &[Vec<f32>]) -> VmfStats {
    let mut s = VmfStats::new(dim);
    for r in rows {
        s.push(r).expect("valid view");
    }
    s
}

fn close_slices(a: &[f64], b: &[f64], tol: f64) -> bool {
    let scale = a.iter().chain(b).fold(1.0f64, |m, v| m.max(v.abs()));
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol * scale)
}

/// Random views: non-unit, mixed signs, some tiny components; never the zero vector.
fn views(dim: usize, max_n: usize) -> impl Strategy<Value = Vec<Vec<f32>>> {
    prop::collection::vec(
        prop::collection::vec(-10.0f32..10.0, dim)
            .prop_filter("non-zero", |v| v.iter().map(|x| x * x).sum::<f32>() > 1e-6),
        1..max_n,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn sampled_data_recovers_kappa(dim_idx in 0usize..RECOVERY_DIMS.len(), log_k in 0.0f64..(5000f64).ln(), seed in 0u64..1_000_000) {
        let d = RECOVERY_DIMS[dim_idx];
        let kappa = log_k.exp();
        let n = if d <= 64 { 1000 } else { 400 };
        let (truth, x) = samples(d, kappa, n, seed);
        let fit = Vmf::fit(d, &x).expect("fit");
        let (lo, hi) = kappa_band(d, kappa, n);
        prop_assert!(fit.kappa() >= lo && fit.kappa() <= hi,
            "d={} kappa={} n={}: fit {} outside sampling band [{}, {}]", d, kappa, n, fit.kappa(), lo, hi);
        // The mean direction is found too: mu^T mu_hat = (A + e_par) / R_bar with e_par of
        // standard deviation sqrt(A'/n).
        let cos: f64 = fit.mean().iter().zip(truth.mean()).map(|(a, b)| f64::from(*a) * f64::from(*b)).sum();
        let pair = mean_resultant_length_pair(d, kappa);
        let a = pair.ratio;
        let a1 = (pair.complement * (2.0 - pair.complement) - (d as f64 - 1.0) * a / kappa).max(0.0);
        let r_obs = VmfStats::from_samples(d, &x).unwrap().mean_resultant_length().unwrap();
        let cos_lo = (a - BAND_SDS * (a1 / n as f64).sqrt()) / r_obs - 1e-6;
        prop_assert!(cos >= cos_lo, "d={} kappa={}: cos {} < {}", d, kappa, cos, cos_lo);
    }

    #[test]
    fn streaming_equals_batch(rows in views(7, 40), split in 0usize..40) {
        let d = 7;
        let flat: Vec<f32> = rows.concat();
        let batch = VmfStats::from_samples(d, &flat).expect("batch");
        let streamed = stats_of(d, &rows);
        prop_assert_eq!(&batch, &streamed);
        // Shards merged: a different summation order, equal to f64 rounding.
        let k = split.min(rows.len());
        let mut merged = stats_of(d, &rows[..k]);
        merged.merge(&stats_of(d, &rows[k..])).expect("same dim");
        prop_assert_eq!(merged.count(), batch.count());
        prop_assert!(close_slices(merged.resultant(), batch.resultant(), 1e-12));
        match (Vmf::fit(d, &flat), merged.fit()) {
            (Ok(a), Ok(b)) => {
                prop_assert!((a.kappa() - b.kappa()).abs() <= 1e-9 * a.kappa().max(1.0),
                    "{} vs {}", a.kappa(), b.kappa());
                let batch_fits = fit_batch(std::slice::from_ref(&batch));
                prop_assert_eq!(batch_fits[0].as_ref().ok(), Some(&a));
            }
            (Err(_), Err(_)) => {}
            (a, b) => prop_assert!(false, "batch {:?} vs merged {:?}", a, b),
        }
    }

    #[test]
    fn merge_is_associative(a in views(5, 12), b in views(5, 12), c in views(5, 12)) {
        let (sa, sb, sc) = (stats_of(5, &a), stats_of(5, &b), stats_of(5, &c));
        let mut left = sa.clone();
        left.merge(&sb).unwrap();
        left.merge(&sc).unwrap();
        let mut bc = sb.clone();
        bc.merge(&sc).unwrap();
        let mut right = sa.clone();
        right.merge(&bc).unwrap();
        prop_assert_eq!(left.count(), right.count());
        prop_assert_eq!(left.weight(), right.weight());
        prop_assert!(close_slices(left.resultant(), right.resultant(), 1e-12));
        // and commutative
        let mut ba = sb.clone();
        ba.merge(&sa).unwrap();
        let mut ab = sa.clone();
        ab.merge(&sb).unwrap();
        prop_assert!(close_slices(ab.resultant(), ba.resultant(), 1e-15));
    }

    #[test]
    fn remove_undoes_push(rows in views(16, 20), extra in prop::collection::vec(-3.0f32..3.0, 16), w in 0.01f64..10.0) {
        prop_assume!(extra.iter().any(|v| *v != 0.0));
        let base = stats_of(16, &rows);
        let mut s = base.clone();
        s.push(&extra).unwrap();
        s.remove(&extra).unwrap();
        prop_assert_eq!(s.count(), base.count());
        prop_assert_eq!(s.weight(), base.weight());
        prop_assert!(close_slices(s.resultant(), base.resultant(), 1e-12));
        s.push_weighted(&extra, w).unwrap();
        s.remove_weighted(&extra, w).unwrap();
        prop_assert_eq!(s.count(), base.count());
        prop_assert!((s.weight() - base.weight()).abs() <= 1e-12 * base.weight());
        prop_assert!(close_slices(s.resultant(), base.resultant(), 1e-12));
        // Removing every view restores the empty statistics exactly.
        for r in &rows {
            s.remove(r).unwrap();
        }
        prop_assert_eq!(&s, &VmfStats::new(16));
    }

    #[test]
    fn kappa_grows_with_agreement(rows in views(6, 30)) {
        let s = stats_of(6, &rows);
        prop_assume!(s.count() >= 2);
        if let Ok(fit) = s.fit() {
            // Adding a view along the fitted mean raises R_bar, hence kappa (MLE and MAP).
            let mut more = s.clone();
            more.push(fit.mean()).unwrap();
            let prior = VmfPrior::default();
            let before = s.fit_regularized(&prior).unwrap().kappa();
            let after = more.fit_regularized(&prior).unwrap().kappa();
            prop_assert!(after > before, "MAP {} -> {}", before, after);
            if let Ok(f2) = more.fit() {
                prop_assert!(f2.kappa() > fit.kappa(), "MLE {} -> {}", fit.kappa(), f2.kappa());
            }
        }
    }

    #[test]
    fn kappa_is_increasing_in_r_bar(d in 2usize..4097, r1 in 0.0f64..0.999_999, r2 in 0.0f64..0.999_999) {
        prop_assume!(r1 != r2);
        let (lo, hi) = if r1 < r2 { (r1, r2) } else { (r2, r1) };
        prop_assert!(solve_kappa(d, lo).unwrap() < solve_kappa(d, hi).unwrap());
    }
}

#[test]
fn regularized_kappa_grows_with_view_count() {
    let d = 1024;
    let view = common::mean_direction(d, 3);
    let prior = VmfPrior::default();
    let mut s = VmfStats::new(d);
    let mut last = 0.0;
    for n in 1..=20 {
        s.push(&view).unwrap();
        let k = s.fit_regularized(&prior).unwrap().kappa();
        assert!(k > last, "n={n}: {k} <= {last}");
        // A_d(kappa) = n / (n + 1)
        let expect = n as f64 / (n as f64 + 1.0);
        let a = vmf::special::mean_resultant_length(d, k);
        assert!((a - expect).abs() < 1e-12, "n={n}: A = {a}, want {expect}");
        last = k;
    }
}
