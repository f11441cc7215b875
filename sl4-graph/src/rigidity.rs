//! Residuals that split an SL(4) element into its similarity part and the rest, for graphs whose
//! nodes are projective frames (submaps of a geometric foundation model) of a metric world.
//!
//! Write `X = [[A, t], [pᵀ, w]]` (`A` 3x3, `t`, `p` 3-vectors, `w` scalar). `X` acts on points as a
//! similarity (`x ↦ s R x + t'`) exactly when `p = 0` and `A = s R` with `R ∈ SO(3)`, `s > 0`,
//! i.e. when `p = 0` and `C = (A/w)ᵀ(A/w)` is a multiple of the identity. The other 8 of the 15
//! degrees of freedom are the **shape** of the frame: 5 of anisotropic stretch and shear (the
//! symmetric traceless part of `C`) and 3 projective (`p`).
//!
//! A chain of submaps tied by between factors is determined up to one global SL(4) transform. A
//! prior on the first submap fixes all 15 degrees, and the world then inherits the first submap's
//! shape error (a GFM's affine distortion of 1 % is 5 cm at 5 m). [`SimilarityPriorResidual`] fixes
//! only the similarity part (the metric anchor: gravity, height, scale, heading), and a weak
//! [`ShapeResidual`] on every submap ("this frame is metric up to a similarity", with the GFM's
//! distortion as its sigma) lets the shape of the world be set by all submaps together, so
//! independent distortions average out instead of the first one being kept.

use crate::error::{Error, Result};
use crate::factor::{Factor, Residual};
use crate::lie::SL4;
use crate::linalg::{Real, c};
use crate::noise::{GaussianNoise, NoiseModel};
use crate::values::{Key, Values};
use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Vector3};
use std::any::Any;

/// Pairs `(i, j)`, `i <= j`, of the upper triangle of a symmetric 3x3 matrix.
const UPPER: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];

/// The shape (non-similarity) part of a frame: `r(X) = [3C / tr(C) − I` (upper triangle, 6),
/// `p / w` (3)`]`, with `C = JᵀJ` and `J = (A − t pᵀ / w) / w` the Jacobian of the point map
/// `x ↦ (A x + t) / (pᵀx + w)` at the frame's origin `x = 0`; zero exactly when `X` is a
/// similarity. `J` (not `A / w`) makes the residual invariant to where the world puts the frame:
/// for `X' = S X` with `S` a similarity, `J' = s R J` and `p'/w' = p/w`, so `r(S X) = r(X)`. With
/// `A / w` a frame at distance `|t/w|` from the world origin would read `(t/w)(p/w)ᵀ` of its
/// projective row as stretch and shear (a projective entry of 0.002 / m is a 1 % "stretch" 5 m
/// away), and a prior on every submap of a walk would bend the world by where the submaps lie.
/// For `X ≈ I + ε` the first block is `ε₃ + ε₃ᵀ − (2/3) tr(ε₃) I` (twice the symmetric traceless
/// part of the linear block `ε₃`) and the second is the projective row, so sigmas of twice the
/// expected affine distortion and of the expected projective entries make it the matching
/// Gaussian prior. The projective block has units of 1 / length of the frame's own coordinates.
/// The origin is the frame's reference point: a geometric foundation model's submap frame is its
/// first camera, the part of the submap the model sees best.
#[derive(Debug, Clone, Copy, Default)]
pub struct ShapeResidual;

impl ShapeResidual {
    /// The residual of one matrix (the factor's residual, also usable directly).
    pub fn of<T: Real>(x: &Matrix4<T>) -> DVector<T> {
        FrameShape::new(x).residual()
    }
}

/// The parts of a frame `X = [[Ã, t̃], [p̃ᵀ, w]]` that [`ShapeResidual`] and its Jacobian share:
/// `A = Ã/w`, `τ' = t̃/w`, `π = p̃/w`, the Jacobian at the origin `J = A − τ'πᵀ`, `C = JᵀJ` and
/// `τ = tr C` (the notation of [`ShapeFactor`]'s Jacobian).
struct FrameShape<T: Real> {
    w: T,
    a: Matrix3<T>,
    t: Vector3<T>,
    p: Vector3<T>,
    j: Matrix3<T>,
    cm: Matrix3<T>,
    tr: T,
}

