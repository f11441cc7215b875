//! Keyframe selection (DESIGN.md "Geometric mapping", after VGGT-SLAM): Shi-Tomasi corners tracked
//! with pyramidal Lucas-Kanade from the last keyframe; a frame is a keyframe when the mean
//! displacement exceeds 50 px; corners are re-seeded when fewer than 10 tracks survive; keyframes
//! are batched into submaps of 16 new keyframes + 1 overlap frame.
//!
//! # Shi-Tomasi (`goodFeaturesToTrack`)
//! Sobel gradients, structure tensor `M = sum_{3x3} [[Ix^2, IxIy], [IxIy, Iy^2]]`, score
//! `lambda_min(M) = (a + c)/2 - sqrt(((a - c)/2)^2 + b^2)`; keep 3x3 local maxima above
//! `quality * max score`, strongest first, at least `min_distance` apart, at most `max_corners`.
//!
//! # Pyramidal Lucas-Kanade (Bouguet 2000, as OpenCV's `calcOpticalFlowPyrLK`)
//! Gaussian pyramids (`[1 4 6 4 1]/16`, halving) with `max_level` levels above the image; Scharr
//! gradients of the previous image. At each level, from coarse to fine, with the window `W` (21 x 21)
//! around `p` in the previous image `I` and the guess `q` in the next image `J`:
//! `G = sum_W [[Ix^2, IxIy], [IxIy, Iy^2]]`, iterate `b = sum_W (J(x + q - p) - I(x)) [Ix, Iy]`,
//! `q <- q - G^-1 b` until `|dq| < 0.01 * 2^level` (level pixels; OpenCV uses 0.01 at every level, see
//! [`LkParams::level_epsilon_growth`]) or 30 iterations; the guess doubles to the next finer level.
//! A track is lost when `lambda_min(G) / (1024 |W|) < 1e-4` (OpenCV's scaling) or it leaves the image.
//!
//! # Cost
//! Each frame's pyramid is built once ([`Pyramid::new`], reflect-101 borders stored so windows never
//! test indices); the gradients are computed once, when the pyramid first serves as a source. Per
//! corner and level the source window (image, `Ix`, `Iy`, in structure-of-arrays rows padded to 8
//! lanes with zero gradients) and `G` are sampled once with hoisted bilinear weights; an iteration
//! resamples only the target window, fused with the mismatch sum, without allocating. Corners run in
//! row-band order (cache reuse) over rayon in chunks of 64. On x86-64 CPUs with AVX2 + FMA (run-time
//! detection) the three window kernels (sampling, `G`, mismatch) are explicit AVX2 + FMA code with
//! one accumulator register per 8-column chunk of a window row (3 for the 21-pixel window), inlined
//! into an AVX2 build of the whole loop; elsewhere (aarch64 NEON, older x86) the portable kernels
//! run, plain Rust that the compiler vectorizes, with the same operation order (a unit test checks
//! that both give the same tracks).

use std::sync::OnceLock;

use rayon::prelude::*;

use crate::error::{GfmError, Result};
use crate::image::GrayImage;

/// Shi-Tomasi parameters (VGGT-SLAM's values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CornerParams {
    /// Most corners kept (1000).
    pub max_corners: usize,
    /// Fraction of the best score a corner needs (0.01).
    pub quality_level: f32,
    /// Minimum distance between corners in pixels (8).
    pub min_distance: f32,
}

impl Default for CornerParams {
    fn default() -> Self {
        Self {
            max_corners: 1000,
            quality_level: 0.01,
            min_distance: 8.0,
        }
    }
}

/// Lucas-Kanade parameters (VGGT-SLAM: window 21, 3 pyramid levels above the image).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LkParams {
    /// Window side (odd), 21.
    pub window: usize,
    /// Pyramid levels above the full-resolution image, 3 (OpenCV `maxLevel`).
    pub max_level: usize,
    /// Maximum iterations per level, 30.
    pub max_iterations: usize,
    /// Stop when the update is shorter than this (pixels), 0.01.
    pub epsilon: f32,
    /// OpenCV's `minEigThreshold`, 1e-4. Like OpenCV's it is meant for intensities in [0, 255]:
    /// the window's smallest eigenvalue scales with the square of the intensity range, so on
    /// images in [0, 1] almost every track is lost.
    pub min_eigen_threshold: f32,
    /// Level `l` stops at `epsilon * level_epsilon_growth^l` (in that level's pixels), 2. A coarse
    /// level only provides the starting point of the next finer one, whose basin is half a window
    /// wide, so polishing it to 0.01 px is wasted work: with 2 the iterations drop by a quarter and the
    /// final positions move by less than 1e-3 px on the bench frames. 1 gives OpenCV's criteria at
    /// every level.
    pub level_epsilon_growth: f32,
}

impl Default for LkParams {
    fn default() -> Self {
        Self {
            window: 21,
            max_level: 3,
            max_iterations: 30,
            epsilon: 0.01,
            min_eigen_threshold: 1e-4,
            level_epsilon_growth: 2.0,
        }
    }
}

#[inline]
fn reflect101(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let mut i = i;
    loop {
        if i < 0 {
            i = -i;
        } else if i >= n {
            i = 2 * n - 2 - i;
        } else {
            return i as usize;
        }
    }
}

/// Halves an image with the 5-tap Gaussian `[1 4 6 4 1]/16` (OpenCV `pyrDown`, reflect-101 border).
pub fn pyr_down(img: &GrayImage) -> GrayImage {
    let src = Padded::from_image(img);
    let half = src.halved();
    GrayImage {
        width: half.w,
        height: half.h,
        data: half.interior(),
    }
}

/// Border (pixels) added around every pyramid level (reflect-101) so that LK windows up to
/// [`MAX_FAST_WINDOW`] px (rows read [`lanes`]-rounded) never leave the stored arrays.
const BORDER: usize = 32;

/// Lanes of the accumulators of the window loops (a multiple of the SIMD width on x86-64 and aarch64).
const LANES: usize = 8;

/// Largest window side whose rows, rounded up to [`LANES`], stay inside the [`BORDER`]: larger
/// windows take the (slower) clamped path.
const MAX_FAST_WINDOW: usize = BORDER - 1;

/// A `w x h` plane stored with a [`BORDER`]-pixel reflect-101 border, row stride `pw = w + 2 BORDER`.
#[derive(Debug, Clone)]
struct Padded {
    w: usize,
    h: usize,
    pw: usize,
    ph: usize,
    data: Vec<f32>,
}

impl Padded {
    /// A zeroed plane of interior size `w x h`.
    fn zeros(w: usize, h: usize) -> Self {
        let (pw, ph) = (w + 2 * BORDER, h + 2 * BORDER);
        Self {
            w,
            h,
            pw,
            ph,
            data: vec![0.0; pw * ph],
        }
    }

    fn from_image(img: &GrayImage) -> Self {
        let mut p = Self::zeros(img.width, img.height);
        for (y, row) in img.data.chunks_exact(img.width).enumerate() {
            let o = (y + BORDER) * p.pw + BORDER;
            p.data[o..o + img.width].copy_from_slice(row);
        }
        p.fill_border();
        p
    }

