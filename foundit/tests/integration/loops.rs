//! Loop closure on the simulated apartment: the camera walks a stretch of the trajectory and comes
//! back along it, so the second half revisits the first. Retrieval by image embedding, geometric
//! verification on the GFM oracle's pair output and robust SL(4) factors must find the revisits,
//! and the optimized map must be closer to the ground truth than the open chain.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

use foundit::commands::SimWorld;
use foundit::demo::trajectory_alignment;
use foundit::{Config, Mapper};

use crate::common::map_sim;

fn run(
    poses: &[sim::TrajectoryPose],
    sw: &SimWorld,
    loops: usize,
    photometric: bool,
) -> (Mapper, f64, tempfile::TempDir) {
    let mut config = Config::default();
    config.graph.loops_per_submap = loops;
    if !photometric {
        config.mapping.refine_photometric_weight = 0.0;
    }
    let (mapper, _, dir) = map_sim(sw, poses, config);
    let (_, report) = trajectory_alignment(&mapper).unwrap();
    (mapper, report.ate_rmse_m, dir)
}

#[test]
fn revisits_are_closed_and_reduce_trajectory_error() {
    let sw = SimWorld::new(0).unwrap();
    let out = &sw.poses[..200];
    let mut there_and_back: Vec<sim::TrajectoryPose> = out.to_vec();
    there_and_back.extend(out.iter().rev().cloned());
    // On depth alone the within-submap refinement leaves drift for the closures to remove.
    let (open, ate_open, _d1) = run(&there_and_back, &sw, 0, false);
    assert!(open.loop_closures().is_empty());
    let (closed, ate_closed, _d2) = run(&there_and_back, &sw, 2, false);
    let loops = closed.loop_closures();
    eprintln!(
        "ATE open chain {ate_open:.4} m, with {} loop closures {ate_closed:.4} m",
        loops.len()
    );
    assert!(
        !loops.is_empty(),
        "no loop closed on a path that retraces itself"
    );
    for l in loops {
        assert!(l.old_submap + 1 < l.new_submap);
        assert!(l.overlap >= closed.config().graph.loop_min_inlier_ratio);
    }
    assert!(
        ate_closed < ate_open,
        "loop closures must reduce the error: {ate_closed} vs {ate_open}"
    );
    // The memory follows the optimized graph after the closures (their one re-optimization per
    // submap, `Mapper::apply_loops`, moves the memory nodes): every keyframe's world pose in the
    // store equals the one the submaps give.
    let store = closed.memory().store();
    for k in closed.keyframes() {
        let a = store.world_from_camera(k.memory_id).unwrap();
        let b = closed.world_from_camera(k);
        assert!(
            (a - b).norm() <= 1e-9 * (1.0 + b.norm()),
            "keyframe {} of submap {}: memory {a} vs graph {b}",
            k.memory_id,
            k.submap
        );
    }
    // the map (factors, loops) survives a reopen
    let again = Mapper::open(closed.root()).unwrap();
    assert_eq!(again.loop_closures().len(), loops.len());
    // With the default photometric term the open chain is already within a few millimetres
    // (measured 2.6 mm, and 2.7 mm with the closures: their pair measurements are about as
    // precise as the chain now): the closures are still found and must not cost more than 10 %.
    let (_, ate_open_ph, _d3) = run(&there_and_back, &sw, 0, true);
    let (closed_ph, ate_closed_ph, _d4) = run(&there_and_back, &sw, 2, true);
    eprintln!(
        "with the photometric term: ATE open chain {ate_open_ph:.4} m, with {} loop closures \
         {ate_closed_ph:.4} m",
        closed_ph.loop_closures().len()
    );
    assert!(!closed_ph.loop_closures().is_empty());
    assert!(ate_open_ph < ate_open, "{ate_open_ph} vs {ate_open}");
    assert!(
        ate_closed_ph < 1.1 * ate_open_ph,
        "{ate_closed_ph} vs {ate_open_ph}"
    );
}
