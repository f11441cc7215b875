//! Region queries on synthetic places-like worlds with rooms (walls with one door per wall).
#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    clippy::type_complexity,
    clippy::needless_range_loop
)]

#[path = "../benches/common/mod.rs"]
mod fixtures;

use petgraph::graph::UnGraph;
use petgraph::stable_graph::StableUnGraph;
use proptest::prelude::*;
use regions::{Params, PlaceStat, RegionIndex, Scoring, query, query_detailed};

const DIM: usize = 64;

/// A 30 x 30 world of 3 x 3 rooms of 10 x 10 tiles; categories: 0 kitchen, 1 bedroom, 2 bath,
/// 3 living, 4 hall; two bedrooms (rooms 2 and 6), no two rooms of one category adjacent.
fn world() -> (
    UnGraph<[f64; 3], f64>,
    Vec<usize>,
    Vec<usize>,
    Vec<PlaceStat>,
) {
    let (g, room_of) = fixtures::places_like_graph(30, 10, true, 9);
    let room_category = vec![0, 3, 1, 2, 4, 2, 1, 3, 0];
    let stats = fixtures::place_stats(&g, &room_of, &room_category, DIM, 1.0, 4);
    (g, room_of, room_category, stats)
}

fn rooms_of_category(room_category: &[usize], c: usize) -> Vec<usize> {
    (0..room_category.len())
        .filter(|&r| room_category[r] == c)
        .collect()
}

#[test]
fn each_room_type_query_returns_its_rooms() {
    let (g, room_of, room_category, stats) = world();
    for c in 0..5 {
        let q = fixtures::category_direction(c, DIM);
        let regions = query(&g, &stats, &q, &Params::default()).unwrap();
        let want = rooms_of_category(&room_category, c);
        // Every returned region lies (>= 95%) inside one room of the category; each such room is found.
        let mut found = vec![];
        for r in &regions {
            let mut counts = std::collections::HashMap::new();
            for p in &r.places {
                *counts.entry(room_of[p.index()]).or_insert(0usize) += 1;
            }
            let (&room, &cnt) = counts.iter().max_by_key(|e| *e.1).unwrap();
            assert!(
                want.contains(&room),
                "category {c}: region mostly in room {room}"
            );
            assert!(cnt as f64 >= 0.95 * r.places.len() as f64);
            found.push(room);
        }
        found.sort_unstable();
        found.dedup();
        assert_eq!(found, want, "category {c}: {} regions", regions.len());
        // No two rooms of one category touch: one region per room (two bedrooms -> two regions).
        assert_eq!(regions.len(), want.len(), "category {c}");
    }
}

#[test]
fn region_centroid_and_score() {
    let (g, _, _, stats) = world();
    let q = fixtures::category_direction(0, DIM);
    let out = query_detailed(&g, &stats, &q, &Params::default()).unwrap();
    // Kitchens: room 0 (x, y in [0, 9]) and room 8 (x, y in [20, 29]).
    assert_eq!(out.regions.len(), 2);
    let mut cs: Vec<[f64; 3]> = out.regions.iter().map(|r| r.centroid).collect();
    cs.sort_by(|a, b| a[0].total_cmp(&b[0]));
    for (c, want) in cs.iter().zip([4.5, 24.5]) {
        assert!(
            (c[0] - want).abs() < 0.5 && (c[1] - want).abs() < 0.5,
            "{cs:?}"
        );
    }
    let kitchen = &out.regions[0];
    let mean: f64 = kitchen
        .places
        .iter()
        .map(|p| out.values[p.index()])
        .sum::<f64>()
        / kitchen.places.len() as f64;
    assert!((kitchen.score - mean).abs() < 1e-12);
    assert!(out.regions[0].score >= out.regions[1].score);
    assert!(out.split.in_region(kitchen.score));
}