    /// Row `y` of the interior (`w` values).
    #[inline]
    fn row(&self, y: usize) -> &[f32] {
        let o = (y + BORDER) * self.pw + BORDER;
        &self.data[o..o + self.w]
    }

    /// The interior as a dense row-major vector.
    fn interior(&self) -> Vec<f32> {
        (0..self.h)
            .flat_map(|y| self.row(y).iter().copied())
            .collect()
    }

    /// Fills the border from the interior by reflect-101 (columns first, then whole rows).
    fn fill_border(&mut self) {
        let (w, h, pw) = (self.w, self.h, self.pw);
        for y in BORDER..BORDER + h {
            let r = y * pw;
            for x in 0..BORDER {
                let sx = reflect101(x as isize - BORDER as isize, w);
                self.data[r + x] = self.data[r + BORDER + sx];
                let xr = BORDER + w + x;
                let sx = reflect101((w + x) as isize, w);
                self.data[r + xr] = self.data[r + BORDER + sx];
            }
        }
        for y in (0..BORDER).chain(BORDER + h..self.ph) {
            let sy = reflect101(y as isize - BORDER as isize, h) + BORDER;
            self.data.copy_within(sy * pw..(sy + 1) * pw, y * pw);
        }
    }

    /// `pyrDown`: reads the reflect-101 border instead of reflecting indices.
    fn halved(&self) -> Self {
        let (nw, nh) = (self.w.div_ceil(2), self.h.div_ceil(2));
        // horizontal pass on the input rows -2 ..= 2 nh (all inside the border)
        let rows = 2 * nh + 3;
        let mut tmp = vec![0.0f32; rows * nw];
        for (r, t) in tmp.chunks_exact_mut(nw).enumerate() {
            let y = BORDER + r - 2;
            let src = &self.data[y * self.pw + BORDER - 2..(y + 1) * self.pw];
            for (x, o) in t.iter_mut().enumerate() {
                let s = &src[2 * x..2 * x + 5];
                *o = (s[0] + s[4]) * (1.0 / 16.0)
                    + (s[1] + s[3]) * (4.0 / 16.0)
                    + s[2] * (6.0 / 16.0);
            }
        }
        let mut out = Self::zeros(nw, nh);
        for y in 0..nh {
            let t = |k: usize| &tmp[(2 * y + k) * nw..(2 * y + k + 1) * nw];
            let (t0, t1, t2, t3, t4) = (t(0), t(1), t(2), t(3), t(4));
            let o = (y + BORDER) * out.pw + BORDER;
            for (x, d) in out.data[o..o + nw].iter_mut().enumerate() {
                *d = (t0[x] + t4[x]) * (1.0 / 16.0)
                    + (t1[x] + t3[x]) * (4.0 / 16.0)
                    + t2[x] * (6.0 / 16.0);
            }
        }
        out.fill_border();
        out
    }

    /// Scharr gradients `(d/dx, d/dy) / 32` of the interior (reading the reflect-101 border), each
    /// stored with a reflect-101 border of its own.
    fn scharr(&self) -> (Self, Self) {
        let mut gx = Self::zeros(self.w, self.h);
        let mut gy = Self::zeros(self.w, self.h);
        let pw = self.pw;
        for y in 0..self.h {
            let r = (y + BORDER) * pw + BORDER - 1;
            let up = &self.data[r - pw..r - pw + self.w + 2];
            let mid = &self.data[r..r + self.w + 2];
            let dn = &self.data[r + pw..r + pw + self.w + 2];
            let o = (y + BORDER) * pw + BORDER;
            let ox = &mut gx.data[o..o + self.w];
            for (x, d) in ox.iter_mut().enumerate() {
                *d = (3.0 * (up[x + 2] - up[x] + dn[x + 2] - dn[x]) + 10.0 * (mid[x + 2] - mid[x]))
                    * (1.0 / 32.0);
            }
            let oy = &mut gy.data[o..o + self.w];
            for (x, d) in oy.iter_mut().enumerate() {
                *d = (3.0 * (dn[x] - up[x] + dn[x + 2] - up[x + 2])
                    + 10.0 * (dn[x + 1] - up[x + 1]))
                    * (1.0 / 32.0);
            }
        }
        gx.fill_border();
        gy.fill_border();
        (gx, gy)
    }
}

/// The planes of one source level: the image and its Scharr gradients.
#[derive(Debug, Clone, Copy)]
struct Level<'a> {
    img: &'a Padded,
    gx: &'a Padded,
    gy: &'a Padded,
}

/// A Gaussian pyramid of one frame, built once per frame: the same pyramid is the tracking target of
/// one call and the source of the next ones. The Scharr gradients, needed only when the pyramid is a
/// source (a keyframe), are computed on first use and kept.
#[derive(Debug, Clone)]
pub struct Pyramid {
    base: GrayImage,
    levels: Vec<Padded>,
    gradients: OnceLock<Vec<(Padded, Padded)>>,
}

impl Pyramid {
    /// Builds `max_level + 1` levels (fewer when the image gets smaller than 2 x 2).
    pub fn new(img: &GrayImage, max_level: usize) -> Self {
        let mut levels = vec![Padded::from_image(img)];
        for _ in 0..max_level {
            let Some(last) = levels.last() else { break };
            if last.w < 2 || last.h < 2 {
                break;
            }
            let next = last.halved();
            levels.push(next);
        }
        Self {
            base: img.clone(),
            levels,
            gradients: OnceLock::new(),
        }
    }

    /// The full-resolution image.
    pub fn image(&self) -> &GrayImage {
        &self.base
    }

    /// Number of levels.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// Computes the gradients now (otherwise done by the first [`track`] from this pyramid).
    pub fn prepare_source(&self) {
        let _ = self.gradients();
    }

    fn gradients(&self) -> &[(Padded, Padded)] {
        self.gradients
            .get_or_init(|| self.levels.par_iter().map(Padded::scharr).collect())
    }

    fn source_level(&self, l: usize) -> Level<'_> {
        let (gx, gy) = &self.gradients()[l];
        Level {
            img: &self.levels[l],
            gx,
            gy,
        }
    }
}

/// A tracked point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    /// Position in the next image (x = column, y = row; pixel centres at integers, as OpenCV).
    pub x: f32,
    /// Row coordinate.
    pub y: f32,
    /// Whether the track survived.
    pub ok: bool,
}

/// Bilinear weights and integer top-left corner of a window whose top-left sample is at `(x, y)`
/// (padded coordinates).
#[derive(Debug, Clone, Copy)]
struct Bilinear {
    x0: isize,
    y0: isize,
    w: [f32; 4],
}

impl Bilinear {
    #[inline(always)]
    fn at(x: f32, y: f32) -> Self {
        let (xf, yf) = (x.floor(), y.floor());
        let (ax, ay) = (x - xf, y - yf);
        Self {
            x0: xf as isize,
            y0: yf as isize,
            w: [
                (1.0 - ax) * (1.0 - ay),
                ax * (1.0 - ay),
                (1.0 - ax) * ay,
                ax * ay,
            ],
        }
    }

