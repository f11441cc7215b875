//! Region precision and recall as HOV-SG's room-segmentation evaluator computes them
//! (`hovsg/eval/hm3dsem_evaluator.py`; DESIGN.md "Evaluation protocols").
//!
//! 1. Every room (a point set) is flattened to the floor: `z` is dropped.
//! 2. Each flattened room is voxel-downsampled at [`VOXEL_SIZE`] = 0.05 m: one point per occupied
//!    voxel, the mean of the points in it (Open3D's `voxel_down_sample`).
//! 3. `share(A, B)` = fraction of A's (downsampled) points that have a point of B within
//!    [`MATCH_DISTANCE`] = 0.05 m (distance `<=`).
//! 4. precision = mean over predicted rooms P of `max_G share(P, G)`;
//!    recall = mean over ground-truth rooms G of `max_P share(G, P)`.
//!
//! An empty room contributes share 0; with no predicted (or GT) rooms at all the mean is 0.

use std::collections::HashMap;

use crate::error::{RegionsError, check_finite};

/// Voxel size of the downsampling, metres (HOV-SG).
pub const VOXEL_SIZE: f64 = 0.05;
/// Neighbour distance of `share`, metres (HOV-SG).
pub const MATCH_DISTANCE: f64 = 0.05;

/// Precision and recall of a predicted room set.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct RegionScores {
    /// Mean over predicted rooms of the best share against GT rooms.
    pub precision: f64,
    /// Mean over GT rooms of the best share against predicted rooms.
    pub recall: f64,
}

/// A flattened, voxel-downsampled room with a hash grid for radius queries.
#[derive(Debug, Clone)]
pub struct FlatRoom {
    points: Vec<[f64; 2]>,
    grid: HashMap<(i64, i64), Vec<usize>>,
}

