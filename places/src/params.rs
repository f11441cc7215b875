//! Tunable constants of the places layer, with the reasoning behind each default.

use serde::{Deserialize, Serialize};

use crate::{PlacesError, PlaneFitParams};

/// Settings of the places layer. All lengths are metres in the world frame.
///
/// The paper (Sec. III-C) gives no values for the tile side `n` or for `d_max`; the defaults below are
/// ours, chosen for an indoor ground robot or a person walking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// Tile side `n`. 0.5 m: about the footprint of a small ground robot or a person, so a tile is a
    /// meaningful "place" and a doorway (0.8 to 0.9 m) still holds one tile; a 10 x 10 m room is ~400
    /// places, sparse enough for query-time region clustering.
    pub tile_size: f64,
    /// `d_max`: a tile is dropped when a non-ground point lies above it at a height in
    /// `(overhang_min, d_max]`. 1.5 m: clears tables (0.75 m), desks, beds and shelves' lower boards,
    /// while door lintels (>= 2 m) and ceilings (>= 2.4 m) do not block the floor below them.
    pub overhang_max: f64,
    /// Non-ground points lower than this above a tile do not block it. 0.05 m: below that a point is
    /// indistinguishable from the floor under GFM depth noise (mask-boundary pixels, cables, rugs).
    pub overhang_min: f64,
    /// A new tile is pruned when it overlaps an earlier kept tile (of another submap, same level) by
    /// more than this fraction of a tile's area. 0.5: a tile that overlaps more than half of an existing
    /// one adds less than half a tile of new floor, so it is redundant; tiles that overlap less are kept
    /// and fill gaps (wall margins) that the earlier grid missed.
    pub overlap_max: f64,
    /// Two tiles are on the same level (may be joined by an edge, may prune each other) when their
    /// centres differ by less than this along the mean normal. 0.35 m: adjacent 0.5 m tiles on a standard
    /// stair (rise 0.18 m / run 0.28 m) differ by ~0.32 m and stay connected, while seats (~0.45 m) and
    /// tables (~0.75 m) mislabelled as ground do not join the floor.
    pub step_height: f64,
    /// Edges join tiles whose centres are closer than `edge_factor * tile_size` (paper: 1.5 n). Within
    /// one grid that is the 8-neighbourhood (n and sqrt(2) n).
    pub edge_factor: f64,
    /// Ground points in one tile column are split into levels `round(h / level_spacing)` of height `h`
    /// above the fitted plane, so stacked floors in one submap give stacked tiles. 2.0 m: below a storey
    /// height (>= 2.5 m) and above any stair tile's height span.
    pub level_spacing: f64,
    /// Points per quadrant a tile needs (paper: "points in all four quadrants"). 1 with dense masks.
    pub min_quadrant_points: u32,
    /// An edge must be supported: the points at 3/8, 1/2 and 5/8 along it must lie inside some
    /// candidate tile (kept or pruned, any submap), enlarged by `support_tolerance * tile_size` per
    /// side. This stops edges across thin walls between tiles of different submaps. 0.02: only absorbs
    /// rounding and slight projective distortion (tiles of one grid touch exactly).
    pub support_tolerance: f64,
    /// Ground points farther than this from the ground centroid (in the plane) are ignored: they are
    /// far-field or mis-segmented points and would blow up the per-submap grid. 100 m.
    pub max_extent: f64,
    /// Plane-fit settings (lengths in world metres; converted to the submap's units by the local scale of
    /// `world_from_submap`).
    pub plane: PlaneFitParams,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            tile_size: 0.5,
            overhang_max: 1.5,
            overhang_min: 0.05,
            overlap_max: 0.5,
            step_height: 0.35,
            edge_factor: 1.5,
            level_spacing: 2.0,
            min_quadrant_points: 1,
            support_tolerance: 0.02,
            max_extent: 100.0,
            plane: PlaneFitParams::default(),
        }
    }
}

impl Params {
    /// Checks every value's range.
    ///
    /// # Errors
    /// [`PlacesError::InvalidParams`] naming the first bad field.
    pub fn validate(&self) -> Result<(), PlacesError> {
        let pos = |name: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(PlacesError::InvalidParams {
                    name,
                    reason: format!("must be finite and > 0, got {v}"),
                })
            }
        };
        pos("tile_size", self.tile_size)?;
        pos("overhang_max", self.overhang_max)?;
        pos("step_height", self.step_height)?;
        pos("edge_factor", self.edge_factor)?;
        pos("level_spacing", self.level_spacing)?;
        pos("max_extent", self.max_extent)?;
        pos("plane.inlier_threshold", self.plane.inlier_threshold)?;
        if !(self.overhang_min.is_finite()
            && self.overhang_min >= 0.0
            && self.overhang_min < self.overhang_max)
        {
            return Err(PlacesError::InvalidParams {
                name: "overhang_min",
                reason: format!("must be in [0, overhang_max), got {}", self.overhang_min),
            });
        }
        if !(self.overlap_max.is_finite() && (0.0..1.0).contains(&self.overlap_max)) {
            return Err(PlacesError::InvalidParams {
                name: "overlap_max",
                reason: format!("must be in [0, 1), got {}", self.overlap_max),
            });
        }
        if !(self.support_tolerance.is_finite() && self.support_tolerance >= 0.0) {
            return Err(PlacesError::InvalidParams {
                name: "support_tolerance",
                reason: format!("must be >= 0, got {}", self.support_tolerance),
            });
        }
        if !(0.0..1.0).contains(&self.plane.min_inlier_fraction)
            || !(0.0..1.0).contains(&self.plane.confidence)
        {
            return Err(PlacesError::InvalidParams {
                name: "plane",
                reason: "min_inlier_fraction and confidence must be in [0, 1)".into(),
            });
        }
        Ok(())
    }
}
