//! Sim-world checks (issue 6): a places graph built by the `places` crate from rendered ground of a
//! `sim` apartment, per-place vMFs of the sim's encoder-oracle keyframe embeddings, then region
//! queries for every room type and the outdoor area, and the closed-set partition scored against
//! the sim's ground-truth rooms with the HOV-SG metrics.
#![allow(
    clippy::expect_used,
    clippy::unwrap_used,
    clippy::type_complexity,
    clippy::needless_range_loop
)]

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::Point3;
use regions::metrics::{region_precision_recall, tiles_to_points};
use regions::{Params, PartitionParams, closed_set_partition};
use sim::{EncoderOracle, EncoderOracleParams, HashingEmbedder, World};

mod simmap;
use simmap::SimMap;

/// The default world (seed 0) with the sim's hashing label embedder.
fn build() -> SimMap<HashingEmbedder> {
    simmap::build(
        0,
        EncoderOracle::new(HashingEmbedder::default(), EncoderOracleParams::default()),
    )
}

fn gt_room(world: &World, p: &Point3<f64>) -> Option<u16> {
    world.room_at(p.x, p.y).map(|r| r.0)
}

/// Always checked: the places graph is built, the outdoor query returns the outdoor area (every
/// region >= 90% outdoor places), the closed-set partition has precision > 0.5; room-type results
/// and partition precision/recall are printed.
#[test]
fn sim_world_outdoor_query_and_partition() {
    run(false);
}

/// The strict room-type check of issue 6 (every room type returns its room(s) as the dominant room
/// of a region, the two bedrooms as two regions). It failed with the paper's literal split of
/// `P(kappa <mu, q>)`; it passes with the confidence-weighted scores and the nested split
/// (`regions::Scoring`, `Params::max_region_fraction`). Regions dominated by another room are
/// printed, not asserted: with the HashingEmbedder, bathroom places score 0.22 (median cosine) for
/// "bathroom" against 0.25-0.28 for living-room and bedroom places (the bathroom is mostly seen
/// from the hallway and the hashed labels of its objects share nothing with "bathroom"), so
/// extra regions come back for that query whatever the split.
#[test]
fn sim_world_room_type_queries() {
    run(true);
}