    /// Whether rows of `stride + 1` samples and `rows + 1` rows from the corner lie in `p`.
    #[inline(always)]
    fn fits(&self, p: &Padded, stride: usize, rows: usize) -> bool {
        self.x0 >= 0
            && self.y0 >= 0
            && self.x0 as usize + stride < p.pw
            && self.y0 as usize + rows < p.ph
    }

    /// Sample `(i, j)` of the window with indices clamped to the stored plane (the slow path).
    #[inline(always)]
    fn clamped(&self, p: &Padded, i: usize, j: usize) -> f32 {
        let cx = |x: isize| x.clamp(0, p.pw as isize - 1) as usize;
        let cy = |y: isize| y.clamp(0, p.ph as isize - 1) as usize;
        let (xa, xb) = (cx(self.x0 + i as isize), cx(self.x0 + i as isize + 1));
        let (ya, yb) = (cy(self.y0 + j as isize), cy(self.y0 + j as isize + 1));
        let d = &p.data;
        self.w[0] * d[ya * p.pw + xa]
            + self.w[1] * d[ya * p.pw + xb]
            + self.w[2] * d[yb * p.pw + xa]
            + self.w[3] * d[yb * p.pw + xb]
    }
}

/// `a * b + c`, fused (one rounding) in the builds with FMA (`F = true`), two operations otherwise
/// (a fused call without hardware FMA would be a slow library call).
#[inline(always)]
fn madd<const F: bool>(a: f32, b: f32, c: f32) -> f32 {
    if F { a.mul_add(b, c) } else { a * b + c }
}

/// A bilinear window row: `out[i] = w . (r0[i], r0[i+1], r1[i], r1[i+1])` (`r0`, `r1`: `out.len() + 1`
/// values).
#[inline(always)]
fn bilinear_row<const F: bool>(r0: &[f32], r1: &[f32], w: &[f32; 4], out: &mut [f32]) {
    for (c, o) in out.chunks_exact_mut(LANES).enumerate() {
        let v = lerp::<F>(r0, r1, c, w);
        o.copy_from_slice(&v);
    }
}

/// Chunk `c` (`LANES` samples) of a bilinear window row between the padded rows `r0` and `r1`.
#[inline(always)]
fn lerp<const F: bool>(r0: &[f32], r1: &[f32], c: usize, w: &[f32; 4]) -> [f32; LANES] {
    const Z: [f32; LANES + 1] = [0.0; LANES + 1];
    let s = c * LANES;
    let a: &[f32; LANES + 1] = r0[s..s + LANES + 1].try_into().unwrap_or(&Z);
    let b: &[f32; LANES + 1] = r1[s..s + LANES + 1].try_into().unwrap_or(&Z);
    let mut o = [0.0f32; LANES];
    for l in 0..LANES {
        o[l] = madd::<F>(
            w[3],
            b[l + 1],
            madd::<F>(w[2], b[l], madd::<F>(w[1], a[l + 1], w[0] * a[l])),
        );
    }
    o
}

/// The window kernels of the tracker: the bilinear sampling of a window that lies inside the stored
/// plane, the Gram matrix `G` of the source gradients, and the fused mismatch sum `b` of one
/// iteration. [`Portable`] is plain Rust that the compiler vectorizes for the target (SSE2 on
/// x86-64, NEON on aarch64); [`avx2::Avx2`] is the same arithmetic in explicit AVX2 + FMA
/// intrinsics with `NC` accumulator registers per sum (the compiler's vectorizer splits loop-carried
/// array accumulators into scalars, which made `G` a scalar loop).
trait Kernels: Copy {
    /// `out[j * stride + i]`, `i < stride`, `j < win`: the bilinear samples of the window at `bl`
    /// (fast path: rows of `stride + 1` samples and `win + 1` rows lie in `p`).
    fn sample(self, p: &Padded, bl: &Bilinear, stride: usize, win: usize, out: &mut [f32]);

    /// Zeroes the gradient columns past the window (`mask` on each row's last chunk) and returns
    /// `G = (sum Ix^2, sum Ix Iy, sum Iy^2)`.
    fn gram(
        self,
        gxw: &mut [f32],
        gyw: &mut [f32],
        stride: usize,
        mask: &[f32; LANES],
    ) -> (f32, f32, f32);

    /// `b = sum_W (J(x) - I(x)) [Ix, Iy]` with `J` sampled at `bl` in `p` (fast path).
    fn mismatch(self, p: &Padded, bl: &Bilinear, stride: usize, w: &SourceWindow<'_>)
    -> (f32, f32);
}

/// The sampled source window: image and gradients, rows of `stride` values.
struct SourceWindow<'a> {
    iw: &'a [f32],
    gxw: &'a [f32],
    gyw: &'a [f32],
    win: usize,
}

/// Plain-Rust kernels (`F`: fused multiply-add, true where the target always has it).
#[derive(Debug, Clone, Copy)]
struct Portable<const F: bool>;

impl<const F: bool> Kernels for Portable<F> {
    #[inline(always)]
    fn sample(self, p: &Padded, bl: &Bilinear, stride: usize, win: usize, out: &mut [f32]) {
        for (j, o) in out.chunks_exact_mut(stride).take(win).enumerate() {
            let r = (bl.y0 as usize + j) * p.pw + bl.x0 as usize;
            bilinear_row::<F>(
                &p.data[r..r + stride + 1],
                &p.data[r + p.pw..r + p.pw + stride + 1],
                &bl.w,
                o,
            );
        }
    }

    #[inline(always)]
    fn gram(
        self,
        gxw: &mut [f32],
        gyw: &mut [f32],
        stride: usize,
        mask: &[f32; LANES],
    ) -> (f32, f32, f32) {
        for o in gxw
            .chunks_exact_mut(stride)
            .chain(gyw.chunks_exact_mut(stride))
        {
            let last = o.len() - LANES;
            for (v, m) in o[last..].iter_mut().zip(mask) {
                *v *= m;
            }
        }
        let (mut a11, mut a12, mut a22) = ([0.0f32; LANES], [0.0f32; LANES], [0.0f32; LANES]);
        for (xc, yc) in gxw.chunks_exact(LANES).zip(gyw.chunks_exact(LANES)) {
            for l in 0..LANES {
                a11[l] = madd::<F>(xc[l], xc[l], a11[l]);
                a12[l] = madd::<F>(xc[l], yc[l], a12[l]);
                a22[l] = madd::<F>(yc[l], yc[l], a22[l]);
            }
        }
        (a11.iter().sum(), a12.iter().sum(), a22.iter().sum())
    }

    #[inline(always)]
    fn mismatch(
        self,
        p: &Padded,
        bl: &Bilinear,
        stride: usize,
        s: &SourceWindow<'_>,
    ) -> (f32, f32) {
        let (mut b1, mut b2) = ([0.0f32; LANES], [0.0f32; LANES]);
        let w = bl.w;
        for j in 0..s.win {
            let r = (bl.y0 as usize + j) * p.pw + bl.x0 as usize;
            let r0 = &p.data[r..r + stride + 1];
            let r1 = &p.data[r + p.pw..r + p.pw + stride + 1];
            let row = j * stride..(j + 1) * stride;
            for (c, ((ic, xc), yc)) in s.iw[row.clone()]
                .chunks_exact(LANES)
                .zip(s.gxw[row.clone()].chunks_exact(LANES))
                .zip(s.gyw[row].chunks_exact(LANES))
                .enumerate()
            {
                let jv = lerp::<F>(r0, r1, c, &w);
                for l in 0..LANES {
                    let d = jv[l] - ic[l];
                    b1[l] = madd::<F>(d, xc[l], b1[l]);
                    b2[l] = madd::<F>(d, yc[l], b2[l]);
                }
            }
        }
        (b1.iter().sum(), b2.iter().sum())
    }
}

