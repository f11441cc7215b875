//! Per-submap tiling: ground plane, square tiles on it, quadrant and overhang filters, placement.
//!
//! In the submap frame, with fitted plane `(n, d)`, centroid `o` and in-plane axes `u, v`
//! (`v = n x u`), a point `x` has plane coordinates `a = (x - o) . u`, `b = (x - o) . v` and height
//! `h = (x - o) . n`. Lengths are converted to submap units by the local scale
//! `s = |det J|^(1/3)` of `world_from_submap` at the ground (1 for SE(3)); `n_s = n / s` is the tile
//! side in submap units.
//!
//! **Axes.** `u` is aligned with the dominant direction of the structure standing on the ground
//! (walls, furniture sides; Manhattan assumption), so that square tiles can lie flush against it:
//! the non-ground points at heights `(overhang_min, overhang_max]` are rasterized, and with image
//! gradients `g = gx + i gy` the angle `phi = arg(sum g^4) / 4` is the dominant edge normal modulo
//! 90 degrees. When the resultant is weak (`|sum g^4| < 0.2 sum |g|^4`: no dominant structure) the
//! fallback axis is the coordinate axis least aligned with `n`, projected onto the plane.
//!
//! **Fine raster.** The plane is rasterized in cells of side `r = n_s / S`
//! (`S` = [`Params::placement_steps`]); points of one column are split into levels
//! `k = floor(h s / level_spacing + 1/2)`. Per cell and level the raster holds the ground-point
//! count, the sum of heights and a 128-bit mask of the heights (relative to the level) of the
//! non-ground points above it (and of higher ground levels).
//!
//! **Candidate tiles.** A tile may sit at any multiple of `r`: the tile with lower-left cell `(p, q)`
//! covers cells `[p, p + S) x [q, q + S)`. It is *valid* when every quadrant (`S/2 x S/2` cells)
//! holds at least `min_quadrant_points` ground points, and no mask bit of its cells lies in
//! `(m + overhang_min, m + overhang_max]` above its height `m` (the mean height of its ground
//! points: tiles are not flattened onto the plane, so ramps, stairs and storeys keep their geometry).
//! Heights in the mask are binned relative to the level, in 128 bins over
//! `(-level_spacing / 2 + overhang_min, level_spacing / 2 + overhang_max]` (2.7 cm with the
//! defaults): a bin counts when its centre lies in the band.
//!
//! **Placement.** First the regular grid: the lattice phase `(p mod S, q mod S)` holding the most
//! valid tiles, and every valid tile on it. Then gap filling, cell by cell in raster order: for a
//! cell that some valid tile covers but no chosen tile does, the valid tile containing it that
//! covers the most not-yet-covered cells is added when that is at least [`Params::gap_fill_min_new`]
//! of a tile; so tiles lie flush against walls and furniture, where a fixed grid would leave a strip
//! of `n/2` on average uncovered along every obstacle edge.

use nalgebra::{Point3, Unit, Vector3};

use crate::plane::{Plane, fit_plane_with};
use crate::transform::{TileFrame, local_scale};
use crate::{KeyframeCount, KeyframeId, Params, PlacesError, SubmapId, SubmapObservation};

/// One tile in its submap's frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LocalTile {
    /// Lower-left fine cell `(p, q)` of the tile (in units of `tile_size / placement_steps`, relative
    /// to the submap's ground centroid along the tiling axes) and its level `k`.
    pub key: [i32; 3],
    /// Centre, axes and normal in the submap frame.
    pub frame: TileFrame,
    /// Keyframes whose ground points fell in the tile, with point counts (sorted by keyframe).
    pub keyframes: Vec<KeyframeCount>,
    /// Ground points in the tile.
    pub points: u32,
}

/// The tiling of one submap.
#[derive(Debug, Clone)]
pub(crate) struct SubmapTiling {
    pub plane: Plane,
    pub scale: f64,
    pub tiles: Vec<LocalTile>,
    pub blocked: BlockedMap,
}

/// Where a submap saw obstacles: per level, the fine cells with non-ground evidence at
/// `(overhang_min, overhang_max]` above the level (after the flat closing). Edges must not cross
/// them (two tiles flush against the two sides of a thin wall are closer than the edge's support
/// tolerance could tell apart).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct BlockedMap {
    /// Plane origin and axes (submap frame), cell side (submap units), level spacing (submap units).
    pub origin: Point3<f64>,
    pub u: Vector3<f64>,
    pub v: Vector3<f64>,
    pub n: Vector3<f64>,
    pub cell: f64,
    pub level_spacing: f64,
    pub levels: Vec<BlockedLevel>,
}

/// One level of a [`BlockedMap`]: a bit raster over absolute cells `[i0, i0 + w) x [j0, j0 + h)`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct BlockedLevel {
    pub level: i32,
    pub i0: i32,
    pub j0: i32,
    pub w: u32,
    pub h: u32,
    pub bits: Vec<u64>,
}

