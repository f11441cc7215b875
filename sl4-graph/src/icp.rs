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
//!
//! **Photometric term** (optional, [`BlockCloud::with_intensity`] on both frames and
//! [`IcpParams::photometric_weight`] > 0). Depth alone leaves directions that the geometry does
//! not fix (a wall slides along itself; a corner of two walls along their common line; a far
//! scene trades a small rotation for a sideways move), and where the data observe them only
//! weakly the per-pixel depth noise moves the estimate there. Texture fixes them. Each frame's
//! intensity `I` (in `[0, 1]`) is halved by `2 x 2` means, smoothed by `[1, 2, 1] / 4` in each
//! direction, and its gradient taken by central differences (bilinear in between, per
//! full-resolution pixel). The source's samples are pixels on a [`IcpParams::photo_step`] grid
//! whose smoothed gradient is at least [`IcpParams::photo_min_gradient`] (at most
//! [`IcpParams::photo_max_samples`], spread evenly), back-projected at the depth of their
//! block's plane (the block point and normal, so a sample carries the block's averaged depth,
//! not its own pixel's noise). A sample `q` with intensity `I_s` moves to `y = T q`, projects to `(u, v)` in the
//! target, and gives the residual `r = I_t(u, v) - I_s` (bilinear) with the Jacobian
//! `[(y × g)ᵀ, gᵀ]`, `g = ∂I_t/∂y = (f_x I_u / z, f_y I_v / z, -(f_x I_u x + f_y I_v y) / z²)`.
//! Its sigma is the robust scale of those residuals in the iteration (`1.4826 MAD` of every
//! fourth, at least
//! [`IcpParams::photo_min_sigma`]), with the same Cauchy kernel, and its normal equations are
//! added to the geometric ones times [`IcpParams::photometric_weight`] (neighbouring samples
//! share the smoothing, so their information is discounted). [`IcpResult::information`] then
//! holds both terms.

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
    /// Weight of the photometric term's information (0: off, the default; see the module doc).
    /// It needs intensities on both clouds ([`BlockCloud::with_intensity`] or
    /// [`BlockCloud::with_rgb8`]).
    pub photometric_weight: f64,
    /// Grid step (full-resolution pixels; the samples lie on the half-resolution image, so an
    /// odd step rounds down to even, and 0 or 1 mean 2) of the photometric samples of a source
    /// frame.
    pub photo_step: usize,
    /// Photometric samples of a source frame at most (spread evenly over the candidates).
    pub photo_max_samples: usize,
    /// Smallest smoothed intensity gradient (intensity units per pixel) of a photometric sample.
    pub photo_min_gradient: f64,
    /// Smallest sigma of a photometric residual (intensity units), the floor of its robust scale.
    pub photo_min_sigma: f64,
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
            photometric_weight: 0.0,
            photo_step: 4,
            photo_max_samples: 4096,
            photo_min_gradient: 0.003,
            photo_min_sigma: 0.004,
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
    /// Intensities for the photometric term ([`BlockCloud::with_intensity`]).
    photo: Option<PhotoFrame>,
}

/// A frame's intensity at half resolution, smoothed, with its gradient (as a target) and its
/// photometric samples (as a source).
#[derive(Clone, Debug)]
struct PhotoFrame {
    /// Half-resolution size.
    w: usize,
    h: usize,
    /// Smoothed intensity, row-major (`w x h`); its gradient is taken by central differences
    /// where it is needed.
    intensity: Vec<f32>,
    /// Source samples: camera-frame point and its smoothed intensity.
    samples: Vec<(Vector3<f64>, f64)>,
}

/// `2 x 2` means of a `w x h` image (`w / 2 x h / 2`, odd last row or column dropped): pixel
/// `(i, j)` covers full-resolution pixels `2i, 2i + 1` and `2j, 2j + 1`.
fn half(img: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (hw, hh) = (w / 2, h / 2);
    let mut out = Vec::with_capacity(hw * hh);
    for j in 0..hh {
        let (r0, r1) = (
            &img[2 * j * w..(2 * j + 1) * w],
            &img[(2 * j + 1) * w..(2 * j + 2) * w],
        );
        out.extend((0..hw).map(|i| 0.25 * (r0[2 * i] + r0[2 * i + 1] + r1[2 * i] + r1[2 * i + 1])));
    }
    out
}

