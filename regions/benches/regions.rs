//! Criterion benches of the regions layer (issue 6 targets), on the shared fixtures of
//! `benches/common` (the Python side, `scripts/compare_peers.py`, builds the same inputs).
#![allow(missing_docs, clippy::expect_used, clippy::unwrap_used)]

mod common;

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use regions::gmm::{GmmParams, gmm_split_with};
use regions::{Params, PropagationParams, RegionIndex, louvain, propagate, query};

fn bench_gmm(c: &mut Criterion) {
    use linfa::prelude::*;
    use linfa_clustering::GaussianMixtureModel;
    let data = common::bimodal(6000, 4000, 1);
    let params = GmmParams::default();
    let mut g = c.benchmark_group("gmm_10000");
    g.bench_function("ours", |b| {
        b.iter(|| gmm_split_with(black_box(&data), &params).unwrap())
    });
    let x = ndarray016::Array2::from_shape_vec((data.len(), 1), data.clone()).unwrap();
    let ds = DatasetBase::from(x);
    g.bench_function("linfa", |b| {
        b.iter(|| {
            GaussianMixtureModel::params(2)
                .tolerance(params.tol)
                .max_n_iterations(params.max_iter as u64)
                .reg_covariance(params.reg_covar)
                .fit(black_box(&ds))
                .unwrap()
        })
    });
    g.finish();
}

fn bench_louvain(c: &mut Criterion) {
    let (graph, _) = common::places_like_graph(100, 20, false, 1);
    c.bench_function("louvain_10000_places", |b| {
        b.iter(|| louvain(black_box(&graph), |e| *e.weight(), 1.0, 0).unwrap())
    });
}

fn bench_query(c: &mut Criterion) {
    // 100 x 100 places, rooms of 20 x 20 tiles with doors, 5 categories.
    let (graph, room_of) = common::places_like_graph(100, 20, true, 2);
    let room_category: Vec<usize> = (0..25).map(|r| (r * 3) % 5).collect();
    for dim in [512usize, 1024] {
        let stats = common::place_stats(&graph, &room_of, &room_category, dim, 1.0, 3);
        let q = common::category_direction(1, dim);
        let n_regions = query(&graph, &stats, &q, &Params::default()).unwrap().len();
        eprintln!("query_10000 d={dim}: {n_regions} regions");
        c.bench_function(&format!("query_10000_places_d{dim}"), |b| {
            b.iter(|| {
                query(
                    black_box(&graph),
                    black_box(&stats),
                    black_box(&q),
                    &Params::default(),
                )
                .unwrap()
            })
        });
        if dim == 512 {
            // The same query on a prepared index (adjacency, checks and P kappa done once).
            let index = RegionIndex::new(&graph, &stats, &Params::default()).unwrap();
            c.bench_function("query_10000_places_d512_prepared", |b| {
                b.iter(|| index.query(black_box(&q)).unwrap())
            });
            c.bench_function("region_index_10000_places_d512", |b| {
                b.iter(|| RegionIndex::new(black_box(&graph), &stats, &Params::default()).unwrap())
            });
            let kappas: Vec<f64> = stats.iter().map(|s| s.kappa).collect();
            let scores: Vec<f64> = stats
                .iter()
                .map(|s| {
                    s.kappa
                        * s.mean
                            .iter()
                            .zip(&q)
                            .map(|(a, b)| f64::from(a * b))
                            .sum::<f64>()
                })
                .collect();
            c.bench_function("propagate_10000_places", |b| {
                b.iter(|| {
                    propagate(
                        black_box(&graph),
                        &scores,
                        &kappas,
                        &PropagationParams::default(),
                    )
                    .unwrap()
                })
            });
        }
    }
}

criterion_group!(benches, bench_gmm, bench_louvain, bench_query);
criterion_main!(benches);
