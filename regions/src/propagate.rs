//! Query scoring and confidence-aware label propagation (paper Sec. III-D).
//!
//! Score: `s_i = kappa_i <mu_i, q>` with `q` the unit query (normalized here).
//!
//! Propagation (a confidence-aware variant of Zhou et al.'s label propagation): the fixed point of
//! `x_i = alpha_i s_i + (1 - alpha_i) mean_{j in N(i)} x_j`, with
//! `alpha_i = kappa_i / (kappa_i + lambda deg(i))` and `lambda = median_i kappa_i`.
//! Isolated places (`deg = 0`) have `alpha = 1` and keep their score; where
//! `kappa_i + lambda deg(i) = 0` (only possible with `lambda = 0`) we also take `alpha_i = 1`.
//!
//! Solver: **successive over-relaxation** (Gauss-Seidel sweeps in index order with factor
//! [`OMEGA`]), starting from `x = s`, updating in place. The Gauss-Seidel value is a convex
//! combination of `s_i` and current neighbour values, so the fixed point lies in `[min s, max s]`;
//! each over-relaxed update is clamped to that range, so every iterate stays in it too. The map is a contraction in the max norm when every
//! connected component has a place with `alpha > 0`, so the fixed point is unique and the sweep
//! order changes only the path to it. Stop when a whole sweep changes no value by more than
//! `tol * (max s - min s)` (default `tol = 1e-4`, [`DEFAULT_PROPAGATION_TOL`]; the change measured
//! is the Gauss-Seidel step, before relaxation), or after `max_sweeps`.

use petgraph::visit::{GraphProp, IntoNeighbors, IntoNodeIdentifiers, NodeIndexable};

use crate::csr::Adjacency;
use crate::error::{RegionsError, check_finite};

/// Default relative tolerance of the propagation (fraction of the score range).
///
/// `1e-4` of the score range: the split that follows separates components whose means differ by a
/// sizeable fraction of the range, so smaller residuals change no in/out decision (and each decade
/// costs about eight Gauss-Seidel sweeps on a places grid).
pub const DEFAULT_PROPAGATION_TOL: f64 = 1e-4;
/// Over-relaxation factor of the sweeps (successive over-relaxation; 1 = plain Gauss-Seidel).
///
/// The iteration matrix is a scaled random walk (`(1 - alpha_i) / deg(i)` on each edge), symmetric
/// after a diagonal similarity, so SOR with `1 < omega < 2` converges to the same fixed point; on
/// the 10,000-place bench graph 1.4 needs 15 sweeps to the default tolerance where plain
/// Gauss-Seidel needs 26 (1.3: 16, 1.5: 20, 1.7: 32, 1.9: 95). Each update is clamped to
/// `[min s, max s]` (a projection onto a box holding the fixed point), so iterates stay in the
/// range as with plain Gauss-Seidel.
pub const OMEGA: f64 = 1.4;
/// Default cap on Gauss-Seidel sweeps.
pub const DEFAULT_MAX_SWEEPS: usize = 10_000;

/// Propagation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct PropagationParams {
    /// Stop when no value moves by more than `tol * (max s - min s)` in a sweep.
    pub tol: f64,
    /// Sweep cap.
    pub max_sweeps: usize,
    /// `lambda`; `None` = the median kappa (the paper's choice).
    pub lambda: Option<f64>,
}

impl Default for PropagationParams {
    fn default() -> Self {
        Self {
            tol: DEFAULT_PROPAGATION_TOL,
            max_sweeps: DEFAULT_MAX_SWEEPS,
            lambda: None,
        }
    }
}

/// Result of [`propagate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Propagated {
    /// Propagated scores, indexed like the input (holes of the graph keep their input value).
    pub values: Vec<f64>,
    /// The `lambda` used.
    pub lambda: f64,
    /// Sweeps run.
    pub sweeps: usize,
    /// Whether the tolerance was met.
    pub converged: bool,
}

/// Scores `s_i = kappa_i <mu_i, q>` for row-major means (`n x dim`) and kappas; `q` is normalized here.
///
/// Computed in `f32` dot products with `f64` accumulation per place.
pub fn score(
    means: &[f32],
    dim: usize,
    kappas: &[f64],
    query: &[f32],
) -> Result<Vec<f64>, RegionsError> {
    let q = normalized_query(query, dim)?;
    if means.len() != kappas.len() * dim {
        return Err(RegionsError::LengthMismatch {
            what: "means (n x dim)",
            expected: kappas.len() * dim,
            got: means.len(),
        });
    }
    check_kappas(kappas)?;
    Ok(means
        .chunks_exact(dim)
        .zip(kappas)
        .map(|(mu, &k)| k * f64::from(dot(mu, &q)))
        .collect())
}

