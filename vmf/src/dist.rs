//! The fitted distribution: mean direction, concentration, log-density and sampling.

use rand::{Rng, RngExt};
use rand_distr::{Beta, Distribution, StandardNormal};

use crate::error::VmfError;
use crate::prior::VmfPrior;
use crate::special::{log_normalizer, mean_resultant_length};
use crate::stats::{VmfStats, inverse_norm, sum_squares_f64};

/// A von Mises-Fisher distribution on the unit sphere `S^{d-1}`:
/// `f(x; mu, kappa) = C_d(kappa) exp(kappa mu^T x)`.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Vmf {
    mean: Vec<f32>,
    kappa: f64,
}

impl Vmf {
    /// A vMF with mean direction `mean` (normalized here) and concentration `kappa`.
    ///
    /// Errors: `mean.len() < 2`, a non-finite or zero mean, `kappa` negative or not finite.
    pub fn new(mean: &[f32], kappa: f64) -> Result<Self, VmfError> {
        if mean.len() < 2 {
            return Err(VmfError::InvalidDimension(mean.len()));
        }
        if !(kappa.is_finite() && kappa >= 0.0) {
            return Err(VmfError::InvalidKappa(kappa));
        }
        let inv = inverse_norm(mean, mean.len())?;
        let mean = mean.iter().map(|&v| (f64::from(v) * inv) as f32).collect();
        Ok(Self { mean, kappa })
    }

    /// Internal constructor from an already-unit mean.
    pub(crate) fn from_parts(mean: Vec<f32>, kappa: f64) -> Self {
        Self { mean, kappa }
    }

    /// Maximum-likelihood fit of a row-major `n x dim` buffer (see [`VmfStats::fit`]).
    pub fn fit(dim: usize, samples: &[f32]) -> Result<Self, VmfError> {
        VmfStats::from_samples(dim, samples)?.fit()
    }

    /// Regularized fit of a row-major `n x dim` buffer (see [`VmfStats::fit_regularized`]).
    pub fn fit_regularized(
        dim: usize,
        samples: &[f32],
        prior: &VmfPrior,
    ) -> Result<Self, VmfError> {
        VmfStats::from_samples(dim, samples)?.fit_regularized(prior)
    }

    /// Gives the mean's buffer back (for reuse by the batch fits).
    pub(crate) fn into_mean(self) -> Vec<f32> {
        self.mean
    }

    /// The dimension `d`.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The unit mean direction `mu` (normalized in `f64`, stored as `f32`).
    pub fn mean(&self) -> &[f32] {
        &self.mean
    }

    /// The concentration `kappa >= 0`.
    pub fn kappa(&self) -> f64 {
        self.kappa
    }

    /// `A_d(kappa) = E[mu^T x]`, the expected cosine between a sample and the mean.
    pub fn mean_resultant_length(&self) -> f64 {
        mean_resultant_length(self.dim(), self.kappa)
    }

    /// `ln C_d(kappa) = (d/2 - 1) ln kappa - (d/2) ln(2 pi) - ln I_{d/2-1}(kappa)` (stable for
    /// any `d` and `kappa`; see [`crate::special::log_normalizer`]).
    pub fn log_normalizer(&self) -> f64 {
        log_normalizer(self.dim(), self.kappa)
    }

    /// Log-density `ln C_d(kappa) + kappa mu^T x` with respect to the surface measure of the
    /// sphere. `x` is taken as the direction `x / |x|`; the cosine is formed in `f64` with the
    /// mean renormalized, so `f32` rounding of the stored mean does not leak into it.
    ///
    /// Errors: wrong length, non-finite or zero `x`.
    pub fn log_pdf(&self, x: &[f32]) -> Result<f64, VmfError> {
        Ok(self.log_normalizer() + self.kappa * self.cosine(x)?)
    }

    /// Log-densities of the rows of a row-major `n x dim` buffer (the normalizer is computed
    /// once).
    pub fn log_pdf_many(&self, samples: &[f32]) -> Result<Vec<f64>, VmfError> {
        let dim = self.dim();
        if !samples.len().is_multiple_of(dim) {
            return Err(VmfError::RaggedSamples {
                len: samples.len(),
                dim,
            });
        }
        let c = self.log_normalizer();
        samples
            .chunks_exact(dim)
            .map(|row| Ok(c + self.kappa * self.cosine(row)?))
            .collect()
    }