impl BlockedMap {
    /// Whether the submap-frame point `x` lies over a blocked cell of its level.
    pub fn blocked(&self, x: &Point3<f64>) -> bool {
        if self.levels.is_empty()
            || self.cell.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
        {
            return false;
        }
        let d = x - self.origin;
        let (a, b, hh) = (d.dot(&self.u), d.dot(&self.v), d.dot(&self.n));
        if !(a.is_finite() && b.is_finite() && hh.is_finite()) || a.abs() > 1e7 * self.cell {
            return false;
        }
        let level = ifloor(hh / self.level_spacing + 0.5);
        let (i, j) = (ifloor(a / self.cell), ifloor(b / self.cell));
        self.levels.iter().filter(|l| l.level == level).any(|l| {
            let (di, dj) = (i - l.i0, j - l.j0);
            if di < 0 || dj < 0 || di as u32 >= l.w || dj as u32 >= l.h {
                return false;
            }
            let k = dj as usize * l.w as usize + di as usize;
            l.bits[k / 64] >> (k % 64) & 1 == 1
        })
    }
}

/// `floor(x)` as `i32` without a libm call (baseline x86-64 has no SSE4.1 `roundsd`); `x` is bounded
/// by the extent check, far inside the `i32` range.
#[inline(always)]
fn ifloor(x: f64) -> i32 {
    let t = x as i32;
    t - i32::from(x < t as f64)
}

/// Most cells one level's raster may have; beyond it the placement steps are halved (down to 2), and
/// then the raster is clipped around the ground centroid.
const MAX_CELLS: i64 = 1 << 21;
/// Non-ground points used to estimate the structure direction.
const ALIGN_SAMPLES: usize = 16_384;
/// Bins of the height masks.
const BINS: f64 = 128.0;

/// One level's raster.
struct Level {
    level: i32,
    /// Lower-left absolute cell and size.
    i0: i32,
    j0: i32,
    w: usize,
    h: usize,
    count: Vec<u32>,
    hsum: Vec<f64>,
    mask: Vec<u128>,
    /// Height bins of the masks: bin `k` holds heights in `blo + [k, k + 1) bw`.
    blo: f64,
    bw: f64,
    ibw: f64,
    /// Box bounds while sizing (absolute cells).
    lo: (i32, i32),
    hi: (i32, i32),
}

impl Level {
    #[inline(always)]
    fn cell(&self, i: i32, j: i32) -> Option<usize> {
        let (di, dj) = (i - self.i0, j - self.j0);
        (di >= 0 && dj >= 0 && (di as usize) < self.w && (dj as usize) < self.h)
            .then(|| dj as usize * self.w + di as usize)
    }
    #[inline(always)]
    fn bin(&self, h: f64) -> Option<u32> {
        let t = (h - self.blo) * self.ibw;
        (0.0..BINS).contains(&t).then_some(t as u32)
    }
}

/// Summed-area table over a `w x h` raster: `t[(j) * (w + 1) + i]` = sum over `[0, i) x [0, j)`.
fn sat<T: Copy + Default + std::ops::Add<Output = T> + std::ops::Sub<Output = T>>(
    v: &[T],
    w: usize,
    h: usize,
) -> Vec<T> {
    let mut t = vec![T::default(); (w + 1) * (h + 1)];
    for j in 0..h {
        let mut row = T::default();
        for i in 0..w {
            row = row + v[j * w + i];
            t[(j + 1) * (w + 1) + i + 1] = t[j * (w + 1) + i + 1] + row;
        }
    }
    t
}

#[inline(always)]
fn box_sum<T: Copy + std::ops::Add<Output = T> + std::ops::Sub<Output = T>>(
    t: &[T],
    w: usize,
    (i0, j0): (usize, usize),
    (i1, j1): (usize, usize),
) -> T {
    let s = w + 1;
    t[j1 * s + i1] + t[j0 * s + i0] - t[j0 * s + i1] - t[j1 * s + i0]
}