/// The portable kernels of this target: fused multiply-add where every CPU of the architecture has
/// it (aarch64), separate operations elsewhere (baseline x86-64 has no FMA).
type PortableKernels = Portable<{ cfg!(target_arch = "aarch64") }>;

/// AVX2 + FMA kernels (x86-64, selected at run time).
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx2 {
    use std::arch::x86_64::{
        __m256, _mm_add_ps, _mm_cvtss_f32, _mm_hadd_ps, _mm256_add_ps, _mm256_castps256_ps128,
        _mm256_extractf128_ps, _mm256_fmadd_ps, _mm256_loadu_ps, _mm256_mul_ps, _mm256_set1_ps,
        _mm256_setzero_ps, _mm256_storeu_ps, _mm256_sub_ps,
    };

    use super::{Bilinear, Kernels, LANES, Padded, SourceWindow};

    /// AVX2 + FMA kernels for rows of `NC` chunks of [`LANES`] (`stride = NC * LANES`). A value of
    /// this type exists only where the running CPU has AVX2 and FMA ([`Avx2::detect`]).
    #[derive(Debug, Clone, Copy)]
    pub(super) struct Avx2<const NC: usize> {
        _private: (),
    }

    impl<const NC: usize> Avx2<NC> {
        /// The kernels, if the CPU has AVX2 and FMA.
        pub(super) fn detect() -> Option<Self> {
            (std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma"))
            .then_some(Self { _private: () })
        }
    }

    /// `s[o..o + 8]` as a vector.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn ld(s: &[f32], o: usize) -> __m256 {
        let a = &s[o..o + LANES];
        // SAFETY: `a` is 8 readable f32 (unaligned load).
        unsafe { _mm256_loadu_ps(a.as_ptr()) }
    }

    /// Stores `v` to `s[o..o + 8]`.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn st(s: &mut [f32], o: usize, v: __m256) {
        let a = &mut s[o..o + LANES];
        // SAFETY: `a` is 8 writable f32 (unaligned store).
        unsafe { _mm256_storeu_ps(a.as_mut_ptr(), v) }
    }

    /// Sum of the lanes of the `NC` vectors.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn hsum<const NC: usize>(v: &[__m256; NC]) -> f32 {
        let mut t = _mm256_setzero_ps();
        for x in v {
            t = _mm256_add_ps(t, *x);
        }
        let s = _mm_add_ps(_mm256_castps256_ps128(t), _mm256_extractf128_ps::<1>(t));
        let s = _mm_hadd_ps(s, s);
        _mm_cvtss_f32(_mm_hadd_ps(s, s))
    }

    /// The bilinear weights, broadcast.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn weights(bl: &Bilinear) -> [__m256; 4] {
        [
            _mm256_set1_ps(bl.w[0]),
            _mm256_set1_ps(bl.w[1]),
            _mm256_set1_ps(bl.w[2]),
            _mm256_set1_ps(bl.w[3]),
        ]
    }

    /// Chunk at `s` of the bilinear row between the stored rows `r0` and `r1` (same operation
    /// order as the portable `lerp`).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn lerp(r0: &[f32], r1: &[f32], s: usize, w: &[__m256; 4]) -> __m256 {
        _mm256_fmadd_ps(
            w[3],
            ld(r1, s + 1),
            _mm256_fmadd_ps(
                w[2],
                ld(r1, s),
                _mm256_fmadd_ps(w[1], ld(r0, s + 1), _mm256_mul_ps(w[0], ld(r0, s))),
            ),
        )
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn sample<const NC: usize>(p: &Padded, bl: &Bilinear, win: usize, out: &mut [f32]) {
        let n = NC * LANES;
        let w = weights(bl);
        let base = bl.y0 as usize * p.pw + bl.x0 as usize;
        for (j, o) in out.chunks_exact_mut(n).take(win).enumerate() {
            let r = base + j * p.pw;
            let r0 = &p.data[r..r + n + 1];
            let r1 = &p.data[r + p.pw..r + p.pw + n + 1];
            for c in 0..NC {
                st(o, c * LANES, lerp(r0, r1, c * LANES, &w));
            }
        }
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn gram<const NC: usize>(
        gxw: &mut [f32],
        gyw: &mut [f32],
        mask: &[f32; LANES],
    ) -> (f32, f32, f32) {
        let n = NC * LANES;
        let m = ld(mask, 0);
        let z = _mm256_setzero_ps();
        let (mut a11, mut a12, mut a22) = ([z; NC], [z; NC], [z; NC]);
        for (xr, yr) in gxw.chunks_exact_mut(n).zip(gyw.chunks_exact_mut(n)) {
            for c in 0..NC {
                let (mut x, mut y) = (ld(xr, c * LANES), ld(yr, c * LANES));
                if c == NC - 1 {
                    x = _mm256_mul_ps(x, m);
                    y = _mm256_mul_ps(y, m);
                    st(xr, c * LANES, x);
                    st(yr, c * LANES, y);
                }
                a11[c] = _mm256_fmadd_ps(x, x, a11[c]);
                a12[c] = _mm256_fmadd_ps(x, y, a12[c]);
                a22[c] = _mm256_fmadd_ps(y, y, a22[c]);
            }
        }
        (hsum(&a11), hsum(&a12), hsum(&a22))
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn mismatch<const NC: usize>(p: &Padded, bl: &Bilinear, s: &SourceWindow<'_>) -> (f32, f32) {
        let n = NC * LANES;
        let w = weights(bl);
        let base = bl.y0 as usize * p.pw + bl.x0 as usize;
        let z = _mm256_setzero_ps();
        let (mut b1, mut b2) = ([z; NC], [z; NC]);
        let rows =
            s.iw.chunks_exact(n)
                .zip(s.gxw.chunks_exact(n))
                .zip(s.gyw.chunks_exact(n))
                .take(s.win);
        for (j, ((ir, xr), yr)) in rows.enumerate() {
            let r = base + j * p.pw;
            let r0 = &p.data[r..r + n + 1];
            let r1 = &p.data[r + p.pw..r + p.pw + n + 1];
            for c in 0..NC {
                let o = c * LANES;
                let d = _mm256_sub_ps(lerp(r0, r1, o, &w), ld(ir, o));
                b1[c] = _mm256_fmadd_ps(d, ld(xr, o), b1[c]);
                b2[c] = _mm256_fmadd_ps(d, ld(yr, o), b2[c]);
            }
        }
        (hsum(&b1), hsum(&b2))
    }

    impl<const NC: usize> Kernels for Avx2<NC> {
        #[inline(always)]
        fn sample(self, p: &Padded, bl: &Bilinear, stride: usize, win: usize, out: &mut [f32]) {
            debug_assert_eq!(stride, NC * LANES);
            // SAFETY: `self` exists only where the CPU has AVX2 and FMA (`Avx2::detect`).
            unsafe { sample::<NC>(p, bl, win, out) }
        }

        #[inline(always)]
        fn gram(
            self,
            gxw: &mut [f32],
            gyw: &mut [f32],
            stride: usize,
            mask: &[f32; LANES],
        ) -> (f32, f32, f32) {
            debug_assert_eq!(stride, NC * LANES);
            // SAFETY: as in `sample`.
            unsafe { gram::<NC>(gxw, gyw, mask) }
        }

        #[inline(always)]
        fn mismatch(
            self,
            p: &Padded,
            bl: &Bilinear,
            stride: usize,
            s: &SourceWindow<'_>,
        ) -> (f32, f32) {
            debug_assert_eq!(stride, NC * LANES);
            // SAFETY: as in `sample`.
            unsafe { mismatch::<NC>(p, bl, s) }
        }
    }
}

/// Per-thread scratch of the tracker: the source window (image, gradients) in structure-of-arrays
/// form with rows of `stride` values (`stride` = window rounded up to [`LANES`]; the extra columns
/// have zero gradients, so they add nothing), and a target window for the slow path.
struct Scratch {
    win: usize,
    stride: usize,
    iw: Vec<f32>,
    gxw: Vec<f32>,
    gyw: Vec<f32>,
    jw: Vec<f32>,
    /// 1 for the last chunk's columns inside the window, 0 past it.
    tail_mask: [f32; LANES],
}

impl Scratch {
    fn new(win: usize) -> Self {
        let stride = win.div_ceil(LANES) * LANES;
        let n = win * stride;
        Self {
            win,
            stride,
            iw: vec![0.0; n],
            gxw: vec![0.0; n],
            gyw: vec![0.0; n],
            jw: vec![0.0; n],
            tail_mask: std::array::from_fn(|l| if stride - LANES + l < win { 1.0 } else { 0.0 }),
        }
    }

    /// Whether the window at `bl` can be read from `p` without clamping.
    #[inline(always)]
    fn fast(&self, p: &Padded, bl: &Bilinear) -> bool {
        self.win <= MAX_FAST_WINDOW && bl.fits(p, self.stride, self.win)
    }

    /// Samples the source window at `bl` from `level` and returns `G = (a11, a12, a22)`.
    #[inline(always)]
    fn load_source<K: Kernels>(
        &mut self,
        k: K,
        level: Level<'_>,
        bl: &Bilinear,
    ) -> (f32, f32, f32) {
        let (win, stride) = (self.win, self.stride);
        let fast = self.fast(level.img, bl);
        for (plane, out) in [
            (level.img, &mut self.iw),
            (level.gx, &mut self.gxw),
            (level.gy, &mut self.gyw),
        ] {
            if fast && bl.w == [1.0, 0.0, 0.0, 0.0] {
                // an integer position (every corner at level 0): the samples are the stored
                // values, exactly what the interpolation gives with these weights
                for (j, o) in out.chunks_exact_mut(stride).take(win).enumerate() {
                    let r = (bl.y0 as usize + j) * plane.pw + bl.x0 as usize;
                    o.copy_from_slice(&plane.data[r..r + stride]);
                }
            } else if fast {
                k.sample(plane, bl, stride, win, out);
            } else {
                for (j, o) in out.chunks_exact_mut(stride).enumerate() {
                    for (i, v) in o.iter_mut().enumerate().take(win) {
                        *v = bl.clamped(plane, i, j);
                    }
                }
            }
        }
        k.gram(&mut self.gxw, &mut self.gyw, stride, &self.tail_mask)
    }

    /// `b = sum_W (J(x) - I(x)) [Ix, Iy]` with the target window sampled at `bl` from `plane`,
    /// fused (no window written) on the fast path.
    #[inline(always)]
    fn mismatch<K: Kernels>(&mut self, k: K, plane: &Padded, bl: &Bilinear) -> (f32, f32) {
        let (win, stride) = (self.win, self.stride);
        let fast = self.fast(plane, bl);
        let s = SourceWindow {
            iw: &self.iw,
            gxw: &self.gxw,
            gyw: &self.gyw,
            win,
        };
        if fast {
            return k.mismatch(plane, bl, stride, &s);
        }
        for j in 0..win {
            for i in 0..win {
                self.jw[j * stride + i] = bl.clamped(plane, i, j);
            }
        }
        let (mut b1, mut b2) = ([0.0f32; LANES], [0.0f32; LANES]);
        for (((jc, ic), xc), yc) in self
            .jw
            .chunks_exact(LANES)
            .zip(s.iw.chunks_exact(LANES))
            .zip(s.gxw.chunks_exact(LANES))
            .zip(s.gyw.chunks_exact(LANES))
        {
            for l in 0..LANES {
                let d = jc[l] - ic[l];
                b1[l] += d * xc[l];
                b2[l] += d * yc[l];
            }
        }
        (b1.iter().sum(), b2.iter().sum())
    }
}

/// Height (pixels) of the row bands in which corners are visited.
const SORT_BAND: usize = 16;

/// Corners handed to one rayon task (each task owns one [`Scratch`]).
const TRACK_CHUNK: usize = 64;

/// Tracks `points` (integer-centre pixel coordinates) from `prev` to `next` with pyramidal LK.
/// `guesses` optionally gives initial positions in `next` (same length as `points`).
///
/// Both pyramids carry their gradients (computed once per frame in [`Pyramid::new`]); per corner and
/// level the source window and `G` are sampled once, and each iteration only resamples the target
/// window, fused with the mismatch sum. Corners are tracked in parallel (rayon) in chunks of 64.
pub fn track(
    prev: &Pyramid,
    next: &Pyramid,
    points: &[(f32, f32)],
    guesses: Option<&[(f32, f32)]>,
    params: &LkParams,
) -> Result<Vec<Track>> {
    track_with(prev, next, points, guesses, params, false)
}

/// [`track`], with the portable kernels even where AVX2 + FMA are available (`portable`), so that
/// the tests cover the code that aarch64 runs.
fn track_with(
    prev: &Pyramid,
    next: &Pyramid,
    points: &[(f32, f32)],
    guesses: Option<&[(f32, f32)]>,
    params: &LkParams,
    portable: bool,
) -> Result<Vec<Track>> {
    if params.window < 3 || params.window.is_multiple_of(2) {
        return Err(GfmError::InvalidInput(format!(
            "LK window {} must be odd and >= 3",
            params.window
        )));
    }
    if let Some(g) = guesses
        && g.len() != points.len()
    {
        return Err(GfmError::InvalidInput(
            "guesses and points differ in length".into(),
        ));
    }
    let (pw, ph) = (prev.image().width, prev.image().height);
    if (pw, ph) != (next.image().width, next.image().height) {
        return Err(GfmError::InvalidInput(
            "images to track between differ in size".into(),
        ));
    }
    let levels = prev
        .levels
        .len()
        .min(next.levels.len())
        .min(params.max_level + 1);
    let src: Vec<Level<'_>> = (0..levels).map(|l| prev.source_level(l)).collect();
    // Visit the corners in row bands (then by column) so that consecutive windows share cache
    // lines of the pyramids; results go back to the input order.
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by_key(|&i| {
        let (x, y) = points[i];
        ((y.max(0.0) as usize) / SORT_BAND, x.max(0.0) as usize)
    });
    let sorted_points: Vec<(f32, f32)> = order.iter().map(|&i| points[i]).collect();
    let sorted_guesses: Option<Vec<(f32, f32)>> =
        guesses.map(|g| order.iter().map(|&i| g[i]).collect());
    let lost = Track {
        x: 0.0,
        y: 0.0,
        ok: false,
    };
    let mut sorted = vec![lost; points.len()];
    sorted
        .par_chunks_mut(TRACK_CHUNK)
        .enumerate()
        .for_each(|(ci, chunk)| {
            let range = ci * TRACK_CHUNK..ci * TRACK_CHUNK + chunk.len();
            let job = Chunk {
                src: &src,
                next,
                levels,
                points: &sorted_points[range.clone()],
                guesses: sorted_guesses.as_ref().map(|g| &g[range]),
                params,
                portable,
            };
            job.run(chunk);
        });
    let mut out = vec![lost; points.len()];
    for (t, &i) in sorted.into_iter().zip(&order) {
        out[i] = t;
    }
    Ok(out)
}

/// A chunk of corners for one rayon task.
struct Chunk<'a> {
    src: &'a [Level<'a>],
    next: &'a Pyramid,
    levels: usize,
    points: &'a [(f32, f32)],
    guesses: Option<&'a [(f32, f32)]>,
    params: &'a LkParams,
    /// Use the portable kernels even where AVX2 + FMA are available.
    portable: bool,
}