    /// `mu^T x / (|mu| |x|)` in `f64`.
    fn cosine(&self, x: &[f32]) -> Result<f64, VmfError> {
        let inv_x = inverse_norm(x, self.dim())?;
        let mut dot = 0.0f64;
        let mut mm = 0.0f64;
        for (&m, &v) in self.mean.iter().zip(x) {
            let m = f64::from(m);
            dot += m * f64::from(v);
            mm += m * m;
        }
        Ok((dot * inv_x / mm.sqrt()).clamp(-1.0, 1.0))
    }

    /// `n` independent samples, row-major `n x d`, by Wood's (1994) rejection algorithm:
    ///
    /// with `b = (d-1) / (2 kappa + sqrt(4 kappa^2 + (d-1)^2))`, `x0 = (1-b)/(1+b)`, repeat
    /// `Z ~ Beta((d-1)/2, (d-1)/2)`, `U ~ U(0,1)`, `W = (1 - (1+b) Z) / (1 - (1-b) Z)` until
    /// `kappa (W - x0) + (d-1) ln((1 - x0 W)/(1 - x0^2)) >= ln U`; then
    /// `x = W mu + sqrt(1 - W^2) v` with `v` uniform on the unit sphere orthogonal to `mu`
    /// (a projected Gaussian). `1 - W^2 = 4 b Z (1 - Z) / (1 - (1-b) Z)^2` is formed without
    /// cancellation, so large `kappa` keeps its accuracy.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R, n: usize) -> Vec<f32> {
        let d = self.dim();
        let dm1 = d as f64 - 1.0;
        let kappa = self.kappa;
        let b = dm1 / (2.0 * kappa + (4.0 * kappa * kappa + dm1 * dm1).sqrt());
        let x0 = (1.0 - b) / (1.0 + b);
        let ln_1mx0sq = (4.0 * b / ((1.0 + b) * (1.0 + b))).ln();
        let a = dm1 / 2.0;
        let Ok(beta) = Beta::new(a, a) else {
            unreachable!("Beta({a}, {a}) with a >= 1/2 is valid");
        };
        let mu: Vec<f64> = {
            let m: Vec<f64> = self.mean.iter().map(|&v| f64::from(v)).collect();
            let inv = 1.0 / sum_squares_f64(&m).sqrt();
            m.iter().map(|v| v * inv).collect()
        };
        let mut out = Vec::with_capacity(n * d);
        let mut v = vec![0.0f64; d];
        for _ in 0..n {
            // Component along the mean.
            let (w, sin) = loop {
                let z: f64 = beta.sample(rng);
                let u: f64 = rng.random::<f64>();
                let den = 1.0 - (1.0 - b) * z;
                let w = (1.0 - (1.0 + b) * z) / den;
                let one_minus_w2 = 4.0 * b * z * (1.0 - z) / (den * den);
                // (1 - x0 W) / (1 - x0^2), with 1 - x0 W = (1 - x0) + x0 (1 - W)
                let one_minus_w = 2.0 * b * z / den;
                let one_minus_x0 = 2.0 * b / (1.0 + b);
                let ln_ratio = (one_minus_x0 + x0 * one_minus_w).ln() - ln_1mx0sq;
                let w_minus_x0 = one_minus_x0 - one_minus_w;
                if kappa * w_minus_x0 + dm1 * ln_ratio >= u.ln() {
                    break (w, one_minus_w2.max(0.0).sqrt());
                }
            };
            // Direction orthogonal to the mean.
            let norm = loop {
                for vi in v.iter_mut() {
                    *vi = rng.sample(StandardNormal);
                }
                let proj: f64 = v.iter().zip(&mu).map(|(a, b)| a * b).sum();
                for (vi, m) in v.iter_mut().zip(&mu) {
                    *vi -= proj * m;
                }
                let nn = sum_squares_f64(&v).sqrt();
                if nn > 1e-12 {
                    break nn;
                }
            };
            let s = sin / norm;
            out.extend(mu.iter().zip(&v).map(|(m, vi)| (w * m + s * vi) as f32));
        }
        out
    }
}