/// Normalize the query to unit length (checks its dimension and norm).
pub(crate) fn normalized_query(query: &[f32], dim: usize) -> Result<Vec<f32>, RegionsError> {
    if query.len() != dim {
        return Err(RegionsError::LengthMismatch {
            what: "query embedding",
            expected: dim,
            got: query.len(),
        });
    }
    let norm = query
        .iter()
        .map(|&v| f64::from(v) * f64::from(v))
        .sum::<f64>()
        .sqrt();
    if !(norm.is_finite() && norm > 0.0) {
        return Err(RegionsError::ZeroQuery);
    }
    let inv = (1.0 / norm) as f32;
    Ok(query.iter().map(|&v| v * inv).collect())
}

/// Dot product in 8 independent `f32` lanes (vectorizes well).
#[inline]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

pub(crate) fn check_kappas(kappas: &[f64]) -> Result<(), RegionsError> {
    check_finite("kappa", kappas)?;
    if let Some(index) = kappas.iter().position(|&k| k < 0.0) {
        return Err(RegionsError::Negative {
            what: "kappa",
            index,
            value: kappas[index],
        });
    }
    Ok(())
}

/// Median of the values at present indices (mean of the two middle values for an even count).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let n = v.len();
    let mid = n / 2;
    let (_, &mut hi, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    if n % 2 == 1 {
        hi
    } else {
        let lo = v[..mid].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    }
}

/// Propagate `scores` over the graph (see the module docs). `scores` and `kappas` are indexed by
/// [`NodeIndexable::to_index`] and must have length `node_bound()`.
pub fn propagate<G>(
    graph: G,
    scores: &[f64],
    kappas: &[f64],
    params: &PropagationParams,
) -> Result<Propagated, RegionsError>
where
    G: IntoNodeIdentifiers + IntoNeighbors + NodeIndexable + GraphProp,
{
    let adj = Adjacency::from_graph(graph);
    propagate_adj(&adj, scores, kappas, params)
}

pub(crate) fn propagate_adj(
    adj: &Adjacency,
    scores: &[f64],
    kappas: &[f64],
    params: &PropagationParams,
) -> Result<Propagated, RegionsError> {
    let mut out = propagate_many_adj(adj, &[scores], kappas, params)?;
    out.pop().ok_or(RegionsError::LengthMismatch {
        what: "scores",
        expected: 1,
        got: 0,
    })
}