/// OR over every `s x s` window (`out[q * wp + p]` for windows with lower-left `(p, q)`,
/// `wp = w - s + 1`), separably: rows, then columns.
fn window_or(mask: &[u128], w: usize, h: usize, s: usize) -> Vec<u128> {
    let (wp, hp) = (w + 1 - s, h + 1 - s);
    // van Herk / Gil-Werman: per block of `s`, prefix ORs `g` and suffix ORs `f`; the window
    // `[p, p + s)` is `f[p] | g[p + s - 1]` (three ORs per element whatever `s`).
    fn pass(src: &[u128], n: usize, s: usize, f: &mut [u128], g: &mut [u128], out: &mut [u128]) {
        for b in (0..n).step_by(s) {
            let e = (b + s).min(n);
            let mut acc = 0u128;
            for i in b..e {
                acc |= src[i];
                g[i] = acc;
            }
            acc = 0;
            for i in (b..e).rev() {
                acc |= src[i];
                f[i] = acc;
            }
        }
        for (p, o) in out.iter_mut().enumerate() {
            *o = f[p] | g[p + s - 1];
        }
    }
    let mut f = vec![0u128; w];
    let mut g = vec![0u128; w];
    let mut rows = vec![0u128; wp * h];
    for j in 0..h {
        pass(
            &mask[j * w..(j + 1) * w],
            w,
            s,
            &mut f,
            &mut g,
            &mut rows[j * wp..(j + 1) * wp],
        );
    }
    // columns: the same, with whole rows as the elements
    let mut gg = vec![0u128; wp * h];
    let mut ff = vec![0u128; wp * h];
    for b in (0..h).step_by(s) {
        let e = (b + s).min(h);
        gg[b * wp..(b + 1) * wp].copy_from_slice(&rows[b * wp..(b + 1) * wp]);
        for i in b + 1..e {
            let (prev, cur) = gg.split_at_mut(i * wp);
            let prev = &prev[(i - 1) * wp..];
            for ((c, &p), &x) in cur[..wp]
                .iter_mut()
                .zip(prev)
                .zip(&rows[i * wp..(i + 1) * wp])
            {
                *c = p | x;
            }
        }
        ff[(e - 1) * wp..e * wp].copy_from_slice(&rows[(e - 1) * wp..e * wp]);
        for i in (b..e - 1).rev() {
            let (cur, next) = ff.split_at_mut((i + 1) * wp);
            let cur = &mut cur[i * wp..];
            for ((c, &n), &x) in cur
                .iter_mut()
                .zip(&next[..wp])
                .zip(&rows[i * wp..(i + 1) * wp])
            {
                *c = n | x;
            }
        }
    }
    let mut out = vec![0u128; wp * hp];
    for q in 0..hp {
        let (f, g) = (
            &ff[q * wp..(q + 1) * wp],
            &gg[(q + s - 1) * wp..(q + s) * wp],
        );
        for ((o, &a), &b) in out[q * wp..(q + 1) * wp].iter_mut().zip(f).zip(g) {
            *o = a | b;
        }
    }
    out
}

/// Binary dilation (`dilate`) or erosion by a square of half-side `r`, separably with running
/// counts (rows along the row, columns as whole rows of counts); outside the raster counts as unset.
fn morph(v: &[bool], w: usize, h: usize, r: usize, dilate: bool) -> Vec<bool> {
    let full = 2 * r + 1;
    let keep = |cnt: usize, inside: bool| {
        if dilate {
            cnt > 0
        } else {
            inside && cnt == full
        }
    };
    let mut a = vec![false; w * h];
    for j in 0..h {
        let (src, dst) = (&v[j * w..(j + 1) * w], &mut a[j * w..(j + 1) * w]);
        let mut cnt: usize = src[..r.min(w)].iter().map(|&x| usize::from(x)).sum();
        for i in 0..w {
            if i + r < w {
                cnt += usize::from(src[i + r]);
            }
            if i > r {
                cnt -= usize::from(src[i - r - 1]);
            }
            dst[i] = keep(cnt, i >= r && i + r < w);
        }
    }
    let mut out = vec![false; w * h];
    let mut cnt = vec![0u16; w];
    for row in a.chunks_exact(w).take(r.min(h)) {
        for (c, &x) in cnt.iter_mut().zip(row) {
            *c += u16::from(x);
        }
    }
    for j in 0..h {
        if j + r < h {
            for (c, &x) in cnt.iter_mut().zip(&a[(j + r) * w..(j + r + 1) * w]) {
                *c += u16::from(x);
            }
        }
        if j > r {
            for (c, &x) in cnt.iter_mut().zip(&a[(j - r - 1) * w..(j - r) * w]) {
                *c -= u16::from(x);
            }
        }
        let inside = j >= r && j + r < h;
        for (o, &c) in out[j * w..(j + 1) * w].iter_mut().zip(&cnt) {
            *o = keep(usize::from(c), inside);
        }
    }
    out
}

/// Mask of the bins `ceil(t0)..=floor(t1)` clipped to the mask.
fn band_bits(t0: f64, t1: f64) -> u128 {
    let (b0, b1) = (t0.max(0.0), t1.min(BINS - 1.0));
    if b1 < b0 {
        return 0;
    }
    let (b0, b1) = (b0 as u32, b1 as u32);
    let hi = if b1 >= 127 {
        u128::MAX
    } else {
        (1u128 << (b1 + 1)) - 1
    };
    hi & !((1u128 << b0) - 1)
}

/// Height span (m) up to which a cell's non-ground evidence counts as a horizontal surface.
const FLAT_SPAN: f64 = 0.1;
/// Height groups (m) within which flat evidence is closed together.
const FLAT_GROUP: f64 = 0.25;

