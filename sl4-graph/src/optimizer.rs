//! Levenberg-Marquardt and Gauss-Newton on the sparse normal equations.
//!
//! Each iteration linearizes every factor, whitens (and IRLS-reweights robust factors), assembles
//! `H = Σ JᵀJ`, `g = Σ Jᵀw` into a fixed block pattern, and solves `(H + λI) δ = −g` with faer's
//! sparse Cholesky, reusing the AMD-ordered symbolic factorization for every solve. The lambda
//! policy and stopping rules follow gtsam's `LevenbergMarquardtOptimizer` with its default
//! parameters (see [`LmParams`]).

use crate::error::Result;
use crate::factor::FactorGraph;
use crate::sparse::BlockPattern;
use crate::values::Values;
use std::collections::HashMap;

/// Which algorithm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Method {
    /// Levenberg-Marquardt (default).
    #[default]
    LevenbergMarquardt,
    /// Undamped Gauss-Newton.
    GaussNewton,
}

/// Optimizer parameters; defaults are gtsam 4.3's `LevenbergMarquardtParams` defaults.
#[derive(Clone, Debug)]
pub struct LmParams {
    /// Algorithm.
    pub method: Method,
    /// Maximum outer iterations (gtsam: 100).
    pub max_iterations: usize,
    /// Stop when `(e_prev − e)/e_prev <= rel` (gtsam: 1e-5).
    pub relative_error_tol: f64,
    /// Stop when `e_prev − e <= abs` (gtsam: 1e-5).
    pub absolute_error_tol: f64,
    /// Stop when `e <= tol` (gtsam: 0).
    pub error_tol: f64,
    /// Initial lambda (gtsam: 1e-5).
    pub lambda_initial: f64,
    /// Lambda multiplier (gtsam: 10).
    pub lambda_factor: f64,
    /// Give up above this lambda (gtsam: 1e5).
    pub lambda_upper_bound: f64,
    /// Lambda floor (gtsam: 0).
    pub lambda_lower_bound: f64,
    /// Accept a step when actual/predicted decrease exceeds this (gtsam: 1e-3).
    pub min_model_fidelity: f64,
    /// Damp with `λ diag(H)` (clamped to [1e-6, 1e32]) instead of `λ I` (gtsam: false).
    pub diagonal_damping: bool,
}

impl Default for LmParams {
    fn default() -> Self {
        Self {
            method: Method::LevenbergMarquardt,
            max_iterations: 100,
            relative_error_tol: 1e-5,
            absolute_error_tol: 1e-5,
            error_tol: 0.0,
            lambda_initial: 1e-5,
            lambda_factor: 10.0,
            lambda_upper_bound: 1e5,
            lambda_lower_bound: 0.0,
            min_model_fidelity: 1e-3,
            diagonal_damping: false,
        }
    }
}

/// Why the optimizer stopped.
#[derive(Clone, Debug, PartialEq)]
pub enum Termination {
    /// Relative decrease below tolerance (converged).
    RelativeDecrease,
    /// Absolute decrease below tolerance (converged).
    AbsoluteDecrease,
    /// Error below `error_tol` (converged).
    ErrorTolerance,
    /// Nothing to optimize (no free variables).
    NothingToOptimize,
    /// Gave up: `max_iterations` reached.
    MaxIterations,
    /// Gave up: lambda exceeded its upper bound without an error decrease.
    LambdaUpperBound,
    /// Gave up: the linear solver failed (e.g. an under-constrained Gauss-Newton system).
    SolverFailed(String),
    /// Gave up: the error became non-finite.
    NonFinite,
}

impl Termination {
    /// Whether this is a convergence (rather than giving up).
    pub fn converged(&self) -> bool {
        matches!(
            self,
            Self::RelativeDecrease
                | Self::AbsoluteDecrease
                | Self::ErrorTolerance
                | Self::NothingToOptimize
        )
    }
}

