//! Targets of issue 7: a query that misses the cache over 10,000 keyframes with 1024-d embeddings
//! (< 5 ms excluding segmenter inference), back-projection + filtering + box per segmented
//! 640x480 keyframe (< 2 ms), a cache hit (< 50 us).
//!
//! `cargo bench -p memory --bench memory -- --warm-up-time 1 --measurement-time 3`
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use memory::cloud::{CloudParams, backproject_mask};
use memory::store::{KeyframeStore, NewKeyframe};
use memory::{
    BoxFit, FloatImage, Intrinsics, Mask, ModelError, ObjectMemory, OrientedBox, PixelCentre,
    QueryConfig, RgbImage, ScoredMask, Segmenter, TextEncoder,
};
use nalgebra::{Matrix4, Vector3};

const N: usize = 10_000;
const DIM: usize = 1024;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

struct FixedText(Vec<f32>);
impl TextEncoder for FixedText {
    fn dim(&self) -> usize {
        self.0.len()
    }
    fn encode_text(&self, _: &str) -> Result<Vec<f32>, ModelError> {
        Ok(self.0.clone())
    }
}

/// Answers "nothing here" instantly: what remains is the memory's own cost.
struct NothingSegmenter;
impl Segmenter for NothingSegmenter {
    fn segment(&self, _: &str, _: &RgbImage) -> Result<Vec<ScoredMask>, ModelError> {
        Ok(Vec::new())
    }
}

fn k(w: u32, h: u32) -> Intrinsics {
    Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
        width: w,
        height: h,
        pixel_centre: PixelCentre::Integer,
    }
}

fn big_store(dir: &std::path::Path) -> (ObjectMemory, Vec<f32>) {
    let mut s = KeyframeStore::create(dir, DIM).unwrap();
    s.set_durable(false); // bulk import
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let (w, h) = (16u32, 12u32);
    for i in 0..N {
        s.insert(NewKeyframe {
            image: RgbImage::new(w, h, vec![(i % 251) as u8; (w * h * 3) as usize]).unwrap(),
            depth: FloatImage::new(w, h, vec![2.0; (w * h) as usize]).unwrap(),
            confidence: None,
            intrinsics: Intrinsics {
                cx: 8.0,
                cy: 6.0,
                ..k(w, h)
            },
            node: i as u64,
            node_from_camera: Matrix4::identity(),
            confidence_threshold: None,
            embedding: (0..DIM).map(|_| rng.next()).collect(),
        })
        .unwrap();
    }
    let nodes: Vec<(u64, Matrix4<f64>)> = (0..N as u64).map(|n| (n, Matrix4::identity())).collect();
    s.set_world_from_nodes(&nodes).unwrap();
    let q: Vec<f32> = (0..DIM).map(|_| rng.next()).collect();
    (ObjectMemory::new(s, QueryConfig::default()), q)
}

/// 640x480 keyframe: a box-shaped object 1.5 m away on a wall at 3 m, with noisy depth, a
/// 200 x 160 px mask bleeding 3 px onto the wall.
fn keyframe_640() -> (Mask, FloatImage, FloatImage) {
    let (w, h) = (640usize, 480usize);
    let mut rng = Rng(7);
    let mut depth = vec![3.0f32; w * h];
    let mut mask = vec![false; w * h];
    for v in 160..320 {
        for u in 220..420 {
            depth[v * w + u] = 1.5 + 0.0005 * (u as f32 - 220.0) + 0.003 * rng.next();
        }
    }
    for v in 157..323 {
        for u in 217..423 {
            mask[v * w + u] = true;
        }
    }
    let conf = (0..w * h).map(|_| 1.0 + rng.next()).collect();
    (
        Mask::new(w as u32, h as u32, mask).unwrap(),
        FloatImage::new(w as u32, h as u32, depth).unwrap(),
        FloatImage::new(w as u32, h as u32, conf).unwrap(),
    )
}

