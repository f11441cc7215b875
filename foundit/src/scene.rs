//! The map as the agent's scene graph: object, region and path queries over a [`Mapper`], with ids
//! that stay valid for the whole session. Everything the agent's tools return is cached here (the
//! objects in the memory's cache, the regions in this registry), so `list_cached` is the task-driven
//! scene graph.

use std::collections::BTreeMap;

use agent::scene::{
    CachedEntry, CachedKind, Location, ObjectInfo, ObjectsResult, PathInfo, PathResult, RegionInfo,
    SceneError, SceneGraph,
};
use nalgebra::Point3;
use places::Route;
use regions::PlaceStat;

use crate::pipeline::Mapper;

/// [`SceneGraph`] over a map, a text encoder, a segmenter and a label embedder for region queries.
pub struct MapScene<'a, T: memory::TextEncoder, S: memory::Segmenter> {
    mapper: &'a mut Mapper,
    text: T,
    segmenter: S,
    /// The per-place statistics.
    stats: Vec<PlaceStat>,
    /// The places prepared for region queries (built at the first one: the places do not change
    /// while a scene is queried).
    region_index: Option<regions::RegionIndex<'static, places::petgraph::stable_graph::NodeIndex>>,
    objects: BTreeMap<String, ObjectInfo>,
    object_queries: BTreeMap<String, Vec<String>>,
    regions: BTreeMap<String, RegionInfo>,
    region_queries: BTreeMap<String, Vec<String>>,
}

impl<'a, T: memory::TextEncoder, S: memory::Segmenter> MapScene<'a, T, S> {
    /// A scene over `mapper`; the per-place vMF statistics are fitted once here.
    pub fn new(
        mapper: &'a mut Mapper,
        text: T,
        segmenter: S,
    ) -> Result<Self, crate::PipelineError> {
        let stats = mapper.place_stats()?;
        Ok(Self {
            mapper,
            text,
            segmenter,
            stats,
            region_index: None,
            objects: BTreeMap::new(),
            object_queries: BTreeMap::new(),
            regions: BTreeMap::new(),
            region_queries: BTreeMap::new(),
        })
    }

    fn location(&self, l: &Location) -> Option<Point3<f64>> {
        match l {
            Location::Point(p) => Some(Point3::new(p[0], p[1], p[2])),
            Location::Object(id) => self.objects.get(id).map(|o| Point3::from(o.center)),
            Location::Region(id) => self.regions.get(id).map(|r| Point3::from(r.centroid)),
        }
    }
}

fn err(e: impl std::fmt::Display) -> SceneError {
    SceneError(e.to_string())
}

impl<T: memory::TextEncoder, S: memory::Segmenter> SceneGraph for MapScene<'_, T, S> {
    fn find_objects(&mut self, query: &str) -> Result<ObjectsResult, SceneError> {
        let out = self
            .mapper
            .query_objects(query, &self.text, &self.segmenter)
            .map_err(err)?;
        if let Some(ids) = self.object_queries.get(&out.query) {
            if ids.is_empty() {
                return Ok(ObjectsResult::NotPresent);
            }
            let objects = ids
                .iter()
                .filter_map(|id| self.objects.get(id).cloned())
                .collect();
            return Ok(ObjectsResult::Found { objects });
        }
        let mut ids = Vec::new();
        for (k, inst) in out.result.instances().iter().enumerate() {
            let id = format!("{}#{k}", out.query);
            let b = &inst.bbox;
            self.objects.insert(
                id.clone(),
                ObjectInfo {
                    id: id.clone(),
                    label: out.query.clone(),
                    center: [b.center.x, b.center.y, b.center.z],
                    extents: [b.extents.x, b.extents.y, b.extents.z],
                    score: f64::from(inst.score),
                },
            );
            ids.push(id);
        }
        let result = if ids.is_empty() {
            ObjectsResult::NotPresent
        } else {
            ObjectsResult::Found {
                objects: ids
                    .iter()
                    .filter_map(|id| self.objects.get(id).cloned())
                    .collect(),
            }
        };
        self.object_queries.insert(out.query, ids);
        Ok(result)
    }

    fn find_regions(&mut self, query: &str) -> Result<Vec<RegionInfo>, SceneError> {
        let q = memory::query_text(query).map_err(err)?;
        if let Some(ids) = self.region_queries.get(&q) {
            return Ok(ids
                .iter()
                .filter_map(|id| self.regions.get(id).cloned())
                .collect());
        }
        let e = self.text.encode_text(&q).map_err(err)?;
        let index = match &mut self.region_index {
            Some(index) => index,
            slot => slot.insert(self.mapper.region_index(self.stats.clone()).map_err(err)?),
        };
        let found = index.query(&e).map_err(err)?;
        let g = self.mapper.places().graph();
        let mut ids = Vec::new();
        for (k, r) in found.iter().enumerate() {
            let id = format!("{q}@{k}");
            let places = r
                .places
                .iter()
                .filter_map(|n| g.node_weight(*n))
                .map(|p| [p.centre.x, p.centre.y, p.centre.z])
                .collect();
            self.regions.insert(
                id.clone(),
                RegionInfo {
                    id: id.clone(),
                    label: q.clone(),
                    score: r.score,
                    centroid: r.centroid,
                    places,
                },
            );
            ids.push(id);
        }
        self.region_queries.insert(q, ids.clone());
        Ok(ids
            .iter()
            .filter_map(|id| self.regions.get(id).cloned())
            .collect())
    }

    /// Horizontal radius for "in the region": one tile diagonal and a half, so that objects on
    /// furniture (which has no places under it) attach to the surrounding floor.
    fn region_radius(&self) -> f64 {
        1.5 * self.mapper.config().places.tile_size * std::f64::consts::SQRT_2
    }

    fn plan_path(&mut self, from: &Location, to: &Location) -> Result<PathResult, SceneError> {
        let (Some(a), Some(b)) = (self.location(from), self.location(to)) else {
            return Err(SceneError("unknown location".into()));
        };
        Ok(match self.mapper.plan(&a, &b) {
            Route::Unreachable => PathResult::Unreachable,
            Route::Found(p) => PathResult::Path(PathInfo {
                waypoints: p.points.iter().map(|q| [q.x, q.y, q.z]).collect(),
                length_m: p.length,
            }),
        })
    }

    fn object(&self, id: &str) -> Option<ObjectInfo> {
        self.objects.get(id).cloned()
    }

    fn region(&self, id: &str) -> Option<RegionInfo> {
        self.regions.get(id).cloned()
    }

    fn list_cached(&self) -> Vec<CachedEntry> {
        let objects = self.object_queries.iter().map(|(q, ids)| CachedEntry {
            kind: CachedKind::Object,
            query: q.clone(),
            ids: ids.clone(),
        });
        let regions = self.region_queries.iter().map(|(q, ids)| CachedEntry {
            kind: CachedKind::Region,
            query: q.clone(),
            ids: ids.clone(),
        });
        objects.chain(regions).collect()
    }
}
