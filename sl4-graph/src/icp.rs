//! Rigid alignment of two depth frames: point-to-plane ICP with projective data association.
//!
//! Used to refine the relative camera poses that a geometric foundation model reports inside one
//! submap (its depth is usually more consistent than its poses). Each frame is first reduced to a
//! [`BlockCloud`]: the image is cut into `block x block` pixel blocks (sampled every
//! [`IcpParams::pixel_step`] pixels), and a block whose valid samples cover at least half of it
//! and whose depths agree (relative spread below [`IcpParams::max_block_spread`]) becomes one
//! point, the mean of its back-projected samples (a plane's mean point lies on the plane, and
//! averaging `n` samples divides i.i.d. depth noise by `sqrt(n)`). Normals come from central
//! differences of the neighbouring blocks, `n ∝ (P[x+1] - P[x-1]) × (P[y+1] - P[y-1])`, oriented
//! towards the camera; a block whose neighbours bend out of that plane (a crease, more than
//! [`IcpParams::max_bend`] of their spacing) or jump in depth gets none.
//!
//! [`align`] estimates `T = target_from_source` (rigid). Per iteration every source point `p`
//! moves to `y = T p`, is projected into the target's block grid and paired with that block's
//! point `x` and normal `n` (pairs farther apart than [`IcpParams::max_distance`] `· y_z` are
//! dropped). The residual `r = n · (y - x)` has the Jacobian `[(y × n)ᵀ, nᵀ]` for a left
//! perturbation `T ← exp(ξ) T`, `ξ = (ω, v)`; residuals are weighted by `1 / (σ y_z)²`
//! (depth noise grows with depth, `σ` = [`IcpParams::point_sigma`]) and a Cauchy kernel whose
//! width follows the residuals (MAD) of the iteration ([`IcpParams::robust_c`]). A Gaussian prior keeps `T` near its initial value with sigmas
//! [`IcpParams::prior_rotation_sigma`] and [`IcpParams::prior_translation_sigma`]: the normal
//! equations `(Σ wᵢ Jᵢᵀ Jᵢ + Λ) ξ = -(Σ wᵢ Jᵢᵀ rᵢ + Λ ξ₀)` (`ξ₀` the current offset from the
//! initial value, to first order) then stay well posed where the geometry leaves a direction
//! unobserved (one wall), and the solution is the MAP estimate under both.

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// A pinhole camera: `x = (u + offset - cx) z / fx`, `y = (v + offset - cy) z / fy`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pinhole {
    /// Focal length in x (pixels).
    pub fx: f64,
    /// Focal length in y (pixels).
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
    /// Image width (pixels).
    pub width: usize,
    /// Image height (pixels).
    pub height: usize,
    /// Pixel-centre offset (0 for integer pixel centres, 0.5 for half-integer ones).
    pub offset: f64,
}

impl Pinhole {
    /// Back-projection of pixel `(u, v)` at z-depth `z`.
    pub fn backproject(&self, u: usize, v: usize, z: f64) -> Vector3<f64> {
        Vector3::new(
            (u as f64 + self.offset - self.cx) / self.fx * z,
            (v as f64 + self.offset - self.cy) / self.fy * z,
            z,
        )
    }

    /// Continuous pixel coordinates of a point in front of the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64)> {
        if p.z.is_nan() || p.z <= 1e-9 {
            return None;
        }
        Some((
            self.fx * p.x / p.z + self.cx - self.offset,
            self.fy * p.y / p.z + self.cy - self.offset,
        ))
    }
}

