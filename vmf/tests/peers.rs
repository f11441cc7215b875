//! Cross-checks against peers no one here wrote: mpmath (50-digit Bessel functions) on a grid
//! up to d = 4096 and kappa from 1e-8 to 1e8, and scipy.stats.vonmises_fisher for d <= 64.
#![allow(clippy::expect_used, clippy::unwrap_used)]

mod common;

use common::{close, run_peer, samples};
use serde_json::json;
use vmf::special::{log_normalizer, mean_resultant_length_pair};
use vmf::{Vmf, solve_kappa};

/// Tolerance of the mpmath comparison (relative; for `ln C_d` relative to `max(|ln C|, 1)`
/// because `ln C_d(kappa)` crosses zero for `d >~ 20`).
const MPMATH_TOL: f64 = 1e-9;

#[test]
fn bessel_ratio_and_log_normalizer_match_mpmath() {
    let reference = run_peer("mpmath_bessel.py", "");
    let rows = reference["rows"].as_array().expect("rows");
    assert!(rows.len() >= 300, "grid too small: {}", rows.len());
    let mut worst = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for row in rows {
        let d = row["d"].as_u64().unwrap() as usize;
        let kappa = row["kappa"].as_f64().unwrap();
        let r_ref = row["ratio"].as_f64().unwrap();
        let c_ref = row["complement"].as_f64().unwrap();
        let ln_ref = row["log_norm"].as_f64().unwrap();
        let slope_ref = row["slope"].as_f64().unwrap();
        let got = mean_resultant_length_pair(d, kappa);
        let ln = log_normalizer(d, kappa);
        let er = ((got.ratio - r_ref) / r_ref).abs();
        let ec = ((got.complement - c_ref) / c_ref).abs();
        let el = (ln - ln_ref).abs() / ln_ref.abs().max(1.0);
        assert!(
            er <= MPMATH_TOL,
            "ratio d={d} k={kappa}: {} vs {r_ref} ({er:e})",
            got.ratio
        );
        assert!(
            ec <= MPMATH_TOL,
            "1-ratio d={d} k={kappa}: {} vs {c_ref} ({ec:e})",
            got.complement
        );
        assert!(
            el <= MPMATH_TOL,
            "ln C d={d} k={kappa}: {ln} vs {ln_ref} ({el:e})"
        );
        // The solver recovers kappa from the (double-rounded) reference A_d(kappa), to 1e-10
        // relative plus what rounding A_d to a double costs: eps A / (kappa A'(kappa)).
        if r_ref < 1.0 {
            let k = solve_kappa(d, r_ref).expect("solvable");
            let cond = f64::EPSILON * r_ref / (kappa * slope_ref);
            let tol = 1e-10 + 2.0 * cond;
            let ek = ((k - kappa) / kappa).abs();
            assert!(ek <= tol, "solve d={d} k={kappa}: {k} ({ek:e} > {tol:e})");
            worst.3 = worst.3.max(ek / tol);
        }
        worst = (worst.0.max(er), worst.1.max(ec), worst.2.max(el), worst.3);
    }
    println!(
        "mpmath grid ({} points): worst rel. error ratio {:.2e}, complement {:.2e}, ln C {:.2e}, \
         kappa solve used {:.2e} of its tolerance",
        rows.len(),
        worst.0,
        worst.1,
        worst.2,
        worst.3
    );
}

/// Tolerance of the scipy comparison. scipy's brentq stops at `xtol = 2e-12` absolute /
/// `4 eps` relative, and its `ive` ratio carries ~1e-14: 1e-8 relative on kappa is loose for
/// both. Log-densities: 1e-9 relative to `max(|value|, 1)`.
const SCIPY_KAPPA_TOL: f64 = 1e-8;
const SCIPY_LOGPDF_TOL: f64 = 1e-9;

#[test]
fn fit_and_logpdf_match_scipy_up_to_d64() {
    let dims = [2usize, 3, 5, 10, 32, 64];
    let kappas = [0.5f64, 5.0, 50.0, 500.0];
    let mut cases = Vec::new();
    let mut ours = Vec::new();
    for (i, &d) in dims.iter().enumerate() {
        for (j, &k) in kappas.iter().enumerate() {
            let seed = (i * 10 + j) as u64;
            let (truth, x) = samples(d, k, 400, seed);
            let fit = Vmf::fit(d, &x).expect("fit");
            let points = &x[..20 * d];
            let lp = truth.log_pdf_many(points).expect("logpdf");
            cases.push(json!({
                "dim": d, "samples": x, "mu": truth.mean(), "kappa": k, "points": points,
            }));
            ours.push((d, k, fit, lp));
        }
    }
    let reply = run_peer("scipy_vmf.py", &json!({ "cases": cases }).to_string());
    let theirs = reply["cases"].as_array().expect("cases");
    assert_eq!(theirs.len(), ours.len());
    let (mut worst_k, mut worst_mu, mut worst_lp) = (0.0f64, 0.0f64, 0.0f64);
    for ((d, k, fit, lp), t) in ours.iter().zip(theirs) {
        let tk = t["fit_kappa"].as_f64().unwrap();
        let ek = ((fit.kappa() - tk) / tk).abs();
        assert!(
            ek <= SCIPY_KAPPA_TOL,
            "d={d} k={k}: kappa {} vs scipy {tk}",
            fit.kappa()
        );
        let tmu: Vec<f64> = t["fit_mu"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        // Our mean is stored as f32: compare to f32 rounding.
        let emu = fit
            .mean()
            .iter()
            .zip(&tmu)
            .map(|(a, b)| (f64::from(*a) - b).abs())
            .fold(0.0, f64::max);
        assert!(emu <= 1e-7, "d={d} k={k}: mean differs by {emu}");
        let tlp: Vec<f64> = t["logpdf"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        for (a, b) in lp.iter().zip(&tlp) {
            assert!(
                close(*a, *b, SCIPY_LOGPDF_TOL),
                "d={d} k={k}: logpdf {a} vs scipy {b}"
            );
            worst_lp = worst_lp.max((a - b).abs() / b.abs().max(1.0));
        }
        worst_k = worst_k.max(ek);
        worst_mu = worst_mu.max(emu);
    }
    println!(
        "scipy {}: {} cases, worst kappa rel. diff {worst_k:.2e}, mean abs diff {worst_mu:.2e}, \
         logpdf rel. diff {worst_lp:.2e}",
        reply["scipy"],
        ours.len()
    );
}
