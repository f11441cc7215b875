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
//!
//! **Cost** (one submap of `N` points over `C` cells; every step gives exactly the result of
//! its direct definition, checked against brute-force references in the unit tests):
//! * two passes over the ground points (plane coordinates are recomputed rather than stored;
//!   the cell box follows from the coordinates' min / max, `floor(a / r)` being monotone) and
//!   one over the other points: `O(N)`, 4 bytes kept per ground point;
//! * block test and observed closing on bit rasters ([`crate::bits`]): box operations of radius
//!   `k` cost `O(k)` word operations per 64 cells;
//! * overhang test: the window OR of the masks is streamed one window row at a time (van Herk /
//!   Gil-Werman, `O(C)`, `2 S` rows held), and only windows that pass the block test are tested;
//! * gap filling: the covered cells of the candidate windows of a cell come from running sums
//!   along rows and columns (`O(S^2)` per cell instead of a local summed-area table);
//! * keyframe counts: the points are sorted by cell (counting sort), so a tile's points are `S`
//!   contiguous runs, counted per dense keyframe index (`O(points in the tile)` per tile).

use nalgebra::{Point3, Unit, Vector3};

use crate::bits::Bits;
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
    /// The same rasters for evidence at `(wall_min_height, overhang_max]` above the level (a
    /// subset of `levels`' cells): walls and tall furniture, for line-of-sight tests (maps saved
    /// before it read as empty).
    #[serde(default)]
    pub tall: Vec<BlockedLevel>,
}

/// Which rasters of a [`BlockedMap`] a test reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Raster {
    /// Evidence at `(overhang_min, overhang_max]` above the level (edges, tile drops).
    Overhang,
    /// Evidence at `(wall_min_height, overhang_max]` above the level (line of sight).
    Wall,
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
    /// Coarse index, rebuilt rather than saved ([`BlockedLevel::build_coarse`]): bit `k` is set
    /// when block `k` of `COARSE x COARSE` cells (row-major, `ceil(w / COARSE)` blocks per row)
    /// holds a blocked cell. Empty means "not built" (every query then answers "maybe").
    #[serde(skip)]
    pub coarse: Vec<u64>,
}

/// Side (cells) of the blocks of [`BlockedLevel::coarse`].
const COARSE: usize = 8;

impl BlockedLevel {
    fn coarse_cols(&self) -> usize {
        (self.w as usize).div_ceil(COARSE)
    }

    /// Builds the coarse index from `bits`.
    pub fn build_coarse(&mut self) {
        let (w, h) = (self.w as usize, self.h as usize);
        let cw = self.coarse_cols();
        let mut coarse = vec![0u64; (cw * h.div_ceil(COARSE)).div_ceil(64).max(1)];
        for (m, &word) in self.bits.iter().enumerate() {
            let mut x = word;
            while x != 0 {
                let k = m * 64 + x.trailing_zeros() as usize;
                x &= x - 1;
                if k < w * h {
                    let (i, j) = (k % w, k / w);
                    let b = (j / COARSE) * cw + i / COARSE;
                    coarse[b / 64] |= 1 << (b % 64);
                }
            }
        }
        self.coarse = coarse;
    }

    /// Whether a cell of the absolute box `[i0, i1] x [j0, j1]` may be blocked (exact at the
    /// resolution of the coarse blocks; `true` when the index is not built).
    fn may_hold(&self, (i0, i1): (i32, i32), (j0, j1): (i32, i32)) -> bool {
        if self.coarse.is_empty() {
            return true;
        }
        let (di0, dj0) = ((i0 - self.i0).max(0), (j0 - self.j0).max(0));
        let (di1, dj1) = (
            (i1 - self.i0).min(self.w as i32 - 1),
            (j1 - self.j0).min(self.h as i32 - 1),
        );
        if di1 < di0 || dj1 < dj0 {
            return false;
        }
        let cw = self.coarse_cols();
        let c = COARSE as i32;
        (dj0 / c..=dj1 / c).any(|bj| {
            (di0 / c..=di1 / c).any(|bi| {
                let b = bj as usize * cw + bi as usize;
                self.coarse[b / 64] >> (b % 64) & 1 == 1
            })
        })
    }
}

impl BlockedMap {
    /// Builds every level's coarse index (after tiling and after loading).
    pub fn build_index(&mut self) {
        for l in self.levels.iter_mut().chain(self.tall.iter_mut()) {
            l.build_coarse();
        }
    }

    /// The rasters of `which`.
    pub fn raster(&self, which: Raster) -> &[BlockedLevel] {
        match which {
            Raster::Overhang => &self.levels,
            Raster::Wall => &self.tall,
        }
    }

    /// Whether the submap-frame segment `[x0, x1]`, sampled every half cell (obstacle evidence
    /// can be one cell wide, with holes where its points were sparser than the cells), has a
    /// sample over a cell of the `which` rasters. Segments that [`BlockedMap::may_cross`] rules
    /// out are answered without sampling: the same answer, as no sample can fall outside the box
    /// it tests.
    pub fn segment_hits(&self, which: Raster, x0: &Point3<f64>, x1: &Point3<f64>) -> bool {
        if !self.may_cross(which, x0, x1) {
            return false;
        }
        let levels = self.raster(which);
        let k = ((x1 - x0).norm() / (0.5 * self.cell))
            .ceil()
            .clamp(1.0, 4096.0) as usize;
        (0..=k).any(|i| self.hit(levels, &(x0 + (x1 - x0) * (i as f64 / k as f64))))
    }

