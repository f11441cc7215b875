//! Tunable constants of the places layer, with the reasoning behind each default.

use serde::{Deserialize, Serialize};

use crate::{PlacesError, PlaneFitParams};

/// Settings of the places layer. All lengths are metres in the world frame.
///
/// The paper (Sec. III-C) gives no values for the tile side `n` or for `d_max`; the defaults below are
/// ours, chosen for an indoor ground robot or a person walking.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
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
    /// A tile of a later submap is pruned when more than this fraction of its area is already covered
    /// by the union of the kept tiles of earlier submaps on its level (measured on 8 x 8 sample points).
    /// 0.9: such a tile adds less than a tenth of a tile of new floor. Measured on the default sim
    /// world (issue 5 check): with 0.5 (adds at least half a tile) the union of tiles covers 84.5 %
    /// of the traversable floor, with 0.75 88.4 %, with 0.9 90.2 %; the interior of the floor is
    /// still deduplicated (a tile over an already tiled floor is ~100 % covered), the extra tiles
    /// sit along obstacle edges that the earlier submaps' tiles left uncovered.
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
    /// Tiles may be placed at any multiple of `tile_size / placement_steps` (even, 2 to 64). 16
    /// (3.1 cm with 0.5 m tiles): a fixed grid of side `n` leaves on average `n / 2` uncovered
    /// along every wall and furniture edge (a tile that reaches under an obstacle is dropped), which
    /// on the furnished sim floors is a quarter of the floor (71.8 % coverage with the fixed grid);
    /// a tile placed in steps of `r` can lie within `r` of the first blocked cell of any straight
    /// obstacle edge. Sim world coverage: 8 steps 88.3 %, 16 steps 90.2 %. Raster cells grow
    /// quadratically with the steps. Halved automatically (down to 2) when a submap's ground would
    /// need more than 2^21 cells.
    pub placement_steps: u32,
    /// A tile must hold at least `min_quadrant_points` ground points in each of `observed_blocks^2`
    /// square blocks (2 = the paper's four quadrants; must divide `placement_steps`, else 2 is used).
    /// 4: placement searches many offsets per tile, and with quadrants a tile could then reach up to
    /// almost `n / 2` into unobserved ground (beyond the view, behind obstacles); with blocks of
    /// `n / 4` it reaches less than `n / 4`, and sparse far-field ground (long-range depth, the least
    /// reliable) makes no tiles until it is seen from closer.
    pub observed_blocks: u32,
    /// Horizontal surfaces above the floor (table tops, desks, beds: cells whose non-ground points
    /// span at most 0.1 m in height) are closed, per 0.25 m height group, with this bridging
    /// distance, so the whole surface blocks the floor below it. 0.6 m: a camera just above a table
    /// sees its top at a grazing angle, as one or two lines of points that can lie ~0.6 m apart (at
    /// 4 m, one pixel row spans 0.6 m of a top 0.15 m below the camera), while the floor under the
    /// top is seen densely; without closing, tiles fit between the lines. Gaps narrower than this
    /// between two surfaces of one height group are lost (passages between same-height furniture).
    /// 0 disables it.
    pub flat_closing: f64,
    /// Before the block test, the raster of cells holding ground points is closed (dilated, then
    /// eroded) by a square of this half-side, so sampling gaps between the scan lines of a distant
    /// floor (up to twice this wide) count as observed, while the edge of the observed ground does
    /// not move. 0.125 m (half an observed block).
    pub observed_closing: f64,
    /// Gap filling (see the crate docs): a tile off the regular grid is added only when it covers at
    /// least this fraction of a tile's area not yet covered by the submap's tiles. 0.05 (a strip of
    /// 2.5 cm along a 0.5 m tile): strips along walls and furniture are covered down to the placement
    /// step; tiles that would add nothing are not created. Gap tiles sit only along obstacle edges.
    /// Sim world coverage: 0.25 gives 87.5 %, 0.1 88.8 %, 0.05 90.2 % (with the other defaults).
    pub gap_fill_min_new: f64,
    /// Align each submap's tile axes with the dominant direction of the structure standing on the
    /// ground (walls, furniture; Manhattan assumption), so tiles can lie flush against it. true: indoor
    /// structure is mostly rectilinear; where no direction dominates the fallback axes are used.
    pub align_to_structure: bool,
    /// An edge must be supported: the points at 3/8, 1/2 and 5/8 along it must lie inside some
    /// candidate tile (kept or pruned, any submap), enlarged by `support_tolerance * tile_size` per
    /// side. This stops edges across thin walls, between tiles that lie flush against both of its
    /// sides. 0.001 (0.5 mm): only absorbs rounding (tiles of one submap share the placement lattice,
    /// so neighbours touch or overlap exactly); flush tiles can come within a centimetre of each other
    /// across a thin wall, so a larger tolerance would bridge it.
    pub support_tolerance: f64,
    /// Ground points farther than this from the ground centroid (in the plane) are ignored: they are
    /// far-field or mis-segmented points and would blow up the per-submap grid. 100 m.
    pub max_extent: f64,
    /// Tiles are also dropped when their centre lies over a cell where *another* submap saw an
    /// obstacle in the overhang band (the `d_max` test of step 2 applied with every submap's
    /// evidence, not only the tile's own). true: one view can see the floor under a table without
    /// its top (which it sees from too close, or at too grazing an angle), another view sees the top;
    /// on the demo's apartment (seed 0) two of six room-to-room paths ran under the dining table
    /// through such a tile, 0.29 m inside the table's footprint. The test is on the centre only, so
    /// the few-centimetre misregistration between submaps does not eat tiles along obstacle edges
    /// (a kept tile's centre is at least half a tile from its own submap's obstacle evidence).
    pub cross_submap_blocking: bool,
    /// The cross-submap test probes the tile's centre and eight points at this distance from it
    /// (metres, in the tile's plane): a view that sees a table top at a grazing angle records
    /// only a few lines of cells of it, which can miss the centre of a tile under the top. 0.1 m,
    /// well inside the quarter tile (plus a few centimetres of misregistration) that separates a
    /// kept tile's centre from its own submap's obstacle edge. On the demo's apartment (seed 0,
    /// within-submap pose refinement on) two of six room-to-room paths ran 0.28 m inside the
    /// dining table's footprint through tiles of one submap whose centres no other submap's
    /// evidence covered, while one had 19 blocked cells within 0.15 m; 0 probes the centre only.
    pub cross_submap_radius: f64,
    /// Obstacle evidence at heights in `(wall_min_height, overhang_max]` above the floor is kept in
    /// a second raster per submap, of *walls* (and tall furniture: wardrobes, shelves, fridges),
    /// for [`crate::PlacesLayer::line_of_sight`]: the floor on the two sides of a bed, a table or
    /// a sofa sees itself across it, the floor of the next room does not see through the wall.
    /// 1.2 m: above beds (~0.6 m), tables and desks (~0.75 m), sofas (~0.8 m) and counters
    /// (~0.9 m); the sim's camera at 0.9 m sees walls over that band from any distance.
    pub wall_min_height: f64,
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
            overlap_max: 0.9,
            step_height: 0.35,
            edge_factor: 1.5,
            level_spacing: 2.0,
            min_quadrant_points: 1,
            placement_steps: 16,
            observed_blocks: 4,
            flat_closing: 0.6,
            observed_closing: 0.125,
            gap_fill_min_new: 0.05,
            align_to_structure: true,
            support_tolerance: 0.001,
            max_extent: 100.0,
            cross_submap_blocking: true,
            cross_submap_radius: 0.1,
            wall_min_height: 1.2,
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
        if !(self.wall_min_height.is_finite()
            && self.wall_min_height >= self.overhang_min
            && self.wall_min_height < self.overhang_max)
        {
            return Err(PlacesError::InvalidParams {
                name: "wall_min_height",
                reason: format!(
                    "must be in [overhang_min, overhang_max), got {}",
                    self.wall_min_height
                ),
            });
        }
        if !(self.cross_submap_radius.is_finite()
            && self.cross_submap_radius >= 0.0
            && self.cross_submap_radius < 0.5 * self.tile_size)
        {
            return Err(PlacesError::InvalidParams {
                name: "cross_submap_radius",
                reason: format!(
                    "must be in [0, tile_size / 2), got {}",
                    self.cross_submap_radius
                ),
            });
        }
        if !(self.overlap_max.is_finite() && (0.0..1.0).contains(&self.overlap_max)) {
            return Err(PlacesError::InvalidParams {
                name: "overlap_max",
                reason: format!("must be in [0, 1), got {}", self.overlap_max),
            });
        }
        if !(2..=64).contains(&self.placement_steps) || !self.placement_steps.is_multiple_of(2) {
            return Err(PlacesError::InvalidParams {
                name: "placement_steps",
                reason: format!("must be even and in [2, 64], got {}", self.placement_steps),
            });
        }
        if !(self.gap_fill_min_new.is_finite()
            && self.gap_fill_min_new > 0.0
            && self.gap_fill_min_new <= 1.0)
        {
            return Err(PlacesError::InvalidParams {
                name: "gap_fill_min_new",
                reason: format!("must be in (0, 1], got {}", self.gap_fill_min_new),
            });
        }
        for (name, v) in [
            ("flat_closing", self.flat_closing),
            ("observed_closing", self.observed_closing),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(PlacesError::InvalidParams {
                    name,
                    reason: format!("must be finite and >= 0, got {v}"),
                });
            }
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