/// The result: always the best values found, with the reason for stopping.
#[derive(Clone, Debug)]
pub struct Solution {
    /// Best values.
    pub values: Values,
    /// Error at the initial values.
    pub initial_error: f64,
    /// Error at `values`.
    pub final_error: f64,
    /// Outer iterations (linearizations) done.
    pub iterations: usize,
    /// Linear solves done (lambda trials included).
    pub linear_solves: usize,
    /// Why it stopped.
    pub termination: Termination,
}

/// (key a, key b, slot, block a, block b)
type PairSlot = (usize, usize, usize, usize, usize);

struct Structure {
    signature: u64,
    order: Vec<u64>,
    index: HashMap<u64, usize>,
    pattern: BlockPattern,
    /// per factor: block index per key (None = fixed)
    factor_blocks: Vec<Vec<Option<usize>>>,
    /// per factor: (key a, key b, slot, block a, block b) with block a <= block b
    factor_pairs: Vec<Vec<PairSlot>>,
}

/// A reusable optimizer: keeps the sparse structure and symbolic factorization between calls, and
/// rebuilds them only when the graph's variables or factor connectivity change (incremental use:
/// add nodes/factors, call [`Optimizer::optimize`] again, warm-started from the last values).
#[derive(Default)]
pub struct Optimizer {
    /// Parameters.
    pub params: LmParams,
    structure: Option<Structure>,
    /// How many times the structure was (re)built.
    pub structure_builds: usize,
}

fn signature(graph: &FactorGraph, order: &[u64]) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    order.hash(&mut h);
    for f in graph.factors() {
        f.keys().hash(&mut h);
    }
    graph.fixed().iter().for_each(|k| k.hash(&mut h));
    h.finish()
}

struct Linear {
    h: Vec<f64>,
    g: Vec<f64>,
    error: f64,
}

impl Optimizer {
    /// With parameters.
    pub fn new(params: LmParams) -> Self {
        Self {
            params,
            structure: None,
            structure_builds: 0,
        }
    }

    fn ensure_structure(&mut self, graph: &FactorGraph, values: &Values) -> Result<()> {
        let mut used = std::collections::BTreeSet::new();
        for f in graph.factors() {
            for &k in f.keys() {
                if !graph.fixed().contains(&k) {
                    if !values.contains(k) {
                        return Err(crate::Error::MissingKey(k));
                    }
                    used.insert(k);
                }
            }
        }
        let order: Vec<u64> = used.into_iter().collect();
        let sig = signature(graph, &order);
        if self.structure.as_ref().is_some_and(|s| s.signature == sig) {
            return Ok(());
        }
        let index: HashMap<u64, usize> = order.iter().enumerate().map(|(i, k)| (*k, i)).collect();
        let mut dims = Vec::with_capacity(order.len());
        for k in &order {
            dims.push(values.get_dyn(*k).map_or(0, |v| v.dim()));
        }
        let mut factor_blocks = Vec::with_capacity(graph.len());
        let mut pairs = Vec::new();
        for f in graph.factors() {
            let blocks: Vec<Option<usize>> =
                f.keys().iter().map(|k| index.get(k).copied()).collect();
            for (a, ba) in blocks.iter().enumerate() {
                for bb in blocks.iter().skip(a + 1) {
                    if let (Some(x), Some(y)) = (ba, bb) {
                        pairs.push((*x, *y));
                    }
                }
            }
            factor_blocks.push(blocks);
        }
        let pattern = BlockPattern::new(&dims, pairs)?;
        let mut factor_pairs = Vec::with_capacity(graph.len());
        for blocks in &factor_blocks {
            let mut fp = Vec::new();
            for (a, ba) in blocks.iter().enumerate() {
                for (b, bb) in blocks.iter().enumerate().skip(a) {
                    let (Some(x), Some(y)) = (*ba, *bb) else {
                        continue;
                    };
                    let (ka, kb, x, y) = if x <= y { (a, b, x, y) } else { (b, a, y, x) };
                    let slot = pattern
                        .pair_slot(x, y)
                        .ok_or_else(|| crate::Error::Solver("pattern lacks a block".into()))?;
                    fp.push((ka, kb, slot, x, y));
                    if x == y && ka != kb {
                        fp.push((kb, ka, slot, x, y));
                    }
                }
            }
            factor_pairs.push(fp);
        }
        self.structure = Some(Structure {
            factor_pairs,
            signature: sig,
            order,
            index,
            pattern,
            factor_blocks,
        });
        self.structure_builds += 1;
        Ok(())
    }

