//! SO(3) helpers shared by [`super::SE3`] and [`super::Sim3`] (Rodrigues formulas with Taylor
//! expansions near zero so that dual numbers stay finite at the identity).

use crate::linalg::{Real, c};
use nalgebra::{Matrix3, Vector3};

/// Skew-symmetric matrix `[w]_×`.
pub fn hat<T: Real>(w: &Vector3<T>) -> Matrix3<T> {
    let z = T::zero();
    Matrix3::new(z, -w.z, w.y, w.z, z, -w.x, -w.y, w.x, z)
}

/// Inverse of [`hat`] (takes the skew part).
pub fn vee<T: Real>(m: &Matrix3<T>) -> Vector3<T> {
    let h = c::<T>(0.5);
    Vector3::new(
        (m[(2, 1)] - m[(1, 2)]) * h,
        (m[(0, 2)] - m[(2, 0)]) * h,
        (m[(1, 0)] - m[(0, 1)]) * h,
    )
}

/// `(sin θ/θ, (1−cos θ)/θ², (θ − sin θ)/θ³)` as functions of `θ²`.
pub fn coefficients<T: Real>(theta2: T) -> (T, T, T) {
    if theta2 < c(1e-8) {
        let t4 = theta2 * theta2;
        (
            T::one() - theta2 / c(6.0) + t4 / c(120.0),
            c::<T>(0.5) - theta2 / c(24.0) + t4 / c(720.0),
            c::<T>(1.0 / 6.0) - theta2 / c(120.0) + t4 / c(5040.0),
        )
    } else {
        let th = theta2.sqrt();
        let (s, co) = (th.sin(), th.cos());
        (s / th, (T::one() - co) / theta2, (th - s) / (theta2 * th))
    }
}

/// Rodrigues: `exp([w]_×)`.
pub fn exp<T: Real>(w: &Vector3<T>) -> Matrix3<T> {
    let (a, b, _) = coefficients(w.norm_squared());
    let k = hat(w);
    Matrix3::identity() + k * a + k * k * b
}

/// `V(w) = I + B [w] + C [w]²`, the left Jacobian of SO(3) (translation part of SE(3) exp).
pub fn left_jacobian<T: Real>(w: &Vector3<T>) -> Matrix3<T> {
    let (_, b, cc) = coefficients(w.norm_squared());
    let k = hat(w);
    Matrix3::identity() + k * b + k * k * cc
}

/// `V(w)⁻¹ = I − ½[w] + D [w]²`, `D = (1 − A/(2B))/θ²`.
pub fn left_jacobian_inverse<T: Real>(w: &Vector3<T>) -> Matrix3<T> {
    let t2 = w.norm_squared();
    let d = if t2 < c(1e-6) {
        c::<T>(1.0 / 12.0) + t2 / c(720.0) + t2 * t2 / c(30240.0)
    } else {
        let (a, b, _) = coefficients(t2);
        (T::one() - a / (b * c(2.0))) / t2
    };
    let k = hat(w);
    Matrix3::identity() - k * c::<T>(0.5) + k * k * d
}

/// Logarithm of a rotation matrix, angle in `[0, π]`; accurate near 0 and near π.
pub fn log<T: Real>(r: &Matrix3<T>) -> Vector3<T> {
    let s = vee(r); // sin θ · axis
    let cos = ((r.trace() - T::one()) * c(0.5)).clamp(-T::one(), T::one());
    let s2 = s.norm_squared();
    if cos > c(0.99) {
        // θ small: θ/sin θ ≈ 1 + sin²θ/6 + 3 sin⁴θ/40
        if s2 < c(1e-10) {
            return s * (T::one() + s2 / c(6.0));
        }
        let sn = s2.sqrt();
        let th = sn.atan2(cos);
        return s * (th / sn);
    }
    if cos > c(-0.99) {
        let sn = s2.sqrt();
        let th = sn.atan2(cos);
        return s * (th / sn);
    }
    // near π: symmetric part (R + Rᵀ)/2 − cos I = (1 − cos) a aᵀ
    let sym = (r + r.transpose()) * c::<T>(0.5) - Matrix3::identity() * cos;
    let omc = T::one() - cos;
    let mut k = 0;
    for i in 1..3 {
        if sym[(i, i)] > sym[(k, k)] {
            k = i;
        }
    }
    let ak = (sym[(k, k)] / omc).max(T::zero()).sqrt();
    let mut axis = Vector3::zeros();
    for i in 0..3 {
        axis[i] = if i == k { ak } else { sym[(i, k)] / (omc * ak) };
    }
    if axis.dot(&s) < T::zero() {
        axis = -axis;
    }
    let th = s2.sqrt().atan2(cos);
    axis * th
}

/// Projects a 3x3 matrix onto SO(3) (nearest rotation in Frobenius norm, by SVD).
pub fn project(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => {
            let mut d = Matrix3::identity();
            if (u * vt).determinant() < 0.0 {
                d[(2, 2)] = -1.0;
            }
            u * d * vt
        }
        _ => Matrix3::identity(),
    }
}