fn run(strict: bool) {
    let m = build();
    let g = m.layer.graph();
    eprintln!(
        "sim world: {} places, {} edges",
        g.node_count(),
        g.edge_count()
    );
    assert!(g.node_count() > 100);
    // Room names -> GT room ids (two bedrooms share the name).
    let mut by_name: BTreeMap<String, BTreeSet<u16>> = BTreeMap::new();
    for r in m.world.rooms() {
        by_name.entry(r.name.clone()).or_default().insert(r.id.0);
    }
    // Only rooms that hold enough places can be found.
    let mut places_in: BTreeMap<u16, usize> = BTreeMap::new();
    for p in g.node_weights() {
        if let Some(r) = gt_room(&m.world, &p.centre) {
            *places_in.entry(r).or_default() += 1;
        }
    }
    let mut failures = Vec::new();
    let mut room_failures = Vec::new();
    for (name, rooms) in &by_name {
        let q = m.oracle.text_embedding(name);
        let out = regions::query_detailed(g, &m.stats, &q, &Params::default()).unwrap();
        if std::env::var_os("REGIONS_SIM_DEBUG").is_some() {
            // diagnostics: how well raw and propagated scores separate the rooms of this name
            let t = out.split.threshold;
            let (mut tp, mut fp, mut fnn, mut rtp, mut rfp) = (0, 0, 0, 0, 0);
            let raw = regions::gmm_split(
                &g.node_indices()
                    .map(|n| out.scores[n.index()])
                    .collect::<Vec<_>>(),
            )
            .unwrap();
            for n in g.node_indices() {
                let inside = gt_room(&m.world, &g[n].centre).is_some_and(|r| rooms.contains(&r));
                let x = out.propagated.values[n.index()];
                match (x >= t, inside) {
                    (true, true) => tp += 1,
                    (true, false) => fp += 1,
                    (false, true) => fnn += 1,
                    _ => {}
                }
                match (raw.in_region(out.scores[n.index()]), inside) {
                    (true, true) => rtp += 1,
                    (true, false) => rfp += 1,
                    _ => {}
                }
            }
            let ks: Vec<f64> = g.node_indices().map(|n| m.stats[n.index()].kappa).collect();
            eprintln!(
                "  {name}: propagated tp {tp} fp {fp} fn {fnn}; raw tp {rtp} fp {rfp}; lambda {:.1} kappa range {:.1}..{:.1}; split {:?}",
                out.propagated.lambda,
                ks.iter().copied().fold(f64::INFINITY, f64::min),
                ks.iter().copied().fold(0.0, f64::max),
                out.split.mixture
            );
        }
        let regions = out.regions;
        let mut found = BTreeSet::new();
        let mut purity = Vec::new();
        for r in &regions {
            let mut counts: BTreeMap<Option<u16>, usize> = BTreeMap::new();
            for n in &r.places {
                *counts.entry(gt_room(&m.world, &g[*n].centre)).or_default() += 1;
            }
            let (room, cnt) = counts
                .iter()
                .max_by_key(|e| *e.1)
                .map(|(r, c)| (*r, *c))
                .unwrap();
            purity.push(cnt as f64 / r.places.len() as f64);
            if let Some(room) = room {
                found.insert(room);
            }
        }
        let expected: BTreeSet<u16> = rooms
            .iter()
            .copied()
            .filter(|r| places_in.get(r).copied().unwrap_or(0) >= 3)
            .collect();
        eprintln!(
            "query {name:>12}: {} regions, dominant GT rooms {found:?} (expected {expected:?}), purity {purity:.2?}",
            regions.len()
        );
        // Room types (strict only): every GT room of the name is the dominant room of a returned
        // region (the two bedrooms of two distinct regions). Always: the outdoor area comes back
        // pure. Reported only: the purity of indoor regions (the encoder oracle labels a view by
        // the room the camera stands in, so floor seen through a doorway carries that label).
        if !found.is_superset(&expected) {
            room_failures.push(format!("{name}: found {found:?}, expected {expected:?}"));
        }
        let outdoor = m.world.rooms().iter().any(|r| r.outdoor && &r.name == name);
        if outdoor && (regions.is_empty() || purity.iter().any(|&p| p < 0.9)) {
            failures.push(format!("{name} (outdoor): purity {purity:?}"));
        }
        if name == "bedroom" && regions.len() < 2 {
            room_failures.push(format!("bedroom: {} regions", regions.len()));
        }
    }
    // Closed-set partition over the world's vocabulary, vs the GT rooms (HOV-SG metrics).
    let names: Vec<String> = by_name.keys().cloned().collect();
    let cats: Vec<Vec<f32>> = names.iter().map(|n| m.oracle.text_embedding(n)).collect();
    let part = closed_set_partition(g, &m.stats, &cats, &PartitionParams::default()).unwrap();
    let tile = m.layer.params().tile_size;
    let pred: Vec<Vec<[f64; 3]>> = part
        .rooms
        .iter()
        .map(|r| {
            tiles_to_points(
                &r.places
                    .iter()
                    .map(|&i| m.stats[i].position)
                    .collect::<Vec<_>>(),
                tile,
            )
        })
        .collect();
    let gt: Vec<Vec<[f64; 3]>> = sim::export::room_points(&m.world, regions::metrics::VOXEL_SIZE)
        .into_iter()
        .map(|r| r.points)
        .collect();
    let scores = region_precision_recall(&pred, &gt).unwrap();
    let correct = g
        .node_indices()
        .filter(|n| {
            let want = m
                .world
                .room_at(g[*n].centre.x, g[*n].centre.y)
                .and_then(|r| m.world.room(r))
                .map(|r| r.name.clone());
            want.as_deref() == Some(names[part.labels[n.index()]].as_str())
        })
        .count();
    eprintln!(
        "closed-set partition: {} rooms ({} GT), precision {:.4}, recall {:.4}, place label accuracy {:.4}",
        part.rooms.len(),
        gt.len(),
        scores.precision,
        scores.recall,
        correct as f64 / g.node_count() as f64
    );
    eprintln!("room-type checks failing: {room_failures:?}");
    assert!(failures.is_empty(), "outdoor query: {failures:?}");
    if strict {
        assert!(
            room_failures.is_empty(),
            "queries that missed their rooms: {room_failures:?}"
        );
    }
    assert!(
        scores.precision > 0.5,
        "closed-set precision {}",
        scores.precision
    );
}