/// The masks with the flat cells of each height group closed by a square of half-side `rho`
/// (new cells get the group's lowest bit).
fn close_flat(
    mask: &[u128],
    w: usize,
    h: usize,
    rho: usize,
    flat_bins: u32,
    group: u32,
) -> Vec<u128> {
    let mut out = mask.to_vec();
    // (group, cell, lowest bit) of flat cells
    let mut flat: Vec<(u32, usize, u32)> = Vec::new();
    for (c, &m) in mask.iter().enumerate() {
        if m != 0 {
            let lo = m.trailing_zeros();
            let hi = 127 - m.leading_zeros();
            if hi - lo <= flat_bins {
                flat.push((lo / group, c, lo));
            }
        }
    }
    flat.sort_unstable();
    for chunk in flat.chunk_by(|a, b| a.0 == b.0) {
        if chunk.len() < 2 {
            continue;
        }
        let (mut i0, mut j0, mut i1, mut j1) = (usize::MAX, usize::MAX, 0, 0);
        for &(_, c, _) in chunk {
            let (i, j) = (c % w, c / w);
            i0 = i0.min(i);
            j0 = j0.min(j);
            i1 = i1.max(i);
            j1 = j1.max(j);
        }
        let (bi0, bj0) = (i0.saturating_sub(rho), j0.saturating_sub(rho));
        let (bi1, bj1) = ((i1 + rho).min(w - 1), (j1 + rho).min(h - 1));
        let (bw_, bh_) = (bi1 - bi0 + 1, bj1 - bj0 + 1);
        let mut r = vec![false; bw_ * bh_];
        for &(_, c, _) in chunk {
            r[(c / w - bj0) * bw_ + (c % w - bi0)] = true;
        }
        let d = morph(&r, bw_, bh_, rho, true);
        let e = morph(&d, bw_, bh_, rho, false);
        let bit = 1u128 << chunk.iter().map(|x| x.2).min().unwrap_or(0);
        for j in 0..bh_ {
            for i in 0..bw_ {
                if e[j * bw_ + i] {
                    out[(j + bj0) * w + i + bi0] |= bit;
                }
            }
        }
    }
    out
}

