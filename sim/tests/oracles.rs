//! Oracle behaviours: hashing embedder similarity, encoder room retrieval, segmenter masks and the
//! "not present" answer, GFM distortion, noise statistics, confidence and ground-truth chaining.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::OnceLock;

use nalgebra::{Isometry3, Vector4};
use sim::oracle::cosine;
use sim::{
    EncoderOracle, EncoderOracleParams, Frame, GfmOracle, GfmParams, HashingEmbedder, Intrinsics,
    LabelEmbedder, RoomLabel, SegmenterOracle, SegmenterParams, TrajectoryParams, TrajectoryPose,
    World, WorldParams, render,
};

fn fixture() -> &'static (World, Vec<TrajectoryPose>) {
    static F: OnceLock<(World, Vec<TrajectoryPose>)> = OnceLock::new();
    F.get_or_init(|| {
        let w = World::generate(&WorldParams::default()).unwrap();
        let t = w.trajectory(&TrajectoryParams::default()).unwrap();
        (w, t)
    })
}

#[test]
fn hashing_embedder_is_unit_deterministic_and_word_aware() {
    let e = HashingEmbedder::default();
    let k = e.embed("kitchen");
    assert_eq!(k.len(), e.dim());
    assert!((cosine(&k, &k) - 1.0).abs() < 1e-5);
    assert_eq!(k, HashingEmbedder::default().embed("kitchen"));
    assert!(cosine(&k, &e.embed("Kitchen!")) > 0.999);
    assert!(cosine(&k, &e.embed("bedroom")).abs() < 0.3);
    assert!(cosine(&e.embed("keyboard"), &e.embed("keyboards")) > 0.5);
    assert!(cosine(&e.embed("a photo of a knob"), &e.embed("knob")) > 0.99);
    let empty = e.embed("");
    assert!((cosine(&empty, &empty) - 1.0).abs() < 1e-5);
    assert!(HashingEmbedder::new(4).is_err());
    // No two distinct class labels of the default world reach the segmenter's threshold, so a
    // class name only ever selects its own class.
    let (w, _) = fixture();
    let thr = SegmenterParams::default().threshold;
    for a in w.classes() {
        for b in w.classes() {
            if a != b {
                let c = cosine(&e.embed(a), &e.embed(b));
                assert!(c < thr, "{a} vs {b}: {c}");
            }
        }
    }
}

#[test]
fn segmenter_finds_visible_instances_and_answers_not_present() {
    let (w, t) = fixture();
    let k = Intrinsics::default().scaled(0.5);
    let seg = SegmenterOracle::new(HashingEmbedder::default(), SegmenterParams::default());
    let mut found_keyboard = false;
    let mut found_heart = false;
    for p in t.iter().step_by(25) {
        let f = render(w, &k, &p.world_from_camera);
        assert!(seg.segment(w, &f, "giraffe").is_empty());
        assert!(seg.segment(w, &f, "helicopter").is_empty());
        for s in seg.segment(w, &f, "keyboard") {
            found_keyboard = true;
            assert_eq!(s.label, "keyboard");
            // The mask is exactly the instance's pixels.
            for (i, &m) in s.mask.iter().enumerate() {
                assert_eq!(m, f.instance[i] == s.instance.0);
            }
            assert!(s.score > 0.5 && s.score <= 1.0);
        }
        for s in seg.segment(w, &f, "heart") {
            found_heart = true;
            // The heart's mask is the union of its washers' pixels.
            let heart = w.object(s.instance).unwrap();
            for (i, &m) in s.mask.iter().enumerate() {
                let id = f.instance[i];
                let is_part =
                    id != 0 && w.object(sim::InstanceId(id)).unwrap().part_of == Some(heart.id);
                assert_eq!(m, is_part);
            }
        }
    }
    assert!(found_keyboard && found_heart);
}