/// Parameters of [`BlockCloud::new`] and [`align`].
#[derive(Clone, Debug, PartialEq)]
pub struct IcpParams {
    /// Block size in pixels (points are block means).
    pub block: usize,
    /// Pixel step inside a block (1 = every pixel; 2 = every second row and column).
    pub pixel_step: usize,
    /// Largest relative depth spread `(max - min) / mean` inside a block that still makes a point
    /// (larger: the block straddles a depth edge).
    pub max_block_spread: f64,
    /// A block gets no normal when its point and the midpoints of its opposite neighbours
    /// disagree along the normal by more than this fraction of the neighbour spacing (a crease).
    pub max_bend: f64,
    /// Use every `source_step`-th block of the source frame in both directions.
    pub source_step: usize,
    /// Gauss-Newton iterations at most.
    pub max_iterations: usize,
    /// Pairs farther apart than this fraction of the depth are not associated.
    pub max_distance: f64,
    /// Relative sigma of a block point along the normal (`σ z`).
    pub point_sigma: f64,
    /// Cauchy kernel width in robust sigmas: a pair's weight is `1 / (1 + (r / (c s))²)` with
    /// `r` its residual relative to depth and `s = 1.4826 MAD` of those residuals in this
    /// iteration (pairs across an edge or on a small part weigh little however well the rest
    /// fits).
    pub robust_c: f64,
    /// Smallest robust scale `s` (relative to depth).
    pub min_robust_scale: f64,
    /// Prior sigma of the rotation (rad) around the initial value.
    pub prior_rotation_sigma: f64,
    /// Prior sigma of the translation (frame units) around the initial value.
    pub prior_translation_sigma: f64,
    /// Stop when an update moves less than this (rad + frame units).
    pub tolerance: f64,
    /// Fewest associated pairs for a result.
    pub min_pairs: usize,
}

impl Default for IcpParams {
    fn default() -> Self {
        Self {
            block: 8,
            pixel_step: 2,
            max_block_spread: 0.1,
            max_bend: 0.25,
            source_step: 1,
            max_iterations: 12,
            max_distance: 0.02,
            point_sigma: 0.005,
            robust_c: 2.0,
            min_robust_scale: 1e-4,
            prior_rotation_sigma: 0.01,
            prior_translation_sigma: 0.02,
            tolerance: 1e-6,
            min_pairs: 100,
        }
    }
}

impl IcpParams {
    /// Information of the prior about the initial pose, in [`IcpResult::information`]'s
    /// coordinates `(ω, v)`: `diag(σ_r⁻², σ_r⁻², σ_r⁻², σ_t⁻², σ_t⁻², σ_t⁻²)`.
    pub fn prior_information(&self) -> Matrix6<f64> {
        let (r, t) = (
            1.0 / self.prior_rotation_sigma.powi(2),
            1.0 / self.prior_translation_sigma.powi(2),
        );
        Matrix6::from_diagonal(&Vector6::new(r, r, r, t, t, t))
    }
}

/// A depth frame reduced to block points with normals (see the module doc).
#[derive(Clone, Debug)]
pub struct BlockCloud {
    camera: Pinhole,
    block: usize,
    bw: usize,
    bh: usize,
    /// Block points (NaN = none).
    points: Vec<Vector3<f64>>,
    /// Unit normals (NaN = none).
    normals: Vec<Vector3<f64>>,
}

const NONE: Vector3<f64> = Vector3::new(f64::NAN, f64::NAN, f64::NAN);

