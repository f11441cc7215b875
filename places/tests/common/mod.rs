//! Synthetic scenes shared by the tests and benches: floors, walls, furniture as point samples, cut
//! into submaps with their own `world_from_submap`.
#![allow(dead_code, missing_docs, clippy::unwrap_used, clippy::expect_used)]

use nalgebra::{Matrix4, Point3, Rotation3, Translation3, Vector3};
use places::{GroundPoint, KeyframeId, PlaceId, PlacesLayer, SubmapId, SubmapObservation};

/// World-frame points of a scene.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    pub ground: Vec<(Point3<f64>, u64)>,
    pub other: Vec<Point3<f64>>,
}

impl Scene {
    /// Floor rectangle at height z, sampled every `step`, keyframe id from the x cell of width 2 m.
    pub fn floor(&mut self, x: (f64, f64), y: (f64, f64), z: f64, step: f64) {
        let nx = ((x.1 - x.0) / step).round() as usize;
        let ny = ((y.1 - y.0) / step).round() as usize;
        for i in 0..nx {
            for j in 0..ny {
                let p = Point3::new(
                    x.0 + (i as f64 + 0.5) * step,
                    y.0 + (j as f64 + 0.5) * step,
                    z,
                );
                self.ground.push((p, (p.x / 2.0).floor().max(0.0) as u64));
            }
        }
    }
    /// Horizontal surface (table top) of non-ground points.
    pub fn slab(&mut self, x: (f64, f64), y: (f64, f64), z: f64, step: f64) {
        let nx = ((x.1 - x.0) / step).round().max(1.0) as usize;
        let ny = ((y.1 - y.0) / step).round().max(1.0) as usize;
        for i in 0..nx {
            for j in 0..ny {
                self.other.push(Point3::new(
                    x.0 + (i as f64 + 0.5) * step,
                    y.0 + (j as f64 + 0.5) * step,
                    z,
                ));
            }
        }
    }
    /// Vertical wall segment from (x0, y0) to (x1, y1), heights 0..h, as non-ground points.
    pub fn wall(&mut self, a: (f64, f64), b: (f64, f64), h: f64, step: f64) {
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let n = (len / step).ceil() as usize;
        let m = (h / step).ceil() as usize;
        for i in 0..=n {
            let t = i as f64 / n.max(1) as f64;
            for k in 1..=m {
                self.other.push(Point3::new(
                    a.0 + t * (b.0 - a.0),
                    a.1 + t * (b.1 - a.1),
                    k as f64 * step,
                ));
            }
        }
    }
}

/// SE(3) as a 4x4: rotation about z by `yaw` (plus a small tilt about x), then translation.
pub fn se3(yaw: f64, tilt: f64, t: Vector3<f64>) -> Matrix4<f64> {
    let r = Rotation3::from_euler_angles(tilt, 0.0, yaw);
    Translation3::from(t).to_homogeneous() * r.to_homogeneous()
}

pub fn apply(h: &Matrix4<f64>, p: &Point3<f64>) -> Point3<f64> {
    let v = h * p.to_homogeneous();
    Point3::from(v.xyz() / v.w)
}

/// A submap's points in its own frame.
#[derive(Debug, Clone)]
pub struct SubmapData {
    pub id: SubmapId,
    pub ground: Vec<GroundPoint>,
    pub other: Vec<Point3<f64>>,
    pub world_from_submap: Matrix4<f64>,
}

impl SubmapData {
    pub fn obs(&self) -> SubmapObservation<'_> {
        SubmapObservation {
            ground: &self.ground,
            other: &self.other,
            world_from_submap: self.world_from_submap,
            up_hint: None,
        }
    }
    pub fn with_transform(&self, h: Matrix4<f64>) -> SubmapData {
        SubmapData {
            world_from_submap: h,
            ..self.clone()
        }
    }
}

/// Cuts the scene points inside the x/y window into a submap with `world_from_submap = h`.
pub fn cut(scene: &Scene, id: u64, x: (f64, f64), y: (f64, f64), h: Matrix4<f64>) -> SubmapData {
    let inv = h.try_inverse().expect("invertible");
    let inside = |p: &Point3<f64>| p.x >= x.0 && p.x < x.1 && p.y >= y.0 && p.y < y.1;
    SubmapData {
        id: SubmapId(id),
        ground: scene
            .ground
            .iter()
            .filter(|(p, _)| inside(p))
            .map(|(p, k)| GroundPoint {
                position: apply(&inv, p),
                keyframe: KeyframeId(id * 100 + k),
            })
            .collect(),
        other: scene
            .other
            .iter()
            .filter(|p| inside(p))
            .map(|p| apply(&inv, p))
            .collect(),
        world_from_submap: h,
    }
}

