//! SE(3): rigid transforms `p ↦ R p + t`, tangent `ξ = [ω; v]` (rotation first, gtsam's `Pose3`
//! order), `hat(ξ) = [[ω]_×, v; 0, 0]`.

use super::{LieGroup, Variable, so3};
use crate::linalg::{Real, c};
use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, UnitQuaternion, Vector3};

/// A rigid transform `a_from_b`: rotation and translation.
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct SE3<T: Real = f64> {
    /// Rotation matrix (orthonormal, det 1).
    pub rotation: Matrix3<T>,
    /// Translation.
    pub translation: Vector3<T>,
}

impl<T: Real> SE3<T> {
    /// From rotation and translation (the rotation is trusted to be orthonormal).
    pub fn new(rotation: Matrix3<T>, translation: Vector3<T>) -> Self {
        Self {
            rotation,
            translation,
        }
    }
    /// Applies the transform to a point.
    pub fn transform_point(&self, p: &Vector3<T>) -> Vector3<T> {
        self.rotation * p + self.translation
    }
    /// The 4x4 homogeneous matrix.
    pub fn matrix4(&self) -> Matrix4<T> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }
}

impl SE3<f64> {
    /// From a (not necessarily normalized) quaternion `(qx, qy, qz, qw)` and a translation.
    pub fn from_quaternion(t: Vector3<f64>, qx: f64, qy: f64, qz: f64, qw: f64) -> Self {
        let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(qw, qx, qy, qz));
        Self::new(q.to_rotation_matrix().into_inner(), t)
    }
    /// The rotation as a unit quaternion `(qx, qy, qz, qw)`.
    pub fn quaternion(&self) -> [f64; 4] {
        let rot = nalgebra::Rotation3::from_matrix_unchecked(self.rotation);
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        [q.i, q.j, q.k, q.w]
    }
}

impl<T: Real> LieGroup<T> for SE3<T> {
    const DIM: usize = 6;
    const MATRIX_SIZE: usize = 4;

    fn identity() -> Self {
        Self::new(Matrix3::identity(), Vector3::zeros())
    }
    fn inverse(&self) -> Self {
        let rt = self.rotation.transpose();
        Self::new(rt, -(rt * self.translation))
    }
    fn compose(&self, other: &Self) -> Self {
        Self::new(
            self.rotation * other.rotation,
            self.rotation * other.translation + self.translation,
        )
    }
    fn exp(xi: &DVector<T>) -> Self {
        let w = Vector3::new(xi[0], xi[1], xi[2]);
        let v = Vector3::new(xi[3], xi[4], xi[5]);
        Self::new(so3::exp(&w), so3::left_jacobian(&w) * v)
    }
    fn log(&self) -> DVector<T> {
        let w = so3::log(&self.rotation);
        let v = so3::left_jacobian_inverse(&w) * self.translation;
        DVector::from_column_slice(&[w.x, w.y, w.z, v.x, v.y, v.z])
    }
    fn hat(xi: &DVector<T>) -> DMatrix<T> {
        let mut m = DMatrix::zeros(4, 4);
        let w = so3::hat(&Vector3::new(xi[0], xi[1], xi[2]));
        m.view_mut((0, 0), (3, 3)).copy_from(&w);
        for i in 0..3 {
            m[(i, 3)] = xi[3 + i];
        }
        m
    }
    fn vee(m: &DMatrix<T>) -> DVector<T> {
        let h = c::<T>(0.5);
        DVector::from_column_slice(&[
            (m[(2, 1)] - m[(1, 2)]) * h,
            (m[(0, 2)] - m[(2, 0)]) * h,
            (m[(1, 0)] - m[(0, 1)]) * h,
            m[(0, 3)],
            m[(1, 3)],
            m[(2, 3)],
        ])
    }
    fn to_matrix(&self) -> DMatrix<T> {
        let m = self.matrix4();
        DMatrix::from_column_slice(4, 4, m.as_slice())
    }
    /// `Ad = [[R, 0], [[t]_× R, R]]`.
    fn adjoint(&self) -> DMatrix<T> {
        let mut a = DMatrix::zeros(6, 6);
        a.view_mut((0, 0), (3, 3)).copy_from(&self.rotation);
        a.view_mut((3, 3), (3, 3)).copy_from(&self.rotation);
        a.view_mut((3, 0), (3, 3))
            .copy_from(&(so3::hat(&self.translation) * self.rotation));
        a
    }
    /// `ad = [[[ω], 0], [[v], [ω]]]`.
    fn ad(xi: &DVector<T>) -> DMatrix<T> {
        let w = so3::hat(&Vector3::new(xi[0], xi[1], xi[2]));
        let v = so3::hat(&Vector3::new(xi[3], xi[4], xi[5]));
        let mut a = DMatrix::zeros(6, 6);
        a.view_mut((0, 0), (3, 3)).copy_from(&w);
        a.view_mut((3, 3), (3, 3)).copy_from(&w);
        a.view_mut((3, 0), (3, 3)).copy_from(&v);
        a
    }
}

