//! Timing of the LK tracker outside criterion: 1000 corners between the bench's two 518 x 294
//! frames, `REPS` calls (default 200), median and minimum wall time per call.
//!
//! ```text
//! cargo run --release -p gfm --example lk_timing [-- REPS]
//! ```
#![allow(clippy::unwrap_used, clippy::expect_used)]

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

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let a = texture(518, 294, 0.0, 0.0);
    let b = texture(518, 294, 6.3, -3.7);
    let mut corners = good_features(&a, &CornerParams::default());
    let mut i = 0;
    while corners.len() < 1000 {
        corners.push((20.0 + (i % 40) as f32 * 12.0, 20.0 + (i / 40) as f32 * 10.0));
        i += 1;
    }
    corners.truncate(1000);
    let lk = LkParams::default();
    let pa = Pyramid::new(&a, lk.max_level);
    let pb = Pyramid::new(&b, lk.max_level);
    pa.prepare_source();
    let mut times = Vec::with_capacity(reps);
    let mut t = Vec::new();
    for _ in 0..reps {
        let t0 = std::time::Instant::now();
        t = track(&pa, &pb, &corners, None, &lk).unwrap();
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let ok = t.iter().filter(|t| t.ok).count();
    let sum: f64 = t
        .iter()
        .filter(|t| t.ok)
        .map(|t| f64::from(t.x) + f64::from(t.y))
        .sum();
    println!(
        "{ok} of {} tracks ok (checksum {sum:.4}); {reps} calls: median {:.3} ms, min {:.3} ms",
        t.len(),
        times[times.len() / 2],
        times[0]
    );
}