/// Dominant in-plane direction (radians, modulo 90 degrees) of the edges of the raster of
/// `pts` (plane coordinates), or `None` when no direction dominates.
fn structure_angle(pts: &[(f64, f64)], cell: f64) -> Option<f64> {
    if pts.len() < 32 {
        return None;
    }
    let (mut amin, mut amax, mut bmin, mut bmax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(a, b) in pts {
        amin = amin.min(a);
        amax = amax.max(a);
        bmin = bmin.min(b);
        bmax = bmax.max(b);
    }
    let mut c = cell;
    while ((amax - amin) / c).max((bmax - bmin) / c) > 510.0 {
        c *= 2.0;
    }
    let w = ((amax - amin) / c) as usize + 3;
    let h = ((bmax - bmin) / c) as usize + 3;
    let mut occ = vec![0.0f32; w * h];
    for &(a, b) in pts {
        let i = ((a - amin) / c) as usize + 1;
        let j = ((b - bmin) / c) as usize + 1;
        occ[j * w + i] = 1.0;
    }
    // 3x3 box blur, then central differences.
    let mut bl = vec![0.0f32; w * h];
    for j in 1..h - 1 {
        for i in 1..w - 1 {
            let mut s = 0.0;
            for dj in 0..3 {
                for di in 0..3 {
                    s += occ[(j + dj - 1) * w + i + di - 1];
                }
            }
            bl[j * w + i] = s;
        }
    }
    let (mut re, mut im, mut tot) = (0.0f64, 0.0f64, 0.0f64);
    for j in 2..h.saturating_sub(2) {
        for i in 2..w - 2 {
            let gx = f64::from(bl[j * w + i + 1] - bl[j * w + i - 1]);
            let gy = f64::from(bl[(j + 1) * w + i] - bl[(j - 1) * w + i]);
            // g^4 = (gx + i gy)^4
            let (r2, i2) = (gx * gx - gy * gy, 2.0 * gx * gy);
            re += r2 * r2 - i2 * i2;
            im += 2.0 * r2 * i2;
            tot += (gx * gx + gy * gy).powi(2);
        }
    }
    (tot > 0.0 && re.hypot(im) >= 0.2 * tot).then(|| im.atan2(re) / 4.0)
}

pub(crate) fn tile_submap(
    id: SubmapId,
    obs: &SubmapObservation<'_>,
    params: &Params,
) -> Result<SubmapTiling, PlacesError> {
    let ground = obs.ground;
    let needed = params.plane.min_points.max(3);
    if ground.len() < needed {
        return Err(PlacesError::TooFewPoints {
            got: ground.len(),
            needed,
        });
    }
    // Local metric scale at the ground (strided mean of the points).
    let stride = (ground.len() / 1024).max(1);
    let mut sum = Vector3::zeros();
    let mut cnt = 0.0;
    for (k, g) in ground.iter().step_by(stride).enumerate() {
        if !g.position.coords.iter().all(|c| c.is_finite()) {
            return Err(PlacesError::NonFinitePoint {
                what: "ground",
                index: k * stride,
            });
        }
        sum += g.position.coords;
        cnt += 1.0;
    }
    let mean = Point3::from(sum / cnt);
    let scale = local_scale(&obs.world_from_submap, &mean).ok_or_else(|| {
        PlacesError::InvalidTransform {
            submap: id,
            reason: "maps the ground to infinity".into(),
        }
    })?;
    let inv_s = 1.0 / scale;
    let tau = params.plane.inlier_threshold * inv_s;
    let fit = fit_plane_with(ground.len(), |i| ground[i].position, tau, &params.plane)?;
    let mut plane = fit.plane;

    // Orientation: the hint, else the side most non-ground points are on, else the submap origin's side.
    let up_score = if let Some(hint) = obs.up_hint {
        hint.dot(&plane.normal)
    } else {
        let ostride = (obs.other.len() / 4096).max(1);
        let mut score = 0.0;
        for p in obs.other.iter().step_by(ostride) {
            let d = plane.signed_distance(p);
            if d > tau {
                score += 1.0;
            } else if d < -tau {
                score -= 1.0;
            }
        }
        if score != 0.0 {
            score
        } else {
            // No non-ground evidence: the side of world +z (z-up worlds), else the submap origin's side.
            let wz = crate::transform::map_point(&obs.world_from_submap, &fit.centroid)
                .and_then(|m| m.jacobian.try_inverse())
                .map(|jinv| (jinv.transpose() * plane.normal.into_inner()).normalize().z)
                .unwrap_or(0.0);
            if wz.abs() > 0.1 { wz } else { plane.offset }
        }
    };
    if up_score < 0.0 {
        plane = plane.flipped();
    }
    let n = plane.normal.into_inner();
    let o = fit.centroid;
    let axis = (0..3)
        .min_by(|&a, &b| n[a].abs().total_cmp(&n[b].abs()))
        .unwrap_or(0);
    let e = Vector3::ith(axis, 1.0);
    let u0 = (e - n * n.dot(&e)).normalize();
    let v0 = n.cross(&u0);

    let nl = params.tile_size * inv_s;
    let level_inv = scale / params.level_spacing;
    let ls = params.level_spacing * inv_s;
    let dmin = params.overhang_min * inv_s;
    let dmax = params.overhang_max * inv_s;
    let ext = params.max_extent * inv_s;
    let mut steps = params.placement_steps.max(2) as usize & !1;

    // Tiling axes: aligned with the structure (band points), else the fallback axes.
    let (u, v) = if params.align_to_structure {
        let ostride = (obs.other.len() / ALIGN_SAMPLES).max(1);
        let mut pts = Vec::with_capacity(obs.other.len() / ostride + 1);
        for p in obs.other.iter().step_by(ostride) {
            let d = p - o;
            let h = d.dot(&n);
            let (a, b) = (d.dot(&u0), d.dot(&v0));
            if h > dmin && h <= dmax && a.abs() <= ext && b.abs() <= ext {
                pts.push((a, b));
            }
        }
        match structure_angle(&pts, nl / 8.0) {
            Some(phi) => {
                let (s, c) = phi.sin_cos();
                let u = (u0 * c + v0 * s).normalize();
                (u, n.cross(&u))
            }
            None => (u0, v0),
        }
    } else {
        (u0, v0)
    };

    // Pass 1: plane coordinates, levels and boxes.
    struct Pt {
        a: f64,
        b: f64,
        h: f64,
        slot: u32,
    }
    let mut levels: Vec<Level> = Vec::new();
    let mut pts: Vec<Pt> = Vec::with_capacity(ground.len());
    let mut last_slot = 0usize;
    for (gi, g) in ground.iter().enumerate() {
        let d = g.position - o;
        let (a, b) = (d.dot(&u), d.dot(&v));
        let h = d.dot(&n);
        if !(a.abs() <= ext && b.abs() <= ext && h.is_finite()) {
            if !g.position.coords.iter().all(|c| c.is_finite()) {
                return Err(PlacesError::NonFinitePoint {
                    what: "ground",
                    index: gi,
                });
            }
            pts.push(Pt {
                a,
                b,
                h,
                slot: u32::MAX,
            });
            continue;
        }
        let level = ifloor(h * level_inv + 0.5);
        if levels.get(last_slot).is_none_or(|l| l.level != level) {
            last_slot = match levels.iter().position(|l| l.level == level) {
                Some(s) => s,
                None => {
                    levels.push(Level {
                        level,
                        i0: 0,
                        j0: 0,
                        w: 0,
                        h: 0,
                        count: Vec::new(),
                        hsum: Vec::new(),
                        mask: Vec::new(),
                        blo: 0.0,
                        bw: 1.0,
                        ibw: 1.0,
                        lo: (i32::MAX, i32::MAX),
                        hi: (i32::MIN, i32::MIN),
                    });
                    levels.len() - 1
                }
            };
        }
        pts.push(Pt {
            a,
            b,
            h,
            slot: last_slot as u32,
        });
    }
    // Cell side: halve the steps while a level's raster would be too large.
    let cell_of = |a: f64, inv_r: f64| ifloor(a * inv_r);
    let mut inv_r;
    loop {
        inv_r = steps as f64 / nl;
        for l in &mut levels {
            l.lo = (i32::MAX, i32::MAX);
            l.hi = (i32::MIN, i32::MIN);
        }
        for p in pts.iter().filter(|p| p.slot != u32::MAX) {
            let l = &mut levels[p.slot as usize];
            let (i, j) = (cell_of(p.a, inv_r), cell_of(p.b, inv_r));
            l.lo = (l.lo.0.min(i), l.lo.1.min(j));
            l.hi = (l.hi.0.max(i), l.hi.1.max(j));
        }
        let biggest = levels
            .iter()
            .map(|l| i64::from(l.hi.0 - l.lo.0 + 1) * i64::from(l.hi.1 - l.lo.1 + 1))
            .max()
            .unwrap_or(0);
        if biggest <= MAX_CELLS || steps <= 2 {
            break;
        }
        steps /= 2;
    }
    let s_half = steps / 2;
    let r = nl / steps as f64;
    for l in &mut levels {
        // margin of half a tile: a tile may reach beyond the last ground cell by less than a quadrant
        let m = s_half as i32;
        let (mut i0, mut j0) = (l.lo.0 - m, l.lo.1 - m);
        let (mut i1, mut j1) = (l.hi.0 + m, l.hi.1 + m);
        // clip around the centroid (cell 0) when still too large
        let side = (MAX_CELLS as f64).sqrt() as i32;
        if i64::from(i1 - i0 + 1) * i64::from(j1 - j0 + 1) > MAX_CELLS {
            i0 = i0.max(-side / 2);
            j0 = j0.max(-side / 2);
            i1 = i1.min(i0 + side - 1);
            j1 = j1.min(j0 + side - 1);
        }
        l.i0 = i0;
        l.j0 = j0;
        l.w = (i1 - i0 + 1).max(0) as usize;
        l.h = (j1 - j0 + 1).max(0) as usize;
        let cells = l.w * l.h;
        l.count = vec![0; cells];
        l.hsum = vec![0.0; cells];
        l.mask = vec![0; cells];
    }
    // Height bins per level, relative to its base `k * ls`: `(-ls / 2 + dmin, ls / 2 + dmax]`.
    for l in &mut levels {
        let span = ls + dmax - dmin;
        l.blo = f64::from(l.level) * ls - 0.5 * ls + dmin;
        l.bw = span / BINS;
        l.ibw = 1.0 / l.bw;
    }

    // Pass 2: accumulate ground points (cell index kept for the keyframe pass).
    let mut cell_idx: Vec<u32> = vec![u32::MAX; pts.len()];
    for (k, p) in pts.iter().enumerate() {
        if p.slot == u32::MAX {
            continue;
        }
        let (i, j) = (cell_of(p.a, inv_r), cell_of(p.b, inv_r));
        let l = &mut levels[p.slot as usize];
        if let Some(c) = l.cell(i, j) {
            l.count[c] += 1;
            l.hsum[c] += p.h;
            cell_idx[k] = c as u32;
        }
        if levels.len() > 1 {
            // a higher ground level blocks the levels below it like any other point
            let lv = levels[p.slot as usize].level;
            for l in levels.iter_mut().filter(|l| l.level < lv) {
                if let (Some(c), Some(bit)) = (l.cell(i, j), l.bin(p.h)) {
                    l.mask[c] |= 1u128 << bit;
                }
            }
        }
    }
    // Non-ground points: height masks.
    let (hmin, hmax) = levels
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), l| {
            (a.min(l.blo), b.max(l.blo + BINS * l.bw))
        });
    for (index, p) in obs.other.iter().enumerate() {
        let d = p - o;
        let h = d.dot(&n);
        if !(h >= hmin && h < hmax) {
            if !p.coords.iter().all(|c| c.is_finite()) {
                return Err(PlacesError::NonFinitePoint {
                    what: "other",
                    index,
                });
            }
            continue;
        }
        let (a, b) = (d.dot(&u), d.dot(&v));
        if !(a.abs() <= ext && b.abs() <= ext) {
            continue;
        }
        let (i, j) = (cell_of(a, inv_r), cell_of(b, inv_r));
        for l in &mut levels {
            if let (Some(c), Some(bit)) = (l.cell(i, j), l.bin(h)) {
                l.mask[c] |= 1u128 << bit;
            }
        }
    }

    // Flat (horizontal-surface) evidence: cells whose heights span at most `FLAT_SPAN`; closed per
    // height group with bridging distance `flat_closing`.
    let flat_rho = (0.5 * params.flat_closing * inv_s / r).ceil() as usize;
    let rc = (params.observed_closing * inv_s / r).round() as usize;
    // Candidate validity, placement and keyframes, level by level.
    let min_q = params.min_quadrant_points.max(1);
    let blocks = (params.observed_blocks as usize).clamp(2, steps);
    let blocks = if steps.is_multiple_of(blocks) {
        blocks
    } else {
        2
    };
    let bs = steps / blocks;
    let min_new = ((params.gap_fill_min_new * (steps * steps) as f64).ceil() as u32).max(1);
    let mut tiles: Vec<LocalTile> = Vec::new();
    let mut blocked = BlockedMap {
        origin: o,
        u,
        v,
        n,
        cell: r,
        level_spacing: ls,
        levels: Vec::new(),
    };
    for l in &levels {
        if l.w < steps || l.h < steps {
            continue;
        }
        let (w, h) = (l.w, l.h);
        let (wp, hp) = (w + 1 - steps, h + 1 - steps);
        let csat = sat(&l.count, w, h);
        // Observed cells: ground cells, closed (dilate, then erode) by a square of half-side `rc`.
        let obs_cells: Vec<u32> = if rc == 0 {
            l.count.iter().map(|&c| u32::from(c > 0)).collect()
        } else {
            let seen: Vec<bool> = l.count.iter().map(|&c| c > 0).collect();
            let d = morph(&seen, w, h, rc, true);
            morph(&d, w, h, rc, false)
                .into_iter()
                .map(u32::from)
                .collect()
        };
        let osat = sat(&obs_cells, w, h);
        let hsat = sat(&l.hsum, w, h);
        let closed;
        let mask: &[u128] = if flat_rho > 0 {
            let flat_bins = ((FLAT_SPAN * inv_s) / l.bw).floor() as u32;
            let group_bins = (((FLAT_GROUP * inv_s) / l.bw).round() as u32).max(1);
            closed = close_flat(&l.mask, w, h, flat_rho, flat_bins, group_bins);
            &closed
        } else {
            &l.mask
        };
        let wor = window_or(mask, w, h, steps);
        {
            // bins whose centre lies in (base + dmin, base + dmax]: evidence over the level's floor
            let base = f64::from(l.level) * ls;
            let t0 = f64::from(ifloor((base + dmin - l.blo) * l.ibw - 0.5) + 1);
            let t1 = f64::from(ifloor((base + dmax - l.blo) * l.ibw - 0.5));
            let band = band_bits(t0, t1);
            let mut bits = vec![0u64; (w * h).div_ceil(64)];
            for (k, &m) in mask.iter().enumerate() {
                if m & band != 0 {
                    bits[k / 64] |= 1 << (k % 64);
                }
            }
            blocked.levels.push(BlockedLevel {
                level: l.level,
                i0: l.i0,
                j0: l.j0,
                w: w as u32,
                h: h as u32,
                bits,
            });
        }
        let mut valid = vec![false; wp * hp];
        let tile_height = |p: usize, q: usize| {
            let c = box_sum(&csat, w, (p, q), (p + steps, q + steps));
            box_sum(&hsat, w, (p, q), (p + steps, q + steps)) / f64::from(c)
        };
        let mut phase = vec![0u32; steps * steps];
        // Block test, separably: `occ` marks observed blocks by their lower-left cell, `rows` ANDs
        // the `blocks` blocks along a tile's row, `ok` ANDs those along its column.
        let (wb, hb) = (w + 1 - bs, h + 1 - bs);
        let mut occ = vec![false; wb * hb];
        for j in 0..hb {
            for i in 0..wb {
                occ[j * wb + i] = box_sum(&csat, w, (i, j), (i + bs, j + bs)) >= min_q
                    || (rc > 0 && box_sum(&osat, w, (i, j), (i + bs, j + bs)) > 0);
            }
        }
        let mut rows = vec![false; wp * hb];
        for j in 0..hb {
            let src = &occ[j * wb..(j + 1) * wb];
            for (p, d) in rows[j * wp..(j + 1) * wp].iter_mut().enumerate() {
                *d = (0..blocks).all(|k| src[p + k * bs]);
            }
        }
        for q in 0..hp {
            for p in 0..wp {
                let quads_ok = (0..blocks).all(|k| rows[(q + k * bs) * wp + p]);
                if !quads_ok {
                    continue;
                }
                let evidence = wor[q * wp + p];
                if evidence != 0 {
                    // bins whose centre lies in (m + dmin, m + dmax]
                    let m = tile_height(p, q);
                    let t0 = f64::from(ifloor((m + dmin - l.blo) * l.ibw - 0.5) + 1);
                    let t1 = f64::from(ifloor((m + dmax - l.blo) * l.ibw - 0.5));
                    if evidence & band_bits(t0, t1) != 0 {
                        continue;
                    }
                }
                valid[q * wp + p] = true;
                phase[((q + l.j0.rem_euclid(steps as i32) as usize) % steps) * steps
                    + (p + l.i0.rem_euclid(steps as i32) as usize) % steps] += 1;
            }
        }
        // Regular grid at the best phase (absolute lattice, so it does not depend on the box).
        let best = (0..phase.len())
            .max_by_key(|&k| (phase[k], std::cmp::Reverse(k)))
            .unwrap_or(0);
        let (pi, pj) = (best % steps, best / steps);
        let mut chosen: Vec<(usize, usize)> = Vec::new();
        let mut covered = vec![0u8; w * h];
        let mark = |covered: &mut [u8], p: usize, q: usize| {
            for row in covered[q * w..(q + steps) * w].chunks_exact_mut(w) {
                row[p..p + steps].iter_mut().for_each(|c| *c = 1);
            }
        };
        for q in 0..hp {
            if (q + l.j0.rem_euclid(steps as i32) as usize) % steps != pj {
                continue;
            }
            for p in 0..wp {
                if (p + l.i0.rem_euclid(steps as i32) as usize) % steps == pi && valid[q * wp + p] {
                    chosen.push((p, q));
                    mark(&mut covered, p, q);
                }
            }
        }
        // Gap filling. `coverable`: cells some valid tile covers.
        // (separably: a cell is covered by a valid tile with lower-left in [c - S + 1, c])
        let mut crow = vec![0u16; w * hp];
        for q in 0..hp {
            let mut cnt = 0u16;
            for i in 0..w {
                if i < wp {
                    cnt += u16::from(valid[q * wp + i]);
                }
                if i >= steps {
                    cnt -= u16::from(valid[q * wp + i - steps]);
                }
                crow[q * w + i] = cnt;
            }
        }
        let mut coverable = vec![false; w * h];
        let mut cnt = vec![0u16; w];
        for j in 0..h {
            if j < hp {
                for (c, &x) in cnt.iter_mut().zip(&crow[j * w..(j + 1) * w]) {
                    *c += x;
                }
            }
            if j >= steps {
                for (c, &x) in cnt
                    .iter_mut()
                    .zip(&crow[(j - steps) * w..(j - steps + 1) * w])
                {
                    *c -= x;
                }
            }
            for (o, &c) in coverable[j * w..(j + 1) * w].iter_mut().zip(&cnt) {
                *o = c > 0;
            }
        }
        let area = (steps * steps) as u32;
        let mut local: Vec<u32> = Vec::new();
        for cj in 0..h {
            for ci in 0..w {
                let c = cj * w + ci;
                if !coverable[c] || covered[c] != 0 {
                    continue;
                }
                let mut best: Option<(u32, usize, usize)> = None;
                // local summed-area table of `covered` over the candidates' cells
                let (q0, p0) = (cj.saturating_sub(steps - 1), ci.saturating_sub(steps - 1));
                let (q1, p1) = (cj.min(hp - 1), ci.min(wp - 1));
                let (lw, lh) = (p1 + steps - p0, q1 + steps - q0);
                local.clear();
                local.resize((lw + 1) * (lh + 1), 0);
                for j in 0..lh {
                    let row = &covered[(q0 + j) * w + p0..(q0 + j) * w + p0 + lw];
                    let mut acc = 0u32;
                    for (i, &x) in row.iter().enumerate() {
                        acc += u32::from(x);
                        local[(j + 1) * (lw + 1) + i + 1] = local[j * (lw + 1) + i + 1] + acc;
                    }
                }
                for q in q0..=q1 {
                    for p in p0..=p1 {
                        if !valid[q * wp + p] {
                            continue;
                        }
                        let cov = box_sum(
                            &local,
                            lw,
                            (p - p0, q - q0),
                            (p - p0 + steps, q - q0 + steps),
                        );
                        let new = area - cov;
                        if best.is_none_or(|(bn, _, _)| new > bn) {
                            best = Some((new, p, q));
                        }
                    }
                }
                if let Some((new, p, q)) = best
                    && new >= min_new
                {
                    chosen.push((p, q));
                    mark(&mut covered, p, q);
                }
            }
        }
        // Tiles, with their keyframe counts (cell -> chosen tiles, then one pass over the points).
        chosen.sort_by_key(|&(p, q)| (q, p));
        let mut offsets = vec![0u32; w * h + 1];
        for &(p, q) in &chosen {
            for j in q..q + steps {
                for i in p..p + steps {
                    offsets[j * w + i + 1] += 1;
                }
            }
        }
        for c in 0..w * h {
            offsets[c + 1] += offsets[c];
        }
        let mut fill = offsets.clone();
        let mut members = vec![0u32; offsets[w * h] as usize];
        for (t, &(p, q)) in chosen.iter().enumerate() {
            for j in q..q + steps {
                for i in p..p + steps {
                    let c = j * w + i;
                    members[fill[c] as usize] = t as u32;
                    fill[c] += 1;
                }
            }
        }
        let slot = levels.iter().position(|x| x.level == l.level).unwrap_or(0) as u32;
        let mut kfs: Vec<Vec<(KeyframeId, u32)>> = vec![Vec::new(); chosen.len()];
        for (k, pt) in pts.iter().enumerate() {
            if pt.slot != slot || cell_idx[k] == u32::MAX {
                continue;
            }
            let c = cell_idx[k] as usize;
            let kf = ground[k].keyframe;
            for &t in &members[offsets[c] as usize..offsets[c + 1] as usize] {
                let list = &mut kfs[t as usize];
                match list.last_mut() {
                    Some((x, n)) if *x == kf => *n += 1,
                    _ => {
                        if let Some(e) = list.iter_mut().find(|(x, _)| *x == kf) {
                            e.1 += 1;
                        } else {
                            list.push((kf, 1));
                        }
                    }
                }
            }
        }
        for (t, &(p, q)) in chosen.iter().enumerate() {
            let m = tile_height(p, q);
            let (pa, qa) = (p as i32 + l.i0, q as i32 + l.j0);
            let ca = (f64::from(pa) + s_half as f64) * r;
            let cb = (f64::from(qa) + s_half as f64) * r;
            let centre = o + u * ca + v * cb + n * m;
            let mut keyframes: Vec<KeyframeCount> = kfs[t]
                .iter()
                .map(|&(keyframe, points)| KeyframeCount { keyframe, points })
                .collect();
            keyframes.sort_by_key(|k| k.keyframe);
            tiles.push(LocalTile {
                key: [pa, qa, l.level],
                frame: TileFrame {
                    centre,
                    u: Unit::new_unchecked(u),
                    v: Unit::new_unchecked(v),
                    normal: plane.normal,
                },
                keyframes,
                points: box_sum(&csat, w, (p, q), (p + steps, q + steps)),
            });
        }
    }
    tiles.sort_by_key(|t| (t.key[2], t.key[1], t.key[0]));
    Ok(SubmapTiling {
        plane,
        scale,
        tiles,
        blocked,
    })
}
