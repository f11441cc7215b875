//! Mask -> 3-D points: back-projection with depth, intrinsics and confidence, the projective
//! world transform, and outlier removal (statistical and small-cluster).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use nalgebra::{Matrix4, Point3, Vector4};
use serde::{Deserialize, Serialize};

use crate::error::{MemoryError, Result};
use crate::image::{FloatImage, Intrinsics, Mask};

/// Parameters of [`backproject_mask`] and the filters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CloudParams {
    /// Erode the mask by a `(2r+1)^2` square before back-projection (mask edges straddle depth
    /// discontinuities: "flying pixels"). Default 0: erosion takes `2r` pixels off every extent
    /// of the box, whether or not the edge lies on a discontinuity (on the sim's apartment with
    /// ground-truth depth, 2 px left the 9 px washers of the heart at 0.44 to 0.75 of their width,
    /// IoU 0.18); the depth-edge test ([`Self::depth_edge_tolerance`]) removes the pixels that
    /// erosion was for. A small mask is eroded less (see [`Self::erode_min_keep`]).
    pub erode_radius: u32,
    /// The erosion radius actually used is the largest `r <= erode_radius` whose eroded mask
    /// keeps at least this fraction of the mask's usable pixels and at least [`Self::min_points`]
    /// of them (`r = 0` when none does). A 2 px erosion takes a 7 px wide knob or washer (30 to
    /// 50 pixels, what a 5 cm part covers at 2 m) down to 9 pixels or none, so without this rule
    /// small parts were never mapped; on large masks the rule changes nothing (default 0.25).
    pub erode_min_keep: f64,
    /// Pixels are sampled on a regular stride so that at most this many are back-projected
    /// (a box needs a few thousand points, not 100k). Default 3000.
    pub max_points: usize,
    /// Statistical outlier removal: neighbours per point (open3d's `nb_neighbors`; default 10).
    pub sor_neighbours: usize,
    /// Statistical outlier removal: keep points whose mean neighbour distance is at most
    /// `mean + std_ratio * std` (open3d's `std_ratio`; default 2.0).
    pub sor_std_ratio: f64,
    /// Statistical outlier removal never drops a point whose mean neighbour distance is at most
    /// this multiple of the sample spacing (on clean, regular samples the spread of mean distances
    /// is tiny and plain SOR would shave the cloud's border; default 3).
    pub sor_keep_factor: f64,
    /// Small-cluster removal: voxel side as a multiple of the median sample spacing (default 3).
    pub cluster_voxel_factor: f64,
    /// Small-cluster removal: drop clusters smaller than this fraction of the largest (default 0.1).
    pub min_cluster_fraction: f64,
    /// A detection needs at least this many points after filtering (default 10).
    pub min_points: usize,
    /// Depth-edge test: a sampled mask pixel with depth `d` is dropped when
    /// `|d - m| > tolerance * m`, `m` the median depth of the usable mask pixels in the
    /// `(2w+1)^2` window around it ([`Self::depth_edge_window`]). Pixels mixing foreground and
    /// background depth (flying pixels) and mask pixels that bleed onto a background fail it;
    /// edge pixels of the object itself pass, so the box keeps the mask's extent (default 0.05,
    /// five times the relative depth noise of the sim's GFM; 0 disables).
    pub depth_edge_tolerance: f64,
    /// Half-width `w` of the depth-edge window in pixels (default 2).
    pub depth_edge_window: u32,
    /// A pixel that passes the depth-edge test is back-projected at the depth of a plane fitted
    /// to its window: `1/d = a + b du + c dv` (exact for a planar surface) by least squares over
    /// the window's usable pixels that pass the same test against the window median, evaluated at
    /// the centre (`du = dv = 0`); it needs at least 6 pixels and a well-conditioned fit, else
    /// the pixel's own depth. Per-pixel depth noise (the sim's GFM: 1 % of depth, 2 cm at 2 m)
    /// spreads the points of a flat part along the ray: with ground-truth poses and the GFM's
    /// noise (example `gt_world --noisy`, seed 0) the 1 cm washers got boxes 7 to 14 cm deep and
    /// the fit brings IoU 0.298 -> 0.365. Default false: in `foundit demo` (seed 0, pose error
    /// ATE 6.5 cm) the thinner boxes lose Clio's centroid containment, strict recall 0.468 ->
    /// 0.357 and IoU 0.220 -> 0.213. Re-measured with the shape prior of `foundit` (ATE 2 to
    /// 3 cm), seeds 0 / 1 / 2, off -> on: IoU 0.256 -> 0.285, 0.247 -> 0.277, 0.260 -> 0.312;
    /// strict recall 0.587 -> 0.563, 0.504 -> 0.513, 0.565 -> 0.548; weak recall 0.833 -> 0.778,
    /// 0.521 -> 0.530, 0.800 -> 0.722. Still off: the boxes fit better, and a few more centroids
    /// fall outside them. Again with `foundit`'s within-submap pose refinement (ATE 1.6 to
    /// 1.9 cm), seeds 0 / 1 / 2, off -> on: IoU 0.261 -> 0.312, 0.252 -> 0.283, 0.276 -> 0.329;
    /// strict recall 0.825 -> 0.778, 0.513 -> 0.513, 0.730 -> 0.687: the same trade. With a 9 x 9
    /// window ([`Self::depth_edge_window`] 4) and `foundit`'s deeper walk (0.7 of the best, 40
    /// empty calls): ground-truth poses and noisy depth (`gt_world --noisy`, seed 0) IoU 0.332 ->
    /// 0.442, strict recall 0.929 -> 0.913; `foundit demo` seed 0 IoU 0.260 -> 0.334, strict
    /// recall 0.865 -> 0.825. Once the map's local shape held (split between-factor noise in
    /// `foundit`, lateral error of small objects 1.1 to 1.7 cm), the trade turned: `foundit`
    /// turns it on with the 9 x 9 window and a 3 cm box floor (its `Config` docs give the
    /// measurements; IoU and strict recall rise on all three demo seeds).
    pub plane_depth: bool,
}

