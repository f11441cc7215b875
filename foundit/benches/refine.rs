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
use foundit::pipeline::{
    KeyframeInput, icp_camera, percentile_in_place, refine_icp_params, refine_keyframe_poses,
};
use foundit::sim_source::oracle_submap;
use nalgebra::Isometry3;
use sim::{GfmOracle, GfmParams};
use sl4_graph::icp::{BlockCloud, IcpParams, align};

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

    // The refinement's parts on one submap (17 keyframes), one thread: the block clouds with
    // their images, and the consecutive alignments on them.
    let (kfs, thr) = &subs[0];
    let params = refine_icp_params(&graph);
    let cloud = |k: &KeyframeInput, photo: bool| {
        let c = BlockCloud::new(&k.depth, icp_camera(&k.intrinsics), &params, |j| {
            k.confidence.get(j).is_some_and(|c| c > thr)
        });
        if photo {
            c.with_rgb8(&k.rgb.data, &params)
        } else {
            c
        }
    };
    let mut parts = c.benchmark_group("refine_parts");
    parts.bench_function("block_clouds_of_17", |b| {
        b.iter(|| kfs.iter().map(|k| cloud(k, false)).collect::<Vec<_>>())
    });
    parts.bench_function("block_clouds_of_17_with_images", |b| {
        b.iter(|| kfs.iter().map(|k| cloud(k, true)).collect::<Vec<_>>())
    });
    let clouds: Vec<BlockCloud> = kfs.iter().map(|k| cloud(k, true)).collect();
    // as the pipeline does: each pair's prior translation sigma relative to its source's median
    // depth
    let sigma_t: Vec<f64> = clouds
        .iter()
        .map(|c| graph.refine_prior_translation * c.median_depth().unwrap())
        .collect();
    let rel: Vec<Isometry3<f64>> = kfs
        .windows(2)
        .map(|w| {
            let m = w[0].submap_from_camera.try_inverse().unwrap() * w[1].submap_from_camera;
            let r = nalgebra::Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
            Isometry3::from_parts(
                nalgebra::Translation3::from(m.fixed_view::<3, 1>(0, 3).into_owned()),
                nalgebra::UnitQuaternion::from_rotation_matrix(&r),
            )
        })
        .collect();
    for (name, weight) in [
        ("depth_only", 0.0),
        ("with_images", params.photometric_weight),
    ] {
        let p: Vec<IcpParams> = (0..16)
            .map(|j| IcpParams {
                photometric_weight: weight,
                prior_translation_sigma: sigma_t[j],
                ..params.clone()
            })
            .collect();
        parts.bench_function(format!("align_16_pairs_{name}"), |b| {
            b.iter(|| {
                (0..16)
                    .map(|j| align(&clouds[j], &clouds[j + 1], &rel[j], &p[j]))
                    .collect::<Vec<_>>()
            })
        });
    }
    parts.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
