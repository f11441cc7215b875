//! Exports of a map: our versioned scene-graph JSON, a Spark-DSG JSON, PLY point clouds, a PNG
//! top-down map and (feature `rerun`) a rerun `.rrd` recording.
//!
//! Everything goes through one plain data type, [`SceneGraph`], built once from the crates' public
//! types with [`SceneGraph::from_parts`]:
//!
//! - **objects**: one node per instance of an object query (`"<query>#<k>"`), with its oriented box
//!   `world_from_box = [R | c]` and full side lengths (the memory crate's convention), its source
//!   keyframes, its score and optionally a subsampled point list;
//! - **places**: the places graph, re-indexed densely `0..n` in node-index order, with the stable
//!   `(submap, tile)` id, the tile centre and ground normal, and the observing keyframes; **place
//!   edges** carry their length (the graph's weight);
//! - **regions**: one node per region of a region query (`"<query>@<k>"`), with its places, score
//!   and centroid; **region -> place** edges are its membership;
//! - **object -> place** edges: the place on the floor below or near the object: among the places
//!   whose height `h = p . up` lies in `[h_obj - max_drop, h_obj + tolerance]` of the object's centre
//!   height, the one with the smallest horizontal distance `|(p - c) - ((p - c) . up) up|`, if that
//!   is at most [`ExportOptions::object_place_radius`] (objects on furniture have no place under them,
//!   and the floor along walls is often unmapped, so the radius reaches the surrounding floor);
//! - the keyframe **trajectory**, an optional sparse coloured map (**points**) and planned **paths**.
//!
//! Every file is written atomically (temporary file in the same folder, fsync, rename).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use nalgebra::{Point3, Vector3};
use places::PlacesLayer;
use places::petgraph::stable_graph::NodeIndex;
use serde::{Deserialize, Serialize};

pub mod json;
pub mod ply;
pub mod png;
#[cfg(feature = "rerun")]
pub mod rrd;
pub mod spark_dsg;

pub use json::{read_json, write_json};
pub use ply::write_ply;
pub use png::{TopDownStyle, write_png};
#[cfg(feature = "rerun")]
pub use rrd::write_rrd;
pub use spark_dsg::write_spark_dsg;

/// Name of our schema, the `schema` field of every scene-graph JSON.
pub const SCHEMA: &str = "foundit-scene-graph";
/// Version of our schema that this build writes and reads.
pub const SCHEMA_VERSION: u32 = 1;

/// Errors of the exports.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file could not be parsed or produced.
    #[error("{path}: {source}")]
    Json {
        /// File.
        path: PathBuf,
        /// Cause.
        #[source]
        source: serde_json::Error,
    },
    /// The file is not one of our scene graphs.
    #[error("{path}: not a {SCHEMA} file (schema '{found}')")]
    Schema {
        /// File.
        path: PathBuf,
        /// The schema name found.
        found: String,
    },
    /// The file was written by another version of the schema.
    #[error("{path}: scene-graph schema version {found}, this build reads version {supported}")]
    Version {
        /// File.
        path: PathBuf,
        /// Version in the file.
        found: u32,
        /// Version this build reads.
        supported: u32,
    },
    /// The scene graph is inconsistent (an edge to a missing node, a non-finite coordinate).
    #[error("invalid scene graph: {0}")]
    Invalid(String),
    /// A region refers to a node that is not in the places graph.
    #[error("region '{region}' refers to place node {node}, which is not in the places graph")]
    UnknownPlace {
        /// Region id.
        region: String,
        /// Node index.
        node: usize,
    },
    /// The top-down map would be too large at the requested scale.
    #[error(
        "top-down map of {width} x {height} px exceeds {max} px per side; raise metres_per_pixel"
    )]
    ImageTooLarge {
        /// Width the map would have.
        width: u64,
        /// Height the map would have.
        height: u64,
        /// Largest side allowed.
        max: u32,
    },
    /// Nothing to draw or write (empty scene graph where content is required).
    #[error("nothing to export: {0}")]
    Empty(String),
    /// PNG encoding failed.
    #[error("{path}: PNG encoding: {source}")]
    Png {
        /// File.
        path: PathBuf,
        /// Cause.
        #[source]
        source: ::png::EncodingError,
    },
    /// The keyframe store failed (sparse map from keyframes).
    #[error(transparent)]
    Memory(#[from] memory::MemoryError),
    /// The rerun SDK failed.
    #[cfg(feature = "rerun")]
    #[error("{path}: rerun: {message}")]
    Rerun {
        /// File.
        path: PathBuf,
        /// What rerun said.
        message: String,
    },
    /// The format needs a cargo feature that this build does not have.
    #[error(
        "the {format} export needs the cargo feature '{feature}' (rebuild with --features {feature})"
    )]
    FeatureDisabled {
        /// Format.
        format: &'static str,
        /// Feature.
        feature: &'static str,
    },
}