impl CloudParams {
    /// Checks the filters' settings: `erode_min_keep` and `min_cluster_fraction` in `[0, 1]`,
    /// `sor_std_ratio`, `sor_keep_factor` and `cluster_voxel_factor` finite and `> 0`,
    /// `depth_edge_tolerance` finite and `>= 0`.
    ///
    /// # Errors
    /// [`MemoryError::Invalid`] naming the first setting out of range.
    pub fn validate(&self) -> Result<()> {
        use crate::error::{NON_NEGATIVE, POSITIVE, UNIT};
        #[rustfmt::skip]
        let checks = [
            ("erode_min_keep", self.erode_min_keep, UNIT),
            ("sor_std_ratio", self.sor_std_ratio, POSITIVE),
            ("sor_keep_factor", self.sor_keep_factor, POSITIVE),
            ("cluster_voxel_factor", self.cluster_voxel_factor, POSITIVE),
            ("min_cluster_fraction", self.min_cluster_fraction, UNIT),
            ("depth_edge_tolerance", self.depth_edge_tolerance, NON_NEGATIVE),
        ];
        crate::error::check_ranges("cloud params", &checks)
    }
}

impl Default for CloudParams {
    fn default() -> Self {
        Self {
            erode_radius: 0,
            erode_min_keep: 0.25,
            max_points: 3000,
            sor_neighbours: 10,
            sor_std_ratio: 2.0,
            sor_keep_factor: 5.0,
            cluster_voxel_factor: 5.0,
            min_cluster_fraction: 0.1,
            min_points: 10,
            depth_edge_tolerance: 0.05,
            depth_edge_window: 2,
            plane_depth: false,
        }
    }
}

/// A back-projected detection: camera-frame and world-frame points (same order).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MaskCloud {
    /// Points in the keyframe's camera frame.
    pub camera: Vec<Point3<f64>>,
    /// The same points in the world frame.
    pub world: Vec<Point3<f64>>,
}

/// `dehomogenize(m * [p; 1])`, `None` when the result is not finite (w ~ 0 under SL(4)).
#[inline]
pub fn transform_point(m: &Matrix4<f64>, p: &Point3<f64>) -> Option<Point3<f64>> {
    let h = m * Vector4::new(p.x, p.y, p.z, 1.0);
    let q = Point3::new(h.x / h.w, h.y / h.w, h.z / h.w);
    (q.x.is_finite() && q.y.is_finite() && q.z.is_finite() && h.w.abs() > 1e-12).then_some(q)
}

/// First and last set entries of a mask row. Rows are scanned 16 pixels at a time with a
/// non-short-circuiting OR (which compiles to vector code); most rows of a mask are empty.
fn set_span(row: &[bool]) -> Option<(usize, usize)> {
    const L: usize = 16;
    let any = |c: &[bool]| c.iter().fold(false, |a, &x| a | x);
    let mut first = None;
    for (k, c) in row.chunks(L).enumerate() {
        if any(c) {
            first = c.iter().position(|&x| x).map(|i| k * L + i);
            break;
        }
    }
    let first = first?;
    let mut last = first;
    for (k, c) in row.rchunks(L).enumerate() {
        if any(c) {
            let end = row.len() - k * L;
            last = c
                .iter()
                .rposition(|&x| x)
                .map_or(first, |i| end - c.len() + i);
            break;
        }
    }
    Some((first, last))
}

