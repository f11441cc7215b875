//! Keyframe selection on the simulator's rendered frames through foundit's tracker input
//! ([`foundit::source::gray`]): tracks must survive between consecutive processed frames, so
//! the disparity test decides. (With intensities in [0, 1] instead of OpenCV's [0, 255] the
//! tracker's eigenvalue threshold lost every track and every frame became a keyframe.)

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

use foundit::commands::SimWorld;
use foundit::config::KeyframeConfig;
use gfm::keyframe::{KeyframeDecision, KeyframeSelector};

#[test]
fn sim_frames_keep_their_tracks_and_the_disparity_test_decides() {
    let sw = SimWorld::new(0).unwrap();
    let defaults = KeyframeConfig::default();
    let mut selector = KeyframeSelector::new(defaults.selector_params());
    // 60 processed frames at the default stride, from the middle of the trajectory
    let decisions: Vec<KeyframeDecision> = (0..60)
        .map(|i| {
            let pose = sw.poses[300 + defaults.frame_stride * i].world_from_camera;
            let f = sim::render(&sw.world, &sw.intrinsics, &pose);
            let g = foundit::source::gray(f.width, f.height, &f.rgb);
            selector.process(&g).unwrap()
        })
        .collect();
    assert_eq!(decisions[0], KeyframeDecision::First);
    let reseeded = decisions
        .iter()
        .filter(|d| matches!(d, KeyframeDecision::Reseeded(_)))
        .count();
    let skipped = decisions.iter().filter(|d| !d.is_keyframe()).count();
    let by_disparity: Vec<f32> = decisions
        .iter()
        .filter_map(|d| match d {
            KeyframeDecision::Disparity(m) => Some(*m),
            _ => None,
        })
        .collect();
    eprintln!(
        "60 frames: {skipped} skipped, {} by disparity, {reseeded} re-seeded",
        by_disparity.len()
    );
    // measured: 17 skipped, 41 by disparity, 1 re-seeded; before the fix all 59 re-seeded
    assert!(reseeded <= 3, "{decisions:?}");
    assert!(skipped >= 10, "{decisions:?}");
    assert!(!by_disparity.is_empty() && by_disparity.iter().all(|m| *m > 50.0));
}

/// The driver: `min_disparity_px = 0` (the demo's `Config::demo`) takes every processed frame,
/// VGGT-SLAM's 50 px fewer.
#[test]
fn zero_disparity_takes_every_processed_frame() {
    let sw = SimWorld::new(0).unwrap();
    let counts: Vec<(usize, usize)> = [foundit::Config::demo(), foundit::Config::default()]
        .into_iter()
        .map(|config| {
            let (_, stats, _dir) = crate::common::map_sim(&sw, &sw.poses[300..420], config);
            (stats.frames, stats.keyframes)
        })
        .collect();
    eprintln!("frames, keyframes: {counts:?}");
    // 120 frames at stride 2: 60 processed; measured 60 and 43 keyframes (43: the first frame,
    // 41 by disparity and 1 re-seeded, as in the test above)
    assert_eq!(counts[0], (60, 60), "{counts:?}");
    assert_eq!(counts[1].0, 60, "{counts:?}");
    assert!(counts[1].1 < 55 && counts[1].1 > 20, "{counts:?}");
}