#[test]
fn encoder_image_embedding_is_nearest_to_the_room_label() {
    let (w, t) = fixture();
    let k = Intrinsics::default().scaled(0.25);
    // the camera's room is the truth of this check
    let enc = EncoderOracle::new(
        HashingEmbedder::default(),
        EncoderOracleParams {
            room_label: RoomLabel::Camera,
            ..EncoderOracleParams::default()
        },
    );
    let names: Vec<String> = {
        let mut v: Vec<String> = w.rooms().iter().map(|r| r.name.clone()).collect();
        v.dedup();
        v
    };
    let labels: Vec<Vec<f32>> = names.iter().map(|n| enc.text_embedding(n)).collect();
    let (mut right, mut total) = (0, 0);
    for (i, p) in t.iter().enumerate().step_by(40) {
        let Some(room) = p.room else { continue };
        let f = render(w, &k, &p.world_from_camera);
        let e = enc.image_embedding(w, &f, &p.world_from_camera, i as u64);
        assert!((cosine(&e, &e) - 1.0).abs() < 1e-4);
        let best = labels
            .iter()
            .enumerate()
            .max_by(|a, b| cosine(&e, a.1).total_cmp(&cosine(&e, b.1)))
            .unwrap()
            .0;
        total += 1;
        if names[best] == w.room(room).unwrap().name {
            right += 1;
        }
        // Same frame, same index: same embedding (deterministic noise).
        assert_eq!(
            e,
            enc.image_embedding(w, &f, &p.world_from_camera, i as u64)
        );
    }
    assert!(total >= 20);
    assert!(
        right * 100 >= total * 95,
        "{right} of {total} nearest to their room"
    );
}

#[test]
/// `RoomLabel::Visible`: a view whose floor lies mostly in another room than the camera's reads
/// as that room; with `RoomLabel::Camera` it reads as the camera's room. Checked on every such
/// trajectory view (visible floor >= 80 % in one other room, no object pixel, so only the room
/// term and the noise make the embedding).
fn visible_room_label_follows_the_floor_in_view() {
    let (w, t) = fixture();
    let k = Intrinsics::default().scaled(0.25);
    let params = |room_label| EncoderOracleParams {
        noise: 0.0,
        room_label,
        ..EncoderOracleParams::default()
    };
    let camera = EncoderOracle::new(HashingEmbedder::default(), params(RoomLabel::Camera));
    let visible = EncoderOracle::new(HashingEmbedder::default(), params(RoomLabel::Visible));
    let mut checked = 0;
    for (i, p) in t.iter().enumerate().step_by(3) {
        let Some(here) = p.room else { continue };
        let f = render(w, &k, &p.world_from_camera);
        let mut floor = std::collections::BTreeMap::<u16, usize>::new();
        for &r in f.room.iter().filter(|&&r| r != 0) {
            *floor.entry(r).or_default() += 1;
        }
        let n: usize = floor.values().sum();
        let Some((&other, &c)) = floor.iter().max_by_key(|e| *e.1) else {
            continue;
        };
        let (here_name, other_name) = (
            &w.room(here).unwrap().name,
            &w.room(sim::RoomId(other)).unwrap().name,
        );
        if other == here.0
            || here_name == other_name
            || c * 10 < n * 8
            || f.instance.iter().any(|&x| x != 0)
        {
            continue;
        }
        let (eh, eo) = (
            camera.text_embedding(here_name),
            camera.text_embedding(other_name),
        );
        let ec = camera.image_embedding(w, &f, &p.world_from_camera, i as u64);
        let ev = visible.image_embedding(w, &f, &p.world_from_camera, i as u64);
        assert!(cosine(&ec, &eh) > 0.99, "camera label, view {i}");
        assert!(
            cosine(&ev, &eo) > cosine(&ev, &eh) + 0.3,
            "visible label, view {i}"
        );
        checked += 1;
    }
    assert!(checked >= 3, "{checked} views looking into another room");
}

fn submap_frames(
    n: usize,
    start: usize,
    stride: usize,
) -> (Vec<Frame>, Vec<Isometry3<f64>>, Intrinsics) {
    let (w, t) = fixture();
    let k = Intrinsics::default().scaled(0.25);
    let poses: Vec<_> = (0..n)
        .map(|i| t[start + i * stride].world_from_camera)
        .collect();
    let frames = poses.iter().map(|p| render(w, &k, p)).collect();
    (frames, poses, k)
}