impl BlockCloud {
    /// Blocks of `depth` (row-major, `camera.width x camera.height`; non-finite or non-positive =
    /// none) over the pixels where `valid(index)` holds.
    pub fn new(
        depth: &[f32],
        camera: Pinhole,
        params: &IcpParams,
        valid: impl Fn(usize) -> bool,
    ) -> Self {
        let b = params.block.max(1);
        let (w, h) = (camera.width, camera.height);
        let (bw, bh) = (w / b, h / b);
        let mut points = vec![NONE; bw * bh];
        let step = params.pixel_step.clamp(1, b);
        let off = camera.offset;
        if depth.len() == w * h {
            for by in 0..bh {
                for bx in 0..bw {
                    // sums of z, u z and v z: the mean back-projected point without a division
                    // per pixel
                    let (mut n, mut sz, mut suz, mut svz) = (0usize, 0f64, 0f64, 0f64);
                    let (mut lo, mut hi) = (f32::INFINITY, 0f32);
                    for v in (by * b..(by + 1) * b).step_by(step) {
                        let row = v * w;
                        for u in (bx * b..(bx + 1) * b).step_by(step) {
                            let i = row + u;
                            let z = depth[i];
                            if !(z.is_finite() && z > 0.0 && valid(i)) {
                                continue;
                            }
                            n += 1;
                            lo = lo.min(z);
                            hi = hi.max(z);
                            let z = f64::from(z);
                            sz += z;
                            suz += u as f64 * z;
                            svz += v as f64 * z;
                        }
                    }
                    let per = b.div_ceil(step);
                    if 2 * n < per * per {
                        continue;
                    }
                    let inv = 1.0 / n as f64;
                    let mz = sz * inv;
                    if f64::from(hi - lo) > params.max_block_spread * mz {
                        continue;
                    }
                    points[by * bw + bx] = Vector3::new(
                        (suz * inv + (off - camera.cx) * mz) / camera.fx,
                        (svz * inv + (off - camera.cy) * mz) / camera.fy,
                        mz,
                    );
                }
            }
        }
        let mut normals = vec![NONE; bw * bh];
        for by in 1..bh.saturating_sub(1) {
            for bx in 1..bw.saturating_sub(1) {
                let i = by * bw + bx;
                let p = points[i];
                let (l, r) = (points[i - 1], points[i + 1]);
                let (u, d) = (points[i - bw], points[i + bw]);
                if [p, l, r, u, d].iter().any(|q| q.x.is_nan()) {
                    continue;
                }
                let (dx, dy) = (r - l, d - u);
                // neighbours across a depth step (an edge between blocks) give no normal
                let gate = 8.0 * params.block as f64 * p.z / camera.fx.min(camera.fy);
                if dx.norm() > 2.0 * gate || dy.norm() > 2.0 * gate {
                    continue;
                }
                let mut nrm = dx.cross(&dy);
                let len = nrm.norm();
                if len.is_nan() || len <= 0.0 {
                    continue;
                }
                nrm /= len;
                // a crease (corner of two planes) bends the neighbours out of the plane
                let bend =
                    nrm.dot(&(p - 0.5 * (l + r))).abs() + nrm.dot(&(p - 0.5 * (u + d))).abs();
                if bend > params.max_bend * 0.5 * (dx.norm() + dy.norm()) {
                    continue;
                }
                if nrm.dot(&p) > 0.0 {
                    nrm = -nrm;
                }
                normals[i] = nrm;
            }
        }
        Self {
            camera,
            block: b,
            bw,
            bh,
            points,
            normals,
        }
    }

    /// Number of blocks with a point.
    pub fn len(&self) -> usize {
        self.points.iter().filter(|p| !p.x.is_nan()).count()
    }

    /// Median z-depth of the block points (`None` when there are none).
    pub fn median_depth(&self) -> Option<f64> {
        let mut z: Vec<f64> = self
            .points
            .iter()
            .map(|p| p.z)
            .filter(|z| !z.is_nan())
            .collect();
        if z.is_empty() {
            return None;
        }
        let k = z.len() / 2;
        let (_, m, _) = z.select_nth_unstable_by(k, f64::total_cmp);
        Some(*m)
    }

    /// Whether no block has a point.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The block (point, normal) that a camera-frame point projects to.
    fn lookup(&self, y: &Vector3<f64>) -> Option<(Vector3<f64>, Vector3<f64>)> {
        let (u, v) = self.camera.project(y)?;
        if !(u >= 0.0 && v >= 0.0) {
            return None;
        }
        let (bx, by) = (u as usize / self.block, v as usize / self.block);
        if bx >= self.bw || by >= self.bh {
            return None;
        }
        let i = by * self.bw + bx;
        let n = self.normals[i];
        if n.x.is_nan() {
            return None;
        }
        Some((self.points[i], n))
    }
}