impl Chunk<'_> {
    /// Tracks the chunk into `out`, with the AVX2 + FMA kernels where the CPU has them.
    fn run(&self, out: &mut [Track]) {
        #[cfg(target_arch = "x86_64")]
        if !self.portable {
            macro_rules! avx2 {
                ($($nc:literal)*) => {
                    match self.params.window.div_ceil(LANES) {
                        $($nc => {
                            if let Some(k) = avx2::Avx2::<$nc>::detect() {
                                #[allow(unsafe_code)]
                                // SAFETY: `k` exists, so the CPU has AVX2 and FMA.
                                unsafe {
                                    self.run_avx2(k, out)
                                };
                                return;
                            }
                        })*
                        _ => {}
                    }
                };
            }
            avx2!(1 2 3 4 5 6 7 8);
        }
        self.run_with(PortableKernels {}, out);
    }

    /// [`Chunk::run_with`] compiled with AVX2 + FMA enabled (the whole tracking loop, so that the
    /// kernels inline into it).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn run_avx2<const NC: usize>(&self, k: avx2::Avx2<NC>, out: &mut [Track]) {
        self.run_with(k, out);
    }

    /// The tracking loop; inlined into each build so that the target features apply to all of it.
    #[inline(always)]
    fn run_with<K: Kernels>(&self, k: K, out: &mut [Track]) {
        let mut scratch = Scratch::new(self.params.window);
        for (i, o) in out.iter_mut().enumerate() {
            *o = track_one(
                k,
                self.src,
                self.next,
                self.levels,
                self.points[i],
                self.guesses.map(|g| g[i]),
                self.params,
                &mut scratch,
            );
        }
    }
}

