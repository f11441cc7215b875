//! Properties of scoring and propagation.
#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    clippy::type_complexity,
    clippy::needless_range_loop
)]

use petgraph::graph::UnGraph;
use proptest::prelude::*;
use regions::{PropagationParams, propagate};

fn graph_strategy() -> impl Strategy<Value = (usize, Vec<(u32, u32)>, Vec<f64>, Vec<f64>)> {
    (1usize..40).prop_flat_map(|n| {
        (
            Just(n),
            prop::collection::vec((0..n as u32, 0..n as u32), 0..(3 * n)),
            prop::collection::vec(-50.0f64..50.0, n),
            prop::collection::vec(prop_oneof![Just(0.0), 0.0f64..100.0], n),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Every propagated value lies in [min s, max s] (each update is a convex combination).
    #[test]
    fn propagation_stays_within_score_bounds((n, edges, s, kappa) in graph_strategy()) {
        let mut g = UnGraph::<(), ()>::with_capacity(n, edges.len());
        for _ in 0..n { g.add_node(()); }
        for (a, b) in edges { g.add_edge(a.into(), b.into(), ()); }
        let p = propagate(&g, &s, &kappa, &PropagationParams::default()).unwrap();
        let lo = s.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let slack = 1e-12 * (hi - lo).max(1.0);
        for (i, v) in p.values.iter().enumerate() {
            prop_assert!(*v >= lo - slack && *v <= hi + slack, "x[{i}] = {v} outside [{lo}, {hi}]");
        }
        // Isolated places keep their score exactly.
        for i in 0..n {
            if g.neighbors((i as u32).into()).all(|j| j.index() == i) {
                prop_assert_eq!(p.values[i], s[i]);
            }
        }
    }

    /// The result is a fixed point of the update (to the stated tolerance).
    #[test]
    fn result_is_a_fixed_point((n, edges, s, kappa) in graph_strategy()) {
        let mut g = UnGraph::<(), ()>::with_capacity(n, edges.len());
        for _ in 0..n { g.add_node(()); }
        for (a, b) in &edges { g.add_edge((*a).into(), (*b).into(), ()); }
        let params = PropagationParams { tol: 1e-10, ..PropagationParams::default() };
        let p = propagate(&g, &s, &kappa, &params).unwrap();
        prop_assume!(p.converged);
        let range = s.iter().copied().fold(f64::NEG_INFINITY, f64::max) - s.iter().copied().fold(f64::INFINITY, f64::min);
        for i in 0..n {
            let mut nb: Vec<usize> = g.neighbors((i as u32).into()).map(|j| j.index()).filter(|&j| j != i).collect();
            nb.sort_unstable();
            nb.dedup();
            if nb.is_empty() { continue; }
            let deg = nb.len() as f64;
            let den = kappa[i] + p.lambda * deg;
            let alpha = if den > 0.0 { kappa[i] / den } else { 1.0 };
            let mean = nb.iter().map(|&j| p.values[j]).sum::<f64>() / deg;
            let rhs = alpha * s[i] + (1.0 - alpha) * mean;
            // a contraction with factor c < 1: residual <= step; allow 1e-6 of the range
            prop_assert!((p.values[i] - rhs).abs() <= 1e-6 * range.max(1e-300) + 1e-12, "node {i}: {} vs {rhs}", p.values[i]);
        }
    }
}

#[test]
fn lambda_is_the_median_kappa_and_alpha_blends() {
    // Path 0 - 1 - 2; kappas 1, 3, 5 -> lambda = 3.
    let g = UnGraph::<(), ()>::from_edges([(0, 1), (1, 2)]);
    let s = [3.0, 0.0, 0.0];
    let k = [1.0, 3.0, 5.0];
    let p = propagate(
        &g,
        &s,
        &k,
        &PropagationParams {
            tol: 1e-14,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(p.lambda, 3.0);
    // alpha = 1/4, 3/9, 5/8. Fixed point: x2 = 3/8 x1, x1 = 1/3 (x0 + x2), x0 = 3/4 + 3/4 x1.
    // x1 = (3/4 + 3/4 x1 + 3/8 x1)/3 -> x1 (1 - 3/8) = 1/4 -> x1 = 0.4, x0 = 1.05, x2 = 0.15.
    let want = [1.05, 0.4, 0.15];
    for (v, w) in p.values.iter().zip(want) {
        assert!((v - w).abs() < 1e-12, "{:?}", p.values);
    }
}

#[test]
fn length_and_value_errors() {
    let g = UnGraph::<(), ()>::from_edges([(0, 1)]);
    let d = PropagationParams::default();
    assert!(propagate(&g, &[1.0], &[1.0, 1.0], &d).is_err());
    assert!(propagate(&g, &[1.0, f64::NAN], &[1.0, 1.0], &d).is_err());
    assert!(propagate(&g, &[1.0, 0.0], &[1.0, -1.0], &d).is_err());
}

#[test]
fn score_is_kappa_times_cosine() {
    let means = [1.0f32, 0.0, 0.6, 0.8];
    let s = regions::score(&means, 2, &[2.0, 10.0], &[0.0, 3.0]).unwrap();
    assert!((s[0] - 0.0).abs() < 1e-7 && (s[1] - 8.0).abs() < 1e-5);
    assert!(regions::score(&means, 2, &[2.0, 10.0], &[0.0, 0.0]).is_err());
}