/// Back-projects the pixels of `mask` (eroded) with valid depth and confidence `>= threshold`,
/// maps them to the world by `world_from_camera` (projectively), drops non-finite points and
/// outliers (statistical, over each sample's image neighbours, then small clusters). Pixel `(u, v)` at depth `d` becomes `X = ((u + o - cx) d / fx, (v + o - cy) d / fy, d)`
/// with `o` the pixel-centre offset of `intrinsics`.
pub fn backproject_mask(
    mask: &Mask,
    depth: &FloatImage,
    confidence: Option<&FloatImage>,
    threshold: f32,
    intrinsics: &Intrinsics,
    world_from_camera: &Matrix4<f64>,
    params: &CloudParams,
) -> Result<MaskCloud> {
    let (w, h) = (intrinsics.width, intrinsics.height);
    let n = intrinsics.pixel_count();
    for (what, len, dims) in [
        ("mask pixels", mask.data.len(), (mask.width, mask.height)),
        (
            "depth pixels",
            depth.data.len(),
            (depth.width, depth.height),
        ),
    ] {
        if len != n || dims != (w, h) {
            return Err(MemoryError::SizeMismatch {
                what,
                expected: n,
                actual: len,
            });
        }
    }
    if let Some(c) = confidence
        && (c.data.len() != n || (c.width, c.height) != (w, h))
    {
        return Err(MemoryError::SizeMismatch {
            what: "confidence pixels",
            expected: n,
            actual: c.data.len(),
        });
    }
    // work inside the mask's bounding box (pixels outside it are unset, so cropping does not
    // change the erosion)
    let (wu, hu) = (w as usize, h as usize);
    let (mut u0, mut u1, mut v0, mut v1) = (wu, 0usize, hu, 0usize);
    for v in 0..hu {
        if let Some((a, b)) = set_span(&mask.data[v * wu..(v + 1) * wu]) {
            u0 = u0.min(a);
            u1 = u1.max(b + 1);
            v0 = v0.min(v);
            v1 = v1.max(v + 1);
        }
    }
    if u0 >= u1 {
        return Ok(MaskCloud::default());
    }
    let (cw, ch) = (u1 - u0, v1 - v0);
    let mut crop = Vec::with_capacity(cw * ch);
    for v in v0..v1 {
        crop.extend_from_slice(&mask.data[v * wu + u0..v * wu + u1]);
    }
    // erosion clears pixels whose window leaves the crop: outside it the mask is unset, and at
    // the image border the crop border is the image border, so this equals eroding the full mask
    let base = Mask {
        width: cw as u32,
        height: ch as u32,
        data: crop,
    };
    // usable = in the (eroded) mask, valid depth, confident
    let usable_in = |m: &Mask, cu: usize, cv: usize| {
        let i = (cv + v0) * wu + cu + u0;
        m.data[cv * cw + cu] && {
            let d = depth.data[i];
            d.is_finite() && d > 0.0 && confidence.is_none_or(|c| c.data[i] >= threshold)
        }
    };
    // the usable pixels of crop row `cv` of `m` as 0 or the depth's bits: `usable_in` on row
    // slices, branch-free (which vectorizes)
    let usable_row =
        |m: &Mask, cv: usize, out: &mut Vec<u32>| {
            let at = (cv + v0) * wu + u0;
            let (mrow, drow) = (&m.data[cv * cw..(cv + 1) * cw], &depth.data[at..at + cw]);
            let bits = |ok: bool, d: f32| if ok { d.to_bits() } else { 0 };
            match confidence {
                Some(c) => out.extend(mrow.iter().zip(drow).zip(&c.data[at..at + cw]).map(
                    |((&m, &d), &c)| bits(m & d.is_finite() & (d > 0.0) & (c >= threshold), d),
                )),
                None => out.extend(
                    mrow.iter()
                        .zip(drow)
                        .map(|(&m, &d)| bits(m & d.is_finite() & (d > 0.0), d)),
                ),
            }
        };
    let count_in = |m: &Mask| {
        let mut row = Vec::with_capacity(cw);
        (0..ch)
            .map(|cv| {
                row.clear();
                usable_row(m, cv, &mut row);
                row.iter().filter(|&&b| b != 0).count()
            })
            .sum::<usize>()
    };
    let win = params.depth_edge_window as usize;
    let tol = params.depth_edge_tolerance;
    let edge_on = (tol > 0.0 || params.plane_depth) && win > 0;
    // depth of the usable pixels of the uneroded mask as f32 bit patterns, 0 elsewhere, for the
    // window tests: usable depths are positive and finite, and those order as their bits do
    // (also as `i32`, their sign bit being clear), so the window's range, counts and median are
    // integer operations (which vectorize; f32 min / max with their NaN rule do not)
    let mut full = 0usize;
    let ud: Vec<u32> = if edge_on {
        let mut ud = Vec::with_capacity(cw * ch);
        for cv in 0..ch {
            let before = ud.len();
            usable_row(&base, cv, &mut ud);
            full += ud[before..].iter().filter(|&&b| b != 0).count();
        }
        ud
    } else {
        full = count_in(&base);
        Vec::new()
    };
    if full == 0 {
        return Ok(MaskCloud::default());
    }
    // the largest radius that leaves enough of the mask (CloudParams::erode_min_keep)
    let mut chosen: Option<(Mask, usize)> = None;
    for r in (1..=params.erode_radius).rev() {
        let e = base.eroded(r);
        let n = count_in(&e);
        if n >= params.min_points.max(1) && n as f64 >= params.erode_min_keep * full as f64 {
            chosen = Some((e, n));
            break;
        }
    }
    let (cropped, count) = match &chosen {
        Some((m, n)) => (m, *n),
        None => (&base, full),
    };
    let usable = |cu: usize, cv: usize| usable_in(cropped, cu, cv);
    let stride = ((count as f64 / params.max_points.max(1) as f64)
        .sqrt()
        .ceil() as usize)
        .max(1);
    let mut camera = Vec::with_capacity(count.min(params.max_points * 2));
    let mut world = Vec::with_capacity(camera.capacity());
    // grid position of each sample (for the spacing estimate)
    let gw = cw.div_ceil(stride);
    let mut slot = vec![u32::MAX; gw * ch.div_ceil(stride)];
    // the plane fit's sums by row prefix: entry `v * (cw + 1) + u` holds, over the usable pixels
    // `x < u` of crop row `v`, [count, sum x, sum x^2, sum z, sum x z] with `z = 1/d`; a window
    // row's sums are then two lookups (computed once per crop, not once per window)
    let pre: Vec<[f64; 5]> = if edge_on && params.plane_depth {
        let mut pre = Vec::with_capacity(ch * (cw + 1));
        for row in ud.chunks_exact(cw) {
            let mut acc = [0.0f64; 5];
            pre.push(acc);
            for (cu, &b) in row.iter().enumerate() {
                if b != 0 {
                    let (x, z) = (cu as f64, 1.0 / f64::from(f32::from_bits(b)));
                    acc[0] += 1.0;
                    acc[1] += x;
                    acc[2] += x * x;
                    acc[3] += z;
                    acc[4] += x * z;
                }
                pre.push(acc);
            }
        }
        pre
    } else {
        Vec::new()
    };
    // the window's usable depths (bits) for the median: integer selection is faster than a
    // float comparator
    let mut wd: Vec<u32> = Vec::with_capacity((2 * win + 1) * (2 * win + 1));
    for cv in (0..ch).step_by(stride) {
        for cu in (0..cw).step_by(stride) {
            if !usable(cu, cv) {
                continue;
            }
            let mut d = depth.data[(cv + v0) * wu + cu + u0];
            if edge_on {
                // first pass: the range and count of the window's depths (on their bits; the
                // centre is usable, so `lo_b + 1` is one of them)
                let (wv0, wv1) = (cv.saturating_sub(win), (cv + win + 1).min(ch));
                let (wu0, wu1) = (cu.saturating_sub(win), (cu + win + 1).min(cw));
                let rows = || (wv0..wv1).map(|wv| &ud[wv * cw + wu0..wv * cw + wu1]);
                // (as i32: `(b - 1) & i32::MAX` sends 0 above every depth for the min, and
                // signed min / max exist on every x86-64 vector unit, unsigned ones not)
                let (mut lo_b, mut hi_b, mut cnt) = (i32::MAX, 0i32, 0u32);
                for row in rows() {
                    for &b in row {
                        let b = b as i32;
                        lo_b = lo_b.min(b.wrapping_sub(1) & i32::MAX);
                        hi_b = hi_b.max(b);
                        cnt += u32::from(b != 0);
                    }
                }
                let cnt = cnt as usize;
                let (lo, hi) = (f32::from_bits(lo_b as u32 + 1), f32::from_bits(hi_b as u32));
                // median depth `m` of the usable mask pixels around it. A window whose depths
                // all pass the test needs no median: that holds when they lie within tol of
                // their minimum, or (1 % depth noise over 9 x 9 pixels spans about tol) exactly
                // when `hi / (1 + tol) <= m <= lo / (1 - tol)`, which two counts decide: the
                // median (sorted index `cnt / 2`) is >= a iff at most `cnt / 2` depths lie below
                // a, and <= b iff fewer than `cnt - cnt / 2` lie above b. Every pixel then enters
                // the plane fit.
                let smooth = tol <= 0.0
                    || f64::from(hi - lo) <= tol * f64::from(lo)
                    || (tol < 1.0 && {
                        let a = f64::from(hi) / (1.0 + tol);
                        let b = f64::from(lo) / (1.0 - tol);
                        a <= b && {
                            let (mut below, mut above) = (0usize, 0usize);
                            for row in rows() {
                                for &x in row {
                                    let (ok, x) = (x != 0, f64::from(f32::from_bits(x)));
                                    below += usize::from(ok && x < a);
                                    above += usize::from(ok && x > b);
                                }
                            }
                            below <= cnt / 2 && above < cnt - cnt / 2
                        }
                    });
                if !smooth {
                    wd.clear();
                    for row in rows() {
                        wd.extend(row.iter().filter(|&&x| x != 0));
                    }
                }
                let (m, tol_m) = if smooth {
                    (f64::from(d), f64::INFINITY)
                } else {
                    let mid = wd.len() / 2;
                    let m = f64::from(f32::from_bits(*wd.select_nth_unstable(mid).1));
                    (m, if tol > 0.0 { tol * m } else { f64::INFINITY })
                };
                if (f64::from(d) - m).abs() > tol_m {
                    continue;
                }
                if params.plane_depth {
                    // the plane sums over the whole window, only for a pixel that passed
                    let mut sums = PlaneSums::default();
                    let c = cu as f64;
                    for wv in wv0..wv1 {
                        // the row's sums in x, shifted to du = x - cu, then by its dv
                        let (a, b) = (pre[wv * (cw + 1) + wu0], pre[wv * (cw + 1) + wu1]);
                        let [n, sx, sxx, z, xz] = std::array::from_fn(|k| b[k] - a[k]);
                        sums.add_row(
                            wv as f64 - cv as f64,
                            n,
                            sx - n * c,
                            sxx - 2.0 * c * sx + n * c * c,
                            z,
                            xz - c * z,
                        );
                    }
                    if !smooth {
                        // the pixels that fail the same test leave the sums (usually none: a
                        // window rarely straddles an edge, but noise alone spans tol)
                        for wv in wv0..wv1 {
                            let row = wv * cw;
                            let dv = wv as f64 - cv as f64;
                            for x in wu0..wu1 {
                                let dd = f64::from(f32::from_bits(ud[row + x]));
                                if ud[row + x] != 0 && (dd - m).abs() > tol_m {
                                    sums.remove(x as f64 - cu as f64, dv, 1.0 / dd);
                                }
                            }
                        }
                    }
                    if let Some(f) = sums.centre_depth() {
                        d = f as f32;
                    }
                }
            }
            let (u, v) = ((cu + u0) as u32, (cv + v0) as u32);
            let pc = intrinsics.backproject(u, v, f64::from(d));
            if let Some(pw) = transform_point(world_from_camera, &pc) {
                slot[(cv / stride) * gw + cu / stride] = world.len() as u32;
                camera.push(pc);
                world.push(pw);
            }
        }
    }
    // median world distance between grid-adjacent samples = sampling spacing
    let mut gaps = Vec::new();
    for (k, &s) in slot.iter().enumerate() {
        if s == u32::MAX {
            continue;
        }
        if (k + 1) % gw != 0 && slot[k + 1] != u32::MAX {
            gaps.push((world[s as usize] - world[slot[k + 1] as usize]).norm());
        }
    }
    let spacing = if gaps.is_empty() {
        0.0
    } else {
        let mid = gaps.len() / 2;
        *gaps.select_nth_unstable_by(mid, f64::total_cmp).1
    };
    let keep = filter_organized(&world, &slot, gw, spacing, params);
    let mut cloud = MaskCloud::default();
    for (i, k) in keep.iter().enumerate() {
        if *k {
            cloud.camera.push(camera[i]);
            cloud.world.push(world[i]);
        }
    }
    if cloud.world.len() < params.min_points {
        return Ok(MaskCloud::default());
    }
    Ok(cloud)
}