    /// Whether a point sampled on the segment `[x0, x1]` (submap frame) may lie over a cell of
    /// the `which` rasters: `false` only when no level holds such a cell within one cell of the
    /// box spanned by the end points' plane coordinates. The plane coordinates are affine in `x`,
    /// so every point of the segment has coordinates inside that box, and a sample computed in
    /// floating point deviates from it by rounding only (`~1e-15` of the coordinates' magnitude,
    /// far below a cell under the guard below), so no sample lies over such a cell then.
    pub fn may_cross(&self, which: Raster, x0: &Point3<f64>, x1: &Point3<f64>) -> bool {
        let levels = self.raster(which);
        if levels.is_empty() || self.cell.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return false;
        }
        let mag = x0.coords.amax() + x1.coords.amax() + self.origin.coords.amax();
        if !(mag.is_finite() && mag * 1e-9 < self.cell) {
            return true;
        }
        let (d0, d1) = (x0 - self.origin, x1 - self.origin);
        let (a0, a1) = (d0.dot(&self.u), d1.dot(&self.u));
        let (b0, b1) = (d0.dot(&self.v), d1.dot(&self.v));
        let ci = (
            ifloor(a0.min(a1) / self.cell) - 1,
            ifloor(a0.max(a1) / self.cell) + 1,
        );
        let cj = (
            ifloor(b0.min(b1) / self.cell) - 1,
            ifloor(b0.max(b1) / self.cell) + 1,
        );
        levels.iter().any(|l| l.may_hold(ci, cj))
    }

    /// Whether the submap-frame point `x` lies over a blocked cell of its level.
    pub fn blocked(&self, x: &Point3<f64>) -> bool {
        self.hit(&self.levels, x)
    }

    fn hit(&self, levels: &[BlockedLevel], x: &Point3<f64>) -> bool {
        if levels.is_empty() || self.cell.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return false;
        }
        let d = x - self.origin;
        let (a, b, hh) = (d.dot(&self.u), d.dot(&self.v), d.dot(&self.n));
        if !(a.is_finite() && b.is_finite() && hh.is_finite()) || a.abs() > 1e7 * self.cell {
            return false;
        }
        let level = ifloor(hh / self.level_spacing + 0.5);
        let (i, j) = (ifloor(a / self.cell), ifloor(b / self.cell));
        levels.iter().filter(|l| l.level == level).any(|l| {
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

/// Dense indices of keyframes: `ids[k]` is the keyframe of index `k`, in order of first
/// appearance. Points come grouped by keyframe, so the last one is tried before the map.
#[derive(Default)]
struct KeyframeIndex {
    ids: Vec<KeyframeId>,
    map: std::collections::HashMap<KeyframeId, u32>,
}

impl KeyframeIndex {
    fn of(&mut self, kf: KeyframeId) -> u32 {
        if self.ids.last() == Some(&kf) {
            return self.ids.len() as u32 - 1;
        }
        let next = self.ids.len() as u32;
        let k = *self.map.entry(kf).or_insert(next);
        if k == next {
            self.ids.push(kf);
        }
        k
    }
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
    /// Per cell: ground-point count and sum of heights, side by side (one cache line per point
    /// in the accumulation pass).
    acc: Vec<CellAcc>,
    mask: Vec<u128>,
    /// Height bins of the masks: bin `k` holds heights in `blo + [k, k + 1) bw`.
    blo: f64,
    bw: f64,
    ibw: f64,
    /// Box bounds while sizing (absolute cells).
    lo: (i32, i32),
    hi: (i32, i32),
    /// Plane-coordinate bounds of the level's ground points: `floor(a / r)` is non-decreasing in
    /// `a`, so the cell box for any cell side `r` follows from them without another pass.
    amin: (f64, f64),
    amax: (f64, f64),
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

/// Ground-point count and height sum of one raster cell.
#[derive(Debug, Clone, Copy, Default)]
struct CellAcc {
    hsum: f64,
    count: u32,
}

/// Summed-area table over a `w x h` raster of values `v(j * w + i)`:
/// `t[j * (w + 1) + i]` = sum over `[0, i) x [0, j)`.
fn sat_by<T: Copy + Default + std::ops::Add<Output = T> + std::ops::Sub<Output = T>>(
    w: usize,
    h: usize,
    v: impl Fn(usize) -> T,
) -> Vec<T> {
    let mut t = vec![T::default(); (w + 1) * (h + 1)];
    for j in 0..h {
        let mut row = T::default();
        for i in 0..w {
            row = row + v(j * w + i);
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

/// OR over every `s x s` window of a `w x h` raster of masks, streamed one output row at a time
/// (row `q` holds the windows with lower-left `(p, q)`, `p < wp = w - s + 1`), so only `2 s` rows
/// are ever held instead of four whole rasters.
///
/// Separable van Herk / Gil-Werman: along a row, per block of `s` cells, prefix ORs `g` and suffix
/// ORs `f` give the window `[p, p + s)` as `f[p] | g[p + s - 1]`; the row results `R[j]` are then
/// combined the same way down the columns: with column blocks of `s` rows starting at `b`,
/// `F[q] = R[q] | ... | R[b + s - 1]` (suffix within `q`'s block) and
/// `G[b + s - 1 + k] = R[b + s] | ... | R[b + s + k - 1]` (prefix within the next block), the
/// window row is `O[b + k] = F[b + k] | G[b + s - 1 + k]`, `O[b] = F[b]`. Three ORs per element,
/// whatever `s`; bitwise OR is exact, so the order of combination does not matter.
struct WindowOr<'a> {
    mask: &'a [u128],
    w: usize,
    h: usize,
    s: usize,
    wp: usize,
    hp: usize,
    /// `F` of the current column block (`s` rows of `wp`).
    cur: Vec<u128>,
    /// `R` of the next column block, filled as it is needed.
    next: Vec<u128>,
    /// Rows of `next` computed so far.
    next_rows: usize,
    /// Running `G` of the next block.
    gacc: Vec<u128>,
    out: Vec<u128>,
    /// Start of the current block and the offset `k` of the next output row in it.
    b: usize,
    k: usize,
    f: Vec<u128>,
    g: Vec<u128>,
}

impl<'a> WindowOr<'a> {
    /// Needs `s <= w` and `s <= h`.
    fn new(mask: &'a [u128], w: usize, h: usize, s: usize) -> Self {
        let (wp, hp) = (w + 1 - s, h + 1 - s);
        let mut me = WindowOr {
            mask,
            w,
            h,
            s,
            wp,
            hp,
            cur: vec![0; s * wp],
            next: vec![0; s * wp],
            next_rows: 0,
            gacc: vec![0; wp],
            out: vec![0; wp],
            b: 0,
            k: 0,
            f: vec![0; w],
            g: vec![0; w],
        };
        // the first block is full (h >= s): its R rows, then F in place
        for j in 0..s {
            me.row_into(j, true, j);
        }
        suffix_rows(&mut me.cur, wp, s);
        me
    }

    /// `R[j]` (the row pass of raster row `j`) into row `slot` of `cur` or `next`.
    fn row_into(&mut self, j: usize, into_cur: bool, slot: usize) {
        let (w, s, wp) = (self.w, self.s, self.wp);
        let src = &self.mask[j * w..(j + 1) * w];
        for b in (0..w).step_by(s) {
            let e = (b + s).min(w);
            let mut acc = 0u128;
            for (g, &x) in self.g[b..e].iter_mut().zip(&src[b..e]) {
                acc |= x;
                *g = acc;
            }
            acc = 0;
            for (f, &x) in self.f[b..e].iter_mut().zip(&src[b..e]).rev() {
                acc |= x;
                *f = acc;
            }
        }
        let dst = if into_cur {
            &mut self.cur[slot * wp..(slot + 1) * wp]
        } else {
            &mut self.next[slot * wp..(slot + 1) * wp]
        };
        for (p, o) in dst.iter_mut().enumerate() {
            *o = self.f[p] | self.g[p + s - 1];
        }
    }

    /// The next window row (`q = 0, 1, ..., hp - 1` in turn); `None` after the last.
    fn next_row(&mut self) -> Option<&[u128]> {
        let (s, wp) = (self.s, self.wp);
        if self.k == s {
            // move to the next block: finish its R rows (it is full: b + s < hp + s - 1 < h + 1),
            // F in place, and it becomes the current block
            self.b += s;
            self.k = 0;
            if self.b >= self.hp {
                return None;
            }
            for slot in self.next_rows..s {
                self.row_into(self.b + slot, false, slot);
            }
            suffix_rows(&mut self.next, wp, s);
            std::mem::swap(&mut self.cur, &mut self.next);
            self.next_rows = 0;
        }
        let q = self.b + self.k;
        if q >= self.hp {
            return None;
        }
        if self.k == 0 {
            self.out.copy_from_slice(&self.cur[..wp]);
            self.gacc.iter_mut().for_each(|x| *x = 0);
        } else {
            // row b + s + k - 1 < h because q + s - 1 <= h - 1
            let slot = self.k - 1;
            let j = self.b + s + slot;
            debug_assert!(j < self.h && slot == self.next_rows);
            self.row_into(j, false, slot);
            self.next_rows += 1;
            let row = &self.next[slot * wp..(slot + 1) * wp];
            let cur = &self.cur[self.k * wp..(self.k + 1) * wp];
            for (((o, g), &r), &c) in self.out.iter_mut().zip(&mut self.gacc).zip(row).zip(cur) {
                *g |= r;
                *o = c | *g;
            }
        }
        self.k += 1;
        Some(&self.out)
    }
}

/// Suffix ORs over the `s` rows of `v` (rows of `wp`), in place: row `i` becomes `R[i] | ... | R[s-1]`.
fn suffix_rows(v: &mut [u128], wp: usize, s: usize) {
    for i in (0..s.saturating_sub(1)).rev() {
        let (a, b) = v.split_at_mut((i + 1) * wp);
        for (x, &y) in a[i * wp..].iter_mut().zip(&b[..wp]) {
            *x |= y;
        }
    }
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

/// Closes, in place, the flat cells of each height group of the masks by a square of half-side
/// `rho` (new cells get the group's lowest bit). The flat cells are found on the input masks
/// before any is changed.
fn close_flat(mask: &mut [u128], w: usize, h: usize, rho: usize, flat_bins: u32, group: u32) {
    let out = mask;
    // (group, cell, lowest bit) of flat cells
    let mut flat: Vec<(u32, usize, u32)> = Vec::new();
    for (c, &m) in out.iter().enumerate() {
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
        let mut r = Bits::new(bw_, bh_);
        for &(_, c, _) in chunk {
            r.set(c % w - bi0, c / w - bj0);
        }
        let e = r.morph(rho, true).morph(rho, false);
        let bit = 1u128 << chunk.iter().map(|x| x.2).min().unwrap_or(0);
        e.for_each_set(|i, j| out[(j + bj0) * w + i + bi0] |= bit);
    }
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
    // occupancy 0/1 and its 3x3 box sums (0..=9) are small integers: bytes hold them exactly
    let mut occ = vec![0u8; w * h];
    for &(a, b) in pts {
        let i = ((a - amin) / c) as usize + 1;
        let j = ((b - bmin) / c) as usize + 1;
        occ[j * w + i] = 1;
    }
    // 3x3 box blur (separably: row sums, then column sums), then central differences.
    let mut rs = vec![0u8; w * h];
    for j in 0..h {
        let (src, dst) = (&occ[j * w..(j + 1) * w], &mut rs[j * w..(j + 1) * w]);
        for i in 1..w - 1 {
            dst[i] = src[i - 1] + src[i] + src[i + 1];
        }
    }
    let mut bl = vec![0u8; w * h];
    for j in 1..h - 1 {
        for i in 1..w - 1 {
            bl[j * w + i] = rs[(j - 1) * w + i] + rs[j * w + i] + rs[(j + 1) * w + i];
        }
    }
    let diff = |x: u8, y: u8| f64::from(i16::from(x) - i16::from(y));
    let (mut re, mut im, mut tot) = (0.0f64, 0.0f64, 0.0f64);
    for j in 2..h.saturating_sub(2) {
        for i in 2..w - 2 {
            let gx = diff(bl[j * w + i + 1], bl[j * w + i - 1]);
            let gy = diff(bl[(j + 1) * w + i], bl[(j - 1) * w + i]);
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

    // Pass 1: plane coordinates, levels and boxes. Only each point's level slot is kept (the
    // plane coordinates are recomputed, bit for bit, in pass 2: cheaper than storing them).
    let plane_coords = |x: &Point3<f64>| {
        let d = x - o;
        (d.dot(&u), d.dot(&v), d.dot(&n))
    };
    let mut levels: Vec<Level> = Vec::new();
    // per point: its level slot (pass 1), then its cell (pass 2); `u32::MAX` when ignored
    let mut cell_idx: Vec<u32> = Vec::with_capacity(ground.len());
    let mut last_slot = 0usize;
    for (gi, g) in ground.iter().enumerate() {
        let (a, b, h) = plane_coords(&g.position);
        if !(a.abs() <= ext && b.abs() <= ext && h.is_finite()) {
            if !g.position.coords.iter().all(|c| c.is_finite()) {
                return Err(PlacesError::NonFinitePoint {
                    what: "ground",
                    index: gi,
                });
            }
            cell_idx.push(u32::MAX);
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
                        acc: Vec::new(),
                        mask: Vec::new(),
                        blo: 0.0,
                        bw: 1.0,
                        ibw: 1.0,
                        lo: (i32::MAX, i32::MAX),
                        hi: (i32::MIN, i32::MIN),
                        amin: (f64::INFINITY, f64::INFINITY),
                        amax: (f64::NEG_INFINITY, f64::NEG_INFINITY),
                    });
                    levels.len() - 1
                }
            };
        }
        let l = &mut levels[last_slot];
        l.amin = (l.amin.0.min(a), l.amin.1.min(b));
        l.amax = (l.amax.0.max(a), l.amax.1.max(b));
        cell_idx.push(last_slot as u32);
    }
    // Cell side: halve the steps while a level's raster would be too large.
    let cell_of = |a: f64, inv_r: f64| ifloor(a * inv_r);
    let mut inv_r;
    loop {
        inv_r = steps as f64 / nl;
        for l in &mut levels {
            // min / max of `floor(a / r)` over the points = floor of the min / max `a` (monotone)
            l.lo = (cell_of(l.amin.0, inv_r), cell_of(l.amin.1, inv_r));
            l.hi = (cell_of(l.amax.0, inv_r), cell_of(l.amax.1, inv_r));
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
        l.acc = vec![CellAcc::default(); cells];
        l.mask = vec![0; cells];
    }
    // Height bins per level, relative to its base `k * ls`: `(-ls / 2 + dmin, ls / 2 + dmax]`.
    for l in &mut levels {
        let span = ls + dmax - dmin;
        l.blo = f64::from(l.level) * ls - 0.5 * ls + dmin;
        l.bw = span / BINS;
        l.ibw = 1.0 / l.bw;
    }

    // Pass 2: accumulate ground points. `cell_idx` turns from the slot into the cell index
    // within all levels' cells (level `s` owns `[base[s], base[s + 1])`), for the keyframe pass.
    let mut base = Vec::with_capacity(levels.len() + 1);
    base.push(0usize);
    for l in &levels {
        base.push(base[base.len() - 1] + l.w * l.h);
    }
    // cell indices must fit in u32 (`u32::MAX` marks ignored points)
    let fits = base[levels.len()] < u32::MAX as usize;
    // dense keyframe index of each point (for the keyframe counts)
    let mut kfi = KeyframeIndex::default();
    let mut kf_idx: Vec<u32> = Vec::with_capacity(ground.len());
    for (g, ci) in ground.iter().zip(cell_idx.iter_mut()) {
        kf_idx.push(kfi.of(g.keyframe));
        if *ci == u32::MAX {
            continue;
        }
        let slot = *ci as usize;
        *ci = u32::MAX;
        let (a, b, h) = plane_coords(&g.position);
        let (i, j) = (cell_of(a, inv_r), cell_of(b, inv_r));
        let l = &mut levels[slot];
        if let Some(c) = l.cell(i, j) {
            let e = &mut l.acc[c];
            e.count += 1;
            e.hsum += h;
            if fits {
                *ci = (base[slot] + c) as u32;
            }
        }
        if levels.len() > 1 {
            // a higher ground level blocks the levels below it like any other point
            let lv = levels[slot].level;
            for l in levels.iter_mut().filter(|l| l.level < lv) {
                if let (Some(c), Some(bit)) = (l.cell(i, j), l.bin(h)) {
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
        tall: Vec::new(),
    };
    let dwall = params.wall_min_height * inv_s;
    for (slot, l) in levels.iter_mut().enumerate() {
        if l.w < steps || l.h < steps {
            continue;
        }
        let (w, h) = (l.w, l.h);
        let (wp, hp) = (w + 1 - steps, h + 1 - steps);
        let csat = sat_by(w, h, |c| l.acc[c].count);
        let hsat = sat_by(w, h, |c| l.acc[c].hsum);
        // Block test, separably on bit rows. `occ` marks observed blocks by their lower-left cell:
        // at least `min_q` ground points, or an observed cell (ground cells closed, i.e. dilated
        // then eroded, by a square of half-side `rc`); `quads` ANDs the `blocks` blocks along a
        // tile's row, then along its column.
        let (wb, hb) = (w + 1 - bs, h + 1 - bs);
        let seen = Bits::from_fn(w, h, |c| l.acc[c].count > 0);
        let closed = (rc > 0).then(|| seen.morph(rc, true).morph(rc, false));
        let occ = if min_q == 1 {
            // ">= 1 point in the block" is "some ground cell in the block"
            let mut src = seen;
            if let Some(c) = &closed {
                src.or_with(c);
            }
            src.window_any(bs)
        } else {
            let mut occ = Bits::from_fn(wb, hb, |k| {
                let (i, j) = (k % wb, k / wb);
                box_sum(&csat, w, (i, j), (i + bs, j + bs)) >= min_q
            });
            if let Some(c) = &closed {
                occ.or_with(&c.window_any(bs));
            }
            occ
        };
        let quads = occ.all_along_rows(blocks, bs).all_along_cols(blocks, bs);
        debug_assert_eq!((quads.w, quads.h), (wp, hp));
        let mut mask = std::mem::take(&mut l.mask);
        if flat_rho > 0 {
            let flat_bins = ((FLAT_SPAN * inv_s) / l.bw).floor() as u32;
            let group_bins = (((FLAT_GROUP * inv_s) / l.bw).round() as u32).max(1);
            close_flat(&mut mask, w, h, flat_rho, flat_bins, group_bins);
        }
        {
            // bins whose centre lies in (base + dmin, base + dmax]: evidence over the level's floor
            let base = f64::from(l.level) * ls;
            let t0 = f64::from(ifloor((base + dmin - l.blo) * l.ibw - 0.5) + 1);
            let t1 = f64::from(ifloor((base + dmax - l.blo) * l.ibw - 0.5));
            let band = band_bits(t0, t1);
            // and in (base + wall_min_height, base + dmax]: walls
            let tw = f64::from(ifloor((base + dwall - l.blo) * l.ibw - 0.5) + 1);
            let wall_band = band_bits(tw, t1);
            let mut bits = vec![0u64; (w * h).div_ceil(64)];
            let mut tall = vec![0u64; (w * h).div_ceil(64)];
            for (k, &m) in mask.iter().enumerate() {
                if m & band != 0 {
                    bits[k / 64] |= 1 << (k % 64);
                }
                if m & wall_band != 0 {
                    tall[k / 64] |= 1 << (k % 64);
                }
            }
            blocked.tall.push(BlockedLevel {
                level: l.level,
                i0: l.i0,
                j0: l.j0,
                w: w as u32,
                h: h as u32,
                bits: tall,
                coarse: Vec::new(),
            });
            blocked.levels.push(BlockedLevel {
                level: l.level,
                i0: l.i0,
                j0: l.j0,
                w: w as u32,
                h: h as u32,
                bits,
                coarse: Vec::new(),
            });
        }
        let mut valid = vec![false; wp * hp];
        let tile_height = |p: usize, q: usize| {
            let c = box_sum(&csat, w, (p, q), (p + steps, q + steps));
            box_sum(&hsat, w, (p, q), (p + steps, q + steps)) / f64::from(c)
        };
        let mut phase = vec![0u32; steps * steps];
        let mut wor = WindowOr::new(&mask, w, h, steps);
        let (pi0, pj0) = (
            l.i0.rem_euclid(steps as i32) as usize,
            l.j0.rem_euclid(steps as i32) as usize,
        );
        let pmod: Vec<usize> = (0..wp).map(|p| (p + pi0) % steps).collect();
        for q in 0..hp {
            let Some(wrow) = wor.next_row() else {
                break;
            };
            let prow = ((q + pj0) % steps) * steps;
            for (m, &word) in quads.row(q).iter().enumerate() {
                let mut x = word;
                while x != 0 {
                    let p = m * 64 + x.trailing_zeros() as usize;
                    x &= x - 1;
                    let evidence = wrow[p];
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
                    phase[prow + pmod[p]] += 1;
                }
            }
        }
        #[cfg(test)]
        if tests::CROSS_CHECK.with(|c| c.get()) {
            let counts: Vec<u32> = l.acc.iter().map(|c| c.count).collect();
            let want = tests::reference_valid(&tests::RefLevel {
                w,
                h,
                steps,
                blocks,
                min_q,
                rc,
                counts: &counts,
                mask: &mask,
                band: &|p, q| {
                    let m = tile_height(p, q);
                    let t0 = f64::from(ifloor((m + dmin - l.blo) * l.ibw - 0.5) + 1);
                    let t1 = f64::from(ifloor((m + dmax - l.blo) * l.ibw - 0.5));
                    band_bits(t0, t1)
                },
            });
            assert!(
                want == valid,
                "valid windows differ from the brute-force reference"
            );
            tests::CHECKED.with(|c| c.set(c.get() + valid.iter().filter(|&&v| v).count()));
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
        let (mut rc, mut cov): (Vec<u32>, Vec<u32>) = (Vec::new(), Vec::new());
        for cj in 0..h {
            for ci in 0..w {
                let c = cj * w + ci;
                if !coverable[c] || covered[c] != 0 {
                    continue;
                }
                let mut best: Option<(u32, usize, usize)> = None;
                // Covered cells of every candidate window `(p, q)`, `p0 <= p <= p1`,
                // `q0 <= q <= q1` (the tiles holding the cell), by running sums: along each row,
                // `rc(j, p + 1) = rc(j, p) + covered(p + S, j) - covered(p, j)`, then down the
                // columns, `cov(p, q + 1) = cov(p, q) + rc(q + S, p) - rc(q, p)` (exact integers).
                let (q0, p0) = (cj.saturating_sub(steps - 1), ci.saturating_sub(steps - 1));
                let (q1, p1) = (cj.min(hp - 1), ci.min(wp - 1));
                let (np, nq) = (p1 - p0 + 1, q1 - q0 + 1);
                let nr = nq + steps - 1;
                rc.clear();
                rc.resize(nr * np, 0);
                for (jj, out) in rc.chunks_exact_mut(np).enumerate() {
                    let start = (q0 + jj) * w + p0;
                    let row = &covered[start..start + np - 1 + steps];
                    let mut acc: u32 = row[..steps].iter().map(|&x| u32::from(x)).sum();
                    out[0] = acc;
                    for ((o, &add), &sub) in out[1..].iter_mut().zip(&row[steps..]).zip(row) {
                        acc = acc + u32::from(add) - u32::from(sub);
                        *o = acc;
                    }
                }
                cov.clear();
                cov.resize(nq * np, 0);
                for src in rc.chunks_exact(np).take(steps) {
                    for (c, &x) in cov[..np].iter_mut().zip(src) {
                        *c += x;
                    }
                }
                for qq in 1..nq {
                    let (prev, cur) = cov.split_at_mut(qq * np);
                    let prev = &prev[(qq - 1) * np..];
                    let add = &rc[(qq - 1 + steps) * np..(qq + steps) * np];
                    let sub = &rc[(qq - 1) * np..qq * np];
                    for (((c, &pv), &a), &sb) in cur[..np].iter_mut().zip(prev).zip(add).zip(sub) {
                        *c = pv + a - sb;
                    }
                }
                for q in q0..=q1 {
                    for p in p0..=p1 {
                        if !valid[q * wp + p] {
                            continue;
                        }
                        let new = area - cov[(q - q0) * np + (p - p0)];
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
        // Tiles, with their keyframe counts: the level's points are sorted by cell (counting sort
        // on `count`), so a tile's points are `steps` contiguous runs, one per row of its cells.
        chosen.sort_by_key(|&(p, q)| (q, p));
        // `end[c]`: one past the last point of cell `c` in `by_cell` (after the fill below)
        let mut end = vec![0u32; w * h];
        let mut acc = 0u32;
        for (e, c) in end.iter_mut().zip(&l.acc) {
            *e = acc;
            acc += c.count;
        }
        let (lo, hi) = (base[slot], base[slot + 1]);
        let mut by_cell = vec![0u32; acc as usize];
        for ((g, &ci), &kf) in ground.iter().zip(&cell_idx).zip(&kf_idx) {
            let c = if fits {
                let ci = ci as usize;
                if ci < lo || ci >= hi {
                    continue;
                }
                ci - lo
            } else {
                // more than 2^32 cells over all levels (thousands of levels): recompute
                let (a, b, hh) = plane_coords(&g.position);
                if !(a.abs() <= ext && b.abs() <= ext && hh.is_finite())
                    || ifloor(hh * level_inv + 0.5) != l.level
                {
                    continue;
                }
                match l.cell(cell_of(a, inv_r), cell_of(b, inv_r)) {
                    Some(c) => c,
                    None => continue,
                }
            };
            let e = &mut end[c];
            by_cell[*e as usize] = kf;
            *e += 1;
        }
        let start_of = |c: usize| if c == 0 { 0 } else { end[c - 1] as usize };
        let mut kfs: Vec<Vec<(KeyframeId, u32)>> = Vec::with_capacity(chosen.len());
        let mut counts = vec![0u32; kfi.ids.len()];
        let mut touched: Vec<u32> = Vec::new();
        for &(p, q) in &chosen {
            for j in q..q + steps {
                let run = &by_cell[start_of(j * w + p)..end[j * w + p + steps - 1] as usize];
                for &k in run {
                    let c = &mut counts[k as usize];
                    if *c == 0 {
                        touched.push(k);
                    }
                    *c += 1;
                }
            }
            let list = touched
                .drain(..)
                .map(|k| (kfi.ids[k as usize], std::mem::take(&mut counts[k as usize])))
                .collect();
            kfs.push(list);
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
    blocked.build_index();
    Ok(SubmapTiling {
        plane,
        scale,
        tiles,
        blocked,
    })
}

#[cfg(test)]
mod tests {
    //! The optimized tiling against straightforward references on sim submaps.
    use super::*;
    use crate::GroundPoint;
    use nalgebra::Isometry3;
    use sim::{Intrinsics, TrajectoryParams, World, WorldParams, render};
    use std::cell::Cell;

    thread_local! {
        /// When set, `tile_submap` checks every level's valid windows against [`reference_valid`].
        pub(super) static CROSS_CHECK: Cell<bool> = const { Cell::new(false) };
        /// Valid windows checked so far.
        pub(super) static CHECKED: Cell<usize> = const { Cell::new(0) };
    }

    /// One level's rasters as `tile_submap` has them before placement.
    pub(super) struct RefLevel<'a> {
        pub w: usize,
        pub h: usize,
        pub steps: usize,
        pub blocks: usize,
        pub min_q: u32,
        pub rc: usize,
        pub counts: &'a [u32],
        /// Height masks after the flat closing.
        pub mask: &'a [u128],
        /// Bins of the band `(m + d_min, m + d_max]` for the tile's mean height `m`.
        pub band: &'a dyn Fn(usize, usize) -> u128,
    }

    /// Brute force: a window is valid when every block holds `min_q` points or a cell of the
    /// closed observed raster, and the OR of its cells' masks has no bit in its band.
    pub(super) fn reference_valid(l: &RefLevel<'_>) -> Vec<bool> {
        let (w, h, s) = (l.w, l.h, l.steps);
        let bs = s / l.blocks;
        let seen: Vec<bool> = l.counts.iter().map(|&c| c > 0).collect();
        // closing by counting (outside the raster counts as unset)
        let morph = |v: &[bool], dilate: bool| -> Vec<bool> {
            let r = l.rc as isize;
            let mut out = vec![false; w * h];
            for j in 0..h as isize {
                for i in 0..w as isize {
                    let mut cnt = 0;
                    for dj in -r..=r {
                        for di in -r..=r {
                            let (x, y) = (i + di, j + dj);
                            if x >= 0 && y >= 0 && x < w as isize && y < h as isize {
                                cnt += usize::from(v[y as usize * w + x as usize]);
                            }
                        }
                    }
                    let full = ((2 * r + 1) * (2 * r + 1)) as usize;
                    out[j as usize * w + i as usize] = if dilate { cnt > 0 } else { cnt == full };
                }
            }
            out
        };
        let closed = if l.rc > 0 {
            morph(&morph(&seen, true), false)
        } else {
            vec![false; w * h]
        };
        let (wp, hp) = (w + 1 - s, h + 1 - s);
        let mut valid = vec![false; wp * hp];
        for q in 0..hp {
            for p in 0..wp {
                let blocks_ok = (0..l.blocks).all(|by| {
                    (0..l.blocks).all(|bx| {
                        let cells = (0..bs).flat_map(|dj| {
                            (0..bs).map(move |di| (q + by * bs + dj) * w + p + bx * bs + di)
                        });
                        let pts: u32 = cells.clone().map(|c| l.counts[c]).sum();
                        pts >= l.min_q || cells.clone().any(|c| closed[c])
                    })
                });
                if !blocks_ok {
                    continue;
                }
                let mut evidence = 0u128;
                for dj in 0..s {
                    for di in 0..s {
                        evidence |= l.mask[(q + dj) * w + p + di];
                    }
                }
                valid[q * wp + p] = evidence == 0 || evidence & (l.band)(p, q) == 0;
            }
        }
        valid
    }

    #[test]
    fn window_or_stream_matches_brute_force() {
        let (w, h) = (53, 41);
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let mask: Vec<u128> = (0..w * h)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                if x.is_multiple_of(7) {
                    1u128 << (x % 128)
                } else {
                    0
                }
            })
            .collect();
        for s in [2, 3, 8, 16] {
            let mut wor = WindowOr::new(&mask, w, h, s);
            for q in 0..h + 1 - s {
                let row = wor.next_row().expect("row").to_vec();
                for (p, &got) in row.iter().enumerate() {
                    let mut want = 0u128;
                    for dj in 0..s {
                        for di in 0..s {
                            want |= mask[(q + dj) * w + p + di];
                        }
                    }
                    assert_eq!(got, want, "s {s} window ({p}, {q})");
                }
            }
            assert!(wor.next_row().is_none());
        }
    }

    /// The first `n` submaps (16 keyframes each, every 6th frame) of the default sim world at
    /// quarter resolution, in their first keyframe's frame.
    type SubmapPoints = (Vec<GroundPoint>, Vec<Point3<f64>>, nalgebra::Matrix4<f64>);

    fn sim_submaps(n: usize) -> Vec<SubmapPoints> {
        let world = World::generate(&WorldParams::default()).expect("world");
        let poses = world
            .trajectory(&TrajectoryParams::default())
            .expect("trajectory");
        let k = Intrinsics::default().scaled(0.25);
        let keyframes: Vec<(usize, Isometry3<f64>)> = poses
            .iter()
            .enumerate()
            .step_by(6)
            .map(|(i, p)| (i, p.world_from_camera))
            .collect();
        keyframes
            .chunks(16)
            .take(n)
            .map(|chunk| {
                let world_from_submap = chunk[0].1;
                let submap_from_world = world_from_submap.inverse();
                let (mut ground, mut other) = (Vec::new(), Vec::new());
                for &(i, world_from_camera) in chunk {
                    let frame = render(&world, &k, &world_from_camera);
                    let submap_from_camera = submap_from_world * world_from_camera;
                    for v in 0..frame.height {
                        for u in 0..frame.width {
                            let idx = frame.index(u, v);
                            let d = frame.depth[idx];
                            if !d.is_finite() {
                                continue;
                            }
                            let p = submap_from_camera
                                * k.backproject(u as f64, v as f64, f64::from(d));
                            if frame.ground[idx] {
                                ground.push(GroundPoint {
                                    position: p,
                                    keyframe: KeyframeId(i as u64),
                                });
                            } else {
                                other.push(p);
                            }
                        }
                    }
                }
                (ground, other, world_from_submap.to_homogeneous())
            })
            .collect()
    }

    /// On sim submaps: the valid windows equal the brute-force reference (checked inside
    /// `tile_submap`), and every tile's point and keyframe counts and height equal a direct count
    /// over the ground points.
    #[test]
    fn tiling_matches_straightforward_reference_on_sim_submaps() {
        let params = Params::default();
        CROSS_CHECK.with(|c| c.set(true));
        let mut tiles_checked = 0;
        for (s, (ground, other, h)) in sim_submaps(4).into_iter().enumerate() {
            let obs = SubmapObservation {
                ground: &ground,
                other: &other,
                world_from_submap: h,
                up_hint: None,
            };
            let tiling = tile_submap(SubmapId(s as u64), &obs, &params).expect("tiling");
            // Cells of the ground points, recomputed with tile_submap's own formulas.
            let bm = &tiling.blocked;
            let inv_s = 1.0 / tiling.scale;
            let nl = params.tile_size * inv_s;
            let steps = (nl / bm.cell).round() as usize;
            let inv_r = steps as f64 / nl;
            let level_inv = tiling.scale / params.level_spacing;
            let ext = params.max_extent * inv_s;
            let cells: Vec<Option<(i32, i32, i32, f64)>> = ground
                .iter()
                .map(|g| {
                    let d = g.position - bm.origin;
                    let (a, b, hh) = (d.dot(&bm.u), d.dot(&bm.v), d.dot(&bm.n));
                    (a.abs() <= ext && b.abs() <= ext && hh.is_finite()).then(|| {
                        let level = ifloor(hh * level_inv + 0.5);
                        (ifloor(a * inv_r), ifloor(b * inv_r), level, hh)
                    })
                })
                .collect();
            assert!(!tiling.tiles.is_empty(), "submap {s} has no tiles");
            // The coarse obstacle index never hides a blocked sample: segments between tile
            // centres (sampled every half cell, as the edge test does) touch a blocked cell only
            // where `may_cross` says they may.
            let (mut maybe, mut hits) = (0, 0);
            for (ta, tb) in tiling.tiles.iter().zip(tiling.tiles.iter().skip(7)) {
                let (a, b) = (ta.frame.centre, tb.frame.centre);
                let k = ((b - a).norm() / (0.5 * bm.cell)).ceil().clamp(1.0, 4096.0) as usize;
                let blocked = (0..=k).any(|i| bm.blocked(&(a + (b - a) * (i as f64 / k as f64))));
                let may = bm.may_cross(Raster::Overhang, &a, &b);
                assert!(
                    may || !blocked,
                    "submap {s}: may_cross false on a blocked segment"
                );
                assert_eq!(bm.segment_hits(Raster::Overhang, &a, &b), blocked);
                // the wall cells are a subset of the blocked ones, and the same holds for them
                let wall = (0..=k).any(|i| {
                    bm.hit(
                        bm.raster(Raster::Wall),
                        &(a + (b - a) * (i as f64 / k as f64)),
                    )
                });
                assert!(
                    !wall || blocked,
                    "submap {s}: a wall cell that is not blocked"
                );
                assert!(bm.may_cross(Raster::Wall, &a, &b) || !wall);
                assert_eq!(bm.segment_hits(Raster::Wall, &a, &b), wall);
                maybe += usize::from(may);
                hits += usize::from(blocked);
            }
            assert!(
                hits > 0 && maybe < tiling.tiles.len(),
                "{hits} blocked, {maybe} maybe"
            );
            for t in &tiling.tiles {
                let [pa, qa, level] = t.key;
                let mut counts: std::collections::BTreeMap<KeyframeId, u32> = Default::default();
                let (mut n, mut hsum) = (0u32, 0.0);
                for (g, c) in ground.iter().zip(&cells) {
                    if let Some((i, j, lv, hh)) = *c
                        && lv == level
                        && (pa..pa + steps as i32).contains(&i)
                        && (qa..qa + steps as i32).contains(&j)
                    {
                        *counts.entry(g.keyframe).or_default() += 1;
                        n += 1;
                        hsum += hh;
                    }
                }
                let want: Vec<KeyframeCount> = counts
                    .into_iter()
                    .map(|(keyframe, points)| KeyframeCount { keyframe, points })
                    .collect();
                assert_eq!(t.keyframes, want, "submap {s} tile {:?}", t.key);
                assert_eq!(t.points, n);
                let height = (t.frame.centre - bm.origin).dot(&bm.n);
                assert!((height - hsum / f64::from(n)).abs() < 1e-9);
                tiles_checked += 1;
            }
        }
        CROSS_CHECK.with(|c| c.set(false));
        let windows = CHECKED.with(|c| c.get());
        assert!(
            tiles_checked > 100 && windows > 1000,
            "{tiles_checked} tiles, {windows} windows"
        );
    }
}
