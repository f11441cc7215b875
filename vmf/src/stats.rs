//! Streaming sufficient statistics of a vMF: the weighted resultant vector and the total weight.

use crate::dist::Vmf;
use crate::error::VmfError;
use crate::kappa::solve_kappa;
use crate::prior::VmfPrior;

/// `1 - R_bar` at or below this is "1 to within rounding": the kappa MLE is reported as
/// non-existent ([`VmfError::NoMle`]). The rounding of `R_bar` itself, accumulated in `f64`
/// over up to millions of views, is below 1e-13; at `1 - R_bar = 1e-12` the MLE would already
/// be `kappa ~ (d - 1) 5e11` and carry no information beyond "all views agree".
pub const R_BAR_ONE_TOL: f64 = 1e-12;

/// Sufficient statistics of a vMF sample: `sum_i w_i x_i / |x_i|` (in `f64`), `sum_i w_i` and
/// the number of views.
///
/// Inputs are `f32` embeddings; each is L2-normalized here (the crate boundary), in `f64`, so
/// callers may pass unnormalized vectors. A rejected vector leaves the statistics unchanged.
/// Accumulating in `f64` makes `push(x)` then `remove(x)` restore the resultant to within
/// `~1e-16 |resultant|` (and exactly once the last view is removed: the sums are then reset).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct VmfStats {
    dim: usize,
    sum: Vec<f64>,
    weight: f64,
    count: u64,
}

/// `sum x_i^2` in `f64` with eight independent accumulators (so it vectorizes).
#[inline]
pub(crate) fn sum_squares_f32(x: &[f32]) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            let v = f64::from(v);
            *a += v * v;
        }
    }
    let mut s: f64 = acc.iter().sum();
    for &v in rest {
        let v = f64::from(v);
        s += v * v;
    }
    s
}

/// `sum x_i^2` of an `f64` slice with eight accumulators.
#[inline]
pub(crate) fn sum_squares_f64(x: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let chunks = x.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += v * v;
        }
    }
    let mut s: f64 = acc.iter().sum();
    for &v in rest {
        s += v * v;
    }
    s
}

/// Checks length, finiteness and non-zero norm; returns `1/|x|`.
#[inline]
pub(crate) fn inverse_norm(x: &[f32], dim: usize) -> Result<f64, VmfError> {
    if x.len() != dim {
        return Err(VmfError::DimensionMismatch {
            expected: dim,
            got: x.len(),
        });
    }
    // Squares of finite f32 values cannot overflow an f64 sum, so the sum is finite exactly
    // when every component is.
    let ss = sum_squares_f32(x);
    if !ss.is_finite() {
        let (index, &value) = x
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
            .unwrap_or((0, &f32::NAN));
        return Err(VmfError::NonFinite { index, value });
    }
    if ss == 0.0 {
        return Err(VmfError::ZeroVector);
    }
    Ok(1.0 / ss.sqrt())
}

fn check_weight(w: f64) -> Result<(), VmfError> {
    if w.is_finite() && w > 0.0 {
        Ok(())
    } else {
        Err(VmfError::InvalidWeight(w))
    }
}

impl VmfStats {
    /// Empty statistics for embeddings of dimension `dim`.
    ///
    /// # Panics
    /// If `dim < 2` (a programming error; use [`VmfStats::try_new`] for a dimension read from data).
    #[track_caller]
    pub fn new(dim: usize) -> Self {
        assert!(dim >= 2, "VmfStats::new: dimension {dim} < 2");
        Self::empty(dim)
    }

    /// Empty statistics, or [`VmfError::InvalidDimension`] if `dim < 2`.
    pub fn try_new(dim: usize) -> Result<Self, VmfError> {
        if dim < 2 {
            return Err(VmfError::InvalidDimension(dim));
        }
        Ok(Self::empty(dim))
    }

    fn empty(dim: usize) -> Self {
        Self {
            dim,
            sum: vec![0.0; dim],
            weight: 0.0,
            count: 0,
        }
    }

    /// Statistics of a row-major `n x dim` buffer of samples.
    pub fn from_samples(dim: usize, samples: &[f32]) -> Result<Self, VmfError> {
        let mut stats = Self::try_new(dim)?;
        if !samples.len().is_multiple_of(dim) {
            return Err(VmfError::RaggedSamples {
                len: samples.len(),
                dim,
            });
        }
        for row in samples.chunks_exact(dim) {
            stats.push(row)?;
        }
        Ok(stats)
    }

