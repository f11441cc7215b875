//! Criterion benches: integrating one submap (16 keyframes of 518 x 294 points) and Dijkstra across a
//! 20,000-place graph.
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

#[path = "../tests/common/mod.rs"]
mod common;

use common::*;
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use nalgebra::{Point3, Vector3};
use places::{GroundPoint, KeyframeId, Params, PlacesLayer, SubmapId, SubmapObservation};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const W: usize = 518;
const H: usize = 294;
const KEYFRAMES: usize = 16;

/// One submap's worth of points: 16 x 518 x 294, 40 % ground (a 10 x 8 m room floor with noise), the rest
/// on walls, two tables and clutter, in a submap frame rotated/translated from the world.
fn submap_points(
    seed: u64,
    per_kf: usize,
) -> (Vec<GroundPoint>, Vec<Point3<f64>>, nalgebra::Matrix4<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let h = se3(0.3, 0.01, Vector3::new(1.0, 0.5, 1.2));
    let inv = h.try_inverse().unwrap();
    let mut ground = Vec::with_capacity(KEYFRAMES * per_kf * 2 / 5);
    let mut other = Vec::with_capacity(KEYFRAMES * per_kf * 3 / 5);
    for k in 0..KEYFRAMES {
        for _ in 0..per_kf {
            let r: f64 = rng.random();
            if r < 0.4 {
                let p = Point3::new(
                    rng.random_range(0.0..10.0),
                    rng.random_range(0.0..8.0),
                    rng.random_range(-0.005..0.005),
                );
                ground.push(GroundPoint {
                    position: apply(&inv, &p),
                    keyframe: KeyframeId(k as u64),
                });
            } else {
                let p = if r < 0.85 {
                    // walls
                    let t = rng.random_range(0.0..36.0);
                    let z = rng.random_range(0.0..2.6);
                    if t < 10.0 {
                        Point3::new(t, 0.0, z)
                    } else if t < 18.0 {
                        Point3::new(10.0, t - 10.0, z)
                    } else if t < 28.0 {
                        Point3::new(t - 18.0, 8.0, z)
                    } else {
                        Point3::new(0.0, t - 28.0, z)
                    }
                } else if r < 0.95 {
                    // tables
                    let x = rng.random_range(0.0..2.0);
                    let y = rng.random_range(0.0..1.0);
                    if rng.random::<bool>() {
                        Point3::new(2.0 + x, 2.0 + y, 0.75)
                    } else {
                        Point3::new(6.0 + x, 5.0 + y, 0.75)
                    }
                } else {
                    // ceiling
                    Point3::new(rng.random_range(0.0..10.0), rng.random_range(0.0..8.0), 2.6)
                };
                other.push(apply(&inv, &p));
            }
        }
    }
    (ground, other, h)
}

fn bench_integrate(c: &mut Criterion) {
    // Every pixel (16 x 518 x 294), and the foundit pipeline's density: point stride 4 (130 x 74
    // points per keyframe), ~75 % of them kept.
    for (name, per_kf) in [
        ("integrate_submap_16x518x294", W * H),
        (
            "integrate_submap_pipeline_16x130x74x0.75",
            W.div_ceil(4) * H.div_ceil(4) * 3 / 4,
        ),
    ] {
        bench_integrate_at(c, name, per_kf);
    }
}

fn bench_integrate_at(c: &mut Criterion, name: &str, per_kf: usize) {
    let (ground, other, h) = submap_points(1, per_kf);
    // A layer that already holds 8 earlier submaps over the same room (so merging has work to do).
    let scene = {
        let mut s = Scene::default();
        s.floor((0.0, 10.0), (0.0, 8.0), 0.0, 0.05);
        s
    };
    let mut base = PlacesLayer::new(Params::default()).unwrap();
    for i in 0..8u64 {
        let hi = se3(
            0.4 * i as f64,
            0.0,
            Vector3::new(0.1 * i as f64, 0.07 * i as f64, 0.0),
        );
        let s = cut(&scene, i, (0.0, 10.0), (0.0, 8.0), hi);
        base.integrate_submap(s.id, &s.obs()).unwrap();
    }
    let obs = SubmapObservation {
        ground: &ground,
        other: &other,
        world_from_submap: h,
        up_hint: None,
    };
    println!(
        "submap: {} ground + {} other points; base layer {} places",
        ground.len(),
        other.len(),
        base.len()
    );
    c.bench_function(name, |b| {
        b.iter_batched(
            || base.clone(),
            |mut layer| {
                layer.integrate_submap(SubmapId(100), &obs).unwrap();
                layer
            },
            BatchSize::LargeInput,
        )
    });
}

fn bench_dijkstra(c: &mut Criterion) {
    // ~20,000 places: a 71 x 71 m floor at 0.1 m sampling, one submap per 10 x 10 m block.
    let side = 71.0;
    let mut s = Scene::default();
    s.floor((0.0, side), (0.0, side), 0.0, 0.1);
    let mut layer = PlacesLayer::new(Params::default()).unwrap();
    let mut id = 0;
    let mut x0 = 0.0;
    while x0 < side {
        let mut y0 = 0.0;
        while y0 < side {
            let sub = cut(
                &s,
                id,
                (x0, x0 + 10.0),
                (y0, y0 + 10.0),
                nalgebra::Matrix4::identity(),
            );
            layer.integrate_submap(sub.id, &sub.obs()).unwrap();
            id += 1;
            y0 += 10.0;
        }
        x0 += 10.0;
    }
    let a = layer.nearest_place(&Point3::new(0.3, 0.3, 0.0)).unwrap();
    let b = layer
        .nearest_place(&Point3::new(side - 0.3, side - 0.3, 0.0))
        .unwrap();
    let len = layer.shortest_path(a, b).unwrap().path().unwrap().length;
    println!(
        "graph: {} places, {} edges; corner-to-corner path length {len:.2} m",
        layer.len(),
        layer.graph().edge_count()
    );
    c.bench_function("dijkstra_20k_places_corner_to_corner", |bch| {
        bch.iter(|| layer.shortest_path(a, b).unwrap())
    });
}

criterion_group!(benches, bench_integrate, bench_dijkstra);
criterion_main!(benches);
