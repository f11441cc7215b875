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
//! `q <- q - G^-1 b` until `|dq| < 0.01` or 30 iterations; the guess doubles to the next finer level.
//! A track is lost when `lambda_min(G) / (1024 |W|) < 1e-4` (OpenCV's scaling) or it leaves the image.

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
    /// OpenCV's `minEigThreshold`, 1e-4.
    pub min_eigen_threshold: f32,
}

impl Default for LkParams {
    fn default() -> Self {
        Self {
            window: 21,
            max_level: 3,
            max_iterations: 30,
            epsilon: 0.01,
            min_eigen_threshold: 1e-4,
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
    let (w, h) = (img.width, img.height);
    let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
    const K: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];
    // horizontal at every input row, subsampled columns
    let mut tmp = vec![0.0f32; nw * h];
    for y in 0..h {
        let row = &img.data[y * w..(y + 1) * w];
        for x in 0..nw {
            let cx = 2 * x as isize;
            let mut s = 0.0;
            for (k, kv) in K.iter().enumerate() {
                s += kv * row[reflect101(cx + k as isize - 2, w)];
            }
            tmp[y * nw + x] = s;
        }
    }
    let mut out = vec![0.0f32; nw * nh];
    for y in 0..nh {
        let cy = 2 * y as isize;
        for (k, kv) in K.iter().enumerate() {
            let r = reflect101(cy + k as isize - 2, h);
            let src = &tmp[r * nw..(r + 1) * nw];
            let dst = &mut out[y * nw..(y + 1) * nw];
            for (d, s) in dst.iter_mut().zip(src) {
                *d += kv * s;
            }
        }
    }
    GrayImage {
        width: nw,
        height: nh,
        data: out,
    }
}

/// Border (pixels) added around every pyramid level (reflect-101) so that LK windows up to 31 px
/// never leave the stored arrays.
const BORDER: usize = 32;

/// One pyramid level with Scharr gradients, stored with a reflect-101 border of [`BORDER`] pixels.
#[derive(Debug, Clone)]
struct Level {
    img: GrayImage,
    /// Padded width / height.
    pw: usize,
    ph: usize,
    data: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
}

fn pad(v: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (pw, ph) = (w + 2 * BORDER, h + 2 * BORDER);
    let mut out = vec![0.0f32; pw * ph];
    for y in 0..ph {
        let sy = reflect101(y as isize - BORDER as isize, h);
        for x in 0..pw {
            out[y * pw + x] = v[sy * w + reflect101(x as isize - BORDER as isize, w)];
        }
    }
    out
}

fn scharr(img: &GrayImage) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (img.width, img.height);
    let mut gx = vec![0.0f32; w * h];
    let mut gy = vec![0.0f32; w * h];
    let at = |x: isize, y: isize| img.data[reflect101(y, h) * w + reflect101(x, w)];
    for y in 0..h as isize {
        for x in 0..w as isize {
            let dx = 3.0 * (at(x + 1, y - 1) - at(x - 1, y - 1))
                + 10.0 * (at(x + 1, y) - at(x - 1, y))
                + 3.0 * (at(x + 1, y + 1) - at(x - 1, y + 1));
            let dy = 3.0 * (at(x - 1, y + 1) - at(x - 1, y - 1))
                + 10.0 * (at(x, y + 1) - at(x, y - 1))
                + 3.0 * (at(x + 1, y + 1) - at(x + 1, y - 1));
            gx[(y as usize) * w + x as usize] = dx / 32.0;
            gy[(y as usize) * w + x as usize] = dy / 32.0;
        }
    }
    (gx, gy)
}

/// A Gaussian pyramid, optionally with gradients (needed for the image tracked *from*).
#[derive(Debug, Clone)]
pub struct Pyramid {
    levels: Vec<Level>,
}