#[test]
fn gfm_distortion_is_sl4_and_ground_truth_maps_points_back() {
    let (frames, poses, k) = submap_frames(6, 300, 7);
    let clean = GfmOracle::new(GfmParams {
        depth_noise: 0.0,
        drift_translation: 0.0,
        drift_rotation: 0.0,
        distortion_affine: 0.03,
        distortion_projective: 0.01,
        ..GfmParams::default()
    })
    .unwrap();
    let s = clean.submap(&frames, &poses, &k, 3).unwrap();
    assert!((s.distortion.determinant() - 1.0).abs() < 1e-9);
    assert!((s.world_from_submap.determinant().abs() - 1.0).abs() < 1e-9);
    assert!(
        (s.distortion - nalgebra::Matrix4::identity()).norm() > 1e-3,
        "not distorted"
    );
    assert!(
        (s.distortion - nalgebra::Matrix4::identity()).norm() < 0.5,
        "not near identity"
    );
    let mut n = 0;
    for (i, f) in frames.iter().enumerate() {
        for v in (0..k.height).step_by(5) {
            for u in (0..k.width).step_by(5) {
                let d = f.depth[f.index(u, v)];
                if !d.is_finite() {
                    continue;
                }
                let truth = poses[i] * k.backproject(u as f64, v as f64, d as f64);
                let x = s.point(i, u, v).unwrap();
                let h = s.world_from_submap * Vector4::new(x.x, x.y, x.z, 1.0);
                let back = nalgebra::Point3::new(h.x / h.w, h.y / h.w, h.z / h.w);
                // f32 depth storage: relative 1e-5.
                assert!(
                    (back - truth).norm() < 1e-4 * (1.0 + d as f64),
                    "{back} vs {truth}"
                );
                n += 1;
            }
        }
    }
    assert!(n > 500);
    // Different submaps get different distortions and scales.
    let s2 = clean.submap(&frames, &poses, &k, 4).unwrap();
    assert!((s.distortion - s2.distortion).norm() > 1e-6);
}

#[test]
fn gfm_noise_statistics_follow_the_parameters() {
    let (frames, poses, k) = submap_frames(8, 1000, 5);
    let sigma = 0.02;
    let o = GfmOracle::new(GfmParams {
        depth_noise: sigma,
        drift_translation: 0.01,
        drift_rotation: 0.002,
        ..GfmParams::default()
    })
    .unwrap();
    let s = o.submap(&frames, &poses, &k, 11).unwrap();
    // Relative depth error: mean ~0, std ~sigma (within 10%).
    let mut errs = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        for (j, &d) in f.depth.iter().enumerate() {
            if d.is_finite() {
                errs.push(s.depth[i][j] as f64 / (s.scale * d as f64) - 1.0);
            }
        }
    }
    let n = errs.len() as f64;
    let mean = errs.iter().sum::<f64>() / n;
    let std = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(mean.abs() < 0.1 * sigma, "mean {mean}");
    assert!((std - sigma).abs() < 0.1 * sigma, "std {std} vs {sigma}");
    // The first pose is the submap origin; drift grows with the frame index.
    assert!(s.submap_from_camera[0].translation.vector.norm() < 1e-12);
    let drift: Vec<f64> = (0..frames.len())
        .map(|i| {
            let truth = poses[0].inverse() * poses[i];
            (s.submap_from_camera[i].translation.vector / s.scale - truth.translation.vector).norm()
        })
        .collect();
    assert!(drift[frames.len() - 1] > 0.0);
    assert!(drift[frames.len() - 1] < 10.0 * 0.01 * (frames.len() as f64).sqrt() + 0.05);
    // Confidence: low at depth edges, zero at the sky, in [0, 1].
    let (mut edge, mut ne, mut flat, mut nf) = (0.0, 0, 0.0, 0);
    for (i, f) in frames.iter().enumerate() {
        let w = k.width as usize;
        for j in 0..f.len() {
            let c = s.confidence[i][j] as f64;
            assert!((0.0..=1.0).contains(&c));
            let d = f.depth[j];
            if !d.is_finite() {
                assert_eq!(c, 0.0);
                continue;
            }
            let (u, v) = (j % w, j / w);
            if u == 0 || v == 0 || u + 1 == w || v + 1 == k.height as usize {
                continue;
            }
            let jump = [j - 1, j + 1, j - w, j + w]
                .iter()
                .map(|&q| ((f.depth[q] - d) / d).abs())
                .fold(0f32, f32::max);
            if jump > 0.2 {
                edge += c;
                ne += 1;
            } else if jump < 0.01 {
                flat += c;
                nf += 1;
            }
        }
    }
    assert!(ne > 50 && nf > 1000);
    assert!(
        edge / (ne as f64) < 0.05 * flat / (nf as f64),
        "edges not low confidence"
    );
    // Bad input gives typed errors.
    assert!(o.submap(&frames[..2], &poses[..3], &k, 0).is_err());
    assert!(o.submap(&[], &[], &k, 0).is_err());
    assert!(
        o.submap(&frames[..1], &poses[..1], &Intrinsics::default(), 0)
            .is_err()
    );
    assert!(
        GfmOracle::new(GfmParams {
            depth_noise: -1.0,
            ..GfmParams::default()
        })
        .is_err()
    );
}
