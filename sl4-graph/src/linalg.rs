//! Dense matrix functions generic over the scalar (so that dual numbers flow through them).
//!
//! * [`expm`]: scaling and squaring with the degree-13 Padé approximant (Higham 2005).
//! * [`logm`]: inverse scaling and squaring: repeated Denman-Beavers square roots until
//!   `||A - I||_1 <= 0.25`, then `log(I + X) = \int_0^1 X (I + tX)^{-1} dt` by 8-point
//!   Gauss-Legendre quadrature (which is the [8/8] Padé approximant of `log(1+x)`), times `2^k`.
//! * [`phi`]: `phi(A) = sum_k A^k / (k+1)! = \int_0^1 exp(sA) ds`, used for right Jacobians.

use nalgebra::{DMatrix, RealField};

/// Scalars the groups are generic over: `f64` and forward-mode dual numbers (`num_dual::Dual64`).
pub trait Real: RealField + Copy {}
impl<T: RealField + Copy> Real for T {}

/// Converts an `f64` constant to `T`.
#[inline]
pub fn c<T: Real>(x: f64) -> T {
    nalgebra::convert(x)
}

/// A NaN of type `T`.
#[inline]
pub fn nan<T: Real>() -> T {
    c(f64::NAN)
}

/// Induced 1-norm (max absolute column sum).
pub fn norm1<T: Real>(a: &DMatrix<T>) -> T {
    let mut best = T::zero();
    for j in 0..a.ncols() {
        let mut s = T::zero();
        for i in 0..a.nrows() {
            s += a[(i, j)].abs();
        }
        if s > best {
            best = s;
        }
    }
    best
}

const PADE13: [f64; 14] = [
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
];
/// Higham's theta_13 for the degree-13 approximant.
const THETA13: f64 = 5.371920351148152;

/// Matrix exponential (scaling and squaring, Padé 13). Returns the identity-sized NaN matrix only if
/// the input holds NaN.
pub fn expm<T: Real>(a: &DMatrix<T>) -> DMatrix<T> {
    let n = a.nrows();
    let id = DMatrix::<T>::identity(n, n);
    let mut norm = norm1(a);
    let mut s = 0u32;
    let theta = c::<T>(THETA13);
    while norm > theta && s < 64 {
        norm /= c(2.0);
        s += 1;
    }
    let scale = c::<T>(2f64.powi(-(s as i32)));
    let a = a * scale;
    let b = PADE13.map(c::<T>);
    let a2 = &a * &a;
    let a4 = &a2 * &a2;
    let a6 = &a4 * &a2;
    let u_inner = &a6 * (&a6 * b[13] + &a4 * b[11] + &a2 * b[9]);
    let u = &a * (u_inner + &a6 * b[7] + &a4 * b[5] + &a2 * b[3] + &id * b[1]);
    let v_inner = &a6 * (&a6 * b[12] + &a4 * b[10] + &a2 * b[8]);
    let v = v_inner + &a6 * b[6] + &a4 * b[4] + &a2 * b[2] + &id * b[0];
    let p = &v + &u;
    let q = &v - &u;
    let mut r = match q.lu().solve(&p) {
        Some(r) => r,
        None => DMatrix::from_element(n, n, crate::linalg::nan::<T>()),
    };
    for _ in 0..s {
        r = &r * &r;
    }
    r
}

/// Principal square root by the Denman-Beavers iteration; `None` if an iterate is singular or the
/// iteration does not converge (eigenvalues on the closed negative real axis).
pub fn sqrtm<T: Real>(a: &DMatrix<T>) -> Option<DMatrix<T>> {
    let n = a.nrows();
    let mut y = a.clone();
    let mut z = DMatrix::<T>::identity(n, n);
    let half = c::<T>(0.5);
    let tol = c::<T>(1e-15);
    let mut converged_at = None;
    for it in 0..100 {
        let yi = y.clone().try_inverse()?;
        let zi = z.clone().try_inverse()?;
        let y_next = (&y + zi) * half;
        let z_next = (&z + yi) * half;
        let delta = norm1(&(&y_next - &y));
        let scale = norm1(&y_next);
        y = y_next;
        z = z_next;
        if let Some(at) = converged_at {
            // two extra sweeps so dual parts settle as well
            if it >= at + 2 {
                return Some(y);
            }
        } else if delta <= tol * scale {
            converged_at = Some(it);
        }
    }
    None
}