/// Pyramidal LK of one corner (see [`track`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn track_one<K: Kernels>(
    k: K,
    src: &[Level<'_>],
    next: &Pyramid,
    levels: usize,
    (px, py): (f32, f32),
    guess: Option<(f32, f32)>,
    params: &LkParams,
    s: &mut Scratch,
) -> Track {
    let win = params.window;
    let wf = win as f32;
    let half = ((win - 1) / 2) as f32;
    let area = (win * win) as f32;
    let eps2 = params.epsilon * params.epsilon;
    let b = BORDER as f32;
    let scale = (1u32 << (levels - 1)) as f32;
    let (mut qx, mut qy) = match guess {
        Some((gx, gy)) => (gx / scale, gy / scale),
        None => (px / scale, py / scale),
    };
    let mut ok = true;
    for l in (0..levels).rev() {
        let sl = (1u32 << l) as f32;
        let lp = src[l];
        let ln = &next.levels[l];
        let (w, h) = (lp.img.w as f32, lp.img.h as f32);
        let (ix, iy) = (px / sl - half, py / sl - half);
        let next_level = |qx: &mut f32, qy: &mut f32| {
            if l > 0 {
                *qx *= 2.0;
                *qy *= 2.0;
            }
        };
        if ix < -wf || iy < -wf || ix >= w || iy >= h {
            if l == 0 {
                ok = false;
            }
            next_level(&mut qx, &mut qy);
            continue;
        }
        let (a11, a12, a22) = s.load_source(k, lp, &Bilinear::at(ix + b, iy + b));
        let det = a11 * a22 - a12 * a12;
        let min_eig = (a22 + a11 - ((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12).sqrt())
            / (2.0 * area * 1024.0);
        if min_eig < params.min_eigen_threshold || det < f32::EPSILON {
            if l == 0 {
                ok = false;
            }
            next_level(&mut qx, &mut qy);
            continue;
        }
        let inv = 1.0 / det;
        // coarse levels only seed the finer ones: stop them at epsilon * growth^level (level pixels)
        let eps2 = eps2 * params.level_epsilon_growth.powi(2 * l as i32);
        let mut prev_delta = (0.0f32, 0.0f32);
        for it in 0..params.max_iterations {
            let (jx, jy) = (qx - half, qy - half);
            if jx < -wf || jy < -wf || jx >= w || jy >= h {
                if l == 0 {
                    ok = false;
                }
                break;
            }
            let (b1, b2) = s.mismatch(k, ln, &Bilinear::at(jx + b, jy + b));
            let dx = (a12 * b2 - a22 * b1) * inv;
            let dy = (a12 * b1 - a11 * b2) * inv;
            qx += dx;
            qy += dy;
            if dx * dx + dy * dy <= eps2 {
                break;
            }
            if it > 0 && (dx + prev_delta.0).abs() < 0.01 && (dy + prev_delta.1).abs() < 0.01 {
                qx -= dx * 0.5;
                qy -= dy * 0.5;
                break;
            }
            prev_delta = (dx, dy);
        }
        next_level(&mut qx, &mut qy);
    }
    let (w0, h0) = (src[0].img.w as f32, src[0].img.h as f32);
    if !(qx.is_finite()
        && qy.is_finite()
        && qx >= 0.0
        && qy >= 0.0
        && qx <= w0 - 1.0
        && qy <= h0 - 1.0)
    {
        ok = false;
    }
    Track { x: qx, y: qy, ok }
}

/// Shi-Tomasi corners, strongest first (see the module docs).
pub fn good_features(img: &GrayImage, params: &CornerParams) -> Vec<(f32, f32)> {
    let (w, h) = (img.width, img.height);
    if w < 3 || h < 3 || params.max_corners == 0 {
        return Vec::new();
    }
    let at = |x: isize, y: isize| img.data[reflect101(y, h) * w + reflect101(x, w)];
    // Sobel 3x3
    let mut dxx = vec![0.0f32; w * h];
    let mut dxy = vec![0.0f32; w * h];
    let mut dyy = vec![0.0f32; w * h];
    for y in 0..h as isize {
        for x in 0..w as isize {
            let gx = (at(x + 1, y - 1) - at(x - 1, y - 1))
                + 2.0 * (at(x + 1, y) - at(x - 1, y))
                + (at(x + 1, y + 1) - at(x - 1, y + 1));
            let gy = (at(x - 1, y + 1) - at(x - 1, y - 1))
                + 2.0 * (at(x, y + 1) - at(x, y - 1))
                + (at(x + 1, y + 1) - at(x + 1, y - 1));
            let i = y as usize * w + x as usize;
            dxx[i] = gx * gx;
            dxy[i] = gx * gy;
            dyy[i] = gy * gy;
        }
    }
    // 3x3 box sums and min eigenvalue
    let mut score = vec![0.0f32; w * h];
    for y in 0..h as isize {
        for x in 0..w as isize {
            let (mut a, mut b, mut c) = (0.0f32, 0.0f32, 0.0f32);
            for j in -1..=1 {
                for i in -1..=1 {
                    let k = reflect101(y + j, h) * w + reflect101(x + i, w);
                    a += dxx[k];
                    b += dxy[k];
                    c += dyy[k];
                }
            }
            let (a, c) = (a * 0.5, c * 0.5);
            score[y as usize * w + x as usize] = (a + c) - ((a - c) * (a - c) + b * b).sqrt();
        }
    }
    let max = score.iter().copied().fold(0.0f32, f32::max);
    if max <= 0.0 {
        return Vec::new();
    }
    let thresh = params.quality_level * max;
    let mut cands: Vec<(f32, usize, usize)> = Vec::new();
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let v = score[y * w + x];
            if v <= thresh {
                continue;
            }
            let mut is_max = true;
            'n: for j in y - 1..=y + 1 {
                for i in x - 1..=x + 1 {
                    if score[j * w + i] > v {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                cands.push((v, x, y));
            }
        }
    }
    cands.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.2.cmp(&b.2)).then(a.1.cmp(&b.1)));
    let md = params.min_distance.max(0.0);
    let cell = md.max(1.0);
    let gw = (w as f32 / cell).ceil() as usize + 1;
    let gh = (h as f32 / cell).ceil() as usize + 1;
    let mut grid: Vec<Vec<(f32, f32)>> = vec![Vec::new(); gw * gh];
    let mut out = Vec::new();
    for (_, x, y) in cands {
        let (fx, fy) = (x as f32, y as f32);
        let (cx, cy) = ((fx / cell) as usize, (fy / cell) as usize);
        let mut good = true;
        'g: for gy in cy.saturating_sub(1)..=(cy + 1).min(gh - 1) {
            for gx in cx.saturating_sub(1)..=(cx + 1).min(gw - 1) {
                for &(ox, oy) in &grid[gy * gw + gx] {
                    if (ox - fx) * (ox - fx) + (oy - fy) * (oy - fy) < md * md {
                        good = false;
                        break 'g;
                    }
                }
            }
        }
        if good {
            grid[cy * gw + cx].push((fx, fy));
            out.push((fx, fy));
            if out.len() >= params.max_corners {
                break;
            }
        }
    }
    out
}