/// Least-squares sums of the plane `1/d = a + b du + c dv` over window samples `(du, dv, 1/d)`.
#[derive(Default, Clone, Copy)]
struct PlaneSums {
    n: f64,
    su: f64,
    sv: f64,
    suu: f64,
    svv: f64,
    suv: f64,
    r0: f64,
    ru: f64,
    rv: f64,
}

impl PlaneSums {
    /// Adds the sums of one window row at offset `dv`: its sample count `n`, `sum du`,
    /// `sum du^2`, `sum z` and `sum du z`.
    #[inline]
    fn add_row(&mut self, dv: f64, n: f64, su: f64, suu: f64, z: f64, uz: f64) {
        self.n += n;
        self.su += su;
        self.sv += dv * n;
        self.suu += suu;
        self.svv += dv * dv * n;
        self.suv += dv * su;
        self.r0 += z;
        self.ru += uz;
        self.rv += dv * z;
    }

    /// Takes back a sample at pixel offset `(du, dv)` with inverse depth `z` that
    /// [`Self::add_row`] counted (a usable pixel: its depth is positive and finite).
    #[inline]
    fn remove(&mut self, du: f64, dv: f64, z: f64) {
        self.n -= 1.0;
        self.su -= du;
        self.sv -= dv;
        self.suu -= du * du;
        self.svv -= dv * dv;
        self.suv -= du * dv;
        self.r0 -= z;
        self.ru -= du * z;
        self.rv -= dv * z;
    }