    fn linearize(s: &Structure, graph: &FactorGraph, values: &Values) -> Result<Linear> {
        let p = &s.pattern;
        let mut h = vec![0.0; p.nnz()];
        let mut g = vec![0.0; p.n];
        let mut error = 0.0;
        for ((f, blocks), pairs) in graph
            .factors()
            .iter()
            .zip(&s.factor_blocks)
            .zip(&s.factor_pairs)
        {
            let (r, mut jacs) = f.linearize(values)?;
            let noise = f.noise();
            let mut w = noise.gaussian.whiten(&r);
            let mut scale = 1.0;
            match noise.robust {
                None => error += 0.5 * w.norm_squared(),
                Some(k) => {
                    let e = w.norm();
                    error += k.loss(e);
                    scale = k.weight(e).sqrt();
                    w *= scale;
                }
            }
            let m = w.len();
            for (j, b) in jacs.iter_mut().zip(blocks) {
                if b.is_some() {
                    let mut wj = noise.gaussian.whiten_matrix(j);
                    if scale != 1.0 {
                        wj *= scale;
                    }
                    *j = wj;
                }
            }
            for (j, b) in jacs.iter().zip(blocks) {
                let Some(b) = b else { continue };
                let off = p.offsets[*b];
                for (k, col) in j.column_iter().enumerate() {
                    g[off + k] += col.dot(&w);
                }
            }
            for &(ka, kb, slot, x, y) in pairs {
                p.add_jtj_at(
                    &mut h,
                    slot,
                    x,
                    y,
                    jacs[ka].as_slice(),
                    jacs[kb].as_slice(),
                    m,
                );
            }
        }
        Ok(Linear { h, g, error })
    }

    fn retracted(s: &Structure, values: &Values, delta: &[f64]) -> Values {
        let mut out = values.clone();
        for (b, id) in s.order.iter().enumerate() {
            let off = s.pattern.offsets[b];
            let d = s.pattern.dims[b];
            out.retract_id(*id, &delta[off..off + d]);
        }
        out
    }

