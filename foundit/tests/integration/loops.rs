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
) -> (Mapper, f64, tempfile::TempDir) {
    let mut config = Config::default();
    config.graph.loops_per_submap = loops;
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
    let (open, ate_open, _d1) = run(&there_and_back, &sw, 0);
    assert!(open.loop_closures().is_empty());
    let (closed, ate_closed, _d2) = run(&there_and_back, &sw, 2);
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
}