impl<T: Real> FrameShape<T> {
    fn new(x: &Matrix4<T>) -> Self {
        let w = x[(3, 3)];
        let a: Matrix3<T> = x.fixed_view::<3, 3>(0, 0).into_owned() / w;
        let t: Vector3<T> = x.fixed_view::<3, 1>(0, 3).into_owned() / w;
        let p: Vector3<T> = Vector3::new(x[(3, 0)], x[(3, 1)], x[(3, 2)]) / w;
        let j = a - t * p.transpose();
        let cm = j.transpose() * j;
        let tr = cm.trace();
        Self {
            w,
            a,
            t,
            p,
            j,
            cm,
            tr,
        }
    }

    /// `[3C / tr(C) − I` (upper triangle), `π]`.
    fn residual(&self) -> DVector<T> {
        let mut r = DVector::zeros(9);
        for (k, &(i, j)) in UPPER.iter().enumerate() {
            let id = if i == j { T::one() } else { T::zero() };
            r[k] = self.cm[(i, j)] * c::<T>(3.0) / self.tr - id;
        }
        for k in 0..3 {
            r[6 + k] = self.p[k];
        }
        r
    }
}

impl Residual<SL4> for ShapeResidual {
    fn dim(&self) -> usize {
        9
    }
    fn residual<T: Real>(&self, x: &[SL4<T>]) -> DVector<T> {
        Self::of(x[0].matrix())
    }
}

/// [`ShapeResidual`] on one SL(4) variable as a [`Factor`] with its Jacobian in closed form
/// (what a pose graph with a shape factor on every node evaluates at each iteration; the
/// dual-number [`crate::AutoFactor`] of the same residual takes 15 passes). With
/// `dX = X hat(e_k)` (both of the crate's charts, to first order), `A = X₃/w`, `τ' = t/w`,
/// `π = p/w`, `J = A − τ'πᵀ`, `C = JᵀJ`, `τ = tr C`: `dA = (dX₃ − A dw)/w`,
/// `dτ' = (dt − τ' dw)/w`, `dπ = (dp − π dw)/w`, `dJ = dA − dτ' πᵀ − τ' dπᵀ`,
/// `dC = dJᵀJ + JᵀdJ` and `d(3C/τ) = 3 dC/τ − 3C tr(dC)/τ²`.
pub struct ShapeFactor {
    keys: [u64; 1],
    noise: NoiseModel,
}

impl ShapeFactor {
    /// A shape factor on `key`.
    ///
    /// # Errors
    /// [`crate::Error::Dimension`] unless the noise has dimension 9.
    pub fn new(key: Key<SL4>, noise: impl Into<NoiseModel>) -> Result<Self> {
        let noise = noise.into();
        if noise.gaussian.dim() != 9 {
            return Err(Error::Dimension {
                what: "shape factor noise",
                expected: 9,
                got: noise.gaussian.dim(),
            });
        }
        Ok(Self {
            keys: [key.id],
            noise,
        })
    }
}