    /// Depth of the fitted plane at the window centre (`du = dv = 0`); `None` with fewer than 6
    /// samples, a near-singular system or a non-positive result.
    fn centre_depth(&self) -> Option<f64> {
        let &Self {
            n,
            su,
            sv,
            suu,
            svv,
            suv,
            r0,
            ru,
            rv,
        } = self;
        if n < 6.0 {
            return None;
        }
        // Cramer's rule for the first unknown of the symmetric normal equations
        let det =
            n * (suu * svv - suv * suv) - su * (su * svv - suv * sv) + sv * (su * suv - suu * sv);
        if !(det.abs() > 1e-9 * n * n * n) {
            return None;
        }
        let inv = (r0 * (suu * svv - suv * suv) - su * (ru * svv - suv * rv)
            + sv * (ru * suv - suu * rv))
            / det;
        (inv > 0.0 && inv.is_finite()).then(|| 1.0 / inv)
    }
}

/// Statistical then small-cluster outlier removal; `spacing` is the typical distance between
/// neighbouring samples (0 disables both filters). Returns a keep flag per point.
pub fn filter_outliers(points: &[Point3<f64>], spacing: f64, params: &CloudParams) -> Vec<bool> {
    if !(spacing > 0.0) || points.len() <= params.sor_neighbours {
        return vec![true; points.len()];
    }
    let mut keep = statistical_outliers(
        points,
        params.sor_neighbours,
        params.sor_std_ratio,
        2.0 * spacing,
        params.sor_keep_factor * spacing,
    );
    let idx: Vec<usize> = (0..points.len()).filter(|&i| keep[i]).collect();
    let sub: Vec<Point3<f64>> = idx.iter().map(|&i| points[i]).collect();
    let ck = small_clusters(
        &sub,
        params.cluster_voxel_factor * spacing,
        params.min_cluster_fraction,
    );
    for (j, &i) in idx.iter().enumerate() {
        keep[i] = ck[j];
    }
    keep
}

