//! # places: a traversable places graph from ground points (FOUND-IT, paper Sec. III-C)
//!
//! Each submap brings ground-segmented points (with the keyframe that produced each), its other points
//! and `world_from_submap` `H` (an SE(3) or SL(4) element as a plain [`nalgebra::Matrix4`], applied
//! projectively: `x_w = (A x + b) / (c^T x + e)`). The layer:
//!
//! 1. **Plane fit** ([`fit_plane`]): RANSAC on a seeded subsample, then total least squares on the
//!    consensus: `n` = eigenvector of the smallest eigenvalue of `sum (x_i - x_bar)(x_i - x_bar)^T`,
//!    `d = -n . x_bar`. Degenerate ground is a typed error ([`PlacesError::TooFewPoints`],
//!    [`PlacesError::NoConsensus`], [`PlacesError::Collinear`]).
//! 2. **Tiles** of side `n` ([`Params::tile_size`]) on the plane, in the submap frame (lengths converted by
//!    the local scale `s = |det J_H|^(1/3)`), with axes aligned to the dominant direction of the
//!    structure on the ground (Manhattan). The plane is rasterized in cells of `n / S`
//!    ([`Params::placement_steps`]); a tile may sit at any multiple of a cell. A tile is *valid* when
//!    each of its `B x B` blocks ([`Params::observed_blocks`]; `B = 2` are the paper's quadrants) holds
//!    ground points and no non-ground point lies above it at a height in `(overhang_min, d_max]`
//!    ([`Params::overhang_max`]; horizontal surfaces seen at grazing angles are closed first,
//!    [`Params::flat_closing`]). Placement: the regular grid at the lattice phase with the most valid
//!    tiles, then gap tiles flush against obstacles, each covering at least
//!    [`Params::gap_fill_min_new`] of a tile of new floor (see `tiles.rs` for the formulas). Each tile
//!    keeps its own height (the mean of its points), so ramps, stairs and storeys keep their geometry.
//! 3. **Merge**: tiles are mapped to the world; a tile is pruned when more than
//!    [`Params::overlap_max`] of its area is covered by the union of the kept tiles of earlier
//!    submaps on the same level (priority = submap integration order, then tile order), and dropped
//!    when its centre lies over a cell where another submap saw an obstacle in the overhang band
//!    ([`Params::cross_submap_blocking`]: one view may see the floor under a table, another its top).
//! 4. **Edges** join kept tiles with `|c_a - c_b| < 1.5 n` whose heights along the mean normal differ by
//!    less than [`Params::step_height`] and whose connecting segment is supported by candidate tiles (no
//!    edge through a wall between two submaps' grids) and that crosses no cell where either tile's
//!    submap saw an obstacle. Weight = `|c_a - c_b|`.
//! 5. **Deformation** ([`PlacesLayer::update_transforms`]): tiles are anchored to their submap; new
//!    transforms move them; pruning is re-evaluated (in priority order, cascading) and edges re-formed
//!    only near old and new tile positions (spatial hash). The result equals a from-scratch build.
//! 6. **Planning**: Dijkstra (petgraph) between places or from arbitrary points ([`Route`]).
//!    **Line of sight** ([`PlacesLayer::line_of_sight`]): a floor segment crosses no cell where a
//!    submap saw obstacle evidence at `(wall_min_height, d_max]` ([`Params::wall_min_height`],
//!    1.2 m: walls and tall furniture, not beds, tables or sofas); [`PlacesLayer::components`]
//!    labels the graph's connected components (both for joining room fragments in `regions`).
//! 7. **Serialization**: [`PlacesLayer::save`] / [`PlacesLayer::load`] (JSON, atomic write).
//!
//! The graph ([`PlacesGraph`], a petgraph `StableUnGraph<Place, f64>`) is exposed as is, so crates that
//! only know petgraph (e.g. `regions`) run generic algorithms on `layer.graph()`.
//!
//! ## Example
//!
//! ```
//! use nalgebra::{Matrix4, Point3};
//! use places::{GroundPoint, KeyframeId, Params, PlacesLayer, Route, SubmapId, SubmapObservation};
//!
//! // A 6 m x 3 m floor at z = 0 seen by two keyframes, with a table top (x in [2, 3]) at 0.75 m.
//! let mut ground = Vec::new();
//! let mut other = Vec::new();
//! for i in 0..120 {
//!     for j in 0..60 {
//!         let (x, y) = (i as f64 * 0.05 + 0.025, j as f64 * 0.05 + 0.025);
//!         ground.push(GroundPoint { position: Point3::new(x, y, 0.0), keyframe: KeyframeId(i / 60) });
//!         if (2.0..3.0).contains(&x) && y < 2.0 {
//!             other.push(Point3::new(x, y, 0.75));
//!         }
//!     }
//! }
//! let mut layer = PlacesLayer::new(Params::default()).unwrap();
//! let obs = SubmapObservation {
//!     ground: &ground,
//!     other: &other,
//!     world_from_submap: Matrix4::identity(),
//!     up_hint: None,
//! };
//! layer.integrate_submap(SubmapId(0), &obs).unwrap();
//! assert!(layer.len() > 40);
//! // No place under the table.
//! assert!(layer.places().all(|p| !((2.0..3.0).contains(&p.centre.x) && p.centre.y < 2.0)));
//! // A path from one end to the other goes around the table.
//! match layer.shortest_path_between_points(&Point3::new(0.3, 0.3, 0.0), &Point3::new(5.7, 0.3, 0.0)) {
//!     Route::Found(path) => assert!(path.length > 5.0 && path.points.iter().any(|p| p.y > 2.0)),
//!     Route::Unreachable => panic!("the floor is connected"),
//! }
//! ```

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))]

mod bits;
mod error;
mod io;
mod layer;
mod params;
mod plan;
mod plane;
mod tiles;
mod transform;
mod types;

pub use error::PlacesError;
pub use io::FORMAT_VERSION;
pub use layer::{CandidateTile, PlacesGraph, PlacesLayer};
pub use params::Params;
pub use plan::{Path, Route, dijkstra_path};
pub use plane::{Plane, PlaneFit, PlaneFitParams, fit_plane};
pub use tiles::LocalTile;
pub use transform::TileFrame;
pub use types::{
    GroundPoint, KeyframeCount, KeyframeId, Place, PlaceId, SubmapId, SubmapObservation,
    UpdateSummary,
};

/// Re-export of the petgraph version the graph type comes from.
pub use petgraph;