impl FlatRoom {
    /// Flatten (drop `z`) and downsample 3-D points at [`VOXEL_SIZE`].
    pub fn from_points(points: &[[f64; 3]]) -> Result<Self, RegionsError> {
        for (i, p) in points.iter().enumerate() {
            check_finite("room point", p).map_err(|_| RegionsError::NonFinite {
                what: "room point",
                index: i,
                value: p
                    .iter()
                    .copied()
                    .find(|v| !v.is_finite())
                    .unwrap_or(f64::NAN),
            })?;
        }
        let mut voxels: HashMap<(i64, i64), ([f64; 2], usize)> = HashMap::new();
        for p in points {
            let key = (
                (p[0] / VOXEL_SIZE).floor() as i64,
                (p[1] / VOXEL_SIZE).floor() as i64,
            );
            let e = voxels.entry(key).or_insert(([0.0, 0.0], 0));
            e.0[0] += p[0];
            e.0[1] += p[1];
            e.1 += 1;
        }
        let mut keys: Vec<_> = voxels.into_iter().collect();
        keys.sort_by_key(|(k, _)| *k);
        let points: Vec<[f64; 2]> = keys
            .into_iter()
            .map(|(_, (s, c))| [s[0] / c as f64, s[1] / c as f64])
            .collect();
        let mut grid: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            grid.entry(cell(p)).or_default().push(i);
        }
        Ok(Self { points, grid })
    }

    /// The downsampled 2-D points.
    pub fn points(&self) -> &[[f64; 2]] {
        &self.points
    }

    fn has_neighbour(&self, p: &[f64; 2]) -> bool {
        let (cx, cy) = cell(p);
        let r2 = MATCH_DISTANCE * MATCH_DISTANCE;
        for dx in -1..=1 {
            for dy in -1..=1 {
                if let Some(ids) = self.grid.get(&(cx + dx, cy + dy)) {
                    for &i in ids {
                        let q = self.points[i];
                        let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2);
                        if d2 <= r2 {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

fn cell(p: &[f64; 2]) -> (i64, i64) {
    (
        (p[0] / MATCH_DISTANCE).floor() as i64,
        (p[1] / MATCH_DISTANCE).floor() as i64,
    )
}

/// `share(A, B)`: fraction of A's points with a point of B within [`MATCH_DISTANCE`] (0 if A is empty).
pub fn share(a: &FlatRoom, b: &FlatRoom) -> f64 {
    if a.points.is_empty() {
        return 0.0;
    }
    let hits = a.points.iter().filter(|p| b.has_neighbour(p)).count();
    hits as f64 / a.points.len() as f64
}

/// Precision and recall of `predicted` rooms against `ground_truth` rooms (3-D point sets).
///
/// ```
/// use regions::metrics::region_precision_recall;
/// // GT: two 1 m x 1 m rooms, 1 m apart; prediction: one room covering both.
/// let square = |x0: f64| -> Vec<[f64; 3]> {
///     (0..20).flat_map(|i| (0..20).map(move |j| [x0 + 0.025 + 0.05 * i as f64, 0.025 + 0.05 * j as f64, 0.0])).collect()
/// };
/// let gt = vec![square(0.0), square(2.0)];
/// let pred = vec![[square(0.0), square(2.0)].concat()];
/// let s = region_precision_recall(&pred, &gt)?;
/// assert!((s.precision - 0.5).abs() < 1e-12 && (s.recall - 1.0).abs() < 1e-12);
/// # Ok::<(), regions::RegionsError>(())
/// ```
pub fn region_precision_recall(
    predicted: &[Vec<[f64; 3]>],
    ground_truth: &[Vec<[f64; 3]>],
) -> Result<RegionScores, RegionsError> {
    let pred = predicted
        .iter()
        .map(|r| FlatRoom::from_points(r))
        .collect::<Result<Vec<_>, _>>()?;
    let gt = ground_truth
        .iter()
        .map(|r| FlatRoom::from_points(r))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(precision_recall_flat(&pred, &gt))
}

/// [`region_precision_recall`] on already flattened rooms.
pub fn precision_recall_flat(pred: &[FlatRoom], gt: &[FlatRoom]) -> RegionScores {
    let best =
        |a: &FlatRoom, others: &[FlatRoom]| others.iter().map(|b| share(a, b)).fold(0.0, f64::max);
    let mean = |v: Vec<f64>| {
        if v.is_empty() {
            0.0
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    RegionScores {
        precision: mean(pred.iter().map(|p| best(p, gt)).collect()),
        recall: mean(gt.iter().map(|g| best(g, pred)).collect()),
    }
}

/// Rasterize square floor tiles (centre, side) into points on a [`VOXEL_SIZE`] lattice, so a
/// predicted region made of places can be compared with GT rooms by [`region_precision_recall`].
pub fn tiles_to_points(centres: &[[f64; 3]], side: f64) -> Vec<[f64; 3]> {
    let steps = ((side / VOXEL_SIZE).round() as i64).max(1);
    let step = side / steps as f64;
    let mut out = Vec::with_capacity(centres.len() * (steps * steps) as usize);
    for c in centres {
        for i in 0..steps {
            for j in 0..steps {
                out.push([
                    c[0] - 0.5 * side + (i as f64 + 0.5) * step,
                    c[1] - 0.5 * side + (j as f64 + 0.5) * step,
                    c[2],
                ]);
            }
        }
    }
    out
}

/// A place centre `(x, y)` of predicted room `r`.
type RoomCentre = (usize, [f64; 2]);

/// Dense coverage of a floor mask by predicted rooms (the paper's adaptation (b) of Sec. IV-C:
/// the benchmark's ground-truth mask is dense and wall-bounded, the places graph covers only the
/// traversable floor, so cells under furniture are never predicted and recall is capped; on the
/// sim apartment a partition that labels every place with its true room reaches recall 0.69-0.70
/// on the tile points alone).
///
/// Each point of `floor` (the 2-D floor mask to cover, e.g. the union of the benchmark's room
/// points) joins the predicted room of its nearest place centre (in `x, y`), if that centre lies
/// within `max_dist`; `rooms[r]` holds the place centres of predicted room `r`. Returns, per
/// predicted room, its floor points (ties: the lower room index). `O(|floor| * cells)` with a hash
/// grid of `max_dist` cells.
pub fn fill_floor(
    rooms: &[Vec<[f64; 3]>],
    floor: &[[f64; 3]],
    max_dist: f64,
) -> Result<Vec<Vec<[f64; 3]>>, RegionsError> {
    crate::error::check_positive("max_dist", max_dist)?;
    let mut grid: HashMap<(i64, i64), Vec<RoomCentre>> = HashMap::new();
    let cell = |x: f64, y: f64| ((x / max_dist).floor() as i64, (y / max_dist).floor() as i64);
    for (r, room) in rooms.iter().enumerate() {
        check_finite(
            "room place centre",
            &room.iter().flatten().copied().collect::<Vec<_>>(),
        )?;
        for c in room {
            grid.entry(cell(c[0], c[1]))
                .or_default()
                .push((r, [c[0], c[1]]));
        }
    }
    check_finite(
        "floor point",
        &floor.iter().flatten().copied().collect::<Vec<_>>(),
    )?;
    let mut out = vec![Vec::new(); rooms.len()];
    let r2 = max_dist * max_dist;
    for p in floor {
        let (cx, cy) = cell(p[0], p[1]);
        let mut best: Option<(f64, usize)> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for (r, c) in grid
                    .get(&(cx + dx, cy + dy))
                    .map_or(&[][..], |v| v.as_slice())
                {
                    let d2 = (c[0] - p[0]).powi(2) + (c[1] - p[1]).powi(2);
                    if d2 <= r2 && best.is_none_or(|(bd, br)| d2 < bd || (d2 == bd && *r < br)) {
                        best = Some((d2, *r));
                    }
                }
            }
        }
        if let Some((_, r)) = best {
            out[r].push(*p);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn room(points: &[[f64; 2]]) -> FlatRoom {
        let p: Vec<[f64; 3]> = points.iter().map(|q| [q[0], q[1], 1.7]).collect();
        FlatRoom::from_points(&p).expect("finite")
    }

    #[test]
    fn share_by_hand() {
        // A: 4 points (separate voxels) along x at 0.025 + 0.1 k; B covers the first and third within 0.05.
        let a = room(&[
            [0.025, 0.025],
            [0.125, 0.025],
            [0.225, 0.025],
            [0.325, 0.025],
        ]);
        let b = room(&[[0.025, 0.065], [0.265, 0.025]]);
        // distances: p0-b0 = 0.04 (hit), p1: 0.1 / 0.14 (miss), p2-b1 = 0.04 (hit), p3-b1 = 0.06 (miss)
        assert!((share(&a, &b) - 0.5).abs() < 1e-12);
        // B to A: b0 within 0.04 of p0, b1 within 0.04 of p2 -> 1.
        assert!((share(&b, &a) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn voxel_downsample_merges_points_and_drops_z() {
        let r = FlatRoom::from_points(&[[0.01, 0.01, 0.0], [0.03, 0.03, 5.0], [0.07, 0.01, 1.0]])
            .expect("finite");
        assert_eq!(r.points().len(), 2);
        assert!((r.points()[0][0] - 0.02).abs() < 1e-12 && (r.points()[0][1] - 0.02).abs() < 1e-12);
    }

    #[test]
    fn precision_recall_by_hand() {
        // GT rooms: G0 = 4 points, G1 = 2 points (far away). Predicted: P0 = G0's first 2 points + 2 far
        // points, P1 = G1.
        let g0 = room(&[
            [0.025, 0.025],
            [0.125, 0.025],
            [0.225, 0.025],
            [0.325, 0.025],
        ]);
        let g1 = room(&[[5.025, 0.025], [5.125, 0.025]]);
        let p0 = room(&[[0.025, 0.025], [0.125, 0.025], [9.0, 9.0], [9.1, 9.0]]);
        let p1 = room(&[[5.025, 0.025], [5.125, 0.025]]);
        let s = precision_recall_flat(&[p0, p1], &[g0, g1]);
        // precision: P0 best share 2/4 (vs G0), P1 1.0 -> 0.75; recall: G0 2/4 (vs P0), G1 1.0 -> 0.75.
        assert!((s.precision - 0.75).abs() < 1e-12);
        assert!((s.recall - 0.75).abs() < 1e-12);
        let none = precision_recall_flat(&[], &[room(&[[0.0, 0.0]])]);
        assert_eq!((none.precision, none.recall), (0.0, 0.0));
    }

    #[test]
    fn non_finite_point_is_an_error() {
        assert!(FlatRoom::from_points(&[[0.0, f64::NAN, 0.0]]).is_err());
    }

    #[test]
    fn tiles_rasterize_on_the_voxel_lattice() {
        let pts = tiles_to_points(&[[0.25, 0.25, 0.0]], 0.5);
        assert_eq!(pts.len(), 100);
        assert_eq!(
            FlatRoom::from_points(&pts).expect("finite").points().len(),
            100
        );
    }
}