/// Result of the exports.
pub type Result<T> = std::result::Result<T, ExportError>;

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ExportError + '_ {
    move |source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes `bytes` atomically (see [`crate::io::write_atomic`]), with the path in the error.
pub(crate) fn write_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::io::write_atomic(path, bytes).map_err(io_err(path))
}

/// One object instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectNode {
    /// Id, `"<query>#<k>"` (`k` = rank of the instance in its query's answer).
    pub id: String,
    /// The query text that found it.
    pub query: String,
    /// Box centre (world).
    pub center: [f64; 3],
    /// Full side lengths along the box axes.
    pub extents: [f64; 3],
    /// Rotation, row-major: its columns are the box axes in world coordinates (det +1).
    pub rotation: [[f64; 3]; 3],
    /// Source keyframes (memory ids), in observation order, without repeats.
    pub keyframes: Vec<u32>,
    /// Score (best text-image similarity over the source keyframes).
    pub score: f64,
    /// A subsample of the instance's world points (at most [`ExportOptions::max_object_points`]).
    #[serde(default)]
    pub points: Vec<[f64; 3]>,
}

/// One place (a node of the places graph).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlaceNode {
    /// Dense index `0..places.len()`, referenced by the edges.
    pub id: u32,
    /// Stable id: submap.
    pub submap: u64,
    /// Stable id: tile index within the submap.
    pub tile: u32,
    /// Tile centre (world).
    pub centre: [f64; 3],
    /// Ground normal (world, unit, pointing up).
    pub normal: [f64; 3],
    /// Keyframes (memory ids) that observed the tile.
    pub keyframes: Vec<u64>,
}

/// An edge of the places graph.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlaceEdge {
    /// One place ([`PlaceNode::id`]).
    pub a: u32,
    /// The other place.
    pub b: u32,
    /// Length (m): the graph's edge weight.
    pub length: f64,
}

/// One region of a region query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionNode {
    /// Id, `"<query>@<k>"` (`k` = rank in the query's answer, best score first).
    pub id: String,
    /// The query text.
    pub query: String,
    /// Mean propagated score of its places.
    pub score: f64,
    /// Mean position of its places.
    pub centroid: [f64; 3],
    /// Its places ([`PlaceNode::id`]), increasing.
    pub places: Vec<u32>,
}

/// Object -> place edge: the place on the floor below or near the object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectPlaceEdge {
    /// Object id.
    pub object: String,
    /// Place id.
    pub place: u32,
    /// Horizontal distance from the box centre to the place centre (m).
    pub distance: f64,
}

/// Region -> place edge (membership).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionPlaceEdge {
    /// Region id.
    pub region: String,
    /// Place id.
    pub place: u32,
}

/// One keyframe of the trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrajectoryPoint {
    /// Keyframe (memory id).
    pub keyframe: u32,
    /// Camera centre (world).
    pub position: [f64; 3],
}

/// One point of the sparse coloured map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MapPoint {
    /// Position (world).
    pub position: [f64; 3],
    /// sRGB colour.
    pub color: [u8; 3],
}

