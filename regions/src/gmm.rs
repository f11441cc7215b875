//! Two-component one-dimensional Gaussian mixture, fitted by EM, and the in/out split it implies.
//!
//! # Model
//! `p(x) = w_0 N(x; m_0, v_0) + w_1 N(x; m_1, v_1)` with `m_0 <= m_1`; component 1 (the higher mean)
//! is "in region" (paper Sec. III-D).
//!
//! # Initialisation (deterministic)
//! 1-D two-means (Lloyd) started from the threshold `t = mean(x)`: assign `x >= t` to the upper
//! cluster, recompute the two cluster means, set `t` to their midpoint, repeat until the assignment
//! stops changing. The hard labels then give the first M-step (exactly as scikit-learn's
//! `init_params="kmeans"` turns k-means labels into initial parameters).
//!
//! # EM (scikit-learn's `GaussianMixture` algorithm, specialised to 1-D)
//! E-step: `log r_ik = log w_k + log N(x_i; m_k, v_k) - logsumexp_k(...)`; lower bound
//! `L = mean_i logsumexp_k(...)`. M-step: `n_k = sum_i r_ik + 10 eps`, `m_k = sum_i r_ik x_i / n_k`,
//! `v_k = sum_i r_ik (x_i - m_k)^2 / n_k + reg_covar`, `w_k = n_k / sum n`. Stop when
//! `|L_t - L_{t-1}| < tol` (the returned parameters are those of that last M-step), or after
//! `max_iter` iterations (`converged = false`).
//!
//! # Threshold
//! The point between the means where the two weighted densities (hence posteriors) are equal:
//! the root of `log w_1 N(x; m_1, v_1) = log w_0 N(x; m_0, v_0)`, a quadratic in `x`. If no real
//! root lies in `[m_0, m_1]` the real root nearest the midpoint is used; with no real root at all,
//! the midpoint `(m_0 + m_1) / 2`. The split is monotone: `x` is in region iff `x >= threshold`
//! (so the far tail of a wide lower component never counts as in region).
//!
//! # Degenerate inputs (documented behaviour)
//! - empty input, or a non-finite value: an error.
//! - a single value, or all values equal (spread `<= 4 eps * max|x|`): [`SplitKind::Constant`]:
//!   both means equal that value, variances `reg_covar`, weights `(0, 1)`, threshold = the value,
//!   so **every** sample is in region (nothing distinguishes them; the caller's minimum region size
//!   decides whether such a region is kept).
//! - exactly two distinct values: the two-means init separates them, EM keeps them apart with
//!   variances `reg_covar`; the threshold lies strictly between them. Nothing special is needed.

use crate::error::{RegionsError, check_finite};

/// scikit-learn's default `reg_covar`, added to each variance in every M-step.
pub const DEFAULT_REG_COVAR: f64 = 1e-6;
/// Default tolerance on the change of the mean log-likelihood (scikit-learn's default `tol`).
pub const DEFAULT_TOL: f64 = 1e-3;
/// Default iteration cap (scikit-learn's default `max_iter`).
pub const DEFAULT_MAX_ITER: usize = 100;

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// EM settings.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(default))]
pub struct GmmParams {
    /// Stop when the mean log-likelihood changes by less than this (default [`DEFAULT_TOL`]).
    pub tol: f64,
    /// Iteration cap (default [`DEFAULT_MAX_ITER`]).
    pub max_iter: usize,
    /// Added to each variance (default [`DEFAULT_REG_COVAR`]); keeps variances positive.
    pub reg_covar: f64,
}

impl Default for GmmParams {
    fn default() -> Self {
        Self {
            tol: DEFAULT_TOL,
            max_iter: DEFAULT_MAX_ITER,
            reg_covar: DEFAULT_REG_COVAR,
        }
    }
}

/// Parameters of a two-component mixture; index 0 has the lower mean.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Mixture {
    /// Component means, `means[0] <= means[1]`.
    pub means: [f64; 2],
    /// Component variances (each `>= reg_covar`).
    pub variances: [f64; 2],
    /// Mixing weights, summing to 1.
    pub weights: [f64; 2],
}

/// How the split was obtained.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub enum SplitKind {
    /// A genuine two-component fit.
    TwoComponents,
    /// All values equal (or a single value): everything is in region.
    Constant,
}

