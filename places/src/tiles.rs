//! Per-submap tiling: ground plane, square tiles on it, quadrant and overhang filters.
//!
//! In the submap frame, with fitted plane `(n, d)`, centroid `o` and in-plane axes `u, v`
//! (`v = n x u`), a ground point `x` has plane coordinates `a = (x - o) . u`, `b = (x - o) . v` and
//! height `h = (x - o) . n`. It falls in tile `(i, j) = (floor(a / n_s), floor(b / n_s))` and quadrant
//! `(floor(2a / n_s) - 2i, floor(2b / n_s) - 2j)`, where `n_s = n / s` is the tile side in submap units
//! and `s = |det J|^(1/3)` the local scale of `world_from_submap` at the ground (1 for SE(3)). Points of
//! one column are split into levels `k = floor(h / level_spacing + 1/2)`. A tile's height is the mean `h` of
//! its points, so tiles are not flattened onto the plane (ramps, stairs, other storeys).
//!
//! A tile survives when every quadrant holds at least `min_quadrant_points` points and no non-ground
//! point (nor a higher ground level of the same column) lies above its footprint at a height in
//! `(overhang_min, overhang_max]` above the tile's height.

use std::collections::HashMap;

use nalgebra::{Point3, Unit, Vector3};

use crate::plane::{Plane, fit_plane_with};
use crate::transform::{TileFrame, local_scale};
use crate::{KeyframeCount, KeyframeId, Params, PlacesError, SubmapId, SubmapObservation};

/// One tile in its submap's frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LocalTile {
    /// Grid cell `(i, j)` and level `k`.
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
}

const NONE: u32 = u32::MAX;

/// `floor(x)` as `i32` without a libm call (baseline x86-64 has no SSE4.1 `roundsd`); `x` is bounded
/// by the extent check, far inside the `i32` range.
#[inline(always)]
fn ifloor(x: f64) -> i32 {
    let t = x as i32;
    t - i32::from(x < t as f64)
}

struct Acc {
    level: i32,
    col: (i32, i32),
    quad: [u32; 4],
    h_sum: f64,
    count: u32,
    mean: f64,
    blocked: bool,
    next: u32,
    keyframes: Vec<(KeyframeId, u32)>,
}

/// Column heads: dense over the bulk of the points, a hash map for stragglers outside it.
struct Columns {
    i0: i32,
    j0: i32,
    w: i32,
    h: i32,
    dense: Vec<u32>,
    sparse: HashMap<(i32, i32), u32>,
}

impl Columns {
    #[inline(always)]
    fn head(&self, i: i32, j: i32) -> u32 {
        let (di, dj) = (i - self.i0, j - self.j0);
        if di >= 0 && dj >= 0 && di < self.w && dj < self.h {
            self.dense[(dj * self.w + di) as usize]
        } else {
            self.sparse.get(&(i, j)).copied().unwrap_or(NONE)
        }
    }
    #[inline(always)]
    fn head_mut(&mut self, i: i32, j: i32) -> &mut u32 {
        let (di, dj) = (i - self.i0, j - self.j0);
        if di >= 0 && dj >= 0 && di < self.w && dj < self.h {
            &mut self.dense[(dj * self.w + di) as usize]
        } else {
            self.sparse.entry((i, j)).or_insert(NONE)
        }
    }
}