/// A planned path on the places graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathRecord {
    /// Name (e.g. the query that planned it).
    pub name: String,
    /// Places along it ([`PlaceNode::id`]), start to goal.
    pub places: Vec<u32>,
    /// Polyline (world).
    pub points: Vec<[f64; 3]>,
    /// Length (m).
    pub length: f64,
}

/// The exported scene graph (our schema, [`SCHEMA`] version [`SCHEMA_VERSION`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneGraph {
    /// Always [`SCHEMA`].
    pub schema: String,
    /// Schema version ([`SCHEMA_VERSION`]).
    pub version: u32,
    /// Side of a place tile (m).
    pub tile_size: f64,
    /// World "up" (unit), used for object -> place edges and the top-down map.
    pub up: [f64; 3],
    /// Objects.
    pub objects: Vec<ObjectNode>,
    /// Places.
    pub places: Vec<PlaceNode>,
    /// Place-place edges.
    pub place_edges: Vec<PlaceEdge>,
    /// Regions.
    pub regions: Vec<RegionNode>,
    /// Object -> place edges.
    pub object_place_edges: Vec<ObjectPlaceEdge>,
    /// Region -> place edges.
    pub region_place_edges: Vec<RegionPlaceEdge>,
    /// Keyframe camera centres in keyframe order.
    pub trajectory: Vec<TrajectoryPoint>,
    /// Sparse coloured map (may be empty).
    #[serde(default)]
    pub points: Vec<MapPoint>,
    /// Planned paths (may be empty).
    #[serde(default)]
    pub paths: Vec<PathRecord>,
}

/// Settings of [`SceneGraph::from_parts`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExportOptions {
    /// Points kept per object (evenly subsampled); 0 keeps none. Default 500: enough to see the
    /// object in a viewer, small next to the map.
    pub max_object_points: usize,
    /// Largest horizontal distance (m) of an object's place. Default 3 m, about half a room: on
    /// real maps the floor next to furniture and walls is often unmapped (tiles under overhangs are
    /// pruned, far floor is below the confidence cut), so objects commonly sit 1.5 to 2.5 m from the
    /// nearest place (measured on the simulated apartment); the edge keeps the distance.
    pub object_place_radius: f64,
    /// A place may lie this far below the object's centre (m). Default 2.5 m: the top of a tall
    /// cupboard above its floor, below the next storey's floor.
    pub object_place_max_drop: f64,
    /// ... and this far above it (m). Default 0.3 m: a low object's centre can sit just below the
    /// estimated floor height.
    pub object_place_tolerance: f64,
    /// World up (the pipeline anchors the map gravity-aligned with +z up).
    pub up: Vector3<f64>,
}

impl Default for ExportOptions {
    fn default() -> Self {
        Self {
            max_object_points: 500,
            object_place_radius: 3.0,
            object_place_max_drop: 2.5,
            object_place_tolerance: 0.3,
            up: Vector3::z(),
        }
    }
}

/// One object instance to export: the query text and the instance.
#[derive(Debug, Clone, Copy)]
pub struct ObjectPart<'a> {
    /// Query text (already normalized by the memory).
    pub query: &'a str,
    /// Rank of the instance in its query's answer (goes into the id).
    pub rank: usize,
    /// The instance.
    pub instance: &'a memory::ObjectInstance,
}

/// One region to export: the query text and the region.
#[derive(Debug, Clone, Copy)]
pub struct RegionPart<'a> {
    /// Query text.
    pub query: &'a str,
    /// Rank of the region in its query's answer (goes into the id).
    pub rank: usize,
    /// The region (places as node indices of the places graph).
    pub region: &'a regions::Region<NodeIndex>,
}

/// The objects of one query's answer as [`ObjectPart`]s (ranks `0..`).
pub fn object_parts<'a>(
    query: &'a str,
    instances: &'a [memory::ObjectInstance],
) -> impl Iterator<Item = ObjectPart<'a>> + 'a {
    instances
        .iter()
        .enumerate()
        .map(move |(rank, instance)| ObjectPart {
            query,
            rank,
            instance,
        })
}