/// Result of [`gmm_split`]: the fitted mixture and the in-region threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Split {
    /// The fitted mixture (component 1 = in region).
    pub mixture: Mixture,
    /// Values `>= threshold` are in region.
    pub threshold: f64,
    /// Final mean log-likelihood (scikit-learn's `lower_bound_`).
    pub log_likelihood: f64,
    /// EM iterations run.
    pub iterations: usize,
    /// Whether the tolerance was met within `max_iter`.
    pub converged: bool,
    /// Regular fit or degenerate input.
    pub kind: SplitKind,
}

impl Split {
    /// Component means (lower first).
    pub fn means(&self) -> [f64; 2] {
        self.mixture.means
    }
    /// Component variances.
    pub fn variances(&self) -> [f64; 2] {
        self.mixture.variances
    }
    /// Mixing weights.
    pub fn weights(&self) -> [f64; 2] {
        self.mixture.weights
    }
    /// Whether `x` falls in the region (upper) side.
    pub fn in_region(&self, x: f64) -> bool {
        x >= self.threshold
    }
}

/// Fit the two-component mixture with default [`GmmParams`] and return the split.
///
/// ```
/// let x = [0.1, 0.2, 0.15, 0.12, 2.0, 2.1, 1.9, 2.05];
/// let s = regions::gmm_split(&x)?;
/// assert!(s.means()[0] < 0.3 && s.means()[1] > 1.8);
/// assert!(s.threshold > 0.2 && s.threshold < 1.9);
/// # Ok::<(), regions::RegionsError>(())
/// ```
pub fn gmm_split(data: &[f64]) -> Result<Split, RegionsError> {
    gmm_split_with(data, &GmmParams::default())
}

/// [`gmm_split`] with explicit EM settings.
pub fn gmm_split_with(data: &[f64], params: &GmmParams) -> Result<Split, RegionsError> {
    params.validate()?;
    if let Some(c) = constant_value(data)? {
        return Ok(constant_split(c, params));
    }
    let init = gmm_init(data, params)?;
    gmm_em(data, init, params)
}

impl GmmParams {
    /// Checks the settings: `tol` finite and `>= 0`, `reg_covar` finite and `> 0`.
    ///
    /// # Errors
    /// [`RegionsError::InvalidParameter`].
    pub fn validate(&self) -> Result<(), RegionsError> {
        crate::error::check_non_negative("tol", self.tol)?;
        crate::error::check_positive("reg_covar", self.reg_covar)
    }
}

/// `Some(v)` when the data are all (numerically) equal to `v`; errors on empty / non-finite input.
fn constant_value(data: &[f64]) -> Result<Option<f64>, RegionsError> {
    if data.is_empty() {
        return Err(RegionsError::Empty { what: "gmm data" });
    }
    check_finite("gmm data", data)?;
    let (lo, hi) = min_max(data);
    let scale = lo.abs().max(hi.abs());
    Ok(if hi - lo <= 4.0 * f64::EPSILON * scale {
        Some(0.5 * (lo + hi))
    } else {
        None
    })
}

fn min_max(data: &[f64]) -> (f64, f64) {
    data.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        })
}

fn constant_split(c: f64, params: &GmmParams) -> Split {
    Split {
        mixture: Mixture {
            means: [c, c],
            variances: [params.reg_covar; 2],
            weights: [0.0, 1.0],
        },
        threshold: c,
        log_likelihood: -0.5 * (LN_2PI + params.reg_covar.ln()),
        iterations: 0,
        converged: true,
        kind: SplitKind::Constant,
    }
}