/// Most columns a dense grid may have (beyond that the bulk box is clipped; stragglers go sparse).
const MAX_DENSE_COLUMNS: i64 = 1 << 20;
/// Points used to estimate the dense box and the scale.
const BOX_SAMPLES: usize = 16_384;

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
    let u = (e - n * n.dot(&e)).normalize();
    let v = n.cross(&u);

    let nl = params.tile_size * inv_s;
    let inv_half = 2.0 / nl;
    let level_inv = scale / params.level_spacing;
    let dmin = params.overhang_min * inv_s;
    let dmax = params.overhang_max * inv_s;
    let ext = params.max_extent * inv_s;

    // Dense box from a strided sample of the in-extent points.
    let bstride = (ground.len() / BOX_SAMPLES).max(1);
    let (mut imin, mut imax, mut jmin, mut jmax) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
    for g in ground.iter().step_by(bstride) {
        let d = g.position - o;
        let (a, b) = (d.dot(&u), d.dot(&v));
        if a.abs() <= ext && b.abs() <= ext {
            let (i, j) = (ifloor(a * inv_half) >> 1, ifloor(b * inv_half) >> 1);
            imin = imin.min(i);
            imax = imax.max(i);
            jmin = jmin.min(j);
            jmax = jmax.max(j);
        }
    }
    if imin > imax {
        imin = 0;
        imax = 0;
        jmin = 0;
        jmax = 0;
    }
    // one tile of margin for stragglers just outside the sampled box
    imin -= 1;
    jmin -= 1;
    imax += 1;
    jmax += 1;
    let mut w = (imax - imin + 1) as i64;
    let mut hgt = (jmax - jmin + 1) as i64;
    while w * hgt > MAX_DENSE_COLUMNS {
        w = (w / 2).max(1);
        hgt = (hgt / 2).max(1);
    }
    let mut cols = Columns {
        i0: imin,
        j0: jmin,
        w: w as i32,
        h: hgt as i32,
        dense: vec![NONE; (w * hgt) as usize],
        sparse: HashMap::new(),
    };

    let mut accs: Vec<Acc> = Vec::new();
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
            continue;
        }
        let (qa, qb) = (ifloor(a * inv_half), ifloor(b * inv_half));
        let (i, j) = (qa >> 1, qb >> 1);
        let level = ifloor(h * level_inv + 0.5);
        let head = cols.head_mut(i, j);
        let mut idx = *head;
        while idx != NONE && accs[idx as usize].level != level {
            idx = accs[idx as usize].next;
        }
        if idx == NONE {
            idx = accs.len() as u32;
            accs.push(Acc {
                level,
                col: (i, j),
                quad: [0; 4],
                h_sum: 0.0,
                count: 0,
                mean: 0.0,
                blocked: false,
                next: *head,
                keyframes: Vec::new(),
            });
            *head = idx;
        }
        let acc = &mut accs[idx as usize];
        acc.quad[((qa & 1) | ((qb & 1) << 1)) as usize] += 1;
        acc.h_sum += h;
        acc.count += 1;
        match acc.keyframes.last_mut() {
            Some((k, c)) if *k == g.keyframe => *c += 1,
            _ => {
                if let Some(e) = acc.keyframes.iter_mut().find(|(k, _)| *k == g.keyframe) {
                    e.1 += 1;
                } else {
                    acc.keyframes.push((g.keyframe, 1));
                }
            }
        }
    }
    for acc in &mut accs {
        acc.mean = acc.h_sum / acc.count as f64;
    }
    // Overhang by non-ground points. Points outside the height band that any tile could be blocked
    // from are rejected on their height alone (one dot product), before the column lookup.
    let lo = accs.iter().map(|a| a.mean).fold(f64::INFINITY, f64::min) + dmin;
    let hi = accs
        .iter()
        .map(|a| a.mean)
        .fold(f64::NEG_INFINITY, f64::max)
        + dmax;
    for (index, p) in obs.other.iter().enumerate() {
        let d = p - o;
        let h = d.dot(&n);
        let (a, b) = (d.dot(&u), d.dot(&v));
        if !(h > lo && h <= hi && a.abs() <= ext && b.abs() <= ext) {
            if !p.coords.iter().all(|c| c.is_finite()) {
                return Err(PlacesError::NonFinitePoint {
                    what: "other",
                    index,
                });
            }
            continue;
        }
        let (i, j) = (ifloor(a * inv_half) >> 1, ifloor(b * inv_half) >> 1);
        let mut idx = cols.head(i, j);
        while idx != NONE {
            let acc = &mut accs[idx as usize];
            let dh = h - acc.mean;
            acc.blocked |= (dh > dmin) & (dh <= dmax);
            idx = acc.next;
        }
    }
    // Overhang by a higher ground level of the same column.
    for k in 0..accs.len() {
        let (col, mean) = (accs[k].col, accs[k].mean);
        let mut idx = cols.head(col.0, col.1);
        while idx != NONE {
            let other = &accs[idx as usize];
            let dh = other.mean - mean;
            let next = other.next;
            if dh > dmin && dh <= dmax {
                accs[k].blocked = true;
            }
            idx = next;
        }
    }

    let min_q = params.min_quadrant_points.max(1);
    let mut tiles: Vec<LocalTile> = accs
        .into_iter()
        .filter(|a| !a.blocked && a.quad.iter().all(|&q| q >= min_q))
        .map(|a| {
            let (i, j) = a.col;
            let centre = o + u * ((i as f64 + 0.5) * nl) + v * ((j as f64 + 0.5) * nl) + n * a.mean;
            let mut keyframes: Vec<KeyframeCount> = a
                .keyframes
                .iter()
                .map(|&(keyframe, points)| KeyframeCount { keyframe, points })
                .collect();
            keyframes.sort_by_key(|k| k.keyframe);
            LocalTile {
                key: [i, j, a.level],
                frame: TileFrame {
                    centre,
                    u: Unit::new_unchecked(u),
                    v: Unit::new_unchecked(v),
                    normal: plane.normal,
                },
                keyframes,
                points: a.count,
            }
        })
        .collect();
    tiles.sort_by_key(|t| (t.key[2], t.key[1], t.key[0]));
    Ok(SubmapTiling {
        plane,
        scale,
        tiles,
    })
}