/// The regions of one query's answer as [`RegionPart`]s (ranks `0..`).
pub fn region_parts<'a>(
    query: &'a str,
    regions: &'a [regions::Region<NodeIndex>],
) -> impl Iterator<Item = RegionPart<'a>> + 'a {
    regions
        .iter()
        .enumerate()
        .map(move |(rank, region)| RegionPart {
            query,
            rank,
            region,
        })
}

fn arr(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

fn finite(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite())
}

/// Every `ceil(n / max)`-th element, so at most `max` (0 = none).
fn subsample<T: Copy>(v: &[T], max: usize) -> Vec<T> {
    if max == 0 || v.is_empty() {
        return Vec::new();
    }
    let step = v.len().div_ceil(max);
    v.iter().step_by(step).copied().collect()
}

impl SceneGraph {
    /// An empty scene graph of the current schema.
    pub fn empty(tile_size: f64) -> Self {
        Self {
            schema: SCHEMA.to_string(),
            version: SCHEMA_VERSION,
            tile_size,
            up: [0.0, 0.0, 1.0],
            objects: Vec::new(),
            places: Vec::new(),
            place_edges: Vec::new(),
            regions: Vec::new(),
            object_place_edges: Vec::new(),
            region_place_edges: Vec::new(),
            trajectory: Vec::new(),
            points: Vec::new(),
            paths: Vec::new(),
        }
    }

    /// Builds the scene graph from the places layer, object instances (with their query), regions
    /// (with their query) and the keyframe trajectory; object -> place and region -> place edges are
    /// derived here (see the module doc). Sparse map points and paths are added with
    /// [`SceneGraph::with_points`] and [`SceneGraph::add_path`].
    ///
    /// # Errors
    /// [`ExportError::UnknownPlace`] when a region names a node that is not in the graph,
    /// [`ExportError::Invalid`] for non-finite coordinates or a zero `up`.
    pub fn from_parts<'o, 'r>(
        places: &PlacesLayer,
        objects: impl IntoIterator<Item = ObjectPart<'o>>,
        regions: impl IntoIterator<Item = RegionPart<'r>>,
        trajectory: impl IntoIterator<Item = TrajectoryPoint>,
        options: &ExportOptions,
    ) -> Result<Self> {
        let up = options
            .up
            .try_normalize(1e-12)
            .ok_or_else(|| ExportError::Invalid("zero up vector".into()))?;
        let mut sg = Self::empty(places.params().tile_size);
        sg.up = [up.x, up.y, up.z];
        let g = places.graph();
        let mut dense: HashMap<NodeIndex, u32> = HashMap::with_capacity(g.node_count());
        for (i, n) in g.node_indices().enumerate() {
            let p = &g[n];
            dense.insert(n, i as u32);
            let centre = arr(&p.centre);
            let normal = [p.normal.x, p.normal.y, p.normal.z];
            if !finite(&centre) || !finite(&normal) {
                return Err(ExportError::Invalid(format!(
                    "place ({}, {}) has a non-finite centre or normal",
                    p.id.submap.0, p.id.tile
                )));
            }
            sg.places.push(PlaceNode {
                id: i as u32,
                submap: p.id.submap.0,
                tile: p.id.tile,
                centre,
                normal,
                keyframes: p.keyframes.iter().map(|k| k.keyframe.0).collect(),
            });
        }
        use places::petgraph::visit::{EdgeRef, IntoEdgeReferences};
        for e in g.edge_references() {
            let (a, b) = (dense[&e.source()], dense[&e.target()]);
            sg.place_edges.push(PlaceEdge {
                a: a.min(b),
                b: a.max(b),
                length: *e.weight(),
            });
        }
        sg.place_edges.sort_by(|x, y| {
            (x.a, x.b)
                .cmp(&(y.a, y.b))
                .then(x.length.total_cmp(&y.length))
        });

        for o in objects {
            let b = &o.instance.bbox;
            let r = &b.rotation;
            let rotation = [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ];
            let center = arr(&b.center);
            let extents = [b.extents.x, b.extents.y, b.extents.z];
            let id = format!("{}#{}", o.query, o.rank);
            if !finite(&center) || !finite(&extents) || !finite(r.as_slice()) {
                return Err(ExportError::Invalid(format!(
                    "object '{id}' has a non-finite box"
                )));
            }
            let mut keyframes: Vec<u32> = Vec::new();
            for k in o.instance.keyframes() {
                if !keyframes.contains(&k) {
                    keyframes.push(k);
                }
            }
            let pts: Vec<[f64; 3]> = o
                .instance
                .points
                .iter()
                .map(arr)
                .filter(|p| finite(p))
                .collect();
            sg.objects.push(ObjectNode {
                id,
                query: o.query.to_string(),
                center,
                extents,
                rotation,
                keyframes,
                score: f64::from(o.instance.score),
                points: subsample(&pts, options.max_object_points),
            });
        }

        for r in regions {
            let id = format!("{}@{}", r.query, r.rank);
            let mut ps = Vec::with_capacity(r.region.places.len());
            for n in &r.region.places {
                let d = dense.get(n).ok_or_else(|| ExportError::UnknownPlace {
                    region: id.clone(),
                    node: n.index(),
                })?;
                ps.push(*d);
            }
            ps.sort_unstable();
            ps.dedup();
            for &p in &ps {
                sg.region_place_edges.push(RegionPlaceEdge {
                    region: id.clone(),
                    place: p,
                });
            }
            sg.regions.push(RegionNode {
                id,
                query: r.query.to_string(),
                score: r.region.score,
                centroid: r.region.centroid,
                places: ps,
            });
        }

        sg.trajectory = trajectory.into_iter().collect();
        if sg.trajectory.iter().any(|t| !finite(&t.position)) {
            return Err(ExportError::Invalid(
                "non-finite trajectory position".into(),
            ));
        }
        sg.object_place_edges = object_place_edges(&sg.objects, &sg.places, &up, options);
        Ok(sg)
    }