/// Deterministic initial mixture: 1-D two-means from the mean, then one M-step from the hard labels.
///
/// Errors on empty or non-finite data. On constant data both components coincide.
pub fn gmm_init(data: &[f64], params: &GmmParams) -> Result<Mixture, RegionsError> {
    params.validate()?;
    if let Some(c) = constant_value(data)? {
        return Ok(constant_split(c, params).mixture);
    }
    let n = data.len() as f64;
    let mut t = data.iter().sum::<f64>() / n;
    let mut prev_count = usize::MAX;
    for _ in 0..1000 {
        let (mut s0, mut c0, mut s1, mut c1) = (0.0, 0usize, 0.0, 0usize);
        for &x in data {
            if x >= t {
                s1 += x;
                c1 += 1;
            } else {
                s0 += x;
                c0 += 1;
            }
        }
        if c0 == 0 || c1 == 0 {
            break; // cannot happen for non-constant data with t = mean, kept as a guard
        }
        let nt = 0.5 * (s0 / c0 as f64 + s1 / c1 as f64);
        if c1 == prev_count && nt == t {
            break;
        }
        prev_count = c1;
        t = nt;
    }
    // One M-step from hard labels (x >= t -> component 1).
    let eps10 = 10.0 * f64::EPSILON;
    let mut nk = [eps10; 2];
    let mut sx = [0.0; 2];
    for &x in data {
        let k = usize::from(x >= t);
        nk[k] += 1.0;
        sx[k] += x;
    }
    let means = [sx[0] / nk[0], sx[1] / nk[1]];
    let mut ss = [0.0; 2];
    for &x in data {
        let k = usize::from(x >= t);
        let d = x - means[k];
        ss[k] += d * d;
    }
    let total = nk[0] + nk[1];
    Ok(Mixture {
        means,
        variances: [
            ss[0] / nk[0] + params.reg_covar,
            ss[1] / nk[1] + params.reg_covar,
        ],
        weights: [nk[0] / total, nk[1] / total],
    })
}

/// EM from a given initial mixture (scikit-learn's loop; see the module docs), then the threshold.
pub fn gmm_em(data: &[f64], init: Mixture, params: &GmmParams) -> Result<Split, RegionsError> {
    params.validate()?;
    if let Some(c) = constant_value(data)? {
        return Ok(constant_split(c, params));
    }
    let n = data.len() as f64;
    let eps10 = 10.0 * f64::EPSILON;
    let mut mix = init;
    let mut lower = f64::NEG_INFINITY;
    let mut converged = false;
    let mut iterations = 0;
    for it in 1..=params.max_iter {
        iterations = it;
        // E-step (log-domain) fused with the M-step sums, shifted by the current means for accuracy.
        let [m0, m1] = mix.means;
        let inv0 = 0.5 / mix.variances[0];
        let inv1 = 0.5 / mix.variances[1];
        let a0 = mix.weights[0].ln() - 0.5 * (LN_2PI + mix.variances[0].ln());
        let a1 = mix.weights[1].ln() - 0.5 * (LN_2PI + mix.variances[1].ln());
        // The E-step runs in LANES independent accumulators (so the loop vectorizes; the sums are
        // reassociated, which moves results by rounding only). sum_i ln(1 + e_i) with e_i in
        // (0, 1]: each lane multiplies up to 64 factors in [1, 2] (< 2^64, no overflow) and takes
        // one logarithm per block.
        let mut acc = Lanes::new();
        let chunks = data.chunks_exact(LANES);
        let tail = chunks.remainder();
        for (c, block) in chunks.enumerate() {
            for (k, &x) in block.iter().enumerate() {
                acc.add(k, x, [m0, m1], [a0, a1], [inv0, inv1]);
            }
            if c % 64 == 63 {
                acc.fold_products();
            }
        }
        for (k, &x) in tail.iter().enumerate() {
            acc.add(k, x, [m0, m1], [a0, a1], [inv0, inv1]);
        }
        acc.fold_products();
        let ll = acc.ll.iter().sum::<f64>();
        let (r0s, r1s) = (acc.r0.iter().sum::<f64>(), acc.r1.iter().sum::<f64>());
        let (r0d, r1d) = (acc.r0d.iter().sum::<f64>(), acc.r1d.iter().sum::<f64>());
        let (r0dd, r1dd) = (acc.r0dd.iter().sum::<f64>(), acc.r1dd.iter().sum::<f64>());
        let prev = lower;
        lower = ll / n;
        let n0 = r0s + eps10;
        let n1 = r1s + eps10;
        let s0 = r0d / n0;
        let s1 = r1d / n1;
        let total = n0 + n1;
        mix = Mixture {
            means: [m0 + s0, m1 + s1],
            variances: [
                (r0dd / n0 - s0 * s0).max(0.0) + params.reg_covar,
                (r1dd / n1 - s1 * s1).max(0.0) + params.reg_covar,
            ],
            weights: [n0 / total, n1 / total],
        };
        if (lower - prev).abs() < params.tol {
            converged = true;
            break;
        }
    }
    if mix.means[0] > mix.means[1] {
        mix.means.swap(0, 1);
        mix.variances.swap(0, 1);
        mix.weights.swap(0, 1);
    }
    let threshold = equal_posterior_threshold(&mix);
    Ok(Split {
        mixture: mix,
        threshold,
        log_likelihood: lower,
        iterations,
        converged,
        kind: SplitKind::TwoComponents,
    })
}

