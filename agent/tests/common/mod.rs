//! A scene graph over a fixed list of labelled objects and rectangular regions, for the agent's tests.
//! Object queries match a label exactly or by its last word ("table" finds "dining table"), with a
//! score that favours exact matches; results are cached as a mapping backend would.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use agent::scene::*;

pub struct TestObject {
    pub id: &'static str,
    pub label: &'static str,
    pub center: [f64; 3],
}

pub struct TestRegion {
    pub id: &'static str,
    pub label: &'static str,
    /// x0, y0, x1, y1
    pub rect: [f64; 4],
}

pub struct TestScene {
    pub objects: Vec<TestObject>,
    pub regions: Vec<TestRegion>,
    pub cache: BTreeMap<String, CachedEntry>,
    pub object_queries: usize,
}

impl TestScene {
    /// Kitchen (0..5 x 0..4) with a stove, a fridge, milk, a towel; bathroom (5..8 x 0..4) with a
    /// towel and a sink; living room (0..8 x 4..8) with a dining table and a lamp.
    pub fn apartment() -> Self {
        let o = |id, label, x, y| TestObject {
            id,
            label,
            center: [x, y, 0.5],
        };
        Self {
            objects: vec![
                o("obj-1", "stove", 1.0, 1.0),
                o("obj-2", "fridge", 4.0, 1.0),
                o("obj-3", "milk", 4.0, 1.2),
                o("obj-4", "towel", 2.0, 3.5),
                o("obj-5", "towel", 6.5, 3.0),
                o("obj-6", "sink", 7.0, 1.0),
                o("obj-7", "dining table", 3.0, 6.0),
                o("obj-8", "lamp", 7.0, 7.0),
            ],
            regions: vec![
                TestRegion {
                    id: "reg-kitchen",
                    label: "kitchen",
                    rect: [0.0, 0.0, 5.0, 4.0],
                },
                TestRegion {
                    id: "reg-bathroom",
                    label: "bathroom",
                    rect: [5.0, 0.0, 8.0, 4.0],
                },
                TestRegion {
                    id: "reg-living",
                    label: "living room",
                    rect: [0.0, 4.0, 8.0, 8.0],
                },
            ],
            cache: BTreeMap::new(),
            object_queries: 0,
        }
    }

    fn info(o: &TestObject, score: f64) -> ObjectInfo {
        ObjectInfo {
            id: o.id.to_string(),
            label: o.label.to_string(),
            center: o.center,
            extents: [0.5, 0.5, 0.5],
            score,
        }
    }

    fn region_info(r: &TestRegion) -> RegionInfo {
        let mut places = Vec::new();
        let mut x = r.rect[0] + 0.25;
        while x < r.rect[2] {
            let mut y = r.rect[1] + 0.25;
            while y < r.rect[3] {
                places.push([x, y, 0.0]);
                y += 0.5;
            }
            x += 0.5;
        }
        RegionInfo {
            id: r.id.to_string(),
            label: r.label.to_string(),
            score: 1.0,
            centroid: [
                (r.rect[0] + r.rect[2]) / 2.0,
                (r.rect[1] + r.rect[3]) / 2.0,
                0.0,
            ],
            places,
        }
    }
}

impl SceneGraph for TestScene {
    fn find_objects(&mut self, query: &str) -> Result<ObjectsResult, SceneError> {
        self.object_queries += 1;
        let found: Vec<ObjectInfo> = self
            .objects
            .iter()
            .filter_map(|o| {
                if o.label == query {
                    Some(Self::info(o, 0.9))
                } else if o.label.rsplit(' ').next() == Some(query) {
                    Some(Self::info(o, 0.6))
                } else {
                    None
                }
            })
            .collect();
        self.cache.insert(
            format!("o:{query}"),
            CachedEntry {
                kind: CachedKind::Object,
                query: query.to_string(),
                ids: found.iter().map(|o| o.id.clone()).collect(),
            },
        );
        Ok(if found.is_empty() {
            ObjectsResult::NotPresent
        } else {
            ObjectsResult::Found { objects: found }
        })
    }

    fn find_regions(&mut self, query: &str) -> Result<Vec<RegionInfo>, SceneError> {
        let found: Vec<RegionInfo> = self
            .regions
            .iter()
            .filter(|r| r.label == query)
            .map(Self::region_info)
            .collect();
        self.cache.insert(
            format!("r:{query}"),
            CachedEntry {
                kind: CachedKind::Region,
                query: query.to_string(),
                ids: found.iter().map(|r| r.id.clone()).collect(),
            },
        );
        Ok(found)
    }

    fn plan_path(&mut self, from: &Location, to: &Location) -> Result<PathResult, SceneError> {
        let pos = |l: &Location| -> Option<[f64; 3]> {
            match l {
                Location::Point(p) => Some(*p),
                Location::Object(id) => self.object(id).map(|o| o.center),
                Location::Region(id) => self.region(id).map(|r| r.centroid),
            }
        };
        let (Some(a), Some(b)) = (pos(from), pos(to)) else {
            return Err(SceneError("unknown location".into()));
        };
        if a[0] > 100.0 || b[0] > 100.0 {
            return Ok(PathResult::Unreachable);
        }
        let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        Ok(PathResult::Path(PathInfo {
            waypoints: vec![a, b],
            length_m: d,
        }))
    }

    fn object(&self, id: &str) -> Option<ObjectInfo> {
        self.objects
            .iter()
            .find(|o| o.id == id)
            .map(|o| Self::info(o, 0.9))
    }

    fn region(&self, id: &str) -> Option<RegionInfo> {
        self.regions
            .iter()
            .find(|r| r.id == id)
            .map(Self::region_info)
    }

    fn list_cached(&self) -> Vec<CachedEntry> {
        self.cache.values().cloned().collect()
    }
}