    /// Adds a sparse coloured map (replacing any earlier one); non-finite points are dropped.
    pub fn with_points(mut self, points: impl IntoIterator<Item = MapPoint>) -> Self {
        self.points = points.into_iter().filter(|p| finite(&p.position)).collect();
        self
    }

    /// Adds a planned path (from [`places::PlacesLayer::shortest_path_between_points`] on the same
    /// layer the graph was built from).
    ///
    /// # Errors
    /// [`ExportError::Invalid`] when the path names a place that is not in this graph.
    pub fn add_path(&mut self, name: &str, path: &places::Path) -> Result<()> {
        let index: HashMap<(u64, u32), u32> = self
            .places
            .iter()
            .map(|p| ((p.submap, p.tile), p.id))
            .collect();
        let places = path
            .places
            .iter()
            .map(|id| {
                index.get(&(id.submap.0, id.tile)).copied().ok_or_else(|| {
                    ExportError::Invalid(format!(
                        "path '{name}' visits place ({}, {}), which is not in the graph",
                        id.submap.0, id.tile
                    ))
                })
            })
            .collect::<Result<Vec<u32>>>()?;
        self.paths.push(PathRecord {
            name: name.to_string(),
            places,
            points: path.points.iter().map(arr).collect(),
            length: path.length,
        });
        Ok(())
    }