/// Keyframe-selection parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyframeParams {
    /// Corner detection.
    pub corners: CornerParams,
    /// Tracking.
    pub lk: LkParams,
    /// A frame is a keyframe when the mean displacement of the tracks exceeds this (pixels), 50.
    pub min_disparity: f32,
    /// Re-seed (and take a keyframe) when fewer tracks survive, 10.
    pub min_tracks: usize,
}

impl Default for KeyframeParams {
    fn default() -> Self {
        Self {
            corners: CornerParams::default(),
            lk: LkParams::default(),
            min_disparity: 50.0,
            min_tracks: 10,
        }
    }
}

/// Why a frame was (or was not) taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum KeyframeDecision {
    /// The first frame.
    First,
    /// Mean displacement above the threshold.
    Disparity(f32),
    /// Fewer than `min_tracks` tracks survived: corners re-seeded on this frame.
    Reseeded(usize),
    /// Not a keyframe (mean displacement given).
    Skip(f32),
}

impl KeyframeDecision {
    /// Whether the frame became a keyframe.
    pub fn is_keyframe(&self) -> bool {
        !matches!(self, KeyframeDecision::Skip(_))
    }
}

/// Streams frames and decides keyframes (VGGT-SLAM's disparity test).
#[derive(Debug, Clone)]
pub struct KeyframeSelector {
    params: KeyframeParams,
    keyframe: Option<Pyramid>,
    corners: Vec<(f32, f32)>,
    last_tracks: Vec<(f32, f32)>,
}

impl KeyframeSelector {
    /// A selector with the given parameters.
    pub fn new(params: KeyframeParams) -> Self {
        Self {
            params,
            keyframe: None,
            corners: Vec::new(),
            last_tracks: Vec::new(),
        }
    }

    fn seed(&mut self, pyr: Pyramid) {
        self.corners = good_features(pyr.image(), &self.params.corners);
        self.last_tracks = self.corners.clone();
        self.keyframe = Some(pyr);
    }

    /// Processes the next frame; on a keyframe the tracks restart from it.
    pub fn process(&mut self, frame: &GrayImage) -> Result<KeyframeDecision> {
        let pyr = Pyramid::new(frame, self.params.lk.max_level);
        let Some(kf) = &self.keyframe else {
            self.seed(pyr);
            return Ok(KeyframeDecision::First);
        };
        let tracks = track(
            kf,
            &pyr,
            &self.corners,
            Some(&self.last_tracks),
            &self.params.lk,
        )?;
        let good: Vec<usize> = (0..tracks.len()).filter(|&i| tracks[i].ok).collect();
        if good.len() < self.params.min_tracks {
            let n = good.len();
            self.seed(pyr);
            return Ok(KeyframeDecision::Reseeded(n));
        }
        let mean = good
            .iter()
            .map(|&i| {
                let (x0, y0) = self.corners[i];
                ((tracks[i].x - x0).powi(2) + (tracks[i].y - y0).powi(2)).sqrt()
            })
            .sum::<f32>()
            / good.len() as f32;
        if mean > self.params.min_disparity {
            self.seed(pyr);
            return Ok(KeyframeDecision::Disparity(mean));
        }
        self.corners = good.iter().map(|&i| self.corners[i]).collect();
        self.last_tracks = good.iter().map(|&i| (tracks[i].x, tracks[i].y)).collect();
        Ok(KeyframeDecision::Skip(mean))
    }

    /// Corners of the current keyframe that are still tracked.
    pub fn corners(&self) -> &[(f32, f32)] {
        &self.corners
    }
}

/// New keyframes per submap (VGGT-SLAM: 16).
pub const SUBMAP_KEYFRAMES: usize = 16;

/// Batches keyframes into submaps: each submap after the first starts with the last keyframe of the
/// previous one (the overlap frame), then `SUBMAP_KEYFRAMES` new ones (16 + 1 = 17 frames).
#[derive(Debug, Clone)]
pub struct SubmapBatcher<T> {
    size: usize,
    overlap: Option<T>,
    pending: Vec<T>,
}

