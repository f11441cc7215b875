//! Keyframe tracker on sim sequences: the LK flow agrees with the ground-truth flow from depth and
//! poses (median error < 0.5 px) and with OpenCV's calcOpticalFlowPyrLK on the same images and corners.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::PathBuf;
use std::sync::OnceLock;

use gfm::GrayImage;
use gfm::keyframe::{
    CornerParams, KeyframeParams, KeyframeSelector, LkParams, Pyramid, SubmapBatcher,
    good_features, track,
};
use nalgebra::{Isometry3, Point3};

struct Pair {
    a: GrayImage,
    b: GrayImage,
    depth_a: Vec<f32>,
    k: sim::Intrinsics,
    pose_a: Isometry3<f64>,
    pose_b: Isometry3<f64>,
}

fn gray_u8(f: &sim::Frame) -> GrayImage {
    let data = f
        .rgb
        .chunks_exact(3)
        .map(|p| {
            (0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2]))
                .round()
                .clamp(0.0, 255.0)
        })
        .collect();
    GrayImage::new(f.width as usize, f.height as usize, data).unwrap()
}

/// Two nearby frames of the default world's trajectory (full 518 x 294 resolution).
fn pair() -> &'static Pair {
    static P: OnceLock<Pair> = OnceLock::new();
    P.get_or_init(|| {
        let world = sim::World::generate(&sim::WorldParams::default()).unwrap();
        let poses = world.trajectory(&sim::TrajectoryParams::default()).unwrap();
        let k = sim::Intrinsics::default();
        let (ia, ib) = (40, 41);
        let fa = sim::render(&world, &k, &poses[ia].world_from_camera);
        let fb = sim::render(&world, &k, &poses[ib].world_from_camera);
        Pair {
            a: gray_u8(&fa),
            b: gray_u8(&fb),
            depth_a: fa.depth.clone(),
            k,
            pose_a: poses[ia].world_from_camera,
            pose_b: poses[ib].world_from_camera,
        }
    })
}

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

#[test]
fn lk_flow_matches_ground_truth_flow() {
    let p = pair();
    let corners = good_features(&p.a, &CornerParams::default());
    assert!(corners.len() > 100, "{} corners", corners.len());
    let lk = LkParams::default();
    let tracks = track(
        &Pyramid::new(&p.a, lk.max_level),
        &Pyramid::new(&p.b, lk.max_level),
        &corners,
        None,
        &lk,
    )
    .unwrap();
    let b_from_a = p.pose_b.inverse() * p.pose_a;
    let w = p.a.width;
    let mut errs = Vec::new();
    let mut flow = Vec::new();
    for (c, t) in corners.iter().zip(&tracks) {
        let d = p.depth_a[c.1 as usize * w + c.0 as usize];
        if !t.ok || !d.is_finite() {
            continue;
        }
        let x_a: Point3<f64> =
            p.k.backproject(f64::from(c.0), f64::from(c.1), f64::from(d));
        let Some(q) = p.k.project(&(b_from_a * x_a)) else {
            continue;
        };
        errs.push(
            (((q.x - f64::from(t.x)).powi(2) + (q.y - f64::from(t.y)).powi(2)).sqrt()) as f32,
        );
        flow.push(
            (((q.x - f64::from(c.0)).powi(2) + (q.y - f64::from(c.1)).powi(2)).sqrt()) as f32,
        );
    }
    let (m, mf) = (median(errs.clone()), median(flow));
    eprintln!(
        "LK vs ground-truth flow: {} tracks, median error {m:.3} px (median flow {mf:.2} px)",
        errs.len()
    );
    assert!(errs.len() > 100);
    assert!(mf > 1.0, "the frames should move: median flow {mf}");
    assert!(m < 0.5, "median error {m}");
}

