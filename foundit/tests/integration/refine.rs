//! Within-submap refinement of the GFM oracle's keyframe poses ([`refine_keyframe_poses`]): the
//! oracle's poses carry a planted random-walk drift (`GfmParams::drift_*`, default 3 mm and
//! 1 mrad per frame), its depth only 1 % noise; aligning each keyframe's depth to its
//! predecessor's must recover most of the drift, and the default pose graph over skip pairs too
//! (keyframe `j` to `j + k`) more of it, and the photometric term (the keyframes' images) more
//! than depth alone. Errors are measured on the relative poses
//! `P_0⁻¹ P_j` (rigid, in submap units) against the ground truth scaled by the submap's scale.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

use foundit::commands::SimWorld;
use foundit::pipeline::{KeyframeInput, refine_keyframe_poses};
use foundit::sim_source::oracle_submap;
use foundit::{Config, pipeline};
use nalgebra::{Isometry3, Matrix4};
use sim::{GfmOracle, GfmParams};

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
    let gfm = GfmOracle::new(GfmParams::default()).unwrap();
    let config = Config::default();
    let mut chained = config.mapping.clone();
    chained.refine_skips.clear();
    let mut depth_only = config.mapping.clone();
    depth_only.refine_photometric_weight = 0.0;
    let (mut before_t, mut before_r, mut after_t, mut after_r) = (vec![], vec![], vec![], vec![]);
    let (mut chain_t, mut chain_r) = (vec![], vec![]);
    let (mut depth_t, mut depth_r) = (vec![], vec![]);
    // three submaps of 17 keyframes (every second frame, as the demo's keyframes fall)
    for (sub, start) in [(3usize, 300usize), (7, 900), (11, 1500)] {
        let idx: Vec<usize> = (0..17).map(|i| start + 2 * i).collect();
        let (frames, mut kfs) =
            oracle_submap(&sw.world, &sw.poses, &sw.intrinsics, &gfm, &idx, sub).unwrap();
        // the submap's scale, from the depth ratio to the rendered truth
        let mut ratios: Vec<f64> = frames[0]
            .depth
            .as_ref()
            .unwrap()
            .iter()
            .zip(&kfs[0].depth)
            .filter(|(t, g)| t.is_finite() && **t > 0.0 && g.is_finite())
            .map(|(t, g)| f64::from(*g) / f64::from(*t))
            .collect();
        ratios.sort_by(f64::total_cmp);
        let scale = ratios[ratios.len() / 2];
        let truth: Vec<Isometry3<f64>> = frames
            .iter()
            .map(|f| f.world_from_camera.unwrap())
            .collect();
        let (bt, br) = errors(&kfs, &truth, scale);
        let mut conf: Vec<f32> = kfs.iter().flat_map(|k| k.confidence.clone()).collect();
        let thr = pipeline::percentile_in_place(&mut conf, 25.0).unwrap();
        let mut kfs_chained = kfs.clone();
        let chain_report = refine_keyframe_poses(&mut kfs_chained, thr, &chained);
        assert_eq!(
            (chain_report.skip_pairs, chain_report.graph_solved),
            (0, false)
        );
        let (ct, cr) = errors(&kfs_chained, &truth, scale);
        chain_t.extend(ct);
        chain_r.extend(cr);
        let mut kfs_depth = kfs.clone();
        refine_keyframe_poses(&mut kfs_depth, thr, &depth_only);
        let (dt, dr) = errors(&kfs_depth, &truth, scale);
        depth_t.extend(dt);
        depth_r.extend(dr);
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
        // skip pairs (j, j + k), k = 2, 4, 8, 16: 8 + 4 + 2 + 1
        assert_eq!(report.skip_pairs, 15);
        assert!(
            report.skip_aligned >= 12 && report.graph_solved,
            "{report:?}"
        );
        before_t.extend(bt);
        before_r.extend(br);
        after_t.extend(at);
        after_r.extend(ar);
    }
    let (bt, br, at, ar) = (rms(&before_t), rms(&before_r), rms(&after_t), rms(&after_r));
    let (ct, cr) = (rms(&chain_t), rms(&chain_r));
    let (dt, dr) = (rms(&depth_t), rms(&depth_r));
    eprintln!(
        "relative-pose RMS error: GFM {:.2} mm {:.2} mrad, chained {:.2} mm {:.2} mrad, \
         pose graph {:.2} mm {:.2} mrad, pose graph on depth alone {:.2} mm {:.2} mrad",
        bt * 1e3,
        br * 1e3,
        ct * 1e3,
        cr * 1e3,
        at * 1e3,
        ar * 1e3,
        dt * 1e3,
        dr * 1e3
    );
    // The planted drift is ~1-3 cm and 8-11 mrad at a submap's last keyframe (RMS over all
    // keyframes 14.4 mm, 7.1 mrad). Measured with the consecutive alignments chained: 2.66 mm,
    // 1.63 mrad (on depth alone 5.7 mm, 3.8 mrad); required: at least half the translation error
    // and 35 % of the rotation error removed.
    assert!(ct < 0.5 * bt, "chained translation {ct} vs {bt}");
    assert!(cr < 0.65 * br, "chained rotation {cr} vs {br}");
    // With the skip edges' pose graph (the default), measured 1.69 mm, 0.73 mrad: each keyframe
    // is at most 4 alignments from the first instead of up to 16, so the pairs' errors add up
    // less. Required: a fifth of the chained rotation error removed, translation no worse.
    assert!(ar < 0.8 * cr, "pose-graph rotation {ar} vs chained {cr}");
    assert!(at <= ct, "pose-graph translation {at} vs chained {ct}");
    assert!(at < 0.5 * bt && ar < 0.5 * br, "{at} {ar} vs {bt} {br}");
    // On depth alone (`refine_photometric_weight = 0`) the same pose graph gives 5.08 mm,
    // 2.36 mrad: the depth noise (1 %) leaves one rotation-translation direction of each pair
    // weakly observed (the sim's walls slide along themselves), where the prior on the GFM's
    // relative pose keeps it; the texture fixes it. Required: the photometric term removes 40 %
    // of each error.
    assert!(at < 0.6 * dt, "translation {at} vs depth alone {dt}");
    assert!(ar < 0.6 * dr, "rotation {ar} vs depth alone {dr}");
}