impl<T: Clone> SubmapBatcher<T> {
    /// A batcher of `size` new keyframes per submap (16).
    pub fn new(size: usize) -> Result<Self> {
        if size == 0 {
            return Err(GfmError::InvalidInput(
                "submap size must be positive".into(),
            ));
        }
        Ok(Self {
            size,
            overlap: None,
            pending: Vec::new(),
        })
    }

    /// Adds a keyframe; returns a full submap (overlap frame first) when one is complete.
    pub fn push(&mut self, keyframe: T) -> Option<Vec<T>> {
        self.pending.push(keyframe);
        if self.pending.len() < self.size {
            return None;
        }
        Some(self.emit())
    }

    fn emit(&mut self) -> Vec<T> {
        let mut batch = Vec::with_capacity(self.pending.len() + 1);
        if let Some(o) = self.overlap.take() {
            batch.push(o);
        }
        batch.append(&mut self.pending);
        self.overlap = batch.last().cloned();
        batch
    }

    /// Emits the remaining keyframes (with the overlap frame) at the end of a sequence.
    pub fn flush(&mut self) -> Option<Vec<T>> {
        if self.pending.is_empty() {
            None
        } else {
            Some(self.emit())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob_image(w: usize, h: usize, dx: f32, dy: f32) -> GrayImage {
        // 60 Gaussian blobs at pseudo-random places (a non-periodic texture)
        let mut state = 12345u64;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as f32 / (1u64 << 31) as f32
        };
        let blobs: Vec<(f32, f32, f32, f32)> = (0..60)
            .map(|_| {
                (
                    rnd() * 1.2 - 0.1,
                    rnd() * 1.2 - 0.1,
                    4.0 + 10.0 * rnd(),
                    200.0 * rnd() - 100.0,
                )
            })
            .collect();
        let mut data = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f32 - dx, y as f32 - dy);
                let mut v = 128.0;
                for &(bx, by, r, a) in &blobs {
                    let d2 = (fx - bx * w as f32).powi(2) + (fy - by * h as f32).powi(2);
                    v += a * (-d2 / (2.0 * r * r)).exp();
                }
                data[y * w + x] = v;
            }
        }
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn tracks_a_known_shift() {
        let a = blob_image(160, 120, 0.0, 0.0);
        let b = blob_image(160, 120, 3.3, -2.1);
        let corners = good_features(&a, &CornerParams::default());
        assert!(corners.len() > 20);
        let p = LkParams::default();
        let t = track(
            &Pyramid::new(&a, 3),
            &Pyramid::new(&b, 3),
            &corners,
            None,
            &p,
        )
        .unwrap();
        let mut errs: Vec<f32> = corners
            .iter()
            .zip(&t)
            .filter(|(c, t)| t.ok && c.0 > 15.0 && c.0 < 145.0 && c.1 > 15.0 && c.1 < 105.0)
            .map(|(c, t)| ((t.x - c.0 - 3.3).powi(2) + (t.y - c.1 + 2.1).powi(2)).sqrt())
            .collect();
        errs.sort_by(f32::total_cmp);
        assert!(
            errs[errs.len() / 2] < 0.05,
            "median error {}",
            errs[errs.len() / 2]
        );
    }

    #[test]
    fn portable_kernels_agree_with_the_dispatched_ones() {
        // the dispatched kernels are AVX2 + FMA on most x86-64 CPUs; the portable ones are what
        // aarch64 (and x86-64 without AVX2) runs
        let a = blob_image(200, 150, 0.0, 0.0);
        let b = blob_image(200, 150, 4.6, 2.3);
        let corners = good_features(&a, &CornerParams::default());
        assert!(corners.len() > 30);
        let (pa, pb) = (Pyramid::new(&a, 3), Pyramid::new(&b, 3));
        for window in [5, 21, 31, 33] {
            let p = LkParams {
                window,
                ..LkParams::default()
            };
            let fast = track(&pa, &pb, &corners, None, &p).unwrap();
            let port = track_with(&pa, &pb, &corners, None, &p, true).unwrap();
            let same_status = fast.iter().zip(&port).filter(|(f, q)| f.ok == q.ok).count();
            assert!(
                same_status as f32 >= 0.97 * corners.len() as f32,
                "window {window}: status agreement {same_status}/{}",
                corners.len()
            );
            let mut d: Vec<f32> = fast
                .iter()
                .zip(&port)
                .filter(|(f, q)| f.ok && q.ok)
                .map(|(f, q)| ((f.x - q.x).powi(2) + (f.y - q.y).powi(2)).sqrt())
                .collect();
            d.sort_by(f32::total_cmp);
            eprintln!(
                "window {window}: status {same_status}/{}, |diff| median {:.2e} p90 {:.2e} max {:.2e} px",
                corners.len(),
                d[d.len() / 2],
                d[d.len() * 9 / 10],
                d[d.len() - 1]
            );
            assert!(d.len() > 20, "window {window}");
            assert!(
                d[d.len() / 2] < 1e-4,
                "window {window}: median {}",
                d[d.len() / 2]
            );
            assert!(
                d[d.len() * 9 / 10] < 1e-3,
                "window {window}: p90 {}",
                d[d.len() * 9 / 10]
            );
        }
    }

    #[test]
    fn min_distance_and_count() {
        let a = blob_image(200, 150, 0.0, 0.0);
        let c = good_features(
            &a,
            &CornerParams {
                max_corners: 50,
                quality_level: 0.01,
                min_distance: 8.0,
            },
        );
        assert!(c.len() <= 50);
        for i in 0..c.len() {
            for j in 0..i {
                let d2 = (c[i].0 - c[j].0).powi(2) + (c[i].1 - c[j].1).powi(2);
                assert!(d2 >= 64.0);
            }
        }
    }

    #[test]
    fn batcher_overlaps() {
        let mut b = SubmapBatcher::new(16).unwrap();
        let mut subs = Vec::new();
        for i in 0..40 {
            if let Some(s) = b.push(i) {
                subs.push(s);
            }
        }
        subs.extend(b.flush());
        assert_eq!(subs[0], (0..16).collect::<Vec<_>>());
        assert_eq!(subs[1].len(), 17);
        assert_eq!(subs[1][0], 15);
        assert_eq!(subs[2], vec![31, 32, 33, 34, 35, 36, 37, 38, 39]);
    }

    #[test]
    fn selector_takes_keyframes_on_motion() {
        let mut s = KeyframeSelector::new(KeyframeParams {
            min_disparity: 5.0,
            ..KeyframeParams::default()
        });
        assert_eq!(
            s.process(&blob_image(160, 120, 0.0, 0.0)).unwrap(),
            KeyframeDecision::First
        );
        assert!(
            !s.process(&blob_image(160, 120, 2.0, 0.0))
                .unwrap()
                .is_keyframe()
        );
        let d = s.process(&blob_image(160, 120, 4.0, 0.0)).unwrap();
        assert!(!d.is_keyframe(), "{d:?}");
        let d = s.process(&blob_image(160, 120, 6.5, 0.0)).unwrap();
        assert!(d.is_keyframe(), "{d:?}");
    }
}
