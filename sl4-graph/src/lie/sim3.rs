//! Sim(3): similarity transforms `p ↦ s R p + t`, matrix `[[sR, t], [0, 1]]`, tangent
//! `ξ = [ω; v; λ]` with `hat(ξ) = [[[ω]_× + λ I, v], [0, 0]]` and `s = e^λ`.
//!
//! (gtsam's `Similarity3` uses the matrix `[[R, t], [0, 1/s]]` instead; this crate keeps the
//! action form `s R p + t`, which is what VGGT-style submap scales need.)

use super::{LieGroup, Variable, so3};
use crate::linalg::{Real, c, phi};
use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Vector3};

/// A similarity transform `a_from_b`.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Sim3<T: Real = f64> {
    /// Rotation (orthonormal).
    pub rotation: Matrix3<T>,
    /// Translation.
    pub translation: Vector3<T>,
    /// Positive scale.
    pub scale: T,
}

impl<T: Real> Sim3<T> {
    /// From parts.
    pub fn new(rotation: Matrix3<T>, translation: Vector3<T>, scale: T) -> Self {
        Self {
            rotation,
            translation,
            scale,
        }
    }
    /// Applies `s R p + t`.
    pub fn transform_point(&self, p: &Vector3<T>) -> Vector3<T> {
        self.rotation * p * self.scale + self.translation
    }
    /// The 4x4 matrix.
    pub fn matrix4(&self) -> Matrix4<T> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(self.rotation * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }
    fn v_matrix(w: &Vector3<T>, lambda: T) -> Matrix3<T> {
        let a = so3::hat(w) + Matrix3::identity() * lambda;
        let p = phi(&DMatrix::from_column_slice(3, 3, a.as_slice()));
        Matrix3::from_column_slice(p.as_slice())
    }
}

impl<T: Real> LieGroup<T> for Sim3<T> {
    const DIM: usize = 7;
    const MATRIX_SIZE: usize = 4;

    fn identity() -> Self {
        Self::new(Matrix3::identity(), Vector3::zeros(), T::one())
    }
    fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        let si = T::one() / self.scale;
        Self::new(rt, -(rt * self.translation) * si, si)
    }
    fn compose(&self, other: &Self) -> Self {
        Self::new(
            self.rotation * other.rotation,
            self.rotation * other.translation * self.scale + self.translation,
            self.scale * other.scale,
        )
    }
    fn exp(xi: &DVector<T>) -> Self {
        let w = Vector3::new(xi[0], xi[1], xi[2]);
        let v = Vector3::new(xi[3], xi[4], xi[5]);
        let lambda = xi[6];
        Self::new(so3::exp(&w), Self::v_matrix(&w, lambda) * v, lambda.exp())
    }
    fn log(&self) -> DVector<T> {
        let w = so3::log(&self.rotation);
        let lambda = self.scale.ln();
        let vm = Self::v_matrix(&w, lambda);
        let v = vm
            .try_inverse()
            .map(|vi| vi * self.translation)
            .unwrap_or_else(|| Vector3::from_element(crate::linalg::nan::<T>()));
        DVector::from_column_slice(&[w.x, w.y, w.z, v.x, v.y, v.z, lambda])
    }
    fn hat(xi: &DVector<T>) -> DMatrix<T> {
        let mut m = DMatrix::zeros(4, 4);
        let w = so3::hat(&Vector3::new(xi[0], xi[1], xi[2])) + Matrix3::identity() * xi[6];
        m.view_mut((0, 0), (3, 3)).copy_from(&w);
        for i in 0..3 {
            m[(i, 3)] = xi[3 + i];
        }
        m
    }
    fn vee(m: &DMatrix<T>) -> DVector<T> {
        let h = c::<T>(0.5);
        let tr = (m[(0, 0)] + m[(1, 1)] + m[(2, 2)]) / c(3.0);
        DVector::from_column_slice(&[
            (m[(2, 1)] - m[(1, 2)]) * h,
            (m[(0, 2)] - m[(2, 0)]) * h,
            (m[(1, 0)] - m[(0, 1)]) * h,
            m[(0, 3)],
            m[(1, 3)],
            m[(2, 3)],
            tr,
        ])
    }
    fn to_matrix(&self) -> DMatrix<T> {
        let m = self.matrix4();
        DMatrix::from_column_slice(4, 4, m.as_slice())
    }
}

impl Variable for Sim3<f64> {
    type Alias<U: Real> = Sim3<U>;
    fn cast<U: Real>(&self) -> Sim3<U> {
        Sim3::new(
            self.rotation.map(c::<U>),
            self.translation.map(c::<U>),
            c::<U>(self.scale),
        )
    }
}
