//! Plain value types of the layer's interface.

use nalgebra::{Matrix4, Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// Identifier of a submap (chosen by the caller, unique within a layer).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct SubmapId(pub u64);

/// Identifier of a keyframe (chosen by the caller).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct KeyframeId(pub u64);

/// Stable identifier of a place: its submap and the index of its tile within that submap.
///
/// It survives deformation, pruning and save/load; a `NodeIndex` of the graph may be reused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct PlaceId {
    /// The submap the tile belongs to.
    pub submap: SubmapId,
    /// Index of the tile among that submap's tiles.
    pub tile: u32,
}

/// A ground-segmented point in its submap's frame and the keyframe that produced it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundPoint {
    /// Position in the submap frame.
    pub position: Point3<f64>,
    /// The keyframe whose ground mask and depth gave the point.
    pub keyframe: KeyframeId,
}

/// One submap's input to [`crate::PlacesLayer::integrate_submap`].
#[derive(Debug, Clone, Copy)]
pub struct SubmapObservation<'a> {
    /// Ground points (submap frame).
    pub ground: &'a [GroundPoint],
    /// All other points of the submap (submap frame), for the overhang test.
    pub other: &'a [Point3<f64>],
    /// `world_from_submap`, an SE(3) or SL(4) element applied projectively.
    pub world_from_submap: Matrix4<f64>,
    /// Optional "up" direction in the submap frame to orient the ground normal. Without it the normal
    /// points to the side holding most non-ground points (else towards the submap origin).
    pub up_hint: Option<Vector3<f64>>,
}

/// How many ground points of one keyframe fell in a place.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct KeyframeCount {
    /// The keyframe.
    pub keyframe: KeyframeId,
    /// Its ground points in the tile.
    pub points: u32,
}

/// A node of the places graph: one kept tile, in world coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Place {
    /// Stable id.
    pub id: PlaceId,
    /// Tile centre (world).
    pub centre: Point3<f64>,
    /// Ground normal at the tile (world, unit, pointing up).
    pub normal: Unit<Vector3<f64>>,
    /// Keyframes that observed the tile, with point counts.
    pub keyframes: Vec<KeyframeCount>,
    /// The submap the tile is anchored to.
    pub submap: SubmapId,
}

/// What an integration or deformation changed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct UpdateSummary {
    /// Candidate tiles produced (integration) or moved (deformation).
    pub tiles: usize,
    /// Tiles whose kept/pruned status was (re)evaluated.
    pub status_checked: usize,
    /// Tiles whose edges were re-formed.
    pub edges_reformed: usize,
    /// Places in the graph afterwards.
    pub places: usize,
    /// Edges in the graph afterwards.
    pub edges: usize,
}
