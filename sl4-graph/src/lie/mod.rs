//! Lie groups: one trait, [`LieGroup`], and its implementations [`SE3`], [`Sim3`], [`SL4`].
//!
//! # Convention (right perturbation)
//!
//! Every Jacobian in this crate is taken with respect to a perturbation on the right:
//! `X ⊕ ξ = X · exp(ξ)`, `Y ⊖ X = log(X⁻¹ · Y)`, and the Jacobian `J` of a map `f` is defined by
//! `f(X ⊕ δ) ≈ f(X) ⊕ (J δ)`. With `Ad(X) ξ = vee(X hat(ξ) X⁻¹)` and `ad(ξ) η = vee([hat ξ, hat η])`:
//!
//! | map | Jacobian |
//! | --- | --- |
//! | `X·Y` w.r.t. `X` | `Ad(Y⁻¹)` |
//! | `X·Y` w.r.t. `Y` | `I` |
//! | `X⁻¹` | `-Ad(X)` |
//! | `exp(ξ)` | `J_r(ξ) = Σ (-ad ξ)^k/(k+1)!` |
//! | `log(X)` | `J_r(log X)⁻¹` |
//!
//! This is gtsam's convention (`Pose3::compose` H1 = `Ad(Y⁻¹)`, `ExpmapDerivative` = `J_r`).

mod se3;
mod sim3;
mod sl4;
pub mod so3;

pub use se3::SE3;
pub use sim3::Sim3;
pub use sl4::SL4;

use crate::linalg::{Real, phi};
use nalgebra::{DMatrix, DVector};

/// A matrix Lie group with a vector tangent space, generic over the scalar `T` (so residuals can be
/// differentiated with dual numbers). See the module docs for the perturbation convention.
pub trait LieGroup<T: Real>: Clone + std::fmt::Debug + Send + Sync + 'static {
    /// Tangent-space dimension (degrees of freedom).
    const DIM: usize;
    /// Side of the square matrix representation.
    const MATRIX_SIZE: usize;

    /// The identity element.
    fn identity() -> Self;
    /// The group inverse.
    fn inverse(&self) -> Self;
    /// The group product `self · other`.
    fn compose(&self, other: &Self) -> Self;
    /// Exponential map from the tangent space (`DIM` entries).
    fn exp(xi: &DVector<T>) -> Self;
    /// Logarithm (inverse of [`LieGroup::exp`] near the identity).
    fn log(&self) -> DVector<T>;
    /// Tangent vector to Lie-algebra matrix.
    fn hat(xi: &DVector<T>) -> DMatrix<T>;
    /// Lie-algebra matrix to tangent vector (orthogonal projection for the basis in use).
    fn vee(m: &DMatrix<T>) -> DVector<T>;
    /// The element's square matrix.
    fn to_matrix(&self) -> DMatrix<T>;

    /// `self⁻¹ · other`.
    fn between(&self, other: &Self) -> Self {
        self.inverse().compose(other)
    }
    /// `self · exp(xi)`.
    fn oplus(&self, xi: &DVector<T>) -> Self {
        self.compose(&Self::exp(xi))
    }
    /// `log(base⁻¹ · self)`, so that `base.oplus(&x.ominus(&base)) == x`.
    fn ominus(&self, base: &Self) -> DVector<T> {
        base.between(self).log()
    }
    /// Adjoint matrix: `Ad(X) ξ = vee(X hat(ξ) X⁻¹)`.
    fn adjoint(&self) -> DMatrix<T> {
        let m = self.to_matrix();
        let mi = self.inverse().to_matrix();
        let mut out = DMatrix::zeros(Self::DIM, Self::DIM);
        for k in 0..Self::DIM {
            let e = DVector::from_fn(Self::DIM, |i, _| if i == k { T::one() } else { T::zero() });
            let col = Self::vee(&(&m * Self::hat(&e) * &mi));
            out.set_column(k, &col);
        }
        out
    }
    /// Small adjoint: `ad(ξ) η = vee(hat ξ · hat η − hat η · hat ξ)`.
    fn ad(xi: &DVector<T>) -> DMatrix<T> {
        let x = Self::hat(xi);
        let mut out = DMatrix::zeros(Self::DIM, Self::DIM);
        for k in 0..Self::DIM {
            let e = DVector::from_fn(Self::DIM, |i, _| if i == k { T::one() } else { T::zero() });
            let h = Self::hat(&e);
            let col = Self::vee(&(&x * &h - &h * &x));
            out.set_column(k, &col);
        }
        out
    }
    /// Right Jacobian `J_r(ξ) = Σ_k (−ad ξ)^k / (k+1)!`: `exp(ξ + δ) ≈ exp(ξ) exp(J_r δ)`.
    fn right_jacobian(xi: &DVector<T>) -> DMatrix<T> {
        phi(&(-Self::ad(xi)))
    }
    /// Inverse of the right Jacobian (identity-sized NaN matrix if singular).
    fn right_jacobian_inverse(xi: &DVector<T>) -> DMatrix<T> {
        let j = Self::right_jacobian(xi);
        let n = j.nrows();
        j.try_inverse()
            .unwrap_or_else(|| DMatrix::from_element(n, n, crate::linalg::nan::<T>()))
    }
    /// Jacobians of `self · other` w.r.t. `self` and `other`.
    fn compose_jacobians(&self, other: &Self) -> (DMatrix<T>, DMatrix<T>) {
        (
            other.inverse().adjoint(),
            DMatrix::identity(Self::DIM, Self::DIM),
        )
    }
    /// Jacobian of `self⁻¹` w.r.t. `self`.
    fn inverse_jacobian(&self) -> DMatrix<T> {
        -self.adjoint()
    }
    /// Jacobian of `exp(ξ)` w.r.t. `ξ`.
    fn exp_jacobian(xi: &DVector<T>) -> DMatrix<T> {
        Self::right_jacobian(xi)
    }
    /// Jacobian of `log(self)` w.r.t. `self`.
    fn log_jacobian(&self) -> DMatrix<T> {
        Self::right_jacobian_inverse(&self.log())
    }
}

