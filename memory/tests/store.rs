//! Store: round trip, typed errors, and crash recovery (torn records, partial folders).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::fs;

use memory::store::{KeyframeStore, NewKeyframe};
use memory::{FloatImage, Intrinsics, MemoryError, PixelCentre, RgbImage};
use nalgebra::Matrix4;
use proptest::prelude::*;

const DIM: usize = 16;

fn intr(w: u32, h: u32) -> Intrinsics {
    Intrinsics {
        fx: 50.0,
        fy: 50.0,
        cx: 8.0,
        cy: 6.0,
        width: w,
        height: h,
        pixel_centre: PixelCentre::Integer,
    }
}

fn kf(seed: u32) -> NewKeyframe {
    let (w, h) = (16u32, 12u32);
    let n = (w * h) as usize;
    NewKeyframe {
        image: RgbImage::new(
            w,
            h,
            (0..n * 3)
                .map(|i| ((i as u32 * 7 + seed) % 251) as u8)
                .collect(),
        )
        .unwrap(),
        depth: FloatImage::new(
            w,
            h,
            (0..n)
                .map(|i| 1.0 + (i as f32) * 0.01 + seed as f32)
                .collect(),
        )
        .unwrap(),
        confidence: Some(FloatImage::new(w, h, (0..n).map(|i| (i % 10) as f32).collect()).unwrap()),
        intrinsics: intr(w, h),
        node: u64::from(seed / 2),
        node_from_camera: Matrix4::identity(),
        confidence_threshold: None,
        embedding: (0..DIM)
            .map(|i| (i as f32 + 1.0) * (seed as f32 + 1.0).sin())
            .collect(),
    }
}

#[test]
fn round_trip_and_reopen() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    for i in 0..5 {
        assert_eq!(s.insert(kf(i)).unwrap(), i);
    }
    s.set_world_from_nodes(&[(
        0,
        Matrix4::new_translation(&nalgebra::Vector3::new(1.0, 2.0, 3.0)),
    )])
    .unwrap();
    let emb = s.embeddings().to_vec();
    drop(s);
    let s = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(s.len(), 5);
    assert_eq!(s.embeddings(), &emb[..]);
    for r in 0..5 {
        let row = &emb[r * DIM..(r + 1) * DIM];
        let n: f32 = row.iter().map(|x| x * x).sum();
        assert!((n - 1.0).abs() < 1e-5, "rows are unit");
    }
    let k = kf(3);
    assert_eq!(s.load_image(3).unwrap(), k.image);
    assert_eq!(s.load_depth(3).unwrap(), k.depth);
    assert_eq!(
        s.load_confidence(3).unwrap().unwrap(),
        k.confidence.unwrap()
    );
    assert_eq!(
        s.keyframe(3).unwrap().confidence_threshold,
        2.0,
        "25th percentile of 0..9 repeated"
    );
    assert_eq!(s.world_from_node(0).unwrap()[(1, 3)], 2.0);
    assert!(matches!(
        s.world_from_node(9),
        Err(MemoryError::UnknownNode(9))
    ));
    assert_eq!(*s.recovery(), Default::default());
    // scores are cosines
    let sc = s.scores(&emb[2 * DIM..3 * DIM]).unwrap();
    assert!((sc[2] - 1.0).abs() < 1e-5);
}

#[test]
fn typed_errors_and_nothing_stored() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    let mut bad = kf(0);
    bad.embedding.push(1.0);
    assert!(matches!(
        s.insert(bad),
        Err(MemoryError::SizeMismatch {
            what: "embedding",
            ..
        })
    ));
    let mut bad = kf(0);
    bad.embedding[3] = f32::NAN;
    assert!(matches!(s.insert(bad), Err(MemoryError::NonFinite { .. })));
    let mut bad = kf(0);
    bad.embedding = vec![0.0; DIM];
    assert!(matches!(s.insert(bad), Err(MemoryError::NonFinite { .. })));
    let mut bad = kf(0);
    bad.depth = FloatImage::new(8, 6, vec![1.0; 48]).unwrap();
    assert!(matches!(
        s.insert(bad),
        Err(MemoryError::SizeMismatch { .. })
    ));
    let mut bad = kf(0);
    bad.intrinsics.fx = f64::NAN;
    assert!(matches!(
        s.insert(bad),
        Err(MemoryError::NonFinite { what: "intrinsics" })
    ));
    let mut bad = kf(0);
    bad.node_from_camera = Matrix4::zeros();
    assert!(matches!(s.insert(bad), Err(MemoryError::Invalid { .. })));
    assert!(matches!(
        s.set_world_from_nodes(&[(1, Matrix4::from_element(f64::NAN))]),
        Err(MemoryError::NonFinite { .. })
    ));
    assert!(RgbImage::new(2, 2, vec![0; 11]).is_err());
    assert_eq!(s.len(), 0);
    // NaN / inf depth is accepted and stored as invalid
    let mut k = kf(0);
    k.depth.data[0] = f32::INFINITY;
    k.depth.data[1] = -1.0;
    s.insert(k).unwrap();
    let d = s.load_depth(0).unwrap();
    assert!(d.data[0].is_nan() && d.data[1].is_nan());
    drop(s);
    assert!(matches!(
        KeyframeStore::create(dir.path(), DIM),
        Err(MemoryError::AlreadyExists(_))
    ));
    let s = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(s.len(), 1);
    assert!(matches!(
        s.load_depth(7),
        Err(MemoryError::UnknownKeyframe(7))
    ));
    // a truncated depth file is a typed error
    let p = dir.path().join("kf/00000000/depth.f32");
    let bytes = fs::read(&p).unwrap();
    fs::write(&p, &bytes[..bytes.len() - 9]).unwrap();
    assert!(matches!(
        s.load_depth(0),
        Err(MemoryError::Truncated { .. })
    ));
    fs::write(&p, &bytes[..10]).unwrap();
    assert!(matches!(
        s.load_depth(0),
        Err(MemoryError::Truncated { .. })
    ));
    let mut flipped = bytes.clone();
    flipped[40] ^= 0xff;
    fs::write(&p, &flipped).unwrap();
    assert!(matches!(s.load_depth(0), Err(MemoryError::Format { .. })));
}

