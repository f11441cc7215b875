//! The scene-graph interface that the agent's tools call.
//!
//! The agent does not depend on the mapping crates: a backend (the `foundit` pipeline wires the `memory`,
//! `regions` and `places` crates into it) implements [`SceneGraph`]. Queries may cache what they find
//! (the paper's cached memory, Sec. III-B); [`SceneGraph::list_cached`] reports that cache.

use serde::{Deserialize, Serialize};

/// A point in world coordinates (metres, z-up).
pub type Point3 = [f64; 3];

/// An object that an object query returned.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectInfo {
    /// Stable id within the scene graph (what `answer` takes).
    pub id: String,
    /// The normalized query that produced it (its label at the query's granularity).
    pub label: String,
    /// Centre of its oriented box.
    pub center: Point3,
    /// Full side lengths of its oriented box.
    pub extents: Point3,
    /// Text-image similarity that ranked it (higher is better).
    pub score: f64,
}

/// A region that a region query returned (a connected set of places).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionInfo {
    /// Stable id within the scene graph.
    pub id: String,
    /// The query that produced it.
    pub label: String,
    /// Region score (mean propagated score of its places).
    pub score: f64,
    /// Centroid of its places.
    pub centroid: Point3,
    /// Positions of its places (used to decide whether an object lies in the region).
    pub places: Vec<Point3>,
}

/// The answer of an object query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum ObjectsResult {
    /// One or more instances.
    Found {
        /// The instances, best first.
        objects: Vec<ObjectInfo>,
    },
    /// The scene does not contain the queried object (a result, not an error).
    NotPresent,
}

/// A planned path on the places graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PathInfo {
    /// Waypoints (place centres), start to goal.
    pub waypoints: Vec<Point3>,
    /// Length in metres.
    pub length_m: f64,
}

/// The answer of a path query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum PathResult {
    /// A path exists.
    Path(PathInfo),
    /// Start and goal are not connected in the places graph.
    Unreachable,
}

/// A start or goal of `plan_path`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Location {
    /// A world point.
    Point(Point3),
    /// An object, by id.
    Object(String),
    /// A region, by id.
    Region(String),
}

/// What the cache holds for one query.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CachedEntry {
    /// `object` or `region`.
    pub kind: CachedKind,
    /// The normalized query.
    pub query: String,
    /// Ids of the cached results (empty for a cached "not present").
    pub ids: Vec<String>,
}

/// Kind of a cached entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CachedKind {
    /// An object query.
    Object,
    /// A region query.
    Region,
}

/// A failure of the backend (I/O, a model error). Reported to the model as a tool error.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct SceneError(pub String);

/// The queries that the agent's tools run. Implemented by the mapping pipeline.
pub trait SceneGraph {
    /// Objects matching a free-text query at the query's granularity ("stove", "knob").
    fn find_objects(&mut self, query: &str) -> Result<ObjectsResult, SceneError>;

    /// Regions matching a free-text query ("kitchen"); zero, one or several.
    fn find_regions(&mut self, query: &str) -> Result<Vec<RegionInfo>, SceneError>;

    /// Objects of `object_query` that lie inside a region of `region_query`.
    ///
    /// The provided implementation runs both queries and keeps objects whose centre lies within
    /// [`SceneGraph::region_radius`] (horizontally) of a place of one of the regions.
    fn objects_in_region(
        &mut self,
        object_query: &str,
        region_query: &str,
    ) -> Result<(ObjectsResult, Vec<RegionInfo>), SceneError> {
        let regions = self.find_regions(region_query)?;
        let objects = match self.find_objects(object_query)? {
            ObjectsResult::NotPresent => return Ok((ObjectsResult::NotPresent, regions)),
            ObjectsResult::Found { objects } => objects,
        };
        let r2 = self.region_radius().powi(2);
        let inside: Vec<ObjectInfo> = objects
            .into_iter()
            .filter(|o| {
                regions.iter().any(|r| {
                    r.places.iter().any(|p| {
                        let (dx, dy) = (p[0] - o.center[0], p[1] - o.center[1]);
                        dx * dx + dy * dy <= r2
                    })
                })
            })
            .collect();
        let result = if inside.is_empty() {
            ObjectsResult::NotPresent
        } else {
            ObjectsResult::Found { objects: inside }
        };
        Ok((result, regions))
    }

    /// Horizontal distance (m) from a place within which an object counts as inside the place's region.
    /// Default 1.0 m: twice the default place tile side of 0.5 m, so objects on furniture (which has no
    /// places under it) still attach to the surrounding floor.
    fn region_radius(&self) -> f64 {
        1.0
    }

    /// A shortest path between two locations on the places graph.
    fn plan_path(&mut self, from: &Location, to: &Location) -> Result<PathResult, SceneError>;

    /// The object with this id, if the scene graph holds it.
    fn object(&self, id: &str) -> Option<ObjectInfo>;

    /// The region with this id, if the scene graph holds it.
    fn region(&self, id: &str) -> Option<RegionInfo>;

    /// Everything that queries have cached so far.
    fn list_cached(&self) -> Vec<CachedEntry>;
}
