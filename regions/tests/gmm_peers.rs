//! GMM split vs scikit-learn's GaussianMixture and linfa-clustering's GaussianMixtureModel.
#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    clippy::type_complexity,
    clippy::needless_range_loop
)]

mod common;
#[path = "../benches/common/mod.rs"]
mod fixtures;

use regions::gmm::{GmmParams, gmm_em, gmm_init};

/// Tolerance of the parameter comparison with scikit-learn (issue 6: 1e-3).
const SKLEARN_TOL: f64 = 1e-3;

fn datasets() -> Vec<(&'static str, Vec<f64>)> {
    let mut skewed = fixtures::bimodal(900, 100, 11);
    skewed.iter_mut().for_each(|x| *x *= 3.0);
    vec![
        ("bimodal 600/400", fixtures::bimodal(600, 400, 1)),
        ("skewed 900/100 x3", skewed),
        ("overlapping", {
            let mut r = fixtures::SplitMix64(5);
            (0..2000)
                .map(|i| {
                    if i % 3 == 0 {
                        1.5 + r.normal()
                    } else {
                        r.normal()
                    }
                })
                .collect()
        }),
        ("two values", vec![1.0, 1.0, 1.0, 5.0, 5.0]),
    ]
}

fn compare(name: &str, ours: [f64; 2], theirs: &[f64], what: &str) {
    for k in 0..2 {
        let d = (ours[k] - theirs[k]).abs();
        assert!(
            d <= SKLEARN_TOL,
            "{name}: {what}[{k}] ours {} sklearn {} (|d| = {d:e})",
            ours[k],
            theirs[k]
        );
    }
}

#[test]
fn matches_sklearn_from_the_same_init() {
    // Same init (ours, handed to sklearn as means/weights/precisions_init) and a tight tol, so both
    // run EM to the same fixed point.
    let params = GmmParams {
        tol: 1e-10,
        max_iter: 10_000,
        ..GmmParams::default()
    };
    for (name, data) in datasets() {
        let init = gmm_init(&data, &params).expect("valid data");
        let ours = gmm_em(&data, init, &params).expect("valid data");
        let req = serde_json::json!({
            "data": data, "tol": params.tol, "max_iter": params.max_iter, "reg_covar": params.reg_covar,
            "init": {"means": init.means, "variances": init.variances, "weights": init.weights},
        });
        let sk = common::run_peer("sklearn_gmm.py", &[], &req.to_string());
        compare(name, ours.means(), &common::f64s(&sk["means"]), "mean");
        compare(
            name,
            ours.variances(),
            &common::f64s(&sk["variances"]),
            "variance",
        );
        compare(
            name,
            ours.weights(),
            &common::f64s(&sk["weights"]),
            "weight",
        );
        let lb = sk["lower_bound"].as_f64().unwrap();
        assert!(
            (ours.log_likelihood - lb).abs() <= SKLEARN_TOL,
            "{name}: lower bound {} vs {lb}",
            ours.log_likelihood
        );
    }
}

#[test]
fn matches_sklearn_default_settings() {
    // scikit-learn with its own k-means init and default tol = 1e-3 vs our default split.
    for (name, data) in datasets().into_iter().take(2) {
        let ours = regions::gmm_split(&data).expect("valid");
        let req = serde_json::json!({"data": data, "tol": 1e-3, "max_iter": 100, "reg_covar": 1e-6, "init": null});
        let sk = common::run_peer("sklearn_gmm.py", &[], &req.to_string());
        // Both stop at |dL| < 1e-3, from slightly different starts: compare at 1e-2.
        for (o, t) in ours.means().iter().zip(common::f64s(&sk["means"])) {
            assert!((o - t).abs() < 1e-2, "{name}: mean {o} vs sklearn {t}");
        }
    }
}

#[test]
fn matches_linfa_gaussian_mixture() {
    use linfa::prelude::*;
    use linfa_clustering::GaussianMixtureModel;
    use ndarray016::Array2;
    let params = GmmParams {
        tol: 1e-10,
        max_iter: 10_000,
        ..GmmParams::default()
    };
    for (name, data) in datasets().into_iter().take(3) {
        let ours = gmm_em(&data, gmm_init(&data, &params).expect("valid"), &params).expect("valid");
        let x = Array2::from_shape_vec((data.len(), 1), data.clone()).expect("shape");
        let ds = DatasetBase::from(x);
        let gmm = GaussianMixtureModel::params(2)
            .tolerance(1e-10)
            .max_n_iterations(10_000)
            .reg_covariance(params.reg_covar)
            .fit(&ds)
            .expect("linfa fit");
        let mut comps: Vec<(f64, f64, f64)> = (0..2)
            .map(|k| {
                (
                    gmm.means()[[k, 0]],
                    gmm.covariances()[[k, 0, 0]],
                    gmm.weights()[k],
                )
            })
            .collect();
        comps.sort_by(|a, b| a.0.total_cmp(&b.0));
        // linfa starts from its own (k-means, random) init: the same optimum to 1e-3.
        compare(name, ours.means(), &[comps[0].0, comps[1].0], "linfa mean");
        compare(
            name,
            ours.variances(),
            &[comps[0].1, comps[1].1],
            "linfa variance",
        );
        compare(
            name,
            ours.weights(),
            &[comps[0].2, comps[1].2],
            "linfa weight",
        );
    }
}