#[test]
fn min_size_drops_small_components_and_errors_are_typed() {
    let g = UnGraph::<(), ()>::from_edges([(0, 1), (2, 3), (3, 4)]);
    let st = |m: [f32; 2]| PlaceStat::new(m.to_vec(), 10.0, [0.0; 3]);
    let stats = vec![
        st([1.0, 0.0]),
        st([1.0, 0.0]),
        st([0.0, 1.0]),
        st([0.0, 1.0]),
        st([0.0, 1.0]),
    ];
    let p = Params {
        min_size: 3,
        ..Params::default()
    };
    assert!(query(&g, &stats, &[1.0, 0.0], &p).unwrap().is_empty());
    assert_eq!(query(&g, &stats, &[0.0, 1.0], &p).unwrap().len(), 1);
    assert!(query(&g, &stats[..4], &[1.0, 0.0], &p).is_err());
    assert!(query(&g, &stats, &[0.0, 0.0], &p).is_err());
    assert!(query(&g, &stats, &[1.0, 0.0, 0.0], &p).is_err());
}

#[test]
fn single_place_and_constant_scores() {
    let g = UnGraph::<(), ()>::from_edges(std::iter::empty::<(u32, u32)>());
    let mut g1 = g.clone();
    g1.add_node(());
    let stats = vec![PlaceStat::new(vec![1.0, 0.0], 5.0, [1.0, 2.0, 0.0])];
    let r = query(
        &g1,
        &stats,
        &[1.0, 0.0],
        &Params {
            min_size: 1,
            ..Params::default()
        },
    )
    .unwrap();
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].centroid, [1.0, 2.0, 0.0]);
}

#[test]
fn works_on_a_stable_graph_with_holes() {
    let mut g = StableUnGraph::<(), ()>::default();
    let n: Vec<_> = (0..7).map(|_| g.add_node(())).collect();
    for w in n.windows(2) {
        g.add_edge(w[0], w[1], ());
    }
    g.remove_node(n[3]); // splits 0-1-2 | 4-5-6
    let st = |m: [f32; 2]| PlaceStat::new(m.to_vec(), 10.0, [0.0; 3]);
    let stats = vec![
        st([1.0, 0.0]),
        st([1.0, 0.0]),
        st([1.0, 0.0]),
        st([0.0, 0.0]),
        st([0.0, 1.0]),
        st([0.0, 1.0]),
        st([0.0, 1.0]),
    ];
    let r = query(&g, &stats, &[1.0, 0.0], &Params::default()).unwrap();
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].places, vec![n[0], n[1], n[2]]);
}