/// [`propagate_adj`] of several score vectors with the same confidences in the same sweeps: the
/// weights `alpha_i` depend only on `kappa` and the graph, so the vectors share them and each
/// neighbour list is read once per sweep for all of them (values interleaved per node). Each
/// vector stops at its own tolerance and is updated in the same order as alone, so the results
/// are bit-identical to separate calls.
pub(crate) fn propagate_many_adj(
    adj: &Adjacency,
    vectors: &[&[f64]],
    kappas: &[f64],
    params: &PropagationParams,
) -> Result<Vec<Propagated>, RegionsError> {
    let n = adj.bound();
    for v in vectors {
        if v.len() != n {
            return Err(RegionsError::LengthMismatch {
                what: "scores",
                expected: n,
                got: v.len(),
            });
        }
    }
    if kappas.len() != n {
        return Err(RegionsError::LengthMismatch {
            what: "kappas",
            expected: n,
            got: kappas.len(),
        });
    }
    for v in vectors {
        check_finite("scores", v)?;
    }
    check_kappas(kappas)?;
    if !(params.tol.is_finite() && params.tol >= 0.0) {
        return Err(RegionsError::InvalidParameter {
            name: "tol",
            value: params.tol,
            why: "must be finite and >= 0",
        });
    }
    let lambda = match params.lambda {
        Some(l) if l.is_finite() && l >= 0.0 => l,
        Some(l) => {
            return Err(RegionsError::InvalidParameter {
                name: "lambda",
                value: l,
                why: "must be finite and >= 0",
            });
        }
        None => median(
            (0..n)
                .filter(|&i| adj.present[i])
                .map(|i| kappas[i])
                .collect(),
        ),
    };
    let m = vectors.len();
    // Per vector: the range [min s, max s] over present nodes.
    let bounds: Vec<(f64, f64)> = vectors
        .iter()
        .map(|v| {
            (0..n)
                .filter(|&i| adj.present[i])
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), i| {
                    (a.min(v[i]), b.max(v[i]))
                })
        })
        .collect();
    // Interleaved values: x[j * m + v].
    let mut x = vec![0.0; n * m];
    for (v, vec) in vectors.iter().enumerate() {
        for j in 0..n {
            x[j * m + v] = vec[j];
        }
    }
    // Per node: alpha s (fixed part, per vector) and (1 - alpha) / deg (neighbour factor);
    // alpha = 1 nodes skip.
    let mut fixed = vec![0.0; n * m];
    let mut factor = vec![0.0; n];
    let mut active = Vec::with_capacity(n);
    for i in 0..n {
        if !adj.present[i] {
            continue;
        }
        let deg = adj.degree(i) as f64;
        let den = kappas[i] + lambda * deg;
        let alpha = if den > 0.0 && deg > 0.0 {
            kappas[i] / den
        } else {
            1.0
        };
        if alpha < 1.0 {
            for (v, vec) in vectors.iter().enumerate() {
                fixed[i * m + v] = alpha * vec[i];
            }
            factor[i] = (1.0 - alpha) / deg;
            active.push(i);
        }
    }
    let mut done: Vec<bool> = bounds
        .iter()
        .map(|(lo, hi)| hi - lo <= 0.0 || active.is_empty())
        .collect();
    let stop: Vec<f64> = bounds
        .iter()
        .map(|(lo, hi)| params.tol * (hi - lo))
        .collect();
    let mut sweeps = vec![0usize; m];
    let mut converged: Vec<bool> = done.clone();
    let mut sweep = 0;
    let mut change = vec![0.0f64; m];
    while sweep < params.max_sweeps && done.iter().any(|d| !d) {
        sweep += 1;
        change.iter_mut().for_each(|c| *c = 0.0);
        for &i in &active {
            let nb = adj.neighbors(i);
            for v in 0..m {
                if done[v] {
                    continue;
                }
                let sum: f64 = nb.iter().map(|&j| x[j * m + v]).sum();
                let gs = fixed[i * m + v] + factor[i] * sum;
                let xi = x[i * m + v];
                let step = gs - xi;
                change[v] = change[v].max(step.abs());
                // over-relaxed, projected back onto [min s, max s] (which holds the fixed point)
                x[i * m + v] = (xi + OMEGA * step).clamp(bounds[v].0, bounds[v].1);
            }
        }
        for v in 0..m {
            if done[v] {
                continue;
            }
            sweeps[v] = sweep;
            if change[v] <= stop[v] {
                converged[v] = true;
                done[v] = true;
            }
        }
    }
    Ok((0..m)
        .map(|v| Propagated {
            values: (0..n).map(|j| x[j * m + v]).collect(),
            lambda,
            sweeps: sweeps[v],
            converged: converged[v],
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use petgraph::graph::UnGraph;

    /// A 30 x 30 grid with deterministic pseudo-random scores and confidences.
    fn grid() -> (Adjacency, Vec<f64>, Vec<f64>, Vec<f64>) {
        let side = 30usize;
        let mut g = UnGraph::<(), ()>::new_undirected();
        let nodes: Vec<_> = (0..side * side).map(|_| g.add_node(())).collect();
        for r in 0..side {
            for c in 0..side {
                let i = r * side + c;
                if c + 1 < side {
                    g.add_edge(nodes[i], nodes[i + 1], ());
                }
                if r + 1 < side {
                    g.add_edge(nodes[i], nodes[i + side], ());
                }
            }
        }
        let n = side * side;
        let h = |i: usize, k: f64| ((i as f64 * 0.7548 + k).sin() * 43758.5453).fract().abs();
        let kappas: Vec<f64> = (0..n)
            .map(|i| {
                if i % 13 == 0 {
                    0.0
                } else {
                    50.0 + 900.0 * h(i, 1.0)
                }
            })
            .collect();
        let a: Vec<f64> = (0..n).map(|i| kappas[i] * (h(i, 2.0) - 0.3)).collect();
        let b: Vec<f64> = (0..n).map(|i| kappas[i] * h(i, 3.0)).collect();
        (Adjacency::from_graph(&g), a, b, kappas)
    }

    #[test]
    fn joint_propagation_equals_separate_runs_bit_for_bit() {
        let (adj, a, b, kappas) = grid();
        let params = PropagationParams::default();
        let both = propagate_many_adj(&adj, &[&a, &b, &kappas], &kappas, &params).unwrap();
        for (vec, joint) in [&a, &b, &kappas].into_iter().zip(&both) {
            let alone = propagate_adj(&adj, vec, &kappas, &params).unwrap();
            assert_eq!(alone.sweeps, joint.sweeps);
            assert_eq!(alone.converged, joint.converged);
            assert!(alone.sweeps > 1);
            for (x, y) in alone.values.iter().zip(&joint.values) {
                assert_eq!(x.to_bits(), y.to_bits());
            }
        }
        // A constant vector needs no sweep, beside ones that do.
        let flat = vec![2.5; a.len()];
        let r = propagate_many_adj(&adj, &[&flat, &a], &kappas, &params).unwrap();
        assert_eq!(r[0].sweeps, 0);
        assert_eq!(r[0].values, flat);
        assert!(r[1].sweeps > 1);
    }
}