/// `[1, 2, 1] / 4` along rows, then along columns, in place (the border rows and columns keep
/// their row pass, respectively their value).
fn smooth121(img: &mut [f32], w: usize, h: usize) {
    let mut tmp = img.to_vec();
    for (r, t) in img.chunks_exact(w).zip(tmp.chunks_exact_mut(w)) {
        for (o, x) in t[1..w - 1].iter_mut().zip(r.windows(3)) {
            *o = 0.25 * (x[0] + x[2]) + 0.5 * x[1];
        }
    }
    for v in 1..h - 1 {
        let (up, mid, down) = (
            &tmp[(v - 1) * w..v * w],
            &tmp[v * w..(v + 1) * w],
            &tmp[(v + 1) * w..(v + 2) * w],
        );
        for (((o, a), m), b) in img[v * w..(v + 1) * w]
            .iter_mut()
            .zip(up)
            .zip(mid)
            .zip(down)
        {
            *o = 0.25 * (a + b) + 0.5 * m;
        }
    }
    img[..w].copy_from_slice(&tmp[..w]);
    let last = (h - 1) * w;
    img[last..].copy_from_slice(&tmp[last..]);
}

impl PhotoFrame {
    /// Bilinear intensity and gradient (per full-resolution pixel) at the continuous
    /// full-resolution pixel `(u, v)`; `None` outside the pixels whose gradient is defined.
    fn sample(&self, u: f64, v: f64) -> Option<(f64, f64, f64)> {
        // half-resolution pixel i is centred on full-resolution 2i + 0.5
        let (x, y) = (0.5 * (u - 0.5), 0.5 * (v - 0.5));
        if !(x >= 1.0 && y >= 1.0 && x < (self.w - 2) as f64 && y < (self.h - 2) as f64) {
            return None;
        }
        let (x0, y0) = (x as usize, y as usize);
        let (a, b) = (x - x0 as f64, y - y0 as f64);
        // the 4 x 4 patch around the corners (rows y0 - 1 .. y0 + 2, columns x0 - 1 .. x0 + 2)
        let w = self.w;
        let start = (y0 - 1) * w + x0 - 1;
        let img = self.intensity.get(start..start + 3 * w + 4)?;
        let row = |r: usize| -> [f64; 4] {
            let q = &img[r * w..r * w + 4];
            [q[0], q[1], q[2], q[3]].map(f64::from)
        };
        let p = [row(0), row(1), row(2), row(3)];
        // the four corners' values and central differences
        let corners = [(1, 1), (1, 2), (2, 1), (2, 2)];
        let wts = [(1.0 - a) * (1.0 - b), a * (1.0 - b), (1.0 - a) * b, a * b];
        let (mut val, mut gu, mut gv) = (0.0, 0.0, 0.0);
        for ((r, c), wt) in corners.into_iter().zip(wts) {
            val += wt * p[r][c];
            gu += wt * 0.5 * (p[r][c + 1] - p[r][c - 1]);
            gv += wt * 0.5 * (p[r + 1][c] - p[r - 1][c]);
        }
        // per full-resolution pixel
        Some((val, 0.5 * gu, 0.5 * gv))
    }