#[test]
fn version_header_checked() {
    let dir = tempfile::tempdir().unwrap();
    KeyframeStore::create(dir.path(), DIM).unwrap();
    let h = dir.path().join("memory.json");
    let text = fs::read_to_string(&h)
        .unwrap()
        .replace("\"version\": 1", "\"version\": 99");
    fs::write(&h, text).unwrap();
    assert!(matches!(
        KeyframeStore::open(dir.path()),
        Err(MemoryError::Format { .. })
    ));
}

/// Simulates a crash at each stage of a keyframe's commit and checks the reopen.
#[test]
fn crash_mid_keyframe_loses_nothing_completed() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    for i in 0..3 {
        s.insert(kf(i)).unwrap();
    }
    let emb3 = s.embeddings().to_vec();
    drop(s);
    // 1. crash while writing files: a partial temporary folder
    let tmp = dir.path().join("kf/.tmp-00000003");
    fs::create_dir(&tmp).unwrap();
    fs::write(tmp.join("image.png"), b"\x89PNG partial").unwrap();
    // 2. crash after rename, before the log append: an orphan folder
    fs::create_dir(dir.path().join("kf/00000004")).unwrap();
    fs::write(dir.path().join("kf/00000004/depth.f32"), b"FITF32").unwrap();
    // 3. crash mid-append: half a record
    let log = dir.path().join("keyframes.log");
    let mut bytes = fs::read(&log).unwrap();
    let full = bytes.len();
    let one_record = (full - 16) / 3;
    let half = bytes[16..16 + one_record / 2].to_vec();
    bytes.extend_from_slice(&half);
    fs::write(&log, &bytes).unwrap();
    let mut s = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(s.len(), 3);
    assert_eq!(s.embeddings(), &emb3[..]);
    assert_eq!(s.recovery().truncated_log_bytes as usize, one_record / 2);
    assert_eq!(s.recovery().removed_folders, 2);
    assert_eq!(fs::metadata(&log).unwrap().len() as usize, full);
    for i in 0..3 {
        assert_eq!(s.load_depth(i).unwrap(), kf(i).depth);
    }
    // the store keeps working after recovery
    assert_eq!(s.insert(kf(3)).unwrap(), 3);
    drop(s);
    let s = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(s.len(), 4);
    assert_eq!(s.load_image(3).unwrap(), kf(3).image);
}

/// A writer process killed at a random point of the log: reopen keeps every whole record.
#[test]
fn killed_writer_process() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    for i in 0..2 {
        s.insert(kf(i)).unwrap();
    }
    drop(s);
    // a child process appends keyframes in a loop until killed
    let exe = std::env::current_exe().unwrap();
    let mut child = std::process::Command::new(exe)
        .args(["--exact", "writer_child", "--nocapture", "--ignored"])
        .env("MEMORY_WRITER_DIR", dir.path())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(400));
    child.kill().unwrap();
    child.wait().unwrap();
    let s = KeyframeStore::open(dir.path()).unwrap();
    assert!(s.len() >= 2);
    for i in 0..s.len() as u32 {
        assert_eq!(s.load_depth(i).unwrap(), kf(i).depth, "keyframe {i} intact");
        assert_eq!(s.load_image(i).unwrap(), kf(i).image);
    }
}