/// Result of [`align`].
#[derive(Clone, Debug)]
pub struct IcpResult {
    /// `target_from_source`.
    pub target_from_source: Isometry3<f64>,
    /// Pairs associated in the last iteration.
    pub pairs: usize,
    /// Fraction of the source points tried that were associated in the last iteration.
    pub overlap: f64,
    /// RMS of the point-to-plane residuals of the last iteration, relative to depth.
    pub rms_relative: f64,
    /// Iterations run.
    pub iterations: usize,
    /// Information matrix (6x6, `(ω, v)`, left perturbation) of the data term at the solution.
    pub information: Matrix6<f64>,
}

/// `exp` of a twist `(ω, v)` as a rigid transform (first-order in the coupling, exact rotation).
fn exp_twist(xi: &Vector6<f64>) -> Isometry3<f64> {
    let w = Vector3::new(xi[0], xi[1], xi[2]);
    let v = Vector3::new(xi[3], xi[4], xi[5]);
    Isometry3::from_parts(Translation3::from(v), UnitQuaternion::from_scaled_axis(w))
}

/// Twist `(ω, v)` with `exp_twist(ξ) ≈ a · b⁻¹` (rotation exact, translation of the difference).
fn offset(a: &Isometry3<f64>, b: &Isometry3<f64>) -> Vector6<f64> {
    let d = a * b.inverse();
    let w = d.rotation.scaled_axis();
    let t = d.translation.vector;
    Vector6::new(w.x, w.y, w.z, t.x, t.y, t.z)
}