/// Gauss-Legendre nodes and weights (8 points) on [-1, 1].
#[allow(clippy::excessive_precision)]
const GL8: [(f64, f64); 8] = [
    (-0.960_289_856_497_536_3, 0.101_228_536_290_376_26),
    (-0.796_666_477_413_626_7, 0.222_381_034_453_374_47),
    (-0.525_532_409_916_329_0, 0.313_706_645_877_887_3),
    (-0.183_434_642_495_649_8, 0.362_683_783_378_362_0),
    (0.183_434_642_495_649_8, 0.362_683_783_378_362_0),
    (0.525_532_409_916_329_0, 0.313_706_645_877_887_3),
    (0.796_666_477_413_626_7, 0.222_381_034_453_374_47),
    (0.960_289_856_497_536_3, 0.101_228_536_290_376_26),
];

/// Principal matrix logarithm by inverse scaling and squaring; `None` when the principal real
/// logarithm does not exist (a square root fails).
pub fn logm<T: Real>(a: &DMatrix<T>) -> Option<DMatrix<T>> {
    let n = a.nrows();
    let id = DMatrix::<T>::identity(n, n);
    let mut m = a.clone();
    let mut k = 0i32;
    let thresh = c::<T>(0.25);
    while norm1(&(&m - &id)) > thresh {
        if k >= 60 {
            return None;
        }
        m = sqrtm(&m)?;
        k += 1;
    }
    let x = &m - &id;
    let mut l = DMatrix::<T>::zeros(n, n);
    for (node, weight) in GL8 {
        let t = c::<T>(0.5 * (node + 1.0));
        let w = c::<T>(0.5 * weight);
        let den = &id + &x * t;
        let term = den.lu().solve(&x)?;
        l += term * w;
    }
    Some(l * c::<T>(2f64.powi(k)))
}

/// `phi(A) = sum_{k>=0} A^k / (k+1)!`. Series for `||A||_1 <= 2`, else the top-right block of
/// `expm([[A, I], [0, 0]])`.
pub fn phi<T: Real>(a: &DMatrix<T>) -> DMatrix<T> {
    let n = a.nrows();
    let id = DMatrix::<T>::identity(n, n);
    let nrm = norm1(a);
    if nrm <= c(2.0) {
        let mut sum = id.clone();
        let mut term = id;
        let tiny = c::<T>(1e-18);
        for k in 1..60 {
            term = &term * a * c::<T>(1.0 / (k as f64 + 1.0));
            sum += &term;
            if norm1(&term) <= tiny {
                break;
            }
        }
        sum
    } else {
        let mut big = DMatrix::<T>::zeros(2 * n, 2 * n);
        big.view_mut((0, 0), (n, n)).copy_from(a);
        big.view_mut((0, n), (n, n)).copy_from(&id);
        let e = expm(&big);
        e.view((0, n), (n, n)).into_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_log_roundtrip_far_from_identity() {
        let a = DMatrix::from_row_slice(
            4,
            4,
            &[
                0.3, -1.2, 0.4, 0.1, 1.1, 0.2, -0.3, 0.5, -0.2, 0.6, -0.1, 0.9, 0.0, -0.4, 0.3,
                -0.4,
            ],
        );
        let e = expm(&a);
        let l = logm(&e).expect("log exists");
        assert!((l - a).norm() < 1e-12);
    }

    #[test]
    fn expm_of_zero_is_identity_and_phi_matches_integral() {
        let z = DMatrix::<f64>::zeros(3, 3);
        assert!((expm(&z) - DMatrix::identity(3, 3)).norm() < 1e-15);
        let a = DMatrix::from_row_slice(2, 2, &[0.0, -3.0, 3.0, 0.0]);
        // phi via series vs via block exponential agree
        let p_big = phi(&a);
        let p_small = phi(&(&a * 0.5));
        // phi(A) for rotation generator theta: sin(t)/t on the diagonal
        assert!((p_big[(0, 0)] - 3f64.sin() / 3.0).abs() < 1e-12);
        assert!((p_small[(0, 0)] - 1.5f64.sin() / 1.5).abs() < 1e-12);
    }
}