#[test]
fn lk_agrees_with_opencv() {
    let p = pair();
    let corners = good_features(&p.a, &CornerParams::default());
    let lk = LkParams::default();
    let tracks = track(
        &Pyramid::new(&p.a, lk.max_level),
        &Pyramid::new(&p.b, lk.max_level),
        &corners,
        None,
        &lk,
    )
    .unwrap();
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("gfm-opencv-lk");
    std::fs::create_dir_all(&dir).unwrap();
    let to_u8 = |g: &GrayImage| g.data.iter().map(|&v| v as u8).collect::<Vec<u8>>();
    std::fs::write(dir.join("a.u8"), to_u8(&p.a)).unwrap();
    std::fs::write(dir.join("b.u8"), to_u8(&p.b)).unwrap();
    let pts: Vec<u8> = corners
        .iter()
        .flat_map(|c| [c.0.to_le_bytes(), c.1.to_le_bytes()])
        .flatten()
        .collect();
    std::fs::write(dir.join("p.f32"), pts).unwrap();
    let script = common::root().join("gfm/tests/peers/opencv_lk.py");
    let (w, h) = (p.a.width.to_string(), p.a.height.to_string());
    let d = |n: &str| dir.join(n).to_str().unwrap().to_string();
    let out: serde_json::Value = serde_json::from_str(&common::run_python(
        &script,
        &[&d("a.u8"), &d("b.u8"), &w, &h, &d("p.f32")],
    ))
    .unwrap();
    let next = out["next"].as_array().unwrap();
    let status = out["status"].as_array().unwrap();
    let mut diffs = Vec::new();
    let mut both = 0;
    let mut agree_status = 0;
    for (i, t) in tracks.iter().enumerate() {
        let ok_cv = status[i].as_u64() == Some(1);
        if ok_cv == t.ok {
            agree_status += 1;
        }
        if ok_cv && t.ok {
            both += 1;
            let (x, y) = (
                next[i][0].as_f64().unwrap() as f32,
                next[i][1].as_f64().unwrap() as f32,
            );
            diffs.push(((x - t.x).powi(2) + (y - t.y).powi(2)).sqrt());
        }
    }
    let m = median(diffs.clone());
    let mut sorted = diffs.clone();
    sorted.sort_by(f32::total_cmp);
    let p90 = sorted[sorted.len() * 9 / 10];
    let cv_corners = out["cv_corners"].as_array().unwrap().len();
    eprintln!(
        "LK vs OpenCV calcOpticalFlowPyrLK: {both} tracks in both, status agreement {agree_status}/{}, median |diff| {m:.4} px, p90 {p90:.4} px; corners ours {} vs OpenCV {cv_corners}",
        tracks.len(),
        corners.len()
    );
    // lost/kept decisions near the thresholds may differ (OpenCV works in fixed point)
    assert!(
        agree_status as f32 >= 0.9 * tracks.len() as f32,
        "status agreement {agree_status}"
    );
    assert!(
        both as f32 >= 0.8 * tracks.len() as f32,
        "{both} tracks in both"
    );
    assert!(m < 0.05, "median diff {m}");
    assert!(p90 < 0.5, "p90 diff {p90}");
}

#[test]
fn selector_and_batcher_on_a_sim_sequence() {
    let world = sim::World::generate(&sim::WorldParams::default()).unwrap();
    let poses = world.trajectory(&sim::TrajectoryParams::default()).unwrap();
    let k = sim::Intrinsics::default().scaled(0.5);
    let mut sel = KeyframeSelector::new(KeyframeParams {
        min_disparity: 25.0,
        ..KeyframeParams::default()
    });
    let mut batcher = SubmapBatcher::new(4).unwrap();
    let mut keyframes = Vec::new();
    let mut submaps = Vec::new();
    for (i, pose) in poses.iter().take(60).enumerate() {
        let f = sim::render(&world, &k, &pose.world_from_camera);
        let decision = sel.process(&gray_u8(&f)).unwrap();
        if decision.is_keyframe() {
            keyframes.push(i);
            submaps.extend(batcher.push(i));
        }
    }
    eprintln!("keyframes of 60 frames: {keyframes:?}");
    assert_eq!(keyframes[0], 0);
    assert!(
        keyframes.len() >= 3 && keyframes.len() < 40,
        "{keyframes:?}"
    );
    if submaps.len() >= 2 {
        assert_eq!(submaps[1][0], *submaps[0].last().unwrap());
    }
}
