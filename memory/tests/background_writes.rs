//! Background writes of the keyframe store: the files on disk are byte for byte those of
//! synchronous inserts, queued keyframes read back from RAM, `truncate` and reopening see a
//! consistent store, and a failed write is reported by `flush` and by every later insert.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::fs;
use std::path::Path;

use memory::store::{KeyframeStore, NewKeyframe};
use memory::{FloatImage, Intrinsics, PixelCentre, RgbImage};
use nalgebra::Matrix4;

const DIM: usize = 8;

fn kf(seed: u32) -> NewKeyframe {
    let (w, h) = (40u32, 30u32);
    let n = (w * h) as usize;
    NewKeyframe {
        image: RgbImage::new(
            w,
            h,
            (0..n * 3)
                .map(|i| ((i as u32 * 13 + seed * 7) % 251) as u8)
                .collect(),
        )
        .unwrap(),
        depth: FloatImage::new(
            w,
            h,
            (0..n)
                .map(|i| {
                    if i % 17 == 0 {
                        f32::NAN
                    } else {
                        1.0 + i as f32 * 0.003 + seed as f32
                    }
                })
                .collect(),
        )
        .unwrap(),
        confidence: (!seed.is_multiple_of(3))
            .then(|| FloatImage::new(w, h, (0..n).map(|i| (i % 11) as f32).collect()).unwrap()),
        intrinsics: Intrinsics {
            fx: 30.0,
            fy: 30.0,
            cx: 20.0,
            cy: 15.0,
            width: w,
            height: h,
            pixel_centre: PixelCentre::Half,
        },
        node: u64::from(seed / 4),
        node_from_camera: Matrix4::new_translation(&nalgebra::Vector3::new(seed as f64, 0.5, 0.0)),
        confidence_threshold: None,
        embedding: (0..DIM)
            .map(|i| ((i as f32 + 1.0) * (seed as f32 + 0.3)).cos())
            .collect(),
    }
}

/// Every file under `root` with its bytes.
fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().display().to_string();
                out.insert(rel, fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn background_writes_store_the_same_bytes_as_synchronous_ones() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let mut bg = KeyframeStore::create(a.path(), DIM).unwrap();
    bg.set_background_writes(true).unwrap();
    assert!(bg.background_writes());
    let mut sync = KeyframeStore::create(b.path(), DIM).unwrap();
    for i in 0..24 {
        let id = bg.insert(kf(i)).unwrap();
        assert_eq!(sync.insert(kf(i)).unwrap(), id);
        // Read back at once: from RAM while queued, from disk once written; equal either way.
        let want = kf(i);
        assert_eq!(bg.load_image(id).unwrap(), want.image);
        let d = bg.load_depth(id).unwrap();
        assert_eq!(d.data.len(), want.depth.data.len());
        for (x, y) in d.data.iter().zip(&want.depth.data) {
            assert!(x == y || (x.is_nan() && y.is_nan()));
        }
        assert_eq!(bg.load_confidence(id).unwrap(), want.confidence);
        // Scoring sees the keyframe immediately.
        assert_eq!(bg.len(), id as usize + 1);
        assert_eq!(bg.embedding(id).unwrap(), sync.embedding(id).unwrap());
    }
    bg.flush().unwrap();
    let (written, ms) = bg.background_stats();
    assert_eq!(written, 24);
    assert!(ms > 0.0);
    assert_eq!(files(a.path()), files(b.path()));
    // Reopened, the folder is the same store.
    drop(bg);
    let re = KeyframeStore::open(a.path()).unwrap();
    assert_eq!(re.len(), 24);
    assert_eq!(re.embeddings(), sync.embeddings());
    assert_eq!(re.load_image(5).unwrap(), kf(5).image);
}

#[test]
fn dropping_the_store_finishes_queued_writes_and_truncate_flushes_first() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
        s.set_background_writes(true).unwrap();
        for i in 0..10 {
            s.insert(kf(i)).unwrap();
        }
        // no flush: dropping the store joins the writer after its queue
    }
    let mut s = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(s.len(), 10);
    assert_eq!(s.recovery().removed_folders, 0);
    s.set_background_writes(true).unwrap();
    for i in 10..16 {
        s.insert(kf(i)).unwrap();
    }
    s.truncate(12).unwrap();
    assert_eq!(s.len(), 12);
    drop(s);
    let s = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(s.len(), 12);
    assert_eq!(s.recovery().removed_folders, 0);
    assert_eq!(s.load_depth(11).unwrap().data.len(), 1200);
    assert!(s.load_image(12).is_err());
}

#[test]
fn a_failed_background_write_is_reported_and_stops_further_inserts() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    s.insert(kf(0)).unwrap(); // committed synchronously
    s.set_background_writes(true).unwrap();
    // A plain file where the writer's temporary folder for keyframe 1 goes: its commit fails.
    let blocker = dir.path().join("kf").join(".tmp-00000001");
    fs::write(&blocker, b"not a folder").unwrap();
    s.insert(kf(1)).unwrap();
    let e = s.flush().unwrap_err().to_string();
    assert!(e.contains("keyframe 1"), "{e}");
    // Sticky: the store in RAM is ahead of the disk, so it accepts nothing more.
    assert!(s.flush().is_err());
    assert!(s.insert(kf(2)).is_err());
    assert!(s.set_background_writes(false).is_err());
    // The log on disk still holds exactly the committed keyframe.
    drop(s);
    fs::remove_file(&blocker).unwrap();
    let re = KeyframeStore::open(dir.path()).unwrap();
    assert_eq!(re.len(), 1);
    assert_eq!(re.load_image(0).unwrap(), kf(0).image);
}

#[test]
fn read_only_stores_have_no_background_writer() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = KeyframeStore::create(dir.path(), DIM).unwrap();
    s.insert(kf(0)).unwrap();
    drop(s);
    let mut r = KeyframeStore::open_read_only(dir.path(), None).unwrap();
    assert!(r.set_background_writes(true).is_err());
    assert!(!r.background_writes());
    r.flush().unwrap();
}