pub fn build(params: &places::Params, submaps: &[SubmapData]) -> PlacesLayer {
    let mut layer = PlacesLayer::new(params.clone()).unwrap();
    for s in submaps {
        layer.integrate_submap(s.id, &s.obs()).unwrap();
    }
    layer
}

/// Sorted edge list by place ids with weights.
pub fn edge_list(layer: &PlacesLayer) -> Vec<(PlaceId, PlaceId, f64)> {
    use petgraph::visit::{EdgeRef, IntoEdgeReferences};
    let g = layer.graph();
    let mut v: Vec<_> = g
        .edge_references()
        .map(|e| {
            let (a, b) = (g[e.source()].id, g[e.target()].id);
            let (a, b) = if a < b { (a, b) } else { (b, a) };
            (a, b, *e.weight())
        })
        .collect();
    v.sort_by_key(|x| (x.0, x.1));
    v
}

/// Asserts the two layers hold the same places (ids; centres/normals within `tol`) and edges.
pub fn assert_same_graph(a: &PlacesLayer, b: &PlacesLayer, tol: f64) {
    let mut pa: Vec<_> = a.places().collect();
    let mut pb: Vec<_> = b.places().collect();
    pa.sort_by_key(|p| p.id);
    pb.sort_by_key(|p| p.id);
    assert_eq!(
        pa.iter().map(|p| p.id).collect::<Vec<_>>(),
        pb.iter().map(|p| p.id).collect::<Vec<_>>(),
        "place sets differ"
    );
    for (x, y) in pa.iter().zip(&pb) {
        assert!((x.centre - y.centre).norm() <= tol, "centre of {:?}", x.id);
        assert!(
            (x.normal.into_inner() - y.normal.into_inner()).norm() <= tol,
            "normal of {:?}",
            x.id
        );
        assert_eq!(x.keyframes, y.keyframes);
    }
    let (ea, eb) = (edge_list(a), edge_list(b));
    assert_eq!(ea.len(), eb.len(), "edge counts differ");
    for (x, y) in ea.iter().zip(&eb) {
        assert_eq!((x.0, x.1), (y.0, y.1), "edge sets differ");
        assert!((x.2 - y.2).abs() <= tol);
    }
}

/// An office-like scene: floor 20 x 8 m, interior wall at x = 10 with a 1 m door, tables.
pub fn office() -> Scene {
    let mut s = Scene::default();
    s.floor((0.0, 20.0), (0.0, 8.0), 0.0, 0.05);
    // outer walls
    s.wall((0.0, 0.0), (20.0, 0.0), 2.5, 0.05);
    s.wall((0.0, 8.0), (20.0, 8.0), 2.5, 0.05);
    s.wall((0.0, 0.0), (0.0, 8.0), 2.5, 0.05);
    s.wall((20.0, 0.0), (20.0, 8.0), 2.5, 0.05);
    // interior wall with a doorway y in [3.5, 4.5]
    s.wall((10.0, 0.0), (10.0, 3.5), 2.5, 0.05);
    s.wall((10.0, 4.5), (10.0, 8.0), 2.5, 0.05);
    // lintel above the door at 2.1 m (does not block: above d_max)
    s.slab((9.95, 10.05), (3.5, 4.5), 2.1, 0.05);
    // tables
    s.slab((3.0, 5.0), (2.0, 3.0), 0.75, 0.05);
    s.slab((14.0, 16.0), (5.0, 6.0), 0.75, 0.05);
    s
}

/// Overlapping submap windows over the office, each with its own SE(3).
pub fn office_submaps(scene: &Scene) -> Vec<SubmapData> {
    let mut v = Vec::new();
    let mut id = 0;
    for (k, x0) in [0.0, 4.0, 8.0, 12.0, 16.0].into_iter().enumerate() {
        for (l, y0) in [0.0, 3.0].into_iter().enumerate() {
            let yaw = 0.3 * k as f64 - 0.5 * l as f64 + 0.1;
            let t = Vector3::new(x0 + 1.0, y0 + 0.7, 0.4);
            let h = se3(yaw, 0.02 * (k as f64 - 2.0), t);
            v.push(cut(scene, id, (x0, x0 + 5.0), (y0, y0 + 5.0), h));
            id += 1;
        }
    }
    v
}