/// Half-width of the sample-grid window searched for neighbours by the organized filter.
const ORGANIZED_WINDOW: isize = 2;

/// [`filter_outliers`] for samples on an image grid (`slot[row * gw + col]` = point index or
/// `u32::MAX`): the `k` nearest neighbours of a sample are searched among the samples of the
/// surrounding 5 x 5 grid window (its image neighbours), which on depth images is where the 3-D
/// neighbours of surface points lie; flying pixels have only distant ones. Same thresholds.
fn filter_organized(
    points: &[Point3<f64>],
    slot: &[u32],
    gw: usize,
    spacing: f64,
    params: &CloudParams,
) -> Vec<bool> {
    let n = points.len();
    let k = params.sor_neighbours;
    if !(spacing > 0.0) || n <= k || k == 0 || gw == 0 {
        return vec![true; n];
    }
    let mean_d = organized_mean_distances(points, slot, gw, k);
    let finite: Vec<f64> = mean_d.iter().copied().filter(|d| d.is_finite()).collect();
    if finite.is_empty() {
        return vec![false; n];
    }
    let mu = finite.iter().sum::<f64>() / finite.len() as f64;
    let var = finite.iter().map(|d| (d - mu) * (d - mu)).sum::<f64>() / finite.len() as f64;
    let limit = (mu + params.sor_std_ratio * var.sqrt()).max(params.sor_keep_factor * spacing);
    let mut keep: Vec<bool> = mean_d.iter().map(|&d| d <= limit).collect();
    let idx: Vec<usize> = (0..n).filter(|&i| keep[i]).collect();
    let sub: Vec<Point3<f64>> = idx.iter().map(|&i| points[i]).collect();
    let ck = small_clusters(
        &sub,
        params.cluster_voxel_factor * spacing,
        params.min_cluster_fraction,
    );
    for (j, &i) in idx.iter().enumerate() {
        keep[i] = ck[j];
    }
    keep
}

/// Mean distance from each sample to its `k` nearest among the samples of its
/// `(2 ORGANIZED_WINDOW + 1)^2` grid window (fewer when the window holds fewer; infinite when it
/// holds none). The grid is copied once into padded coordinate planes with infinite coordinates
/// at empty and border cells, so each window is a fixed set of offsets with no bounds or
/// emptiness tests: an empty neighbour is at infinite distance, so it is selected last and not
/// counted. The `k` smallest squared distances are selected as bit patterns (non-negative `f64`
/// order as their bits, and integer selection is faster than a float comparator).
fn organized_mean_distances(points: &[Point3<f64>], slot: &[u32], gw: usize, k: usize) -> Vec<f64> {
    const R: usize = ORGANIZED_WINDOW as usize;
    const M: usize = (2 * R + 1) * (2 * R + 1) - 1;
    let n = points.len();
    let mut mean_d = vec![f64::INFINITY; n];
    if gw == 0 || k == 0 {
        return mean_d;
    }
    let gh = slot.len() / gw;
    let pw = gw + 2 * R;
    let mut plane = vec![[f64::INFINITY; 3]; pw * (gh + 2 * R)];
    for r in 0..gh {
        for c in 0..gw {
            let i = slot[r * gw + c];
            if i != u32::MAX {
                let p = points[i as usize];
                plane[(r + R) * pw + c + R] = [p.x, p.y, p.z];
            }
        }
    }
    // neighbour offsets in the padded plane (row-major, centre excluded)
    let mut offsets = [0usize; M];
    let mut m = 0;
    for dr in 0..=2 * R {
        for dc in 0..=2 * R {
            if (dr, dc) != (R, R) {
                offsets[m] = dr * pw + dc;
                m += 1;
            }
        }
    }
    let mut d2 = [0u64; M];
    for r in 0..gh {
        for c in 0..gw {
            let i = slot[r * gw + c];
            if i == u32::MAX {
                continue;
            }
            let p = plane[(r + R) * pw + c + R];
            let top_left = r * pw + c;
            let mut valid = 0usize;
            for (d, &o) in d2.iter_mut().zip(&offsets) {
                let q = plane[top_left + o];
                let s = (q[0] - p[0]) * (q[0] - p[0])
                    + (q[1] - p[1]) * (q[1] - p[1])
                    + (q[2] - p[2]) * (q[2] - p[2]);
                valid += usize::from(s.is_finite());
                *d = s.to_bits();
            }
            let take = k.min(valid);
            if take == 0 {
                continue;
            }
            if take < M {
                d2.select_nth_unstable(take - 1);
            }
            mean_d[i as usize] = d2[..take]
                .iter()
                .map(|&b| f64::from_bits(b).sqrt())
                .sum::<f64>()
                / take as f64;
        }
    }
    mean_d
}

