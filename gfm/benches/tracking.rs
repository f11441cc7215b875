//! Tracking 1000 corners between two 518 x 294 frames (target < 3 ms).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use gfm::GrayImage;
use gfm::keyframe::{CornerParams, LkParams, Pyramid, good_features, track};

fn texture(w: usize, h: usize, dx: f32, dy: f32) -> GrayImage {
    let mut state = 777u64;
    let mut rnd = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) as f32 / (1u64 << 31) as f32
    };
    let blobs: Vec<(f32, f32, f32, f32)> = (0..1500)
        .map(|_| {
            (
                rnd() * w as f32,
                rnd() * h as f32,
                1.5 + 3.0 * rnd(),
                160.0 * rnd() - 80.0,
            )
        })
        .collect();
    let mut data = vec![128.0f32; w * h];
    for &(bx, by, r, a) in &blobs {
        let (x0, x1) = (
            (bx - 4.0 * r).max(0.0) as usize,
            ((bx + 4.0 * r) as usize).min(w - 1),
        );
        let (y0, y1) = (
            (by - 4.0 * r).max(0.0) as usize,
            ((by + 4.0 * r) as usize).min(h - 1),
        );
        for y in y0..=y1 {
            for x in x0..=x1 {
                let d2 = (x as f32 - dx - bx).powi(2) + (y as f32 - dy - by).powi(2);
                data[y * w + x] += a * (-d2 / (2.0 * r * r)).exp();
            }
        }
    }
    // 8-bit like a camera frame (and like the frames OpenCV's peer timing reads)
    for v in &mut data {
        *v = v.round().clamp(0.0, 255.0);
    }
    GrayImage::new(w, h, data).unwrap()
}

/// Writes the frames (u8) and corners (f32 pairs) for `tests/peers/opencv_lk_timing.py`.
fn dump(a: &GrayImage, b: &GrayImage, corners: &[(f32, f32)]) {
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("gfm-bench-lk");
    std::fs::create_dir_all(&dir).unwrap();
    let to_u8 = |g: &GrayImage| g.data.iter().map(|&v| v as u8).collect::<Vec<u8>>();
    std::fs::write(dir.join("a.u8"), to_u8(a)).unwrap();
    std::fs::write(dir.join("b.u8"), to_u8(b)).unwrap();
    let pts: Vec<u8> = corners
        .iter()
        .flat_map(|c| [c.0.to_le_bytes(), c.1.to_le_bytes()])
        .flatten()
        .collect();
    std::fs::write(dir.join("p.f32"), pts).unwrap();
    std::fs::write(dir.join("size.txt"), format!("{} {}", a.width, a.height)).unwrap();
    eprintln!(
        "frames and corners for the OpenCV timing written to {}",
        dir.display()
    );
}

fn bench(c: &mut Criterion) {
    let a = texture(518, 294, 0.0, 0.0);
    let b = texture(518, 294, 6.3, -3.7);
    let mut corners = good_features(&a, &CornerParams::default());
    // top up to exactly 1000 points with a grid if the texture gives fewer corners
    let mut i = 0;
    while corners.len() < 1000 {
        corners.push((20.0 + (i % 40) as f32 * 12.0, 20.0 + (i / 40) as f32 * 10.0));
        i += 1;
    }
    corners.truncate(1000);
    let lk = LkParams::default();
    let pa = Pyramid::new(&a, lk.max_level);
    let pb = Pyramid::new(&b, lk.max_level);
    dump(&a, &b, &corners);
    let t = track(&pa, &pb, &corners, None, &lk).unwrap();
    eprintln!(
        "{} of {} tracks ok",
        t.iter().filter(|t| t.ok).count(),
        t.len()
    );
    c.bench_function("lk_track_1000_corners_518x294", |bch| {
        bch.iter(|| track(&pa, &pb, &corners, None, &lk).unwrap())
    });
    // the per-frame cost of the keyframe selector: the new frame's pyramid + tracking from the keyframe
    // (whose gradients were computed once, when it became the source)
    c.bench_function("lk_frame_pyramid_and_track_1000_518x294", |bch| {
        bch.iter(|| {
            let pb = Pyramid::new(&b, lk.max_level);
            track(&pa, &pb, &corners, None, &lk).unwrap()
        })
    });
    c.bench_function("pyramid_518x294", |bch| {
        bch.iter(|| Pyramid::new(&b, lk.max_level))
    });
    c.bench_function("pyramid_with_gradients_518x294", |bch| {
        bch.iter(|| {
            let p = Pyramid::new(&b, lk.max_level);
            p.prepare_source();
            p
        })
    });
    c.bench_function("shi_tomasi_518x294", |bch| {
        bch.iter(|| good_features(&a, &CornerParams::default()))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
