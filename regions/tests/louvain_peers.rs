//! Louvain vs networkx's louvain_communities: modularity within 0.01 on shared graphs.
#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    clippy::type_complexity,
    clippy::needless_range_loop
)]

mod common;
#[path = "../benches/common/mod.rs"]
mod fixtures;

use petgraph::graph::UnGraph;

/// Modularity tolerance vs networkx (issue 6).
const MODULARITY_TOL: f64 = 0.01;

/// Seeds on each side: Louvain's outcome depends on the visiting order, so the comparison is between
/// the mean modularity over the same number of seeds (and the best), not one run.
const SEEDS: u64 = 10;

fn check(g: &UnGraph<[f64; 3], f64>, nx: &serde_json::Value, resolution: f64, what: &str) {
    let theirs = common::f64s(&nx["modularity"]);
    let nx_mean = theirs.iter().sum::<f64>() / theirs.len() as f64;
    let nx_best = theirs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let ours: Vec<f64> = (0..SEEDS)
        .map(|seed| {
            let c = regions::louvain(g, |e| *e.weight(), resolution, seed).expect("valid weights");
            regions::modularity(g, |e| *e.weight(), &c, resolution).expect("has edges")
        })
        .collect();
    let mean = ours.iter().sum::<f64>() / ours.len() as f64;
    let best = ours.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    eprintln!(
        "{what}: ours mean Q = {mean:.5} best {best:.5}; networkx mean Q = {nx_mean:.5} best {nx_best:.5}"
    );
    assert!(
        (mean - nx_mean).abs() <= MODULARITY_TOL,
        "{what}: mean Q {mean} vs networkx {nx_mean}"
    );
    assert!(
        (best - nx_best).abs() <= MODULARITY_TOL,
        "{what}: best Q {best} vs networkx {nx_best}"
    );
}

fn seeds() -> String {
    (0..SEEDS)
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

#[test]
fn karate_club_matches_networkx() {
    for resolution in [1.0, 0.5, 2.0] {
        let nx = common::run_peer(
            "nx_louvain.py",
            &["karate", &resolution.to_string(), &seeds()],
            "",
        );
        let edges: Vec<(u32, u32, f64)> = nx["edges"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e[0].as_u64().unwrap() as u32,
                    e[1].as_u64().unwrap() as u32,
                    e[2].as_f64().unwrap(),
                )
            })
            .collect();
        let mut g = UnGraph::<[f64; 3], f64>::from_edges(edges);
        assert_eq!(g.node_count(), 34);
        g.node_weights_mut().for_each(|w| *w = [0.0; 3]);
        check(
            &g,
            &nx,
            resolution,
            &format!("karate (resolution {resolution})"),
        );
    }
}

#[test]
fn places_graph_10000_matches_networkx() {
    let (g, _) = fixtures::places_like_graph(100, 20, false, 1);
    let nx = common::run_peer("nx_louvain.py", &["places:100:20:0:1", "1.0", "0,1"], "");
    // Same generator on both sides: same graph.
    assert_eq!(nx["nodes"].as_u64().unwrap() as usize, g.node_count());
    assert_eq!(nx["n_edges"].as_u64().unwrap() as usize, g.edge_count());
    let w: f64 = g.edge_weights().sum();
    assert!((nx["edge_weight_sum"].as_f64().unwrap() - w).abs() < 1e-6);
    check(&g, &nx, 1.0, "places-like 100x100");
}

#[test]
fn deterministic_for_a_seed_and_partitions_all_nodes() {
    let (g, _) = fixtures::places_like_graph(30, 10, true, 3);
    let a = regions::louvain(&g, |e| *e.weight(), 1.0, 42).unwrap();
    let b = regions::louvain(&g, |e| *e.weight(), 1.0, 42).unwrap();
    assert_eq!(a, b);
    assert_eq!(a.len(), g.node_count());
    let k = a.iter().max().unwrap() + 1;
    assert!((1..=g.node_count()).contains(&k));
    // With walls and doors, the 9 rooms should be (close to) the communities.
    assert!((6..=20).contains(&k), "{k} communities");
}