    /// Checks that every edge names existing nodes and every coordinate is finite.
    ///
    /// # Errors
    /// [`ExportError::Invalid`] naming the first problem.
    pub fn validate(&self) -> Result<()> {
        let n = self.places.len() as u32;
        for (i, p) in self.places.iter().enumerate() {
            if p.id != i as u32 {
                return Err(ExportError::Invalid(format!(
                    "place {i} has id {} (ids must be 0..n in order)",
                    p.id
                )));
            }
        }
        let bad = |what: &str| Err(ExportError::Invalid(what.to_string()));
        if self.place_edges.iter().any(|e| e.a >= n || e.b >= n) {
            return bad("a place edge names a missing place");
        }
        let objects: std::collections::HashSet<&str> =
            self.objects.iter().map(|o| o.id.as_str()).collect();
        let regions: std::collections::HashSet<&str> =
            self.regions.iter().map(|r| r.id.as_str()).collect();
        if objects.len() != self.objects.len() || regions.len() != self.regions.len() {
            return bad("duplicate object or region ids");
        }
        if self
            .object_place_edges
            .iter()
            .any(|e| e.place >= n || !objects.contains(e.object.as_str()))
        {
            return bad("an object-place edge names a missing node");
        }
        if self
            .region_place_edges
            .iter()
            .any(|e| e.place >= n || !regions.contains(e.region.as_str()))
        {
            return bad("a region-place edge names a missing node");
        }
        if self
            .regions
            .iter()
            .any(|r| r.places.iter().any(|&p| p >= n))
            || self.paths.iter().any(|p| p.places.iter().any(|&q| q >= n))
        {
            return bad("a region or path names a missing place");
        }
        let coords_ok = self
            .places
            .iter()
            .all(|p| finite(&p.centre) && finite(&p.normal))
            && self
                .objects
                .iter()
                .all(|o| finite(&o.center) && finite(&o.extents))
            && self.trajectory.iter().all(|t| finite(&t.position))
            && self.points.iter().all(|p| finite(&p.position))
            && self
                .paths
                .iter()
                .all(|p| p.points.iter().all(|q| finite(q)));
        if !coords_ok {
            return bad("non-finite coordinate");
        }
        Ok(())
    }

    /// For each place, the index of the first region (in [`SceneGraph::regions`] order) that
    /// contains it.
    pub fn place_regions(&self) -> Vec<Option<usize>> {
        let mut out = vec![None; self.places.len()];
        for (ri, r) in self.regions.iter().enumerate() {
            for &p in &r.places {
                if let Some(slot) = out.get_mut(p as usize)
                    && slot.is_none()
                {
                    *slot = Some(ri);
                }
            }
        }
        out
    }

    /// The eight corners of an object's box (world).
    pub fn object_corners(o: &ObjectNode) -> [[f64; 3]; 8] {
        let mut out = [[0.0; 3]; 8];
        for (k, c) in out.iter_mut().enumerate() {
            let s = [
                if k & 1 == 0 { -0.5 } else { 0.5 },
                if k & 2 == 0 { -0.5 } else { 0.5 },
                if k & 4 == 0 { -0.5 } else { 0.5 },
            ];
            for (i, ci) in c.iter_mut().enumerate() {
                *ci = o.center[i]
                    + (0..3)
                        .map(|j| o.rotation[i][j] * s[j] * o.extents[j])
                        .sum::<f64>();
            }
        }
        out
    }
}

/// The scene graph of a map in one call: the places of `mapper`, the objects of every query cached
/// in its object memory (the task-driven object layer: what was asked so far), the given regions
/// (region queries need a text encoder and the per-place statistics, so the caller runs them, e.g.
/// with [`crate::Mapper::query_regions`], and passes them with [`region_parts`]), and the estimated
/// keyframe camera centres. Add the sparse map ([`sparse_map_from_store`] on
/// `mapper.memory().store()`) and paths afterwards.
///
/// # Errors
/// As [`SceneGraph::from_parts`].
pub fn from_mapper<'a>(
    mapper: &crate::Mapper,
    regions: impl IntoIterator<Item = RegionPart<'a>>,
    options: &ExportOptions,
) -> Result<SceneGraph> {
    let memory = mapper.memory();
    let outcomes: Vec<memory::QueryOutcome> = memory
        .cached_queries()
        .filter_map(|q| memory.cached(q))
        .collect();
    let objects = outcomes
        .iter()
        .flat_map(|o| object_parts(&o.query, o.result.instances()));
    let trajectory = mapper.keyframes().iter().filter_map(|k| {
        mapper.camera_centre(k).map(|c| TrajectoryPoint {
            keyframe: k.memory_id,
            position: arr(&c),
        })
    });
    SceneGraph::from_parts(mapper.places(), objects, regions, trajectory, options)
}

