//! SL(4): real 4x4 matrices with determinant 1 (15 DoF), in gtsam's coordinates.
//!
//! Orthonormal basis of sl(4) (Frobenius inner product), in this order, with `E_ij` the unit matrix
//! of row `i`, column `j` (1-based):
//!
//! * `ξ[0..6]`: rotations `(E_ij − E_ji)/√2` for `ij = 12, 13, 14, 23, 24, 34`;
//! * `ξ[6..12]`: shears `(E_ij + E_ji)/√2`, same pair order;
//! * `ξ[12..15]`: `diag(1,−1,0,0)/√2`, `diag(1,1,−2,0)/√6`, `diag(1,1,1,−3)/√12`.
//!
//! `vee` is the orthogonal projection on this basis (so `vee(M) = vee(M − tr(M)/4 · I)`), exactly
//! as `gtsam.SL4.Vee`. Two charts are offered:
//!
//! * exponential: `X ⊕ ξ = X expm(hat ξ)`, `log` by the principal matrix logarithm;
//! * gtsam's retraction chart: [`SL4::retract`] `= X (I + hat v) / det(X (I + hat v))^{1/4}` and
//!   [`SL4::local_coordinates`]`(A, B) = vee(A⁻¹B − I)`; the two agree to first order at `v = 0`,
//!   so Jacobians at the linearization point are the same for both.

use super::{LieGroup, Variable};
use crate::error::{Error, Result};
use crate::linalg::{Real, c, expm, logm};
use nalgebra::{DMatrix, DVector, Matrix4, SVector};

/// A 15-vector of sl(4) coordinates.
pub type Sl4Tangent<T> = SVector<T, 15>;

const PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];

/// An element of SL(4).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SL4<T: Real = f64> {
    m: Matrix4<T>,
}

impl SL4<f64> {
    /// From any 4x4 matrix with positive determinant, divided by `det^{1/4}`.
    ///
    /// # Errors
    /// [`Error::NonPositiveDeterminant`] when `det <= 0` or not finite.
    pub fn from_matrix(m: Matrix4<f64>) -> Result<Self> {
        let det = m.determinant();
        if !(det.is_finite() && det > 0.0) {
            return Err(Error::NonPositiveDeterminant { det });
        }
        Ok(Self {
            m: m / det.powf(0.25),
        })
    }
}

impl<T: Real> SL4<T> {
    /// Normalizes by `det^{1/4}`; `None` if `det <= 0`.
    pub fn try_normalize(m: Matrix4<T>) -> Option<Self> {
        let det = m.determinant();
        if det > T::zero() {
            Some(Self {
                m: m / det.powf(c(0.25)),
            })
        } else {
            None
        }
    }
    /// Wraps a matrix that is already in SL(4) (not checked).
    pub fn from_matrix_unchecked(m: Matrix4<T>) -> Self {
        Self { m }
    }
    /// The 4x4 matrix.
    pub fn matrix(&self) -> &Matrix4<T> {
        &self.m
    }
    /// Fixed-size hat.
    pub fn hat4(xi: &[T]) -> Matrix4<T> {
        let r2 = c::<T>(std::f64::consts::FRAC_1_SQRT_2);
        let mut m = Matrix4::zeros();
        for (k, &(i, j)) in PAIRS.iter().enumerate() {
            let a = xi[k] * r2;
            let b = xi[6 + k] * r2;
            m[(i, j)] = a + b;
            m[(j, i)] = b - a;
        }
        let d1 = xi[12] * r2;
        let d2 = xi[13] / c(6f64.sqrt());
        let d3 = xi[14] / c(12f64.sqrt());
        m[(0, 0)] = d1 + d2 + d3;
        m[(1, 1)] = -d1 + d2 + d3;
        m[(2, 2)] = d2 * c(-2.0) + d3;
        m[(3, 3)] = d3 * c(-3.0);
        m
    }
    /// Fixed-size vee (orthogonal projection on the basis).
    pub fn vee4(m: &Matrix4<T>) -> Sl4Tangent<T> {
        let r2 = c::<T>(std::f64::consts::FRAC_1_SQRT_2);
        let mut v = Sl4Tangent::zeros();
        for (k, &(i, j)) in PAIRS.iter().enumerate() {
            v[k] = (m[(i, j)] - m[(j, i)]) * r2;
            v[6 + k] = (m[(i, j)] + m[(j, i)]) * r2;
        }
        let (a, b, cc, d) = (m[(0, 0)], m[(1, 1)], m[(2, 2)], m[(3, 3)]);
        v[12] = (a - b) * r2;
        v[13] = (a + b - cc * c(2.0)) / c(6f64.sqrt());
        v[14] = (a + b + cc - d * c(3.0)) / c(12f64.sqrt());
        v
    }
    /// Fixed-size matrix inverse (falls back to NaN if singular, impossible for det 1 up to rounding).
    pub fn inverse_matrix(&self) -> Matrix4<T> {
        self.m
            .try_inverse()
            .unwrap_or_else(|| Matrix4::from_element(crate::linalg::nan::<T>()))
    }
    /// gtsam's retraction: `X (I + hat v) / det^{1/4}`; if `det(I + hat v) <= 0` (steps far
    /// beyond the chart) it falls back to `X expm(hat v)`.
    pub fn retract(&self, v: &[T]) -> Self {
        let step = Matrix4::identity() + Self::hat4(v);
        match Self::try_normalize(self.m * step) {
            Some(x) => x,
            None => self.oplus(&DVector::from_column_slice(v)),
        }
    }
    /// gtsam's local coordinates: `vee(self⁻¹ · other − I)`.
    pub fn local_coordinates(&self, other: &Self) -> Sl4Tangent<T> {
        Self::vee4(&(self.inverse_matrix() * other.m - Matrix4::identity()))
    }
    /// Principal logarithm; `None` when the real principal logarithm does not exist (negative real
    /// eigenvalues).
    pub fn try_log(&self) -> Option<DVector<T>> {
        let l = logm(&DMatrix::from_column_slice(4, 4, self.m.as_slice()))?;
        let l4 = Matrix4::from_column_slice(l.as_slice());
        Some(DVector::from_column_slice(Self::vee4(&l4).as_slice()))
    }
}