    /// Optimizes `graph` from `initial`. Input errors (a factor's key without a value, a value of
    /// the wrong type) are `Err`; every other outcome is a [`Solution`] holding the best values and
    /// the [`Termination`] reason.
    ///
    /// # Errors
    /// Missing or mistyped values, or a failed symbolic factorization.
    pub fn optimize(&mut self, graph: &FactorGraph, initial: Values) -> Result<Solution> {
        self.ensure_structure(graph, &initial)?;
        let params = self.params.clone();
        let Some(s) = self.structure.as_ref() else {
            return Err(crate::Error::Solver("structure missing".into()));
        };
        let _ = &s.index;
        let initial_error = graph.error(&initial)?;
        let mut values = initial;
        let mut current = initial_error;
        let mut iterations = 0;
        let mut solves = 0;
        let mut lambda = params.lambda_initial;
        let finish = |values, e, iterations, solves, termination| Solution {
            values,
            initial_error,
            final_error: e,
            iterations,
            linear_solves: solves,
            termination,
        };
        if s.order.is_empty() {
            return Ok(finish(
                values,
                current,
                0,
                0,
                Termination::NothingToOptimize,
            ));
        }
        if !current.is_finite() {
            return Ok(finish(values, current, 0, 0, Termination::NonFinite));
        }
        if current <= params.error_tol {
            return Ok(finish(values, current, 0, 0, Termination::ErrorTolerance));
        }
        let n = s.pattern.n;
        loop {
            if iterations >= params.max_iterations {
                return Ok(finish(
                    values,
                    current,
                    iterations,
                    solves,
                    Termination::MaxIterations,
                ));
            }
            let lin = Self::linearize(s, graph, &values)?;
            let previous = current;
            iterations += 1;
            match params.method {
                Method::GaussNewton => {
                    let mut delta: Vec<f64> = lin.g.iter().map(|v| -v).collect();
                    solves += 1;
                    if let Err(e) = s.pattern.solve_in_place(&lin.h, &mut delta, 1) {
                        return Ok(finish(
                            values,
                            current,
                            iterations,
                            solves,
                            Termination::SolverFailed(e.to_string()),
                        ));
                    }
                    let new_values = Self::retracted(s, &values, &delta);
                    let new_error = graph.error(&new_values)?;
                    if !new_error.is_finite() {
                        return Ok(finish(
                            values,
                            current,
                            iterations,
                            solves,
                            Termination::NonFinite,
                        ));
                    }
                    // like gtsam's Gauss-Newton, every step is taken
                    values = new_values;
                    current = new_error;
                }
                Method::LevenbergMarquardt => {
                    let mut accepted = false;
                    loop {
                        let mut damped = lin.h.clone();
                        for d in 0..n {
                            let pos = s.pattern.diag_position(d);
                            let add = if params.diagonal_damping {
                                lambda * lin.h[pos].clamp(1e-6, 1e32)
                            } else {
                                lambda
                            };
                            damped[pos] += add;
                        }
                        let mut delta: Vec<f64> = lin.g.iter().map(|v| -v).collect();
                        solves += 1;
                        let solved = s.pattern.solve_in_place(&damped, &mut delta, 1).is_ok()
                            && delta.iter().all(|x| x.is_finite());
                        let mut stop_searching = false;
                        if solved {
                            let gd: f64 = lin.g.iter().zip(&delta).map(|(a, b)| a * b).sum();
                            let dhd = s.pattern.quadratic_form(&lin.h, &delta);
                            let linear_change = -(gd + 0.5 * dhd);
                            if linear_change >= 0.0 {
                                let new_values = Self::retracted(s, &values, &delta);
                                let new_error = graph.error(&new_values)?;
                                let cost_change = current - new_error;
                                let success = if !new_error.is_finite() {
                                    false
                                } else if linear_change > f64::EPSILON * lin.error {
                                    cost_change / linear_change > params.min_model_fidelity
                                } else {
                                    true
                                };
                                if new_error.is_finite() && cost_change.abs() < 1e-15 {
                                    stop_searching = true;
                                }
                                if success {
                                    values = new_values;
                                    current = new_error;
                                    lambda = (lambda / params.lambda_factor)
                                        .max(params.lambda_lower_bound);
                                    accepted = true;
                                    break;
                                }
                            }
                        }
                        if stop_searching {
                            break;
                        }
                        lambda *= params.lambda_factor;
                        if lambda >= params.lambda_upper_bound {
                            return Ok(finish(
                                values,
                                current,
                                iterations,
                                solves,
                                Termination::LambdaUpperBound,
                            ));
                        }
                    }
                    if !accepted {
                        // cost cannot change any more: converged by absolute decrease
                        return Ok(finish(
                            values,
                            current,
                            iterations,
                            solves,
                            Termination::AbsoluteDecrease,
                        ));
                    }
                }
            }
            if current <= params.error_tol {
                return Ok(finish(
                    values,
                    current,
                    iterations,
                    solves,
                    Termination::ErrorTolerance,
                ));
            }
            let decrease = previous - current;
            if decrease <= params.absolute_error_tol {
                return Ok(finish(
                    values,
                    current,
                    iterations,
                    solves,
                    Termination::AbsoluteDecrease,
                ));
            }
            if decrease / previous <= params.relative_error_tol {
                return Ok(finish(
                    values,
                    current,
                    iterations,
                    solves,
                    Termination::RelativeDecrease,
                ));
            }
        }
    }
}

/// One-shot optimization with parameters `params`.
///
/// # Errors
/// See [`Optimizer::optimize`].
pub fn optimize(graph: &FactorGraph, initial: Values, params: LmParams) -> Result<Solution> {
    Optimizer::new(params).optimize(graph, initial)
}
