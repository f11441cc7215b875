//! Within-submap refinement of the GFM oracle's keyframe poses ([`refine_keyframe_poses`]): the
//! oracle's poses carry a planted random-walk drift (`GfmParams::drift_*`, default 3 mm and
//! 1 mrad per frame), its depth only 1 % noise; aligning each keyframe's depth to its
//! predecessor's must recover most of the drift. Errors are measured on the relative poses
//! `P_0⁻¹ P_j` (rigid, in submap units) against the ground truth scaled by the submap's scale.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

use foundit::commands::SimWorld;
use foundit::pipeline::{KeyframeInput, refine_keyframe_poses};
use foundit::sim_source::{PoseBook, SimModels, sim_source_frame};
use foundit::source::Models;
use foundit::{Config, pipeline};
use nalgebra::{Isometry3, Matrix4};
use sim::{EncoderOracle, GfmOracle, GfmParams, HashingEmbedder};

/// Translation (m, after undoing the scale) and rotation (rad) errors of `P_0⁻¹ P_j`, per j.
fn errors(kfs: &[KeyframeInput], truth: &[Isometry3<f64>], scale: f64) -> (Vec<f64>, Vec<f64>) {
    let p0inv = kfs[0].submap_from_camera.try_inverse().unwrap();
    let t0inv = truth[0].inverse();
    let (mut et, mut er) = (Vec::new(), Vec::new());
    for (kf, t) in kfs.iter().zip(truth).skip(1) {
        let m: Matrix4<f64> = p0inv * kf.submap_from_camera;
        let m = m / m[(3, 3)];
        let rel = t0inv * t;
        let tt = rel.translation.vector * scale;
        let te = nalgebra::Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]) - tt;
        et.push(te.norm() / scale);
        let r = m.fixed_view::<3, 3>(0, 0).into_owned();
        let d = rel.rotation.to_rotation_matrix().matrix().transpose() * r;
        er.push(((d.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos());
    }
    (et, er)
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

#[test]
fn refinement_recovers_most_of_the_planted_drift() {
    let sw = SimWorld::new(0).unwrap();
    let labels = HashingEmbedder::new(HashingEmbedder::DEFAULT_DIM).unwrap();
    let gfm = GfmOracle::new(GfmParams::default()).unwrap();
    let encoder = EncoderOracle::new(labels, foundit::demo::demo_encoder_params(0));
    let models = SimModels {
        world: &sw.world,
        intrinsics: sw.intrinsics,
        gfm: Some(&gfm),
        encoder: &encoder,
        pose_book: PoseBook::default(),
        pose_book_file: None,
    };
    let config = Config::default();
    let (mut before_t, mut before_r, mut after_t, mut after_r) = (vec![], vec![], vec![], vec![]);
    // three submaps of 17 keyframes (every second frame, as the demo's keyframes fall)
    for (sub, start) in [(3usize, 300usize), (7, 900), (11, 1500)] {
        let idx: Vec<usize> = (0..17).map(|i| start + 2 * i).collect();
        let frames: Vec<_> = idx
            .iter()
            .map(|&i| {
                let p = sw.poses[i].world_from_camera;
                let f = sim::render(&sw.world, &sw.intrinsics, &p);
                sim_source_frame(i, f, p, &sw.intrinsics).unwrap()
            })
            .collect();
        let geometry = models.geometry(&frames, sub).unwrap();
        // the submap's scale, from the depth ratio to the rendered truth
        let mut ratios: Vec<f64> = frames[0]
            .depth
            .as_ref()
            .unwrap()
            .iter()
            .zip(&geometry[0].depth)
            .filter(|(t, g)| t.is_finite() && **t > 0.0 && g.is_finite())
            .map(|(t, g)| f64::from(*g) / f64::from(*t))
            .collect();
        ratios.sort_by(f64::total_cmp);
        let scale = ratios[ratios.len() / 2];
        let mut kfs: Vec<KeyframeInput> = frames
            .iter()
            .zip(geometry)
            .map(|(f, g)| KeyframeInput {
                frame_index: f.index,
                rgb: f.rgb.clone(),
                depth: g.depth,
                confidence: g.confidence,
                ground: g.ground,
                intrinsics: g.intrinsics,
                submap_from_camera: g.submap_from_camera,
                embedding: Vec::new(),
                gt_world_from_camera: f.world_from_camera,
            })
            .collect();
        let truth: Vec<Isometry3<f64>> = frames
            .iter()
            .map(|f| f.world_from_camera.unwrap())
            .collect();
        let (bt, br) = errors(&kfs, &truth, scale);
        let mut conf: Vec<f32> = kfs.iter().flat_map(|k| k.confidence.clone()).collect();
        let thr = pipeline::percentile_in_place(&mut conf, 25.0).unwrap();
        let t = std::time::Instant::now();
        let report = refine_keyframe_poses(&mut kfs, thr, &config.mapping);
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let (at, ar) = errors(&kfs, &truth, scale);
        eprintln!(
            "submap {sub}: {report:?} in {ms:.1} ms; last frame before {:.2} mm {:.2} mrad, after {:.2} mm {:.2} mrad",
            bt[15] * 1e3,
            br[15] * 1e3,
            at[15] * 1e3,
            ar[15] * 1e3
        );
        assert!(report.rigid);
        assert_eq!(report.pairs, 16);
        assert!(report.aligned >= 14, "{report:?}");
        before_t.extend(bt);
        before_r.extend(br);
        after_t.extend(at);
        after_r.extend(ar);
    }
    let (bt, br, at, ar) = (rms(&before_t), rms(&before_r), rms(&after_t), rms(&after_r));
    eprintln!(
        "relative-pose RMS error: GFM {:.2} mm {:.2} mrad, refined {:.2} mm {:.2} mrad",
        bt * 1e3,
        br * 1e3,
        at * 1e3,
        ar * 1e3
    );
    // The planted drift is ~1-3 cm and 8-11 mrad at a submap's last keyframe (RMS over all
    // keyframes 14.4 mm, 7.1 mrad); measured after refinement: 5.6 mm, 3.8 mrad. The depth noise
    // (1 %) leaves one rotation-translation direction of each pair weakly observed, where the
    // prior on the GFM's relative pose keeps it; required: at least half the translation error
    // and 35 % of the rotation error removed.
    assert!(at < 0.5 * bt, "translation {at} vs {bt}");
    assert!(ar < 0.65 * br, "rotation {ar} vs {br}");
}