impl<T: Real> LieGroup<T> for SL4<T> {
    const DIM: usize = 15;
    const MATRIX_SIZE: usize = 4;

    fn identity() -> Self {
        Self {
            m: Matrix4::identity(),
        }
    }
    fn inverse(&self) -> Self {
        Self {
            m: self.inverse_matrix(),
        }
    }
    fn compose(&self, other: &Self) -> Self {
        Self {
            m: self.m * other.m,
        }
    }
    fn exp(xi: &DVector<T>) -> Self {
        let h = Self::hat4(xi.as_slice());
        let e = expm(&DMatrix::from_column_slice(4, 4, h.as_slice()));
        Self {
            m: Matrix4::from_column_slice(e.as_slice()),
        }
    }
    /// Principal logarithm; all-NaN when it does not exist (see [`SL4::try_log`]).
    fn log(&self) -> DVector<T> {
        self.try_log()
            .unwrap_or_else(|| DVector::from_element(15, crate::linalg::nan::<T>()))
    }
    fn hat(xi: &DVector<T>) -> DMatrix<T> {
        let h = Self::hat4(xi.as_slice());
        DMatrix::from_column_slice(4, 4, h.as_slice())
    }
    fn vee(m: &DMatrix<T>) -> DVector<T> {
        let m4 = Matrix4::from_column_slice(m.as_slice());
        DVector::from_column_slice(Self::vee4(&m4).as_slice())
    }
    fn to_matrix(&self) -> DMatrix<T> {
        DMatrix::from_column_slice(4, 4, self.m.as_slice())
    }
    fn adjoint(&self) -> DMatrix<T> {
        let mi = self.inverse_matrix();
        let mut out = DMatrix::zeros(15, 15);
        let mut e = [T::zero(); 15];
        for k in 0..15 {
            e[k] = T::one();
            let col = Self::vee4(&(self.m * Self::hat4(&e) * mi));
            e[k] = T::zero();
            out.column_mut(k).copy_from_slice(col.as_slice());
        }
        out
    }
}

impl Variable for SL4<f64> {
    type Alias<U: Real> = SL4<U>;
    fn cast<U: Real>(&self) -> SL4<U> {
        SL4::from_matrix_unchecked(self.m.map(c::<U>))
    }
    fn retract(&self, delta: &[f64]) -> Self {
        SL4::retract(self, delta)
    }
    fn local(&self, other: &Self) -> DVector<f64> {
        DVector::from_column_slice(self.local_coordinates(other).as_slice())
    }
    /// `r = vee(B⁻¹X − I)`, `∂r/∂x[:, k] = vee(B⁻¹ X E_k)`.
    fn local_with_jacobian(&self, x: &Self) -> (DVector<f64>, DMatrix<f64>) {
        let e = self.inverse_matrix() * x.m;
        let r = Self::vee4(&(e - Matrix4::identity()));
        let mut j = DMatrix::zeros(15, 15);
        let mut basis = [0.0; 15];
        for k in 0..15 {
            basis[k] = 1.0;
            let col = Self::vee4(&(e * Self::hat4(&basis)));
            basis[k] = 0.0;
            j.column_mut(k).copy_from_slice(col.as_slice());
        }
        (DVector::from_column_slice(r.as_slice()), j)
    }
}

impl SL4<f64> {
    /// gtsam's `BetweenFactorSL4` residual `r = vee(Z⁻¹ Xi⁻¹ Xj − I)` with its exact Jacobians
    /// `∂r/∂xj[:, k] = vee(Z⁻¹Xi⁻¹Xj E_k)` and `∂r/∂xi[:, k] = −vee(Z⁻¹ E_k Xi⁻¹Xj)`.
    pub fn chart_between_residual(
        z: &Self,
        xi: &Self,
        xj: &Self,
    ) -> (
        Sl4Tangent<f64>,
        nalgebra::SMatrix<f64, 15, 15>,
        nalgebra::SMatrix<f64, 15, 15>,
    ) {
        let zi = z.inverse_matrix();
        let d = xi.inverse_matrix() * xj.m;
        let e = zi * d;
        let r = Self::vee4(&(e - Matrix4::identity()));
        let mut ji = nalgebra::SMatrix::<f64, 15, 15>::zeros();
        let mut jj = nalgebra::SMatrix::<f64, 15, 15>::zeros();
        let mut basis = [0.0; 15];
        for k in 0..15 {
            basis[k] = 1.0;
            let b = Self::hat4(&basis);
            basis[k] = 0.0;
            jj.set_column(k, &Self::vee4(&(e * b)));
            ji.set_column(k, &(-Self::vee4(&(zi * b * d))));
        }
        (r, ji, jj)
    }
}