    /// Central-difference gradient (per half-resolution pixel) at interior pixel `i`.
    fn gradient(&self, i: usize) -> (f64, f64) {
        let img = &self.intensity;
        (
            0.5 * f64::from(img[i + 1] - img[i - 1]),
            0.5 * f64::from(img[i + self.w] - img[i - self.w]),
        )
    }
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
                        let row = v * w + bx * b;
                        for (k, &z) in depth[row..row + b].iter().enumerate().step_by(step) {
                            let (i, u) = (row + k, bx * b + k);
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
            photo: None,
        }
    }

    /// Adds the frame's intensity (row-major, `width x height`, in `[0, 1]`) for the
    /// photometric term of [`align`] (see the module doc): halved by `2 x 2` means, smoothed,
    /// its gradient, and the source samples, at most [`IcpParams::photo_max_samples`] spread
    /// evenly over the pixels of the [`IcpParams::photo_step`] grid whose gradient is at least
    /// [`IcpParams::photo_min_gradient`] and whose block has a plane. An intensity of another
    /// size or with non-finite values leaves the cloud without one (geometry only).
    pub fn with_intensity(mut self, intensity: &[f32], params: &IcpParams) -> Self {
        let (w, h) = (self.camera.width, self.camera.height);
        self.photo = None;
        if w < 12 || h < 12 || intensity.len() != w * h || intensity.iter().any(|x| !x.is_finite())
        {
            return self;
        }
        let halved = half(intensity, w, h);
        self.attach_photo(halved, params);
        self
    }

    /// [`BlockCloud::with_intensity`] with the luma of an 8-bit RGB image (row-major,
    /// `width x height x 3` bytes; `Y = (77 R + 150 G + 29 B) / 256`, Rec. 601, scaled to
    /// `[0, 1]`), halved as it is read. An image of another size leaves the cloud without one.
    pub fn with_rgb8(mut self, rgb: &[u8], params: &IcpParams) -> Self {
        let (w, h) = (self.camera.width, self.camera.height);
        self.photo = None;
        if w < 12 || h < 12 || rgb.len() != 3 * w * h {
            return self;
        }
        let (hw, hh) = (w / 2, h / 2);
        let norm = 1.0 / (4.0 * 256.0 * 255.0);
        let mut halved = vec![0f32; hw * hh];
        for (j, out) in halved.chunks_exact_mut(hw).enumerate() {
            let r0 = &rgb[6 * j * w..6 * j * w + 6 * hw];
            let r1 = &rgb[3 * (2 * j + 1) * w..3 * (2 * j + 1) * w + 6 * hw];
            for ((o, a), b) in out
                .iter_mut()
                .zip(r0.chunks_exact(6))
                .zip(r1.chunks_exact(6))
            {
                let (r, g, bl) = (
                    u32::from(a[0]) + u32::from(a[3]) + u32::from(b[0]) + u32::from(b[3]),
                    u32::from(a[1]) + u32::from(a[4]) + u32::from(b[1]) + u32::from(b[4]),
                    u32::from(a[2]) + u32::from(a[5]) + u32::from(b[2]) + u32::from(b[5]),
                );
                *o = (77 * r + 150 * g + 29 * bl) as f32 * norm;
            }
        }
        self.attach_photo(halved, params);
        self
    }

    /// Smooths the half-resolution intensity, takes its gradient and picks the samples.
    fn attach_photo(&mut self, halved: Vec<f32>, params: &IcpParams) {
        let (w, h) = (self.camera.width, self.camera.height);
        let (hw, hh) = (w / 2, h / 2);
        let mut smooth = halved;
        smooth121(&mut smooth, hw, hh);
        let photo = PhotoFrame {
            w: hw,
            h: hh,
            intensity: smooth,
            samples: Vec::new(),
        };
        // candidates on the grid (full-resolution pixels), gradient per full-resolution pixel
        let step = params.photo_step.max(2) / 2;
        let min_g = 2.0 * params.photo_min_gradient;
        let mut candidates = Vec::new();
        for v in (2..hh - 2).step_by(step) {
            for u in (2..hw - 2).step_by(step) {
                let (gx, gy) = photo.gradient(v * hw + u);
                if gx * gx + gy * gy >= min_g * min_g {
                    candidates.push((u, v));
                }
            }
        }
        let keep = params.photo_max_samples.max(1);
        let stride = candidates.len().div_ceil(keep).max(1);
        let cam = self.camera;
        let mut samples = Vec::with_capacity(candidates.len().min(keep));
        for &(u, v) in candidates.iter().step_by(stride) {
            // the half-resolution pixel's centre, full-resolution 2u + 0.5
            let (fu, fv) = (2.0 * u as f64 + 0.5, 2.0 * v as f64 + 0.5);
            let (bx, by) = (2 * u / self.block, 2 * v / self.block);
            if bx >= self.bw || by >= self.bh {
                continue;
            }
            let k = by * self.bw + bx;
            let (x, n) = (self.points[k], self.normals[k]);
            if n.x.is_nan() {
                continue;
            }
            // the pixel's ray meets the block's plane n . (p - x) = 0
            let ray = Vector3::new(
                (fu + cam.offset - cam.cx) / cam.fx,
                (fv + cam.offset - cam.cy) / cam.fy,
                1.0,
            );
            let den = n.dot(&ray);
            if den.abs() < 1e-3 {
                continue;
            }
            let z = n.dot(&x) / den;
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            samples.push((ray * z, f64::from(photo.intensity[v * hw + u])));
        }
        self.photo = Some(PhotoFrame { samples, ..photo });
    }

    /// Number of photometric samples (0 without an intensity).
    pub fn photometric_samples(&self) -> usize {
        self.photo.as_ref().map_or(0, |p| p.samples.len())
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
    /// Information matrix (6x6, `(ω, v)`, left perturbation) of the data term at the solution
    /// (geometric and, when used, photometric).
    pub information: Matrix6<f64>,
    /// Photometric samples used in the last iteration (0 when the term is off).
    pub photometric_pairs: usize,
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

/// Adds the photometric normal equations at `t` to `hess` and `grad` (see the module doc);
/// returns the number of samples used. `photo` and `rel` are scratch buffers.
#[allow(clippy::too_many_arguments)]
fn photometric_term(
    target: &BlockCloud,
    tp: &PhotoFrame,
    sp: &PhotoFrame,
    t: &Isometry3<f64>,
    params: &IcpParams,
    photo: &mut Vec<(Vector3<f64>, Vector3<f64>, f64)>,
    rel: &mut Vec<f64>,
    hess: &mut Matrix6<f64>,
    grad: &mut Vector6<f64>,
) -> usize {
    let cam = &target.camera;
    photo.clear();
    for (q, is) in &sp.samples {
        let y = (t * nalgebra::Point3::from(*q)).coords;
        let Some((u, v)) = cam.project(&y) else {
            continue;
        };
        let Some((it, iu, iv)) = tp.sample(u, v) else {
            continue;
        };
        let z = y.z;
        let g = Vector3::new(
            cam.fx * iu / z,
            cam.fy * iv / z,
            -(cam.fx * iu * y.x + cam.fy * iv * y.y) / (z * z),
        );
        photo.push((y, g, it - is));
    }
    if photo.len() < params.min_pairs {
        return 0;
    }
    // the robust scale from every fourth residual (a median needs far fewer than thousands)
    rel.clear();
    rel.extend(photo.iter().step_by(4).map(|p| p.2.abs()));
    let k = rel.len() / 2;
    let (_, mad, _) = rel.select_nth_unstable_by(k, f64::total_cmp);
    let sigma = (1.4826 * *mad).max(params.photo_min_sigma);
    let c = sigma * params.robust_c;
    let scale = params.photometric_weight / (sigma * sigma);
    // upper triangle only, mirrored once at the end
    let mut upper = [0f64; 21];
    let mut g6 = [0f64; 6];
    for (y, g, r) in photo.iter() {
        let u = r / c;
        let wr = scale / (1.0 + u * u);
        let jw = y.cross(g);
        accumulate(
            &mut upper,
            &mut g6,
            &[jw.x, jw.y, jw.z, g.x, g.y, g.z],
            wr,
            *r,
        );
    }
    add_upper(hess, grad, &upper, &g6);
    photo.len()
}

/// Adds one weighted residual to normal equations kept as an upper triangle: `upper += w j jᵀ`
/// (row-major, 21 entries) and `g6 += w r j`.
#[inline]
fn accumulate(upper: &mut [f64; 21], g6: &mut [f64; 6], j: &[f64; 6], w: f64, r: f64) {
    let mut k = 0;
    for a in 0..6 {
        let wa = w * j[a];
        g6[a] += wa * r;
        for jb in &j[a..] {
            upper[k] += wa * jb;
            k += 1;
        }
    }
}

/// Adds the upper triangle `upper` (row-major, 21 entries) of a symmetric 6 x 6 matrix to both
/// triangles of `hess`, and `g6` to `grad`.
fn add_upper(hess: &mut Matrix6<f64>, grad: &mut Vector6<f64>, upper: &[f64; 21], g6: &[f64; 6]) {
    let mut k = 0;
    for a in 0..6 {
        grad[a] += g6[a];
        for b in a..6 {
            hess[(a, b)] += upper[k];
            if b != a {
                hess[(b, a)] += upper[k];
            }
            k += 1;
        }
    }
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
    let mut photo: Vec<(Vector3<f64>, Vector3<f64>, f64)> = Vec::new();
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
        // upper triangle only, mirrored once at the end
        let (mut upper, mut g6) = ([0f64; 21], [0f64; 6]);
        for (y, n, r_rel) in &assoc {
            let sigma = params.point_sigma * y.z;
            let r = r_rel * y.z / sigma;
            let u = r_rel / scale;
            let wr = 1.0 / (1.0 + u * u);
            let jw = y.cross(n) / sigma;
            let j = [jw.x, jw.y, jw.z, n.x / sigma, n.y / sigma, n.z / sigma];
            accumulate(&mut upper, &mut g6, &j, wr, r);
            sq += r_rel * r_rel;
        }
        add_upper(&mut hess, &mut grad, &upper, &g6);
        if pairs < params.min_pairs {
            return None;
        }
        let photometric_pairs = match (&target.photo, &source.photo) {
            (Some(tp), Some(sp)) if params.photometric_weight > 0.0 => photometric_term(
                target, tp, sp, &t, params, &mut photo, &mut rel, &mut hess, &mut grad,
            ),
            _ => 0,
        };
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
            photometric_pairs,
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

    /// A 320 x 240 pinhole with focal length `f` and the principal point at the centre.
    fn camera_320x240(f: f64) -> Pinhole {
        Pinhole {
            fx: f,
            fy: f,
            cx: 159.5,
            cy: 119.5,
            width: 320,
            height: 240,
            offset: 0.0,
        }
    }

    /// Depth and intensity of a textured wall `z = 2` (world) seen from `world_from_camera`:
    /// the texture is a smooth pattern of the wall's `(x, y)` with features about 5 cm across.
    fn render_wall(cam: &Pinhole, world_from_camera: &Isometry3<f64>) -> (Vec<f32>, Vec<f32>) {
        let (mut depth, mut intensity) = (
            vec![f32::NAN; cam.width * cam.height],
            vec![0f32; cam.width * cam.height],
        );
        let o = world_from_camera.translation.vector;
        for v in 0..cam.height {
            for u in 0..cam.width {
                let ray_c = cam.backproject(u, v, 1.0);
                let dir = world_from_camera.rotation * ray_c;
                let s = (2.0 - o.z) / dir.z;
                let hit = o + dir * s;
                let z_cam = s; // ray_c has z = 1
                let i = v * cam.width + u;
                depth[i] = z_cam as f32;
                let (x, y) = (hit.x, hit.y);
                intensity[i] = (0.5
                    + 0.2 * (x * 40.0).sin() * (y * 33.0).cos()
                    + 0.1 * ((x + 0.7 * y) * 71.0).sin()) as f32;
            }
        }
        (depth, intensity)
    }

    /// On one plane the depth cannot see a slide along it: geometry alone keeps a planted
    /// in-plane offset (the prior holds it), the photometric term removes it.
    #[test]
    fn photometric_term_recovers_a_slide_along_a_wall() {
        let cam = camera_320x240(250.0);
        let a = Isometry3::identity();
        let b = Isometry3::from_parts(
            Translation3::new(0.03, 0.01, 0.05),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.004, -0.006, 0.002)),
        );
        let ((da, ia), (db, ib)) = (render_wall(&cam, &a), render_wall(&cam, &b));
        let geometric = IcpParams::default();
        let photometric = IcpParams {
            photometric_weight: 1.0,
            ..IcpParams::default()
        };
        let cloud = |d: &[f32], p: &IcpParams| BlockCloud::new(d, cam, p, |_| true);
        let truth = a.inverse() * b;
        // a slide of 1 cm along the wall (x, y of the target camera, which faces it)
        let planted = Isometry3::from_parts(
            Translation3::new(0.008, -0.006, 0.0),
            UnitQuaternion::identity(),
        ) * truth;
        let in_plane = |r: &IcpResult| {
            let e = offset(&r.target_from_source, &truth);
            (e[3].hypot(e[4]), e.fixed_rows::<3>(0).norm())
        };
        let geo = align(
            &cloud(&da, &geometric),
            &cloud(&db, &geometric),
            &planted,
            &geometric,
        )
        .expect("aligns");
        assert_eq!(geo.photometric_pairs, 0);
        let (geo_slide, _) = in_plane(&geo);
        assert!(
            geo_slide > 0.005,
            "depth alone cannot see the slide: {geo_slide}"
        );
        let (ta, tb) = (
            cloud(&da, &photometric).with_intensity(&ia, &photometric),
            cloud(&db, &photometric).with_intensity(&ib, &photometric),
        );
        assert!(
            tb.photometric_samples() > 500,
            "{}",
            tb.photometric_samples()
        );
        let ph = align(&ta, &tb, &planted, &photometric).expect("aligns");
        assert!(ph.photometric_pairs > 500, "{ph:?}");
        let (slide, rot) = in_plane(&ph);
        eprintln!(
            "slide: depth alone {geo_slide:.5} m, with intensity {slide:.6} m ({rot:.6} rad), {} iterations",
            ph.iterations
        );
        assert!(
            slide < 5e-4 && rot < 5e-4,
            "slide {slide} m, rotation {rot} rad"
        );
        // the information now holds the in-plane directions too
        assert!(ph.information[(3, 3)] > 100.0 * geo.information[(3, 3)].max(1.0));
        // the same from 8-bit grey RGB images (luma weights sum to 1)
        let rgb = |i: &[f32]| -> Vec<u8> {
            i.iter()
                .flat_map(|x| [(x * 255.0).round().clamp(0.0, 255.0) as u8; 3])
                .collect()
        };
        let (ra, rb) = (
            cloud(&da, &photometric).with_rgb8(&rgb(&ia), &photometric),
            cloud(&db, &photometric).with_rgb8(&rgb(&ib), &photometric),
        );
        let r8 = align(&ra, &rb, &planted, &photometric).expect("aligns");
        let (slide8, rot8) = in_plane(&r8);
        assert!(
            slide8 < 5e-4 && rot8 < 5e-4,
            "8-bit: slide {slide8} m, rotation {rot8} rad"
        );
        let bad = cloud(&db, &photometric).with_rgb8(&rgb(&ib)[3..], &photometric);
        assert_eq!(bad.photometric_samples(), 0);
        // an intensity of another size leaves the cloud geometric: the same result as above
        let short = cloud(&db, &photometric).with_intensity(&ib[1..], &photometric);
        assert_eq!(short.photometric_samples(), 0);
        let r = align(&cloud(&da, &photometric), &short, &planted, &photometric).expect("aligns");
        assert_eq!(r.photometric_pairs, 0);
        assert!((in_plane(&r).0 - geo_slide).abs() < 1e-9);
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
        let cam = camera_320x240(200.0);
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