impl Factor for ShapeFactor {
    fn keys(&self) -> &[u64] {
        &self.keys
    }
    fn dim(&self) -> usize {
        9
    }
    fn noise(&self) -> &NoiseModel {
        &self.noise
    }
    fn residual(&self, values: &Values) -> Result<DVector<f64>> {
        Ok(ShapeResidual::of(
            values.get_id::<SL4>(self.keys[0])?.matrix(),
        ))
    }
    fn linearize(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let x = values.get_id::<SL4>(self.keys[0])?.matrix();
        let s = FrameShape::new(x);
        let (w, tr) = (s.w, s.tr);
        let mut jac = DMatrix::zeros(9, 15);
        let mut e = [0.0f64; 15];
        for k in 0..15 {
            e.fill(0.0);
            e[k] = 1.0;
            let dx = x * SL4::hat4(&e);
            let dw = dx[(3, 3)];
            let da: Matrix3<f64> = (dx.fixed_view::<3, 3>(0, 0) - s.a * dw) / w;
            let dt: Vector3<f64> = (dx.fixed_view::<3, 1>(0, 3) - s.t * dw) / w;
            let dp = (Vector3::new(dx[(3, 0)], dx[(3, 1)], dx[(3, 2)]) - s.p * dw) / w;
            let dj = da - dt * s.p.transpose() - s.t * dp.transpose();
            let dc = dj.transpose() * s.j + s.j.transpose() * dj;
            let dtr = dc.trace();
            let dr = dc * (3.0 / tr) - s.cm * (3.0 * dtr / (tr * tr));
            for (row, &(i, jj)) in UPPER.iter().enumerate() {
                jac[(row, k)] = dr[(i, jj)];
            }
            for m in 0..3 {
                jac[(6 + m, k)] = dp[m];
            }
        }
        Ok((s.residual(), vec![jac]))
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// A prior on the similarity part only: with `N = P⁻¹ X / N₄₄` (`P` the prior value) and `B` its
/// linear block, `r = [rotation (B₂₃ − B₃₂, B₃₁ − B₁₃, B₁₂ − B₂₁)/2 (3), translation N₁₄..N₃₄
/// (3), log(tr(B)/3) (1)]`. It vanishes at `X = P` and, to first order, for every `X = P (I + ε)`
/// with `ε` in the shape directions of [`ShapeResidual`] (symmetric traceless linear block,
/// projective row), so it fixes 7 degrees of freedom of a node and leaves its shape to the other
/// factors. Translation is in the prior's units.
#[derive(Debug, Clone)]
pub struct SimilarityPriorResidual {
    prior_inverse: Matrix4<f64>,
}

impl SimilarityPriorResidual {
    /// A prior at `prior`.
    pub fn new(prior: &SL4) -> Self {
        Self {
            prior_inverse: prior.inverse_matrix(),
        }
    }
}

impl Residual<SL4> for SimilarityPriorResidual {
    fn dim(&self) -> usize {
        7
    }
    fn residual<T: Real>(&self, x: &[SL4<T>]) -> DVector<T> {
        let pinv = self.prior_inverse.map(c::<T>);
        let n = pinv * x[0].matrix();
        let n = n / n[(3, 3)];
        let half = c::<T>(0.5);
        let mut r = DVector::zeros(7);
        r[0] = (n[(1, 2)] - n[(2, 1)]) * half;
        r[1] = (n[(2, 0)] - n[(0, 2)]) * half;
        r[2] = (n[(0, 1)] - n[(1, 0)]) * half;
        for k in 0..3 {
            r[3 + k] = n[(k, 3)];
        }
        r[6] = ((n[(0, 0)] + n[(1, 1)] + n[(2, 2)]) / c::<T>(3.0)).ln();
        r
    }
}

/// Noise of a between factor on SL(4) frames whose **relative shape is measured more precisely
/// than their relative similarity**: `sigma_similarity` on the 7 similarity coordinates (rotation,
/// translation, isotropic scale) and `sigma_shape` on the 8 shape ones (5 anisotropic stretch and
/// shear, 3 projective) of the residual `E − I`, `E = Z⁻¹ X_i⁻¹ X_j`
/// ([`SL4::chart_between_residual`]).
///
/// Submaps of a geometric foundation model chained on a shared frame (VGGT-SLAM 2.0) are such a
/// case: the frame's projective camera in each submap carries that submap's distortion, so the
/// relative shape comes out exact, while the relative pose carries the drift of the camera poses
/// and the scale carries the depth-ratio noise. An isotropic sigma (VGGT-SLAM: 0.05 on all 15)
/// lets each submap's weak [`ShapeFactor`] pull its shape away from what the chain measured.
///
/// In the basis of [`SL4`] (`ξ`), `hat ξ = E − I` has rotation `ξ₀, ξ₁, ξ₃` (pairs 12, 13, 23),
/// scale `ξ₁₄`, stretch and shear `ξ₆, ξ₇, ξ₉, ξ₁₂, ξ₁₃`; the pairs `(i, 4)` mix translation and
/// projective entries: with rotation coefficient `a` and shear coefficient `b` of one pair,
/// `t_i = (a + b)/√2` and `p_i = (b − a)/√2`, an orthogonal change of coordinates. The
/// information is `Tᵀ diag(σ⁻²) T` for that change `T`: diagonal on the unmixed coordinates, and
/// per pair the 2x2 block `½ [[u + v, u − v], [u − v, u + v]]` with `u = σ_sim⁻²`, `v = σ_shape⁻²`.
/// Equal sigmas give the isotropic model.
///
/// # Errors
/// [`Error::Noise`] if a sigma is not positive and finite.
pub fn between_noise(sigma_similarity: f64, sigma_shape: f64) -> Result<GaussianNoise> {
    for s in [sigma_similarity, sigma_shape] {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::Noise(format!("sigma {s} is not positive")));
        }
    }
    let (u, v) = (sigma_similarity.powi(-2), sigma_shape.powi(-2));
    let mut info = DMatrix::zeros(15, 15);
    for k in [0, 1, 3, 14] {
        info[(k, k)] = u;
    }
    for k in [6, 7, 9, 12, 13] {
        info[(k, k)] = v;
    }
    // (rotation, shear) coefficients of the pairs 14, 24, 34
    for (a, b) in [(2, 8), (4, 10), (5, 11)] {
        info[(a, a)] = 0.5 * (u + v);
        info[(b, b)] = 0.5 * (u + v);
        info[(a, b)] = 0.5 * (u - v);
        info[(b, a)] = 0.5 * (u - v);
    }
    GaussianNoise::from_information(&info)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lie::LieGroup;
    use nalgebra::{Rotation3, Vector3};