#[test]
#[ignore = "helper process of killed_writer_process"]
fn writer_child() {
    let Ok(d) = std::env::var("MEMORY_WRITER_DIR") else {
        return;
    };
    let mut s = KeyframeStore::open(d).unwrap();
    loop {
        let i = s.len() as u32;
        s.insert(kf(i)).unwrap();
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    /// Truncating the log anywhere keeps exactly the records that end before the cut.
    #[test]
    fn any_log_truncation_keeps_complete_records(cut in 0.0f64..1.0) {
        let dir = tempfile::tempdir().unwrap();
        let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
        s.set_durable(false);
        for i in 0..4 {
            s.insert(kf(i)).unwrap();
        }
        drop(s);
        let log = dir.path().join("keyframes.log");
        let bytes = fs::read(&log).unwrap();
        let rec = (bytes.len() - 16) / 4;
        let keep = 16 + ((bytes.len() - 16) as f64 * cut) as usize;
        fs::write(&log, &bytes[..keep]).unwrap();
        let s = KeyframeStore::open(dir.path()).unwrap();
        prop_assert_eq!(s.len(), (keep - 16) / rec);
        for i in 0..s.len() as u32 {
            prop_assert_eq!(s.load_depth(i).unwrap(), kf(i).depth);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]
    /// The i8 first pass with its error bound returns exactly the candidates of full f32 scoring.
    #[test]
    fn quantized_candidates_equal_exact_ranking(seed in 0u64..1_000_000, ratio in 0.5f32..0.999) {
        use memory::score::QuantizedRows;
        let dim = 96;
        let n = 500;
        let mut h = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || { h ^= h << 13; h ^= h >> 7; h ^= h << 17; ((h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32 };
        // clustered rows so that many scores are close to the best
        let base: Vec<f32> = (0..dim).map(|_| next()).collect();
        let mut m = Vec::new();
        for _ in 0..n {
            let mut row: Vec<f32> = base.iter().map(|b| b + 0.3 * next()).collect();
            memory::store::normalize_embedding(&mut row, "row").unwrap();
            m.extend(row);
        }
        let mut q: Vec<f32> = base.iter().map(|b| b + 0.5 * next()).collect();
        memory::store::normalize_embedding(&mut q, "q").unwrap();
        let qr = QuantizedRows::from_matrix(&m, dim);
        let (fast, best_fast) = qr.candidates(&m, &q, ratio);
        let scores = memory::score::cosine_scores(&m, dim, &q);
        let (slow, best_slow) = memory::query::rank_candidates(&scores, ratio);
        prop_assert_eq!(best_fast, best_slow);
        prop_assert_eq!(fast, slow);
    }
}

#[test]
fn truncate_rolls_back_to_a_prefix_that_reopens() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    for i in 0..6 {
        s.insert(kf(i)).unwrap();
    }
    let kept: Vec<Vec<f32>> = (0..4).map(|i| s.embedding(i).unwrap().to_vec()).collect();
    s.truncate(4).unwrap();
    assert_eq!(s.len(), 4);
    assert!(s.embedding(4).is_err());
    assert!(!dir.path().join("kf").join("00000004").exists());
    assert!(!dir.path().join("kf").join("00000005").exists());
    // appending after a truncate continues the ids
    assert_eq!(s.insert(kf(9)).unwrap(), 4);
    drop(s);
    let s = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(s.len(), 5);
    assert_eq!(s.recovery().removed_folders, 0);
    for (i, e) in kept.iter().enumerate() {
        assert_eq!(s.embedding(i as u32).unwrap(), &e[..]);
    }
    assert_eq!(s.load_depth(4).unwrap().data, kf(9).depth.data);
}

#[test]
fn keyframe_without_confidence_reopens() {
    // its threshold is -inf, which JSON cannot hold as a number
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    let mut k = kf(3);
    k.confidence = None;
    s.insert(k).unwrap();
    drop(s);
    let s = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(
        s.keyframe(0).unwrap().confidence_threshold,
        f32::NEG_INFINITY
    );
}

#[test]
fn read_only_open_changes_nothing_and_refuses_writes() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    for i in 0..3 {
        s.insert(kf(i)).unwrap();
    }
    s.set_world_from_nodes(&[(0, Matrix4::identity())]).unwrap();
    // a writer's unfinished keyframe folder and a torn record: a reader must leave both alone
    fs::create_dir_all(dir.path().join("kf").join(".tmp-00000003")).unwrap();
    let log = dir.path().join("keyframes.log");
    let before = fs::read(&log).unwrap();
    let mut torn = before.clone();
    torn.extend_from_slice(&[0x45, 0x52, 0x46, 0x4B, 3, 0, 0]);
    fs::write(&log, &torn).unwrap();
    let mut r = KeyframeStore::open_read_only(dir.path(), Some(2)).unwrap();
    assert!(r.is_read_only());
    assert_eq!(r.len(), 2, "capped at the reader's snapshot");
    assert_eq!(r.embedding(1).unwrap(), s.embedding(1).unwrap());
    assert!(matches!(r.insert(kf(7)), Err(MemoryError::ReadOnly(_))));
    assert!(matches!(r.truncate(1), Err(MemoryError::ReadOnly(_))));
    r.set_world_from_nodes(&[(0, Matrix4::new_scaling(2.0))])
        .unwrap();
    assert_eq!(fs::read(&log).unwrap(), torn, "log untouched");
    assert!(dir.path().join("kf").join(".tmp-00000003").exists());
    let nodes: serde_json::Value =
        serde_json::from_slice(&fs::read(dir.path().join("nodes.json")).unwrap()).unwrap();
    assert_eq!(
        nodes["nodes"][0]["world_from_node"][0], 1.0,
        "nodes.json untouched"
    );
}