/// Independent accumulators of the E-step (see [`gmm_em`]).
const LANES: usize = 4;

/// Per-lane sums of the fused E/M step.
struct Lanes {
    ll: [f64; LANES],
    prod: [f64; LANES],
    r0: [f64; LANES],
    r1: [f64; LANES],
    r0d: [f64; LANES],
    r1d: [f64; LANES],
    r0dd: [f64; LANES],
    r1dd: [f64; LANES],
}

impl Lanes {
    fn new() -> Self {
        let z = [0.0; LANES];
        Self {
            ll: z,
            prod: [1.0; LANES],
            r0: z,
            r1: z,
            r0d: z,
            r1d: z,
            r0dd: z,
            r1dd: z,
        }
    }

    /// Adds sample `x` to lane `k`: log-densities `l_c = a_c - (x - m_c)^2 inv_c`, responsibilities
    /// `r_1 = 1 / (1 + exp(l_0 - l_1))`, `logsumexp = max + ln(1 + exp(-|l_0 - l_1|))`; moments are
    /// taken about the current means.
    #[inline(always)]
    fn add(&mut self, k: usize, x: f64, m: [f64; 2], a: [f64; 2], inv: [f64; 2]) {
        let d0 = x - m[0];
        let d1 = x - m[1];
        let l0 = a[0] - d0 * d0 * inv[0];
        let l1 = a[1] - d1 * d1 * inv[1];
        let diff = l0 - l1;
        let e = exp_nonpositive(-diff.abs());
        let hi = 1.0 / (1.0 + e);
        let lo = e * hi;
        let first = diff > 0.0;
        let (r0, r1) = if first { (hi, lo) } else { (lo, hi) };
        self.ll[k] += if first { l0 } else { l1 };
        self.prod[k] *= 1.0 + e;
        self.r0[k] += r0;
        self.r1[k] += r1;
        self.r0d[k] += r0 * d0;
        self.r1d[k] += r1 * d1;
        self.r0dd[k] += r0 * d0 * d0;
        self.r1dd[k] += r1 * d1 * d1;
    }

    /// Moves each lane's product of `1 + e` into its log-likelihood sum.
    fn fold_products(&mut self) {
        for (ll, prod) in self.ll.iter_mut().zip(&mut self.prod) {
            *ll += prod.ln();
            *prod = 1.0;
        }
    }
}

/// `exp(x)` for `x <= 0`, inline and branch-free (plain multiply-adds, so it vectorizes on any
/// target), within a few ulp of the correctly rounded value for
/// `x >= -708` and `0` below (where `exp(x) < 3.4e-308` only perturbs `1 + e` far below rounding).
///
/// Range reduction `x = k ln2 + r`, `|r| <= ln2 / 2` (Cody-Waite split of `ln2`), then
/// `exp(r)` by its Taylor polynomial of degree 12 (remainder `< |r|^13 / 13! < 2e-16`), scaled by
/// `2^k` built from the exponent bits.
#[inline(always)]
pub(crate) fn exp_nonpositive(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // ln 2 = LN2_HI + LN2_LO, LN2_HI with 32 trailing zero bits (fdlibm's split)
    const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3DEA_39EF_3579_3C76);
    // 1.5 * 2^52: adding it rounds to an integer in the low mantissa bits
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    let xc = x.max(-708.0);
    let t = xc * LOG2E + SHIFTER;
    let kf = t - SHIFTER;
    // kf * LN2_HI is exact (LN2_HI has 32 trailing zero bits, |kf| <= 1022)
    let r = (xc - kf * LN2_HI) - kf * LN2_LO;
    // Taylor coefficients 1/j!, j = 12..0, Horner
    let mut p = 1.0 / 479_001_600.0;
    for c in [
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    // 2^k, k in [-1022, 0]
    let k = kf as i64;
    let scale = f64::from_bits(((k + 1023) as u64) << 52);
    if x < -708.0 { 0.0 } else { p * scale }
}