/// The prepared index answers exactly as one-shot queries (bit for bit: scores, propagated values,
/// split values, the split and the regions), under both scorings and on a graph with holes.
#[test]
fn prepared_index_equals_one_shot_queries() {
    let (g, _, _, stats) = world();
    for scoring in [Scoring::ConfidenceWeighted, Scoring::Kappa] {
        let params = Params {
            scoring,
            ..Params::default()
        };
        let index = RegionIndex::new(&g, &stats, &params).unwrap();
        let owned = RegionIndex::new_owned(&g, stats.clone(), &params).unwrap();
        assert_eq!(index.len(), g.node_count());
        for c in 0..5 {
            let q = fixtures::category_direction(c, DIM);
            let one = query_detailed(&g, &stats, &q, &params).unwrap();
            let pre = index.query_detailed(&q).unwrap();
            assert!(!one.regions.is_empty());
            assert_eq!(one, pre, "scoring {scoring:?}, category {c}");
            assert_eq!(owned.query_detailed(&q).unwrap(), pre);
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&one.values), bits(&pre.values));
            assert_eq!(bits(&one.propagated.values), bits(&pre.propagated.values));
        }
        // errors of a query against a prepared index
        assert!(index.query(&[1.0; DIM - 1]).is_err());
        assert!(index.query(&[0.0; DIM]).is_err());
    }
    let mut h = StableUnGraph::<(), ()>::default();
    let n: Vec<_> = (0..7).map(|_| h.add_node(())).collect();
    for w in n.windows(2) {
        h.add_edge(w[0], w[1], ());
    }
    h.remove_node(n[3]);
    let st = |m: [f32; 2], k: f64| PlaceStat::new(m.to_vec(), k, [0.0; 3]);
    let hs = vec![
        st([1.0, 0.0], 10.0),
        st([1.0, 0.0], 4.0),
        st([1.0, 0.0], 10.0),
        st([0.0, 0.0], 0.0),
        st([0.0, 1.0], 10.0),
        st([0.0, 1.0], 7.0),
        st([0.0, 1.0], 10.0),
    ];
    let index = RegionIndex::new(&h, &hs, &Params::default()).unwrap();
    for q in [[1.0, 0.0], [0.0, 1.0], [0.6, 0.8]] {
        assert_eq!(
            index.query(&q).unwrap(),
            query(&h, &hs, &q, &Params::default()).unwrap()
        );
    }
    // construction errors: length, empty graph, ragged means, negative kappa, bad fraction
    assert!(RegionIndex::new(&h, &hs[..6], &Params::default()).is_err());
    let empty = UnGraph::<(), ()>::default();
    assert!(RegionIndex::new(&empty, &[], &Params::default()).is_err());
    let mut ragged = hs.clone();
    ragged[5].mean.push(0.0);
    assert!(RegionIndex::new(&h, &ragged, &Params::default()).is_err());
    let mut negative = hs.clone();
    negative[1].kappa = -1.0;
    assert!(RegionIndex::new(&h, &negative, &Params::default()).is_err());
    let bad = Params {
        max_region_fraction: 0.0,
        ..Params::default()
    };
    assert!(RegionIndex::new(&h, &hs, &bad).is_err());
    // every setting is checked when the index is built, naming it
    Params::default().validate().unwrap();
    let d = Params::default();
    for (bad, name) in [
        (bad, "max_region_fraction"),
        (
            Params {
                propagation: regions::PropagationParams {
                    tol: f64::NAN,
                    ..d.propagation
                },
                ..d
            },
            "tol",
        ),
        (
            Params {
                propagation: regions::PropagationParams {
                    lambda: Some(-1.0),
                    ..d.propagation
                },
                ..d
            },
            "lambda",
        ),
        (
            Params {
                gmm: regions::GmmParams {
                    reg_covar: 0.0,
                    ..d.gmm
                },
                ..d
            },
            "reg_covar",
        ),
    ] {
        for e in [
            bad.validate().unwrap_err(),
            RegionIndex::new(&h, &hs, &bad).unwrap_err(),
        ] {
            assert!(
                matches!(e, regions::RegionsError::InvalidParameter { name: n, .. } if n == name),
                "{name}: {e}"
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    /// Regions are disjoint, connected, in-region, at least min_size, and (with min_size 1) cover
    /// exactly the in-region places.
    #[test]
    fn components_partition_the_in_region_set(
        n in 2usize..40,
        edges in prop::collection::vec((0u32..40, 0u32..40), 0..80),
        feats in prop::collection::vec((0.0f32..1.0, 0.0f32..1.0, 0.5f64..20.0), 40),
    ) {
        let mut g = UnGraph::<(), ()>::default();
        for _ in 0..n { g.add_node(()); }
        for (a, b) in edges { if (a as usize) < n && (b as usize) < n { g.add_edge(a.into(), b.into(), ()); } }
        let stats: Vec<PlaceStat> = feats[..n].iter().map(|&(a, b, k)| {
            let norm = (a * a + b * b).sqrt().max(1e-3);
            PlaceStat::new(vec![a / norm, b / norm], k, [0.0; 3])
        }).collect();
        let p = Params { min_size: 1, ..Params::default() };
        let out = query_detailed(&g, &stats, &[1.0, 0.2], &p).unwrap();
        let mut seen = vec![false; n];
        for r in &out.regions {
            for v in &r.places {
                prop_assert!(!seen[v.index()]);
                seen[v.index()] = true;
                prop_assert!(out.split.in_region(out.values[v.index()]));
            }
            // connected: BFS within the region reaches all its places
            let set: std::collections::HashSet<_> = r.places.iter().copied().collect();
            let mut stack = vec![r.places[0]];
            let mut reach = std::collections::HashSet::from([r.places[0]]);
            while let Some(v) = stack.pop() {
                for w in g.neighbors(v) { if set.contains(&w) && reach.insert(w) { stack.push(w); } }
            }
            prop_assert_eq!(reach.len(), r.places.len());
        }
        for i in 0..n {
            prop_assert_eq!(seen[i], out.split.in_region(out.values[i]));
        }
    }
}