/// A group that can be re-expressed over another scalar: what the factor graph stores (`f64`) and
/// what generic residuals see (`f64` or dual numbers).
pub trait Variable: LieGroup<f64> {
    /// The same group over scalar `U`.
    type Alias<U: Real>: LieGroup<U>;
    /// Converts the element to scalar `U`.
    fn cast<U: Real>(&self) -> Self::Alias<U>;

    /// The retraction the optimizer applies to a step (`delta` has `DIM` entries). Default:
    /// `self ⊕ delta` (exponential chart). [`SL4`] uses gtsam's `X (I + hat v)/det^{1/4}`.
    fn retract(&self, delta: &[f64]) -> Self {
        self.oplus(&DVector::from_column_slice(delta))
    }
    /// The chart's local coordinates of `other` around `self` (gtsam `localCoordinates`). Default
    /// `log(self⁻¹ · other)`; [`SL4`]: `vee(self⁻¹ · other − I)`.
    fn local(&self, other: &Self) -> DVector<f64> {
        other.ominus(self)
    }
    /// `local(self, x)` and its Jacobian w.r.t. a right perturbation of `x`.
    fn local_with_jacobian(&self, x: &Self) -> (DVector<f64>, DMatrix<f64>) {
        log_with_jacobian(self, x)
    }
}

/// `r = log(base⁻¹ x)` and `∂r/∂x = J_r(r)⁻¹` (right perturbation of `x`).
pub fn log_with_jacobian<G: LieGroup<f64>>(base: &G, x: &G) -> (DVector<f64>, DMatrix<f64>) {
    let r = base.between(x).log();
    let j = G::right_jacobian_inverse(&r);
    (r, j)
}
