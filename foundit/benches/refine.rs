//! Within-submap keyframe refinement (`foundit::pipeline::refine_keyframe_poses`), part of the
//! geometric-mapping time per submap (issue 10's target: < 30 ms per submap of 16 keyframes at
//! 518 x 294, excluding model inference). Three submaps of the sim apartment (seed 0) through the
//! GFM oracle, as in `tests/integration/refine.rs`: the consecutive alignments chained
//! (`refine_skips = []`), the pose graph with skip edges on depth alone
//! (`refine_photometric_weight = 0`), and the default (pose graph, depth and intensity).
//!
//! `cargo bench -p foundit --bench refine -- --warm-up-time 1 --measurement-time 3`
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use foundit::Config;
use foundit::commands::SimWorld;
use foundit::pipeline::{KeyframeInput, percentile_in_place, refine_keyframe_poses};
use foundit::sim_source::oracle_submap;
use sim::{GfmOracle, GfmParams};

/// Keyframes of submaps 3, 7 and 11 (17 keyframes, every second frame) and their confidence
/// thresholds (the pipeline's 25th percentile).
fn submaps() -> Vec<(Vec<KeyframeInput>, f32)> {
    let sw = SimWorld::new(0).unwrap();
    let gfm = GfmOracle::new(GfmParams::default()).unwrap();
    [(3usize, 300usize), (7, 900), (11, 1500)]
        .into_iter()
        .map(|(sub, start)| {
            let idx: Vec<usize> = (0..17).map(|i| start + 2 * i).collect();
            let (_, kfs) =
                oracle_submap(&sw.world, &sw.poses, &sw.intrinsics, &gfm, &idx, sub).unwrap();
            let mut conf: Vec<f32> = kfs.iter().flat_map(|k| k.confidence.clone()).collect();
            let thr = percentile_in_place(&mut conf, 25.0).unwrap();
            (kfs, thr)
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let subs = submaps();
    let graph = Config::default().mapping;
    let mut chained = graph.clone();
    chained.refine_skips.clear();
    let mut depth_only = graph.clone();
    depth_only.refine_photometric_weight = 0.0;
    let mut group = c.benchmark_group("refine");
    for (name, cfg) in [
        ("chained", &chained),
        ("pose_graph_depth_only", &depth_only),
        ("pose_graph", &graph),
    ] {
        group.bench_function(format!("three_submaps_of_17_{name}"), |b| {
            b.iter_batched(
                || subs.clone(),
                |mut s| {
                    for (kfs, thr) in &mut s {
                        black_box(refine_keyframe_poses(kfs, *thr, cfg));
                    }
                    s
                },
                criterion::BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