/// Object -> place edges (see the module doc).
fn object_place_edges(
    objects: &[ObjectNode],
    places: &[PlaceNode],
    up: &Vector3<f64>,
    options: &ExportOptions,
) -> Vec<ObjectPlaceEdge> {
    let mut out = Vec::new();
    for o in objects {
        let c = Vector3::from(o.center);
        let best = places
            .iter()
            .filter_map(|p| {
                let d = Vector3::from(p.centre) - c;
                let dh = d.dot(up);
                if dh < -options.object_place_max_drop || dh > options.object_place_tolerance {
                    return None;
                }
                let horizontal = (d - dh * up).norm();
                (horizontal <= options.object_place_radius).then_some((horizontal, -dh, p.id))
            })
            .min_by(|a, b| {
                a.0.total_cmp(&b.0)
                    .then(a.1.total_cmp(&b.1))
                    .then(a.2.cmp(&b.2))
            });
        if let Some((distance, _, place)) = best {
            out.push(ObjectPlaceEdge {
                object: o.id.clone(),
                place,
                distance,
            });
        }
    }
    out
}

/// `world_from_camera` of a keyframe, `None` while its node has no pose yet.
fn posed(
    store: &memory::KeyframeStore,
    id: memory::KeyframeId,
) -> Result<Option<nalgebra::Matrix4<f64>>> {
    match store.world_from_camera(id) {
        Ok(m) => Ok(Some(m)),
        Err(memory::MemoryError::UnknownNode(_)) => Ok(None),
        Err(e) => Err(e.into()),
    }
}

/// Keyframe camera centres from the keyframe store (`world_from_camera` applied to the origin),
/// in id order; keyframes whose node has no pose yet or whose centre is at infinity are skipped.
///
/// # Errors
/// [`ExportError::Memory`] when the store fails.
pub fn trajectory_from_store(store: &memory::KeyframeStore) -> Result<Vec<TrajectoryPoint>> {
    let mut out = Vec::with_capacity(store.len());
    for k in store.keyframes() {
        let Some(m) = posed(store, k.id)? else {
            continue;
        };
        if let Some(c) = crate::geometry::transform(&m, &Point3::origin()) {
            out.push(TrajectoryPoint {
                keyframe: k.id,
                position: arr(&c),
            });
        }
    }
    Ok(out)
}

/// A sparse coloured map from the keyframe store: every keyframe's pixels on a `stride` grid whose
/// depth is valid (and confidence at least the keyframe's threshold, when stored), back-projected
/// through the keyframe's current `world_from_camera` (keyframes of unposed nodes are skipped)
/// and coloured by its image; evenly subsampled
/// to at most `max_points`. Reads every keyframe's image and depth from disk.
///
/// # Errors
/// [`ExportError::Memory`] when a keyframe cannot be read.
pub fn sparse_map_from_store(
    store: &memory::KeyframeStore,
    stride: u32,
    max_points: usize,
) -> Result<Vec<MapPoint>> {
    let stride = stride.max(1);
    let mut out = Vec::new();
    for k in store.keyframes() {
        let Some(m) = posed(store, k.id)? else {
            continue;
        };
        let image = store.load_image(k.id)?;
        let depth = store.load_depth(k.id)?;
        let conf = store.load_confidence(k.id)?;
        let (w, h) = (depth.width, depth.height);
        for v in (0..h).step_by(stride as usize) {
            for u in (0..w).step_by(stride as usize) {
                let d = f64::from(depth.at(u, v));
                if !(d.is_finite() && d > 0.0) {
                    continue;
                }
                if let Some(c) = &conf
                    && c.at(u, v) < k.confidence_threshold
                {
                    continue;
                }
                let pc = k.intrinsics.backproject(u, v, d);
                let Some(pw) = crate::geometry::transform(&m, &pc) else {
                    continue;
                };
                let color = if u < image.width && v < image.height {
                    let i = 3 * (v as usize * image.width as usize + u as usize);
                    [image.data[i], image.data[i + 1], image.data[i + 2]]
                } else {
                    [128, 128, 128]
                };
                out.push(MapPoint {
                    position: arr(&pw),
                    color,
                });
            }
        }
    }
    Ok(subsample(&out, max_points))
}