    /// The embedding dimension `d`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of views pushed (minus those removed).
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Total weight `sum_i w_i` (equals [`count`](Self::count) when every view has weight 1).
    pub fn weight(&self) -> f64 {
        self.weight
    }

    /// `true` when no view is stored.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// The resultant vector `sum_i w_i x_i / |x_i|`.
    pub fn resultant(&self) -> &[f64] {
        &self.sum
    }

    /// Length of the resultant, `|sum_i w_i x_i / |x_i||`.
    pub fn resultant_length(&self) -> f64 {
        sum_squares_f64(&self.sum).sqrt()
    }

    /// Mean resultant length `R_bar = |resultant| / weight` in `[0, 1]`; `None` when empty.
    pub fn mean_resultant_length(&self) -> Option<f64> {
        if self.count == 0 || self.weight <= 0.0 {
            None
        } else {
            Some((self.resultant_length() / self.weight).min(1.0))
        }
    }

    /// Adds one view with weight 1. Errors (stats unchanged): wrong length, a non-finite
    /// component, a zero vector.
    #[inline]
    pub fn push(&mut self, x: &[f32]) -> Result<(), VmfError> {
        let inv = inverse_norm(x, self.dim)?;
        self.accumulate(x, inv);
        self.weight += 1.0;
        self.count += 1;
        Ok(())
    }

    /// Adds one view with weight `w` (finite, `> 0`). Errors as [`push`](Self::push), plus
    /// [`VmfError::InvalidWeight`].
    #[inline]
    pub fn push_weighted(&mut self, x: &[f32], w: f64) -> Result<(), VmfError> {
        check_weight(w)?;
        let inv = inverse_norm(x, self.dim)?;
        self.accumulate(x, w * inv);
        self.weight += w;
        self.count += 1;
        Ok(())
    }

    /// Removes one view of weight 1 that was pushed before (e.g. a keyframe dropped after a
    /// loop closure). The statistics cannot tell whether `x` was ever pushed: removing a view
    /// that was not is the caller's bug and yields statistics of a signed sample.
    /// Errors (stats unchanged): as [`push`](Self::push), and [`VmfError::RemoveTooMuch`] when
    /// no view or less than weight 1 is stored.
    pub fn remove(&mut self, x: &[f32]) -> Result<(), VmfError> {
        self.remove_weighted(x, 1.0)
    }

    /// Removes one view of weight `w` pushed before with [`push_weighted`](Self::push_weighted).
    pub fn remove_weighted(&mut self, x: &[f32], w: f64) -> Result<(), VmfError> {
        check_weight(w)?;
        let inv = inverse_norm(x, self.dim)?;
        // Relative slack for the rounding of a sum of weights.
        let slack = 1e-12 * self.weight.max(1.0);
        if self.count == 0 || w > self.weight + slack {
            return Err(VmfError::RemoveTooMuch {
                requested: w,
                available: self.weight,
                count: self.count,
            });
        }
        self.count -= 1;
        if self.count == 0 {
            self.clear();
            return Ok(());
        }
        self.accumulate(x, -w * inv);
        self.weight = (self.weight - w).max(0.0);
        Ok(())
    }

    /// Adds another set of statistics of the same dimension (associative and commutative up to
    /// `f64` rounding). Error (stats unchanged): [`VmfError::DimensionMismatch`].
    pub fn merge(&mut self, other: &VmfStats) -> Result<(), VmfError> {
        if other.dim != self.dim {
            return Err(VmfError::DimensionMismatch {
                expected: self.dim,
                got: other.dim,
            });
        }
        for (s, o) in self.sum.iter_mut().zip(&other.sum) {
            *s += o;
        }
        self.weight += other.weight;
        self.count += other.count;
        Ok(())
    }

    /// Removes every view.
    pub fn clear(&mut self) {
        self.sum.iter_mut().for_each(|s| *s = 0.0);
        self.weight = 0.0;
        self.count = 0;
    }

    #[inline]
    fn accumulate(&mut self, x: &[f32], scale: f64) {
        for (s, &v) in self.sum.iter_mut().zip(x) {
            *s += f64::from(v) * scale;
        }
    }