fn benches(c: &mut Criterion) {
    let dir = tempfile::tempdir().unwrap();
    let (mut mem, q) = big_store(dir.path());
    let text = FixedText(q.clone());
    let mut qn = q.clone();
    memory::store::normalize_embedding(&mut qn, "q").unwrap();
    c.bench_function("score_10k_x_1024", |b| {
        b.iter(|| {
            black_box(memory::score::cosine_scores(
                mem.store().embeddings(),
                DIM,
                black_box(&qn),
            ))
        })
    });
    c.bench_function("query_miss_10k_x_1024_empty_segmenter", |b| {
        b.iter(|| {
            mem.invalidate("get the mug");
            black_box(mem.query("get the mug", &text, &NothingSegmenter).unwrap())
        })
    });
    mem.invalidate("get the mug");
    let out = mem.query("get the mug", &text, &NothingSegmenter).unwrap();
    eprintln!("miss-query stats: {:?}", out.stats);
    c.bench_function("cache_hit", |b| {
        b.iter(|| {
            black_box(
                mem.query(black_box("get the mug"), &text, &NothingSegmenter)
                    .unwrap(),
            )
        })
    });

    let (mask, depth, conf) = keyframe_640();
    let kk = k(640, 480);
    let pose = Matrix4::new_translation(&Vector3::new(1.0, 2.0, 0.5));
    let params = CloudParams::default();
    let cloud = backproject_mask(&mask, &depth, Some(&conf), 1.0, &kk, &pose, &params).unwrap();
    eprintln!(
        "640x480 mask: {} points after filtering (of {} mask px)",
        cloud.world.len(),
        mask.count()
    );
    c.bench_function("backproject_filter_640x480", |b| {
        b.iter(|| {
            black_box(
                backproject_mask(&mask, &depth, Some(&conf), 1.0, &kk, &pose, &params).unwrap(),
            )
        })
    });
    // the same without the depth-edge test and the plane depth (their cost)
    let no_edge = CloudParams {
        depth_edge_tolerance: 0.0,
        plane_depth: false,
        ..params
    };
    c.bench_function("backproject_filter_640x480_no_edge_test", |b| {
        b.iter(|| {
            black_box(
                backproject_mask(&mask, &depth, Some(&conf), 1.0, &kk, &pose, &no_edge).unwrap(),
            )
        })
    });
    let raw = backproject_mask(
        &mask,
        &depth,
        Some(&conf),
        1.0,
        &kk,
        &pose,
        &CloudParams {
            sor_neighbours: 1_000_000,
            ..params
        },
    )
    .unwrap();
    c.bench_function("sor_only", |b| {
        b.iter(|| {
            black_box(memory::cloud::statistical_outliers(
                &raw.world, 10, 2.0, 0.023, 0.05,
            ))
        })
    });
    c.bench_function("clusters_only", |b| {
        b.iter(|| black_box(memory::cloud::small_clusters(&raw.world, 0.05, 0.1)))
    });
    c.bench_function("erode_640x480", |b| b.iter(|| black_box(mask.eroded(2))));
    c.bench_function("box_min_volume", |b| {
        b.iter(|| {
            black_box(OrientedBox::fit(
                &cloud.world,
                BoxFit::MinVolume,
                &Vector3::z(),
            ))
        })
    });
    c.bench_function("box_pca", |b| {
        b.iter(|| black_box(OrientedBox::fit(&cloud.world, BoxFit::Pca, &Vector3::z())))
    });
    c.bench_function("segmented_keyframe_total_640x480", |b| {
        b.iter(|| {
            let cl =
                backproject_mask(&mask, &depth, Some(&conf), 1.0, &kk, &pose, &params).unwrap();
            black_box(OrientedBox::fit(
                &cl.world,
                BoxFit::MinVolume,
                &Vector3::z(),
            ))
        })
    });
    // the same with `foundit`'s cloud settings: plane depth over a 9 x 9 window
    let plane = CloudParams {
        plane_depth: true,
        depth_edge_window: 4,
        ..params
    };
    c.bench_function("segmented_keyframe_total_640x480_plane_depth_9x9", |b| {
        b.iter(|| {
            let cl = backproject_mask(&mask, &depth, Some(&conf), 1.0, &kk, &pose, &plane).unwrap();
            black_box(OrientedBox::fit(
                &cl.world,
                BoxFit::MinVolume,
                &Vector3::z(),
            ))
        })
    });
    // disk loads of a 640x480 keyframe (image PNG + raw depth), reported separately
    let d2 = tempfile::tempdir().unwrap();
    let mut s2 = KeyframeStore::create(d2.path(), 8).unwrap();
    let mut rng = Rng(3);
    s2.insert(NewKeyframe {
        image: RgbImage::new(
            640,
            480,
            (0..640 * 480 * 3)
                .map(|_| (rng.next() * 127.0 + 128.0) as u8)
                .collect(),
        )
        .unwrap(),
        depth: depth.clone(),
        confidence: Some(conf.clone()),
        intrinsics: kk,
        node: 0,
        node_from_camera: Matrix4::identity(),
        confidence_threshold: None,
        embedding: vec![1.0; 8],
    })
    .unwrap();
    c.bench_function("load_depth_640x480", |b| {
        b.iter(|| black_box(s2.load_depth(0).unwrap()))
    });
    c.bench_function("load_image_png_640x480_noise", |b| {
        b.iter(|| black_box(s2.load_image(0).unwrap()))
    });
}

criterion_group!(memory_benches, benches);
criterion_main!(memory_benches);
