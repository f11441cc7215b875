//! Gaussian noise models and robust kernels.
//!
//! Error convention (gtsam's): a factor with residual `r`, square-root information `R`
//! (`RᵀR = Σ⁻¹`) and whitened residual `w = R r` contributes `½‖w‖²`, or `ρ(‖w‖)` with a robust
//! kernel. Robust factors are linearized by iteratively reweighted least squares: `w` and `R J`
//! are scaled by `√(ρ'(e)/e)` at `e = ‖w‖`.

use crate::error::{Error, Result};
use nalgebra::{DMatrix, DVector};

/// Gaussian noise as a square-root information matrix (upper triangular).
#[derive(Clone, Debug, PartialEq)]
pub struct GaussianNoise {
    sqrt_info: DMatrix<f64>,
    diagonal: bool,
}

impl GaussianNoise {
    /// Same sigma for all `dim` coordinates.
    ///
    /// # Errors
    /// [`Error::Noise`] if `sigma` is not positive and finite.
    pub fn isotropic(dim: usize, sigma: f64) -> Result<Self> {
        Self::diagonal(&vec![sigma; dim])
    }
    /// Diagonal model from standard deviations.
    ///
    /// # Errors
    /// [`Error::Noise`] if a sigma is not positive and finite.
    pub fn diagonal(sigmas: &[f64]) -> Result<Self> {
        if let Some(s) = sigmas.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(Error::Noise(format!("sigma {s} is not positive")));
        }
        let d = DVector::from_iterator(sigmas.len(), sigmas.iter().map(|s| 1.0 / s));
        Ok(Self {
            sqrt_info: DMatrix::from_diagonal(&d),
            diagonal: true,
        })
    }
    /// Full information matrix `Σ⁻¹` (symmetric positive definite).
    ///
    /// # Errors
    /// [`Error::Noise`] if it is not square, symmetric positive definite and finite.
    pub fn from_information(info: &DMatrix<f64>) -> Result<Self> {
        if info.nrows() != info.ncols() || info.iter().any(|x| !x.is_finite()) {
            return Err(Error::Noise("information must be square and finite".into()));
        }
        let n = info.nrows();
        let mut diagonal = true;
        for i in 0..n {
            for j in 0..n {
                if i != j && info[(i, j)] != 0.0 {
                    diagonal = false;
                }
            }
        }
        if diagonal {
            let mut s = Vec::with_capacity(n);
            for i in 0..n {
                if info[(i, i)] <= 0.0 {
                    return Err(Error::Noise("information is not positive definite".into()));
                }
                s.push(1.0 / info[(i, i)].sqrt());
            }
            return Self::diagonal(&s);
        }
        let sym = (info + info.transpose()) * 0.5;
        let chol = sym
            .cholesky()
            .ok_or_else(|| Error::Noise("information is not positive definite".into()))?;
        // info = L Lᵀ, so R = Lᵀ gives RᵀR = info.
        Ok(Self {
            sqrt_info: chol.l().transpose(),
            diagonal: false,
        })
    }
    /// Dimension.
    pub fn dim(&self) -> usize {
        self.sqrt_info.nrows()
    }
    /// The square-root information `R`.
    pub fn sqrt_information(&self) -> &DMatrix<f64> {
        &self.sqrt_info
    }
    /// The information `RᵀR`.
    pub fn information(&self) -> DMatrix<f64> {
        self.sqrt_info.transpose() * &self.sqrt_info
    }
    /// `R r`.
    pub fn whiten(&self, r: &DVector<f64>) -> DVector<f64> {
        if self.diagonal {
            r.component_mul(&self.sqrt_info.diagonal())
        } else {
            &self.sqrt_info * r
        }
    }
    /// `R J`.
    pub fn whiten_matrix(&self, j: &DMatrix<f64>) -> DMatrix<f64> {
        if self.diagonal {
            let mut out = j.clone();
            for (i, mut row) in out.row_iter_mut().enumerate() {
                row *= self.sqrt_info[(i, i)];
            }
            out
        } else {
            &self.sqrt_info * j
        }
    }
}

/// Robust kernels `ρ(e)` of the whitened residual norm `e` (gtsam's `mEstimator` definitions).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RobustKernel {
    /// `ρ = e²/2` for `e ≤ k`, `k(e − k/2)` beyond.
    Huber(f64),
    /// `ρ = k²/2 · ln(1 + e²/k²)`.
    Cauchy(f64),
    /// `ρ = c² e² / (2 (c² + e²))`.
    GemanMcClure(f64),
}

impl RobustKernel {
    /// `ρ(e)`.
    pub fn loss(&self, e: f64) -> f64 {
        match *self {
            Self::Huber(k) => {
                if e <= k {
                    0.5 * e * e
                } else {
                    k * (e - 0.5 * k)
                }
            }
            Self::Cauchy(k) => 0.5 * k * k * (1.0 + e * e / (k * k)).ln(),
            Self::GemanMcClure(c) => {
                let c2 = c * c;
                0.5 * c2 * e * e / (c2 + e * e)
            }
        }
    }
    /// IRLS weight `ρ'(e)/e`.
    pub fn weight(&self, e: f64) -> f64 {
        match *self {
            Self::Huber(k) => {
                if e <= k {
                    1.0
                } else {
                    k / e
                }
            }
            Self::Cauchy(k) => 1.0 / (1.0 + e * e / (k * k)),
            Self::GemanMcClure(c) => {
                let c2 = c * c;
                let d = c2 + e * e;
                c2 * c2 / (d * d)
            }
        }
    }
}

/// A factor's noise: Gaussian, optionally wrapped by a robust kernel.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseModel {
    /// The Gaussian part.
    pub gaussian: GaussianNoise,
    /// Optional robust kernel on the whitened norm.
    pub robust: Option<RobustKernel>,
}

impl NoiseModel {
    /// Plain Gaussian.
    pub fn gaussian(g: GaussianNoise) -> Self {
        Self {
            gaussian: g,
            robust: None,
        }
    }
    /// Gaussian with a robust kernel.
    pub fn robust(g: GaussianNoise, kernel: RobustKernel) -> Self {
        Self {
            gaussian: g,
            robust: Some(kernel),
        }
    }
    /// Error of an unwhitened residual: `½‖Rr‖²` or `ρ(‖Rr‖)`.
    pub fn error(&self, r: &DVector<f64>) -> f64 {
        let w = self.gaussian.whiten(r);
        match self.robust {
            None => 0.5 * w.norm_squared(),
            Some(k) => k.loss(w.norm()),
        }
    }
}

impl From<GaussianNoise> for NoiseModel {
    fn from(g: GaussianNoise) -> Self {
        Self::gaussian(g)
    }
}