/// Fast hasher for packed voxel keys (multiply-shift; keys are not adversarial).
#[derive(Default, Clone, Copy)]
pub(crate) struct VoxelHasher(u64);
impl Hasher for VoxelHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        }
    }
    fn write_u64(&mut self, k: u64) {
        // splitmix64 finalizer: every key bit reaches the low (bucket) bits
        let mut z = k.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        self.0 = z ^ (z >> 31);
    }
}
type VoxelMap<V> = HashMap<u64, V, BuildHasherDefault<VoxelHasher>>;

#[inline]
fn voxel(p: &Point3<f64>, inv: f64) -> (i64, i64, i64) {
    (
        (p.x * inv).floor() as i64,
        (p.y * inv).floor() as i64,
        (p.z * inv).floor() as i64,
    )
}

#[inline]
fn pack(c: (i64, i64, i64)) -> u64 {
    const M: i64 = (1 << 21) - 1;
    ((c.0 & M) as u64) | (((c.1 & M) as u64) << 21) | (((c.2 & M) as u64) << 42)
}

/// Voxel grid: point indices grouped by voxel of side `cell`.
struct Grid {
    inv: f64,
    cells: VoxelMap<Vec<u32>>,
}

impl Grid {
    fn new(points: &[Point3<f64>], cell: f64) -> Self {
        let inv = 1.0 / cell;
        let mut cells: VoxelMap<Vec<u32>> = VoxelMap::default();
        for (i, p) in points.iter().enumerate() {
            cells.entry(pack(voxel(p, inv))).or_default().push(i as u32);
        }
        Self { inv, cells }
    }
}

/// Statistical outlier removal (as open3d's `remove_statistical_outlier`): for each point the mean
/// distance `m_i` to its `k` nearest neighbours (searched in the 27 voxels of side `cell` around it;
/// exact for neighbours closer than `cell`), then keep `m_i <= max(mean(m) + std_ratio * std(m),
/// keep_below)`. Points with no neighbour in reach are outliers.
pub fn statistical_outliers(
    points: &[Point3<f64>],
    k: usize,
    std_ratio: f64,
    cell: f64,
    keep_below: f64,
) -> Vec<bool> {
    let n = points.len();
    if n == 0 || k == 0 || !(cell > 0.0) {
        return vec![true; n];
    }
    let grid = Grid::new(points, cell);
    let mut mean_d = vec![f64::INFINITY; n];
    let mut cand: Vec<u32> = Vec::with_capacity(256);
    let mut best: Vec<f64> = Vec::with_capacity(k + 1);
    for (key, members) in &grid.cells {
        let _ = key;
        let c = voxel(&points[members[0] as usize], grid.inv);
        cand.clear();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(v) = grid.cells.get(&pack((c.0 + dx, c.1 + dy, c.2 + dz))) {
                        cand.extend_from_slice(v);
                    }
                }
            }
        }
        for &i in members {
            let p = points[i as usize];
            best.clear();
            for &j in &cand {
                if j == i {
                    continue;
                }
                let d2 = (points[j as usize] - p).norm_squared();
                if best.len() < k {
                    let pos = best.partition_point(|&x| x <= d2);
                    best.insert(pos, d2);
                } else if d2 < best[k - 1] {
                    best.pop();
                    let pos = best.partition_point(|&x| x <= d2);
                    best.insert(pos, d2);
                }
            }
            if !best.is_empty() {
                mean_d[i as usize] = best.iter().map(|d| d.sqrt()).sum::<f64>() / best.len() as f64;
            }
        }
    }
    let finite: Vec<f64> = mean_d.iter().copied().filter(|d| d.is_finite()).collect();
    if finite.is_empty() {
        return vec![false; n];
    }
    let mu = finite.iter().sum::<f64>() / finite.len() as f64;
    let var = finite.iter().map(|d| (d - mu) * (d - mu)).sum::<f64>() / finite.len() as f64;
    let limit = (mu + std_ratio * var.sqrt()).max(keep_below);
    mean_d.iter().map(|&d| d <= limit).collect()
}

