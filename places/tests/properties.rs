//! Property tests: edges symmetric with weight = centre distance, no edge longer than 1.5 n, Dijkstra
//! cost equals the sum of the path's edges (and equals networkx-free brute force: Bellman-Ford on the
//! same graph).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use common::*;
use nalgebra::Vector3;
use petgraph::visit::{EdgeRef, IntoEdgeReferences};
use places::{Params, Route};
use proptest::prelude::*;

/// A random scene: a floor with random obstacles, cut into 2-4 overlapping submaps with random SE(3).
fn scene_strategy() -> impl Strategy<Value = (Vec<SubmapData>, f64)> {
    (
        2.0f64..6.0,
        2.0f64..5.0,
        prop::collection::vec((0.0f64..6.0, 0.0f64..5.0, 0.2f64..1.2, 0.3f64..1.4), 0..4),
        prop::collection::vec((-3.2f64..3.2, -0.5f64..0.5, -0.5f64..0.5), 2..5),
        prop::sample::select(vec![0.4f64, 0.5, 0.7]),
    )
        .prop_map(|(w, d, obstacles, poses, n)| {
            let mut s = Scene::default();
            s.floor((0.0, w), (0.0, d), 0.0, 0.05);
            for (x, y, size, z) in obstacles {
                s.slab((x, x + size), (y, y + size), z, 0.05);
            }
            let k = poses.len();
            let subs = poses
                .into_iter()
                .enumerate()
                .map(|(i, (yaw, dx, dy))| {
                    let x0 = w * i as f64 / k as f64 - 0.5;
                    let h = se3(yaw, 0.0, Vector3::new(x0 + dx, d / 2.0 + dy, 0.3));
                    cut(
                        &s,
                        i as u64,
                        (x0, x0 + 2.0 * w / k as f64 + 0.5),
                        (-1.0, d + 1.0),
                        h,
                    )
                })
                .filter(|sd| sd.ground.len() > 200)
                .collect();
            (subs, n)
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn graph_invariants((subs, n) in scene_strategy()) {
        let params = Params { tile_size: n, ..Params::default() };
        prop_assume!(!subs.is_empty());
        let layer = build(&params, &subs);
        let g = layer.graph();
        prop_assert!(layer.len() > 4, "{} places", layer.len());
        prop_assert!(g.edge_count() > 0);
        for e in g.edge_references() {
            let (a, b) = (&g[e.source()], &g[e.target()]);
            let d = (a.centre - b.centre).norm();
            // weight is the Euclidean distance, shorter than 1.5 n
            prop_assert!((e.weight() - d).abs() < 1e-12);
            prop_assert!(*e.weight() < 1.5 * n);
            // symmetric: each end lists the other, exactly once
            prop_assert_eq!(g.edges_connecting(e.source(), e.target()).count(), 1);
            prop_assert!(g.neighbors(e.target()).any(|x| x == e.source()));
            prop_assert!(g.neighbors(e.source()).any(|x| x == e.target()));
        }
        // Dijkstra cost = sum of path edges = Bellman-Ford distance
        let nodes: Vec<_> = g.node_indices().collect();
        if nodes.len() >= 2 {
            let cg = layer.compact_graph();
            let src = nodes[0];
            let pos = nodes.iter().position(|&x| x == src).unwrap();
            let bf = petgraph::algo::bellman_ford(&cg, petgraph::graph::NodeIndex::new(pos)).unwrap();
            for (k, &t) in nodes.iter().enumerate().step_by(7) {
                let route = layer.shortest_path(g[src].id, g[t].id).unwrap();
                match route {
                    Route::Found(p) => {
                        let sum: f64 = p.nodes.windows(2).map(|w| g[g.find_edge(w[0], w[1]).unwrap()]).sum();
                        prop_assert!((sum - p.length).abs() < 1e-9);
                        prop_assert!((bf.distances[k] - p.length).abs() < 1e-9 * p.length.max(1.0));
                        prop_assert_eq!(p.places.first().copied(), Some(g[src].id));
                        prop_assert_eq!(p.places.last().copied(), Some(g[t].id));
                    }
                    Route::Unreachable => prop_assert!(bf.distances[k].is_infinite()),
                }
            }
        }
    }
}