/// The export formats of `foundit export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Format {
    /// Our scene-graph JSON ([`write_json`]).
    Json,
    /// Spark-DSG JSON ([`write_spark_dsg`]).
    SparkDsg,
    /// rerun recording (`write_rrd`, feature `rerun`).
    Rrd,
    /// PLY point cloud ([`write_ply`]).
    Ply,
    /// PNG top-down map ([`write_png`]).
    Png,
}

impl Format {
    /// Every format.
    pub const ALL: [Format; 5] = [
        Format::Json,
        Format::SparkDsg,
        Format::Rrd,
        Format::Ply,
        Format::Png,
    ];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Format::Json => "json",
            Format::SparkDsg => "spark-dsg",
            Format::Rrd => "rrd",
            Format::Ply => "ply",
            Format::Png => "png",
        }
    }

    /// The default file name of the export.
    pub fn default_file_name(self) -> &'static str {
        match self {
            Format::Json => "scene_graph.json",
            Format::SparkDsg => "scene_graph.dsg.json",
            Format::Rrd => "map.rrd",
            Format::Ply => "map.ply",
            Format::Png => "map.png",
        }
    }

    /// Whether this build can write the format.
    pub fn available(self) -> bool {
        self != Format::Rrd || cfg!(feature = "rerun")
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Format::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                format!("unknown export format '{s}' (json | spark-dsg | rrd | ply | png)")
            })
    }
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ExportSummary {
    /// The format.
    pub format: String,
    /// The file.
    pub path: PathBuf,
    /// Counts of what went in (objects, places, ..., points).
    pub counts: BTreeMap<String, usize>,
}

/// Writes `graph` in `format` to `path` with default settings (the PNG with [`TopDownStyle::default`]).
///
/// # Errors
/// The writer's errors; [`ExportError::FeatureDisabled`] for `rrd` without the `rerun` feature.
pub fn export(graph: &SceneGraph, format: Format, path: &Path) -> Result<ExportSummary> {
    let mut counts = BTreeMap::new();
    match format {
        Format::Json => write_json(graph, path)?,
        Format::SparkDsg => write_spark_dsg(graph, path)?,
        Format::Ply => {
            counts.insert("points".to_string(), write_ply(graph, path)?);
        }
        Format::Png => {
            let (w, h) = write_png(graph, path, &TopDownStyle::default())?;
            counts.insert("width".to_string(), w as usize);
            counts.insert("height".to_string(), h as usize);
        }
        Format::Rrd => {
            #[cfg(feature = "rerun")]
            write_rrd(graph, path)?;
            #[cfg(not(feature = "rerun"))]
            return Err(ExportError::FeatureDisabled {
                format: "rrd",
                feature: "rerun",
            });
        }
    }
    for (k, v) in [
        ("objects", graph.objects.len()),
        ("places", graph.places.len()),
        ("place_edges", graph.place_edges.len()),
        ("regions", graph.regions.len()),
        ("object_place_edges", graph.object_place_edges.len()),
        ("region_place_edges", graph.region_place_edges.len()),
        ("trajectory", graph.trajectory.len()),
        ("paths", graph.paths.len()),
    ] {
        counts.insert(k.to_string(), v);
    }
    Ok(ExportSummary {
        format: format.name().to_string(),
        path: path.to_path_buf(),
        counts,
    })
}

/// A fixed palette of distinct colours for regions and objects (no red: red is the path colour).
pub const PALETTE: [[u8; 3]; 12] = [
    [31, 119, 180],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [188, 189, 34],
    [23, 190, 207],
    [174, 199, 232],
    [152, 223, 138],
    [255, 187, 120],
    [197, 176, 213],
];

/// Colour `i` of [`PALETTE`] (cycling).
pub fn palette(i: usize) -> [u8; 3] {
    PALETTE[i % PALETTE.len()]
}