impl Variable for SE3<f64> {
    type Alias<U: Real> = SE3<U>;
    fn cast<U: Real>(&self) -> SE3<U> {
        SE3::new(self.rotation.map(c::<U>), self.translation.map(c::<U>))
    }
}

/// Fixed-size `ad(ξ)` for SE(3).
pub(crate) fn ad6(xi: &nalgebra::SVector<f64, 6>) -> nalgebra::SMatrix<f64, 6, 6> {
    let w = so3::hat(&Vector3::new(xi[0], xi[1], xi[2]));
    let v = so3::hat(&Vector3::new(xi[3], xi[4], xi[5]));
    let mut a = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&w);
    a.fixed_view_mut::<3, 3>(3, 3).copy_from(&w);
    a.fixed_view_mut::<3, 3>(3, 0).copy_from(&v);
    a
}

/// Fixed-size `Ad(X)` for SE(3).
pub(crate) fn adjoint6(x: &SE3<f64>) -> nalgebra::SMatrix<f64, 6, 6> {
    let mut a = nalgebra::SMatrix::<f64, 6, 6>::zeros();
    a.fixed_view_mut::<3, 3>(0, 0).copy_from(&x.rotation);
    a.fixed_view_mut::<3, 3>(3, 3).copy_from(&x.rotation);
    a.fixed_view_mut::<3, 3>(3, 0)
        .copy_from(&(so3::hat(&x.translation) * x.rotation));
    a
}

impl SE3<f64> {
    /// `log` as a fixed-size vector.
    pub fn log6(&self) -> nalgebra::SVector<f64, 6> {
        let w = so3::log(&self.rotation);
        let v = so3::left_jacobian_inverse(&w) * self.translation;
        nalgebra::SVector::<f64, 6>::new(w.x, w.y, w.z, v.x, v.y, v.z)
    }

    /// Fixed-size right Jacobian inverse `J_r(ξ)⁻¹` (series for `J_r`, then LU).
    pub fn right_jacobian_inverse6(xi: &nalgebra::SVector<f64, 6>) -> nalgebra::SMatrix<f64, 6, 6> {
        let a = -ad6(xi);
        let nrm = a.abs().column_sum().max();
        if nrm <= 0.3 {
            // Bernoulli series J_r⁻¹ = Σ B_k (−ad)^k / k!, truncated after k = 8 (error ≲ 1e-13)
            let ad = -a;
            let a2 = ad * ad;
            let a4 = a2 * a2;
            let a6 = a4 * a2;
            let a8 = a4 * a4;
            return nalgebra::SMatrix::<f64, 6, 6>::identity() + ad * 0.5 + a2 * (1.0 / 12.0)
                - a4 * (1.0 / 720.0)
                + a6 * (1.0 / 30240.0)
                - a8 * (1.0 / 1209600.0);
        }
        let jr = if nrm <= 2.0 {
            let mut sum = nalgebra::SMatrix::<f64, 6, 6>::identity();
            let mut term = sum;
            for k in 1..60 {
                term = term * a * (1.0 / (k as f64 + 1.0));
                sum += term;
                if term.abs().max() <= 1e-18 {
                    break;
                }
            }
            sum
        } else {
            let d = <SE3<f64> as LieGroup<f64>>::right_jacobian(&DVector::from_column_slice(
                xi.as_slice(),
            ));
            nalgebra::SMatrix::<f64, 6, 6>::from_column_slice(d.as_slice())
        };
        jr.try_inverse()
            .unwrap_or_else(|| nalgebra::SMatrix::<f64, 6, 6>::from_element(f64::NAN))
    }

    /// gtsam's `BetweenFactor<Pose3>` residual `r = log(Z⁻¹ Xi⁻¹ Xj)` with Jacobians
    /// `∂r/∂xj = J_r(r)⁻¹`, `∂r/∂xi = −J_r(r)⁻¹ Ad(Xj⁻¹ Xi)`.
    pub fn between_residual(
        z: &Self,
        xi: &Self,
        xj: &Self,
    ) -> (
        nalgebra::SVector<f64, 6>,
        nalgebra::SMatrix<f64, 6, 6>,
        nalgebra::SMatrix<f64, 6, 6>,
    ) {
        let e = xi.between(xj);
        let r = z.between(&e).log6();
        let jj = Self::right_jacobian_inverse6(&r);
        let ji = -(jj * adjoint6(&e.inverse()));
        (r, ji, jj)
    }
}