    fn similarity(s: f64, axis: Vector3<f64>, angle: f64, t: Vector3<f64>) -> Matrix4<f64> {
        let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(r.matrix() * s));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        m / m.determinant().powf(0.25)
    }

    #[test]
    fn shape_residual_vanishes_exactly_on_similarities() {
        let m = similarity(
            1.7,
            Vector3::new(0.3, -1.0, 0.4),
            2.1,
            Vector3::new(3.0, -2.0, 0.5),
        );
        assert!(ShapeResidual::of(&m).norm() < 1e-12);
        // a stretch along x, a shear, a projective row: each shows
        let mut stretch = Matrix4::identity();
        stretch[(0, 0)] = 1.02;
        let r = ShapeResidual::of(&(m * stretch));
        assert!(r.norm() > 0.01, "{r}");
        let mut shear = Matrix4::identity();
        shear[(0, 1)] = 0.01;
        assert!(ShapeResidual::of(&(m * shear)).norm() > 0.005);
        let mut proj = Matrix4::identity();
        proj[(3, 2)] = 0.003;
        let r = ShapeResidual::of(&(m * proj));
        assert!(r.rows(6, 3).norm() > 1e-3, "{r}");
    }

    #[test]
    fn shape_residual_does_not_depend_on_where_the_world_puts_the_frame() {
        // a frame with all shape components, placed by similarities far from the origin: the
        // residual is the frame's own (with A / w in place of the Jacobian at the origin the
        // projective row times the placement's translation read as stretch: checked below)
        let d: Matrix4<f64> = Matrix4::new(
            1.01, 0.004, -0.003, 0.02, 0.002, 0.995, 0.006, -0.01, -0.001, 0.003, 0.998, 0.03,
            0.002, -0.0015, 0.001, 1.0,
        );
        let d = d / d.determinant().powf(0.25);
        let r0 = ShapeResidual::of(&d);
        for (sc, t) in [
            (1.0, Vector3::new(6.0, -4.0, 0.9)),
            (0.6, Vector3::new(-12.0, 3.0, 2.0)),
            (1.5, Vector3::new(0.0, 25.0, -1.0)),
        ] {
            let placed = similarity(sc, Vector3::new(0.2, 0.1, 1.0), 1.3, t) * d;
            let r = ShapeResidual::of(&placed);
            assert!((&r - &r0).norm() < 1e-12 * (1.0 + r0.norm()), "{r} vs {r0}");
            // the linear block alone would see the placement
            let w = placed[(3, 3)];
            let a: Matrix3<f64> = placed.fixed_view::<3, 3>(0, 0) / w;
            let cm = a.transpose() * a;
            let naive = (cm * (3.0 / cm.trace()) - Matrix3::identity()).norm();
            let own = r0.rows(0, 6).norm();
            assert!((naive - own).abs() > 0.2 * own, "{naive} vs {own}");
        }
    }

    #[test]
    fn shape_residual_first_order_is_twice_the_symmetric_traceless_part() {
        // X = I + h E for a linear-block E: r ~ h (E + Eᵀ - 2/3 tr(E) I)
        let e: Matrix3<f64> = Matrix3::new(0.3, -0.2, 0.5, 0.1, -0.4, 0.2, 0.7, 0.0, 0.6);
        let h = 1e-6;
        let mut x = Matrix4::identity();
        let block = Matrix3::identity() + e * h;
        x.fixed_view_mut::<3, 3>(0, 0).copy_from(&block);
        let r: DVector<f64> = ShapeResidual::of(&x);
        let expect = (e + e.transpose() - Matrix3::identity() * (2.0 / 3.0 * e.trace())) * h;
        for (k, &(i, j)) in UPPER.iter().enumerate() {
            assert!(
                (r[k] - expect[(i, j)]).abs() < 1e-11,
                "{k}: {} vs {}",
                r[k],
                expect[(i, j)]
            );
        }
    }

    #[test]
    fn similarity_prior_ignores_shape_to_first_order_and_sees_every_similarity_direction() {
        let p = SL4::from_matrix(similarity(
            0.8,
            Vector3::new(1.0, 2.0, -0.5),
            0.7,
            Vector3::new(-1.0, 0.3, 2.0),
        ))
        .unwrap();
        let res = SimilarityPriorResidual::new(&p);
        let at = |m: Matrix4<f64>| res.residual(&[SL4::from_matrix_unchecked(m)]);
        assert!(at(p.matrix().clone_owned()).norm() < 1e-12);
        let h = 1e-6;
        // shape directions: symmetric traceless linear block, projective row
        let mut shape = Matrix4::identity();
        shape[(0, 1)] = h;
        shape[(1, 0)] = h;
        shape[(2, 2)] = 1.0 + h;
        shape[(0, 0)] = 1.0 - h;
        shape[(3, 1)] = h;
        assert!(at(p.matrix() * shape).norm() < 1e-10);
        // similarity directions: each moves the residual by about h
        for k in 0..7 {
            let mut g = Matrix4::identity();
            match k {
                0 => {
                    g[(1, 2)] = h;
                    g[(2, 1)] = -h;
                }
                1 => {
                    g[(2, 0)] = h;
                    g[(0, 2)] = -h;
                }
                2 => {
                    g[(0, 1)] = h;
                    g[(1, 0)] = -h;
                }
                3..=5 => g[(k - 3, 3)] = h,
                _ => {
                    for i in 0..3 {
                        g[(i, i)] = 1.0 + h;
                    }
                }
            }
            let r = at(p.matrix() * g);
            assert!((r.norm() - h).abs() < 1e-9, "{k}: {r}");
        }
    }

    #[test]
    fn the_autodiff_jacobians_match_finite_differences() {
        use crate::factor::{AutoFactor, Factor};
        use crate::noise::GaussianNoise;
        use crate::values::{Key, Values};
        let x = SL4::from_matrix(
            similarity(
                1.2,
                Vector3::new(0.0, 0.3, 1.0),
                0.4,
                Vector3::new(1.0, 2.0, 0.1),
            ) * Matrix4::new(
                1.01, 0.004, 0.0, 0.0, 0.0, 0.99, 0.01, 0.0, 0.002, 0.0, 1.0, 0.0, 0.001, 0.0,
                -0.002, 1.0,
            ),
        )
        .unwrap();
        let prior = SL4::from_matrix(similarity(1.0, Vector3::z(), 0.3, Vector3::x())).unwrap();
        let key = Key::<SL4>::new(0);
        let mut values = Values::new();
        values.insert(key, x.clone());
        let shape = AutoFactor::new(
            &[key],
            ShapeResidual,
            GaussianNoise::isotropic(9, 1.0).unwrap(),
        )
        .unwrap();
        let sim = AutoFactor::new(
            &[key],
            SimilarityPriorResidual::new(&prior),
            GaussianNoise::isotropic(7, 1.0).unwrap(),
        )
        .unwrap();
        let closed = ShapeFactor::new(key, GaussianNoise::isotropic(9, 1.0).unwrap()).unwrap();
        let (ra, ja) = shape.linearize(&values).unwrap();
        let (rc, jc) = closed.linearize(&values).unwrap();
        assert!((ra - rc).norm() < 1e-14);
        assert!(
            (&ja[0] - &jc[0]).norm() < 1e-10 * (1.0 + ja[0].norm()),
            "{}",
            &ja[0] - &jc[0]
        );
        assert!(ShapeFactor::new(key, GaussianNoise::isotropic(8, 1.0).unwrap()).is_err());
        let factors: [&dyn Factor; 3] = [&shape, &sim, &closed];
        for f in factors {
            let (r0, j) = f.linearize(&values).unwrap();
            let h = 1e-6;
            for k in 0..15 {
                let mut d = DVector::zeros(15);
                d[k] = h;
                let mut v = Values::new();
                v.insert(key, x.oplus(&d));
                let fd = (f.residual(&v).unwrap() - &r0) / h;
                let err = (fd - j[0].column(k)).norm();
                assert!(
                    err < 1e-5 * (1.0 + j[0].column(k).norm()),
                    "direction {k}: {err}"
                );
            }
        }
    }
}