    /// Exact maximum-likelihood fit: `mu = resultant / |resultant|` and `kappa` solving
    /// `A_d(kappa) = R_bar` (see the crate docs).
    ///
    /// Errors: [`VmfError::Empty`]; [`VmfError::ZeroResultant`] (mean undefined);
    /// [`VmfError::NoMle`] when `1 - R_bar <= R_BAR_ONE_TOL` (one view, or all views identical:
    /// the MLE is `kappa = infinity`). Use [`fit_regularized`](Self::fit_regularized) where a
    /// finite kappa is needed for every place.
    pub fn fit(&self) -> Result<Vmf, VmfError> {
        self.fit_reusing(Vec::new())
    }

    /// [`fit`](Self::fit) writing the mean into `buf` (reused allocation).
    pub(crate) fn fit_reusing(&self, buf: Vec<f32>) -> Result<Vmf, VmfError> {
        if self.count == 0 || self.weight <= 0.0 {
            return Err(VmfError::Empty);
        }
        let len = self.resultant_length();
        if len == 0.0 {
            return Err(VmfError::ZeroResultant);
        }
        let r_bar = len / self.weight;
        if 1.0 - r_bar <= R_BAR_ONE_TOL {
            return Err(VmfError::NoMle {
                r_bar,
                count: self.count,
            });
        }
        let kappa = solve_kappa(self.dim, r_bar)?;
        Ok(Vmf::from_parts(mean_from(&self.sum, 1.0 / len, buf), kappa))
    }

    /// Regularized (maximum a posteriori) fit under the conjugate prior `prior`: the pseudo-count
    /// `c` adds `c` pseudo-views whose resultant is `r0 mu0` (zero for the default, uniform
    /// prior), so `mu ~ resultant + r0 mu0` and `A_d(kappa) = |resultant + r0 mu0| / (weight + c)`.
    /// Finite for every non-empty sample, including one view. See the crate docs for the
    /// constants and why the regions layer uses [`VmfPrior::default`].
    ///
    /// Errors: [`VmfError::Empty`], [`VmfError::ZeroResultant`] (e.g. two antipodal views and a
    /// uniform prior), [`VmfError::DimensionMismatch`] for a directional prior of another
    /// dimension.
    pub fn fit_regularized(&self, prior: &VmfPrior) -> Result<Vmf, VmfError> {
        self.fit_regularized_reusing(prior, Vec::new())
    }

    /// [`fit_regularized`](Self::fit_regularized) writing the mean into `buf`.
    pub(crate) fn fit_regularized_reusing(
        &self,
        prior: &VmfPrior,
        buf: Vec<f32>,
    ) -> Result<Vmf, VmfError> {
        prior.check()?;
        if self.count == 0 || self.weight <= 0.0 {
            return Err(VmfError::Empty);
        }
        let denom = self.weight + prior.pseudo_count();
        match prior.direction() {
            None => {
                let len = self.resultant_length();
                if len == 0.0 {
                    return Err(VmfError::ZeroResultant);
                }
                let r_bar = (len / denom).min(1.0 - R_BAR_ONE_TOL);
                let kappa = solve_kappa(self.dim, r_bar)?;
                Ok(Vmf::from_parts(mean_from(&self.sum, 1.0 / len, buf), kappa))
            }
            Some(mu0) => {
                if mu0.len() != self.dim {
                    return Err(VmfError::DimensionMismatch {
                        expected: self.dim,
                        got: mu0.len(),
                    });
                }
                let r0 = prior.direction_weight();
                let total: Vec<f64> = self.sum.iter().zip(mu0).map(|(s, m)| s + r0 * m).collect();
                let len = sum_squares_f64(&total).sqrt();
                if len == 0.0 {
                    return Err(VmfError::ZeroResultant);
                }
                let r_bar = (len / denom).min(1.0 - R_BAR_ONE_TOL);
                let kappa = solve_kappa(self.dim, r_bar)?;
                Ok(Vmf::from_parts(mean_from(&total, 1.0 / len, buf), kappa))
            }
        }
    }
}

/// `sum * inv` as `f32`, written into `buf` (its allocation is reused).
#[inline]
fn mean_from(sum: &[f64], inv: f64, mut buf: Vec<f32>) -> Vec<f32> {
    buf.clear();
    buf.extend(sum.iter().map(|&s| (s * inv) as f32));
    buf
}