/// Point-to-plane ICP of `source` onto `target` from `initial` (`target_from_source`); see the
/// module doc. `None` when fewer than [`IcpParams::min_pairs`] pairs associate or the system is
/// singular.
pub fn align(
    target: &BlockCloud,
    source: &BlockCloud,
    initial: &Isometry3<f64>,
    params: &IcpParams,
) -> Option<IcpResult> {
    let step = params.source_step.max(1);
    let src: Vec<Vector3<f64>> = (0..source.bh)
        .step_by(step)
        .flat_map(|by| (0..source.bw).step_by(step).map(move |bx| (bx, by)))
        .map(|(bx, by)| source.points[by * source.bw + bx])
        .filter(|p| !p.x.is_nan())
        .collect();
    if src.len() < params.min_pairs {
        return None;
    }
    let prior = params.prior_information();
    let mut t = *initial;
    let mut last = None;
    let mut assoc: Vec<(Vector3<f64>, Vector3<f64>, f64)> = Vec::with_capacity(src.len());
    let mut rel: Vec<f64> = Vec::with_capacity(src.len());
    for it in 0..params.max_iterations.max(1) {
        let mut hess = Matrix6::zeros();
        let mut grad = Vector6::zeros();
        assoc.clear();
        for p in &src {
            let y = (t * nalgebra::Point3::from(*p)).coords;
            let Some((x, n)) = target.lookup(&y) else {
                continue;
            };
            let d = y - x;
            if d.norm() > params.max_distance * y.z {
                continue;
            }
            assoc.push((y, n, n.dot(&d) / y.z));
        }
        let pairs = assoc.len();
        if pairs < params.min_pairs {
            return None;
        }
        // robust scale of the relative residuals (MAD), for the Cauchy weights
        rel.clear();
        rel.extend(assoc.iter().map(|a| a.2.abs()));
        let k = rel.len() / 2;
        let (_, mad, _) = rel.select_nth_unstable_by(k, f64::total_cmp);
        let scale = (1.4826 * *mad).max(params.min_robust_scale) * params.robust_c;
        let mut sq = 0f64;
        for (y, n, r_rel) in &assoc {
            let sigma = params.point_sigma * y.z;
            let r = r_rel * y.z / sigma;
            let u = r_rel / scale;
            let wr = 1.0 / (1.0 + u * u);
            let jw = y.cross(n) / sigma;
            let j = Vector6::new(jw.x, jw.y, jw.z, n.x / sigma, n.y / sigma, n.z / sigma);
            hess += wr * j * j.transpose();
            grad += wr * r * j;
            sq += r_rel * r_rel;
        }
        if pairs < params.min_pairs {
            return None;
        }
        let xi0 = offset(&t, initial);
        let lhs = hess + prior;
        let rhs = -(grad + prior * xi0);
        let delta = lhs.cholesky()?.solve(&rhs);
        t = exp_twist(&delta) * t;
        last = Some(IcpResult {
            target_from_source: t,
            pairs,
            overlap: pairs as f64 / src.len() as f64,
            rms_relative: (sq / pairs as f64).sqrt(),
            iterations: it + 1,
            information: hess,
        });
        if delta.norm() < params.tolerance {
            break;
        }
    }
    last
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    /// Depth of a box room (planes x = ±2, y = ±1.5, z = 4, floor/ceiling) seen from `world_from_camera`.
    fn render_room(cam: &Pinhole, world_from_camera: &Isometry3<f64>) -> Vec<f32> {
        let mut out = vec![f32::NAN; cam.width * cam.height];
        let planes: [(Vector3<f64>, f64); 5] = [
            (Vector3::x(), 2.0),
            (-Vector3::x(), 2.0),
            (Vector3::y(), 1.5),
            (-Vector3::y(), 1.5),
            (Vector3::z(), 4.0),
        ];
        for v in 0..cam.height {
            for u in 0..cam.width {
                let ray_c = cam.backproject(u, v, 1.0);
                let o = world_from_camera.translation.vector;
                let dir = world_from_camera.rotation * ray_c;
                let mut best = f64::INFINITY;
                for (n, d) in &planes {
                    let den = n.dot(&dir);
                    if den > 1e-9 {
                        let s = (d - n.dot(&o)) / den;
                        if s > 0.0 {
                            best = best.min(s);
                        }
                    }
                }
                if best.is_finite() {
                    out[v * cam.width + u] = best as f32; // ray_c has z = 1: s is the z-depth
                }
            }
        }
        out
    }

    #[test]
    fn prior_information_is_the_inverse_variances() {
        let p = IcpParams {
            prior_rotation_sigma: 0.002,
            prior_translation_sigma: 0.05,
            ..IcpParams::default()
        };
        let info = p.prior_information();
        for k in 0..6 {
            let want = if k < 3 { 250_000.0 } else { 400.0 };
            assert!((info[(k, k)] - want).abs() < 1e-6 * want, "{info}");
        }
        assert_eq!(info.iter().filter(|x| **x != 0.0).count(), 6);
    }

    #[test]
    fn recovers_a_planted_offset_in_a_box_room() {
        let cam = Pinhole {
            fx: 200.0,
            fy: 200.0,
            cx: 159.5,
            cy: 119.5,
            width: 320,
            height: 240,
            offset: 0.0,
        };
        let a = Isometry3::identity();
        let b = Isometry3::from_parts(
            Translation3::new(0.3, 0.05, 0.2),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.02, 0.15, 0.01)),
        );
        let (da, db) = (render_room(&cam, &a), render_room(&cam, &b));
        let p = IcpParams::default();
        let (ca, cb) = (
            BlockCloud::new(&da, cam, &p, |_| true),
            BlockCloud::new(&db, cam, &p, |_| true),
        );
        assert!(ca.len() > 800, "{}", ca.len());
        let truth = a.inverse() * b; // a_from_b
        let planted = Isometry3::from_parts(
            Translation3::new(0.01, -0.008, 0.006),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.004, -0.003, 0.005)),
        ) * truth;
        let r = align(&ca, &cb, &planted, &p).expect("aligns");
        let e = offset(&r.target_from_source, &truth);
        assert!(
            e.fixed_rows::<3>(0).norm() < 3e-4 && e.fixed_rows::<3>(3).norm() < 1e-3,
            "error {e:?}"
        );
        assert!(r.overlap > 0.3, "{r:?}");
    }
}