/// Small-cluster removal: connected components of occupied voxels of side `cell` (26-neighbourhood);
/// keeps the points of components holding at least `min_fraction` of the largest one's points.
pub fn small_clusters(points: &[Point3<f64>], cell: f64, min_fraction: f64) -> Vec<bool> {
    let n = points.len();
    if n == 0 || !(cell > 0.0) {
        return vec![true; n];
    }
    let grid = Grid::new(points, cell);
    let keys: Vec<u64> = grid.cells.keys().copied().collect();
    let index: VoxelMap<usize> = keys.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    let mut comp = vec![usize::MAX; keys.len()];
    let mut sizes: Vec<usize> = Vec::new();
    let mut stack = Vec::new();
    for start in 0..keys.len() {
        if comp[start] != usize::MAX {
            continue;
        }
        let id = sizes.len();
        sizes.push(0);
        comp[start] = id;
        stack.push(start);
        while let Some(c) = stack.pop() {
            let members = &grid.cells[&keys[c]];
            sizes[id] += members.len();
            let v = voxel(&points[members[0] as usize], grid.inv);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(&nb) = index.get(&pack((v.0 + dx, v.1 + dy, v.2 + dz)))
                            && comp[nb] == usize::MAX
                        {
                            comp[nb] = id;
                            stack.push(nb);
                        }
                    }
                }
            }
        }
    }
    let largest = sizes.iter().copied().max().unwrap_or(0) as f64;
    let mut keep = vec![false; n];
    for (c, key) in keys.iter().enumerate() {
        if sizes[comp[c]] as f64 >= min_fraction * largest {
            for &i in &grid.cells[key] {
                keep[i as usize] = true;
            }
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::{ORGANIZED_WINDOW, organized_mean_distances, set_span};
    use nalgebra::Point3;

    /// The chunked scan equals `position` / `rposition` on every row length from 0 to 70 (chunk
    /// remainders on both ends), with set pixels at every position, in pairs, and none.
    #[test]
    fn set_span_equals_the_plain_scan() {
        for len in 0..=70usize {
            let mut rows: Vec<Vec<bool>> = vec![vec![false; len], vec![true; len]];
            for a in 0..len {
                for b in a..len {
                    let mut r = vec![false; len];
                    r[a] = true;
                    r[b] = true;
                    rows.push(r);
                }
            }
            for r in rows {
                let plain = r.iter().position(|&x| x).zip(r.iter().rposition(|&x| x));
                assert_eq!(set_span(&r), plain, "row {r:?}");
            }
        }
    }

    /// The padded-plane kernel equals a direct search (every window cell bounds-checked, the
    /// distances sorted as floats) to 1e-12 relative, on a 23 x 17 grid with holes (a third of
    /// the cells, whole rows and columns included), border samples, isolated samples (infinite)
    /// and outliers, for k below, at and above the window's 24 neighbours.
    #[test]
    fn organized_mean_distances_equal_a_direct_search() {
        let (gw, gh) = (23usize, 17usize);
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut rnd = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut points = Vec::new();
        let mut slot = vec![u32::MAX; gw * gh];
        for r in 0..gh {
            for c in 0..gw {
                if r == 5 || c == 9 || rnd() < 0.33 {
                    continue;
                }
                let z = if rnd() < 0.05 {
                    3.0
                } else {
                    1.0 + 0.01 * rnd()
                };
                slot[r * gw + c] = points.len() as u32;
                points.push(Point3::new(0.01 * c as f64, 0.01 * r as f64, z));
            }
        }
        // an isolated sample: its window holds no other
        for r in 12..17 {
            for c in 18..23 {
                slot[r * gw + c] = u32::MAX;
            }
        }
        slot[14 * gw + 20] = points.len() as u32;
        points.push(Point3::new(0.2, 0.14, 1.0));
        for k in [1usize, 10, 24, 30] {
            let got = organized_mean_distances(&points, &slot, gw, k);
            let w = ORGANIZED_WINDOW;
            for r in 0..gh as isize {
                for c in 0..gw as isize {
                    let i = slot[r as usize * gw + c as usize];
                    if i == u32::MAX {
                        continue;
                    }
                    let mut d: Vec<f64> = Vec::new();
                    for rr in r - w..=r + w {
                        for cc in c - w..=c + w {
                            if rr < 0 || cc < 0 || rr >= gh as isize || cc >= gw as isize {
                                continue;
                            }
                            let j = slot[rr as usize * gw + cc as usize];
                            if j != u32::MAX && j != i {
                                d.push((points[j as usize] - points[i as usize]).norm());
                            }
                        }
                    }
                    d.sort_by(f64::total_cmp);
                    let m = k.min(d.len());
                    let want = if m == 0 {
                        f64::INFINITY
                    } else {
                        d[..m].iter().sum::<f64>() / m as f64
                    };
                    let g = got[i as usize];
                    assert!(
                        g == want || (g - want).abs() <= 1e-12 * want,
                        "k {k} at ({r}, {c}): {g} vs {want}"
                    );
                }
            }
            assert!(got[points.len() - 1].is_infinite());
        }
    }
}