/// The point between the means where `w_0 N(x; m_0, v_0) = w_1 N(x; m_1, v_1)` (see module docs).
pub fn equal_posterior_threshold(mix: &Mixture) -> f64 {
    let [m0, m1] = mix.means;
    let [v0, v1] = mix.variances;
    let mid = 0.5 * (m0 + m1);
    if mix.weights[0] <= 0.0 || mix.weights[1] <= 0.0 {
        return mid;
    }
    let a0 = mix.weights[0].ln() - 0.5 * v0.ln();
    let a1 = mix.weights[1].ln() - 0.5 * v1.ln();
    // f(x) = log-ratio (1 over 0) = A x^2 + B x + C.
    let a = 0.5 / v0 - 0.5 / v1;
    let b = m1 / v1 - m0 / v0;
    let c = a1 - a0 - 0.5 * m1 * m1 / v1 + 0.5 * m0 * m0 / v0;
    let scale = a.abs().max(b.abs() / (m0.abs() + m1.abs() + 1.0));
    let roots: Vec<f64> = if a.abs() <= 1e-12 * scale {
        if b == 0.0 { vec![] } else { vec![-c / b] }
    } else {
        let disc = b * b - 4.0 * a * c;
        if disc < 0.0 {
            vec![]
        } else {
            let q = -0.5 * (b + b.signum() * disc.sqrt());
            let mut r = Vec::with_capacity(2);
            if q != 0.0 {
                r.push(c / q);
            }
            r.push(q / a);
            r
        }
    };
    let finite = roots.into_iter().filter(|r| r.is_finite());
    let inside: Vec<f64> = finite.clone().filter(|&r| r >= m0 && r <= m1).collect();
    let pool = if inside.is_empty() {
        finite.collect()
    } else {
        inside
    };
    pool.into_iter()
        .min_by(|x, y| (x - mid).abs().total_cmp(&(y - mid).abs()))
        .unwrap_or(mid)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_matches_std_within_a_few_ulp() {
        // relative error bound 4e-16 (about 2 ulp) on a dense grid and at the ends
        let mut worst = 0.0f64;
        for i in 0..=200_000 {
            let x = -708.0 * f64::from(i) / 200_000.0;
            let (got, want) = (exp_nonpositive(x), x.exp());
            worst = worst.max(((got - want) / want).abs());
        }
        for x in [
            0.0,
            -0.0,
            -1e-300,
            -0.5 * std::f64::consts::LN_2,
            -1.0,
            -707.999,
        ] {
            let (got, want) = (exp_nonpositive(x), f64::exp(x));
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(worst < 4e-16, "worst relative error {worst:e}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-709.0), 0.0);
        assert_eq!(exp_nonpositive(f64::NEG_INFINITY), 0.0);
    }

    #[test]
    fn empty_and_nan_are_errors() {
        assert!(matches!(gmm_split(&[]), Err(RegionsError::Empty { .. })));
        assert!(matches!(
            gmm_split(&[1.0, f64::NAN]),
            Err(RegionsError::NonFinite { index: 1, .. })
        ));
    }

    #[test]
    fn single_and_constant_are_all_in_region() {
        for data in [vec![3.5], vec![-2.0; 17]] {
            let s = gmm_split(&data).expect("constant data is valid");
            assert_eq!(s.kind, SplitKind::Constant);
            assert!(data.iter().all(|&x| s.in_region(x)));
        }
    }

    #[test]
    fn two_values_are_separated() {
        let data = [1.0, 1.0, 1.0, 5.0, 5.0];
        let s = gmm_split(&data).expect("valid");
        assert_eq!(s.kind, SplitKind::TwoComponents);
        assert!((s.means()[0] - 1.0).abs() < 1e-9 && (s.means()[1] - 5.0).abs() < 1e-9);
        assert!((s.weights()[0] - 0.6).abs() < 1e-9);
        assert!(s.threshold > 1.0 && s.threshold < 5.0);
        assert!(!s.in_region(1.0) && s.in_region(5.0));
    }

    #[test]
    fn threshold_equalizes_weighted_densities() {
        let mix = Mixture {
            means: [0.0, 3.0],
            variances: [0.5, 2.0],
            weights: [0.7, 0.3],
        };
        let t = equal_posterior_threshold(&mix);
        let dens = |k: usize, x: f64| {
            mix.weights[k] * (-(x - mix.means[k]).powi(2) / (2.0 * mix.variances[k])).exp()
                / (2.0 * std::f64::consts::PI * mix.variances[k]).sqrt()
        };
        assert!(t > 0.0 && t < 3.0);
        assert!((dens(0, t) - dens(1, t)).abs() < 1e-12);
    }
}
