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

impl PropagationParams {
    /// Checks the settings: `tol` finite and `>= 0`, a given `lambda` finite and `>= 0`.
    ///
    /// # Errors
    /// [`RegionsError::InvalidParameter`].
    pub fn validate(&self) -> Result<(), RegionsError> {
        crate::error::check_non_negative("tol", self.tol)?;
        match self.lambda {
            Some(l) => crate::error::check_non_negative("lambda", l),
            None => Ok(()),
        }
    }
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

/// Dot product in 32 independent `f32` lanes: vectorizes, and eight vector accumulators hide the
/// latency of the additions (with one, a 512-d dot waits on 64 dependent adds).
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
    propagate_many_inner(adj, vectors, kappas, params, None)
}

/// [`propagate_adj`] started from `start` instead of from the scores (each start value is first
/// clamped to `[min s, max s]`, so every iterate stays in the range). The fixed point is the same;
/// a start close to it needs fewer sweeps to meet the same tolerance (the stopping rule bounds the
/// change of a sweep, not the distance travelled).
pub(crate) fn propagate_from_adj(
    adj: &Adjacency,
    scores: &[f64],
    kappas: &[f64],
    params: &PropagationParams,
    start: &[f64],
) -> Result<Propagated, RegionsError> {
    if start.len() != scores.len() {
        return Err(RegionsError::LengthMismatch {
            what: "propagation start",
            expected: scores.len(),
            got: start.len(),
        });
    }
    check_finite("propagation start", start)?;
    let mut out = propagate_many_inner(adj, &[scores], kappas, params, Some(&[start]))?;
    out.pop().ok_or(RegionsError::LengthMismatch {
        what: "scores",
        expected: 1,
        got: 0,
    })
}

fn propagate_many_inner(
    adj: &Adjacency,
    vectors: &[&[f64]],
    kappas: &[f64],
    params: &PropagationParams,
    starts: Option<&[&[f64]]>,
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
    params.validate()?;
    let lambda = match params.lambda {
        Some(l) => l,
        None => median(
            (0..n)
                .filter(|&i| adj.present[i])
                .map(|i| kappas[i])
                .collect(),
        ),
    };
    // Per node: alpha and the neighbour factor (1 - alpha) / deg. Nodes with alpha = 1 (isolated,
    // or kappa + lambda deg = 0, see the module docs) keep their score and are not swept.
    let mut rows = Vec::with_capacity(n);
    for (i, &kappa) in kappas.iter().enumerate() {
        if !adj.present[i] {
            continue;
        }
        let deg = adj.degree(i) as f64;
        let den = kappa + lambda * deg;
        let alpha = if den > 0.0 && deg > 0.0 {
            kappa / den
        } else {
            1.0
        };
        if alpha < 1.0 {
            rows.push((i, alpha, (1.0 - alpha) / deg));
        }
    }
    // Vectors are solved in groups of up to three, interleaved per node so that each neighbour
    // row is read once per sweep for the whole group; the vectors do not interact, so grouping
    // changes no value.
    let mut out = Vec::with_capacity(vectors.len());
    let mut rest = vectors;
    let mut first = 0;
    while !rest.is_empty() {
        let take = rest.len().min(3);
        let (group, tail) = rest.split_at(take);
        let st = starts.map(|s| &s[first..first + take]);
        first += take;
        let solved = match take {
            1 => solve::<1>(adj, group, st, &rows, params),
            2 => solve::<2>(adj, group, st, &rows, params),
            _ => solve::<3>(adj, group, st, &rows, params),
        };
        out.extend(
            solved
                .into_iter()
                .map(|(values, sweeps, converged)| Propagated {
                    values,
                    lambda,
                    sweeps,
                    converged,
                }),
        );
        rest = tail;
    }
    Ok(out)
}

/// SOR sweeps for `M` vectors at once (`group.len() == M`); `rows` = `(node, alpha,
/// (1 - alpha) / deg)` of the nodes with `alpha < 1`, in index order. Returns per vector the
/// values, the sweeps it ran and whether it met its tolerance.
fn solve<const M: usize>(
    adj: &Adjacency,
    group: &[&[f64]],
    starts: Option<&[&[f64]]>,
    rows: &[(usize, f64, f64)],
    params: &PropagationParams,
) -> Vec<(Vec<f64>, usize, bool)> {
    let n = adj.bound();
    // Per vector: the range [min s, max s] over present nodes, and the stopping change.
    let mut lo = [f64::INFINITY; M];
    let mut hi = [f64::NEG_INFINITY; M];
    for (v, vec) in group.iter().enumerate() {
        for (i, &x) in vec.iter().enumerate() {
            if adj.present[i] {
                lo[v] = lo[v].min(x);
                hi[v] = hi[v].max(x);
            }
        }
    }
    let stop: [f64; M] = std::array::from_fn(|v| params.tol * (hi[v] - lo[v]));
    let mut x: Vec<[f64; M]> = (0..n)
        .map(|i| {
            std::array::from_fn(|v| match starts {
                Some(st) if adj.present[i] => st[v][i].clamp(lo[v], hi[v]),
                _ => group[v][i],
            })
        })
        .collect();
    // Per active node: its index, neighbour factor and the fixed part alpha s of each vector.
    let work: Vec<Work<M>> = rows
        .iter()
        .map(|&(i, alpha, factor)| Work {
            node: i,
            factor,
            fixed: std::array::from_fn(|v| alpha * group[v][i]),
        })
        .collect();
    let mut done: [bool; M] = std::array::from_fn(|v| hi[v] - lo[v] <= 0.0 || work.is_empty());
    let mut converged = done;
    let mut sweeps = [0usize; M];
    let mut sweep = 0;
    while sweep < params.max_sweeps && done.iter().any(|d| !d) {
        sweep += 1;
        let mut change = [0.0f64; M];
        let all = !done.iter().any(|&d| d);
        for w in &work {
            // Two partial sums (even and odd positions of the row) halve the chain of dependent
            // additions, which bounds the sweep's speed; the order is fixed, so results are
            // deterministic.
            let nb = adj.neighbors(w.node);
            let mut even = [0.0f64; M];
            let mut odd = [0.0f64; M];
            let pairs = nb.chunks_exact(2);
            let last = pairs.remainder();
            for pair in pairs {
                let (xa, xb) = (&x[pair[0]], &x[pair[1]]);
                for v in 0..M {
                    even[v] += xa[v];
                    odd[v] += xb[v];
                }
            }
            if let Some(&j) = last.first() {
                for v in 0..M {
                    even[v] += x[j][v];
                }
            }
            let sum: [f64; M] = std::array::from_fn(|v| even[v] + odd[v]);
            let xi = &mut x[w.node];
            for v in 0..M {
                if all || !done[v] {
                    let gs = w.fixed[v] + w.factor * sum[v];
                    let step = gs - xi[v];
                    // plain comparisons (every value is finite): single min/max instructions
                    let a = step.abs();
                    change[v] = if a > change[v] { a } else { change[v] };
                    // over-relaxed, projected back onto [min s, max s] (holds the fixed point)
                    let y = xi[v] + OMEGA * step;
                    let y = if y < lo[v] { lo[v] } else { y };
                    xi[v] = if y > hi[v] { hi[v] } else { y };
                }
            }
        }
        for v in 0..M {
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
    (0..M)
        .map(|v| (x.iter().map(|r| r[v]).collect(), sweeps[v], converged[v]))
        .collect()
}

/// One active node of [`solve`].
struct Work<const M: usize> {
    node: usize,
    factor: f64,
    fixed: [f64; M],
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