impl Pyramid {
    /// Builds `max_level + 1` levels (with gradients: the pyramid can be a tracking source).
    pub fn new(img: &GrayImage, max_level: usize) -> Self {
        let mut imgs = vec![img.clone()];
        for _ in 0..max_level {
            let Some(last) = imgs.last() else { break };
            if last.width < 2 || last.height < 2 {
                break;
            }
            let next = pyr_down(last);
            imgs.push(next);
        }
        let levels = imgs
            .into_par_iter()
            .map(|img| {
                let (gx, gy) = scharr(&img);
                let (w, h) = (img.width, img.height);
                Level {
                    pw: w + 2 * BORDER,
                    ph: h + 2 * BORDER,
                    data: pad(&img.data, w, h),
                    gx: pad(&gx, w, h),
                    gy: pad(&gy, w, h),
                    img,
                }
            })
            .collect();
        Self { levels }
    }

    /// The full-resolution image.
    pub fn image(&self) -> &GrayImage {
        &self.levels[0].img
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

/// Samples `img` bilinearly at `(x, y)` (integer-centre convention) with reflect-101 outside.
#[inline]
fn sample(data: &[f32], w: usize, h: usize, x: f32, y: f32) -> f32 {
    let x0 = x.floor();
    let y0 = y.floor();
    let ax = x - x0;
    let ay = y - y0;
    let (x0, y0) = (x0 as isize, y0 as isize);
    let xa = reflect101(x0, w);
    let xb = reflect101(x0 + 1, w);
    let ya = reflect101(y0, h);
    let yb = reflect101(y0 + 1, h);
    let r0 = ya * w;
    let r1 = yb * w;
    (data[r0 + xa] * (1.0 - ax) + data[r0 + xb] * ax) * (1.0 - ay)
        + (data[r1 + xa] * (1.0 - ax) + data[r1 + xb] * ax) * ay
}

/// Fills `out` (window^2) with the bilinear window of `data` whose top-left sample is at `(x, y)`.
#[inline]
fn window_samples(data: &[f32], w: usize, h: usize, x: f32, y: f32, win: usize, out: &mut [f32]) {
    let x0f = x.floor();
    let y0f = y.floor();
    let ax = x - x0f;
    let ay = y - y0f;
    let (x0, y0) = (x0f as isize, y0f as isize);
    let w00 = (1.0 - ax) * (1.0 - ay);
    let w01 = ax * (1.0 - ay);
    let w10 = (1.0 - ax) * ay;
    let w11 = ax * ay;
    let inside = x0 >= 0 && y0 >= 0 && (x0 as usize + win) < w && (y0 as usize + win) < h;
    if inside {
        let (x0, y0) = (x0 as usize, y0 as usize);
        for j in 0..win {
            let r0 = &data[(y0 + j) * w + x0..(y0 + j) * w + x0 + win + 1];
            let r1 = &data[(y0 + j + 1) * w + x0..(y0 + j + 1) * w + x0 + win + 1];
            let o = &mut out[j * win..(j + 1) * win];
            for i in 0..win {
                o[i] = w00 * r0[i] + w01 * r0[i + 1] + w10 * r1[i] + w11 * r1[i + 1];
            }
        }
    } else {
        for j in 0..win {
            for i in 0..win {
                out[j * win + i] = sample(data, w, h, x + i as f32, y + j as f32);
            }
        }
    }
}

/// `b = sum_k (J_k - I_k) [gx_k, gy_k]` with 8 independent accumulators (vectorizable).
#[inline]
fn mismatch(j: &[f32], i: &[f32], gx: &[f32], gy: &[f32]) -> (f32, f32) {
    const L: usize = 8;
    let mut a1 = [0.0f32; L];
    let mut a2 = [0.0f32; L];
    let n = j.len() / L * L;
    for ((jc, ic), (xc, yc)) in j[..n]
        .chunks_exact(L)
        .zip(i[..n].chunks_exact(L))
        .zip(gx[..n].chunks_exact(L).zip(gy[..n].chunks_exact(L)))
    {
        for l in 0..L {
            let d = jc[l] - ic[l];
            a1[l] += d * xc[l];
            a2[l] += d * yc[l];
        }
    }
    let (mut b1, mut b2) = (a1.iter().sum::<f32>(), a2.iter().sum::<f32>());
    for k in n..j.len() {
        let d = j[k] - i[k];
        b1 += d * gx[k];
        b2 += d * gy[k];
    }
    (b1, b2)
}

/// Tracks `points` (integer-centre pixel coordinates) from `prev` to `next` with pyramidal LK.
/// `guesses` optionally gives initial positions in `next` (same length as `points`).
pub fn track(
    prev: &Pyramid,
    next: &Pyramid,
    points: &[(f32, f32)],
    guesses: Option<&[(f32, f32)]>,
    params: &LkParams,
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
    let win = params.window;
    let half = ((win - 1) / 2) as f32;
    let area = (win * win) as f32;
    let eps2 = params.epsilon * params.epsilon;
    Ok(points
        .par_iter()
        .enumerate()
        .map_init(
            || {
                (
                    vec![0.0f32; win * win],
                    vec![0.0f32; win * win],
                    vec![0.0f32; win * win],
                    vec![0.0f32; win * win],
                )
            },
            |(iwin, gxw, gyw, jwin), (idx, &(px, py))| {
                let top = levels - 1;
                let scale = (1u32 << top) as f32;
                let (mut qx, mut qy) = match guesses {
                    Some(g) => (g[idx].0 / scale, g[idx].1 / scale),
                    None => (px / scale, py / scale),
                };
                let mut ok = true;
                for l in (0..levels).rev() {
                    let s = (1u32 << l) as f32;
                    let lp = &prev.levels[l];
                    let ln = &next.levels[l];
                    let (w, h) = (lp.img.width, lp.img.height);
                    let (ix, iy) = (px / s - half, py / s - half);
                    if ix < -(win as f32) || iy < -(win as f32) || ix >= w as f32 || iy >= h as f32
                    {
                        if l == 0 {
                            ok = false;
                        }
                        if l > 0 {
                            qx *= 2.0;
                            qy *= 2.0;
                        }
                        continue;
                    }
                    let b = BORDER as f32;
                    window_samples(&lp.data, lp.pw, lp.ph, ix + b, iy + b, win, iwin);
                    window_samples(&lp.gx, lp.pw, lp.ph, ix + b, iy + b, win, gxw);
                    window_samples(&lp.gy, lp.pw, lp.ph, ix + b, iy + b, win, gyw);
                    let (mut a11, mut a12, mut a22) = (0.0f32, 0.0f32, 0.0f32);
                    for k in 0..win * win {
                        a11 += gxw[k] * gxw[k];
                        a12 += gxw[k] * gyw[k];
                        a22 += gyw[k] * gyw[k];
                    }
                    let det = a11 * a22 - a12 * a12;
                    let min_eig = (a22 + a11
                        - ((a11 - a22) * (a11 - a22) + 4.0 * a12 * a12).sqrt())
                        / (2.0 * area * 1024.0);
                    if min_eig < params.min_eigen_threshold || det < f32::EPSILON {
                        if l == 0 {
                            ok = false;
                        }
                        if l > 0 {
                            qx *= 2.0;
                            qy *= 2.0;
                        }
                        continue;
                    }
                    let inv = 1.0 / det;
                    let mut prev_delta = (0.0f32, 0.0f32);
                    for it in 0..params.max_iterations {
                        let (jx, jy) = (qx - half, qy - half);
                        if jx < -(win as f32)
                            || jy < -(win as f32)
                            || jx >= w as f32
                            || jy >= h as f32
                        {
                            if l == 0 {
                                ok = false;
                            }
                            break;
                        }
                        window_samples(
                            &ln.data,
                            ln.pw,
                            ln.ph,
                            jx + BORDER as f32,
                            jy + BORDER as f32,
                            win,
                            jwin,
                        );
                        let (b1, b2) = mismatch(jwin, iwin, gxw, gyw);
                        let dx = (a12 * b2 - a22 * b1) * inv;
                        let dy = (a12 * b1 - a11 * b2) * inv;
                        qx += dx;
                        qy += dy;
                        if dx * dx + dy * dy <= eps2 {
                            break;
                        }
                        if it > 0
                            && (dx + prev_delta.0).abs() < 0.01
                            && (dy + prev_delta.1).abs() < 0.01
                        {
                            qx -= dx * 0.5;
                            qy -= dy * 0.5;
                            break;
                        }
                        prev_delta = (dx, dy);
                    }
                    if l > 0 {
                        qx *= 2.0;
                        qy *= 2.0;
                    }
                }
                let (w0, h0) = (pw as f32, ph as f32);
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
            },
        )
        .collect())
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
