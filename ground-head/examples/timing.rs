//! Times the targets: inference of 17 frames (37x21 tokens, C = 2048) and training epochs on 300
//! cached samples at C = 2048 (planted signal: channel 0 = patch ground fraction, the rest noise).
//!
//! `cargo run --release -p ground-head --example timing -- [EPOCHS | default]`
//!
//! `EPOCHS` (default 2) runs exactly that many epochs (patience = EPOCHS); `default` trains with
//! [`TrainConfig::default`] (30 epochs at most, early stopping with patience 5: what the layer probe
//! runs per layer) and reports the wall time of the whole training, the epochs run and the load
//! average (`/proc/loadavg`) before and after.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use candle_core::{Device, Tensor};
use ground_head::{GroundHead, GroundMask, HeadConfig, Sample, TrainConfig, train};

fn main() {
    let arg = std::env::args().nth(1);
    let full = arg.as_deref() == Some("default");
    let epochs: usize = arg.and_then(|s| s.parse().ok()).unwrap_or(2);
    let load = || {
        std::fs::read_to_string("/proc/loadavg")
            .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
            .unwrap_or_else(|_| "?".into())
    };
    let config = HeadConfig::default();
    let head = GroundHead::new(config.clone(), 0).unwrap();
    let tokens = Tensor::randn(
        0f32,
        1.0,
        (17, config.tokens_per_frame(), config.in_channels),
        &Device::Cpu,
    )
    .unwrap();
    let _ = head.predict_logits(&tokens).unwrap();
    let mut times = Vec::new();
    for _ in 0..10 {
        let t = Instant::now();
        let _ = head.predict_logits(&tokens).unwrap();
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "inference 17 frames 37x21 C=2048: median {:.1} ms, min {:.1} ms",
        times[5], times[0]
    );

    let (gh, gw, c) = (
        config.grid_height(),
        config.grid_width(),
        config.in_channels,
    );
    let mut state = 1u64;
    let mut noise = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
    };
    let samples: Vec<Sample> = (0..330)
        .map(|k| {
            let horizon = 100 + (k * 37) % 120;
            let mask: Vec<bool> = (0..config.image_height * config.image_width)
                .map(|i| i / config.image_width > horizon)
                .collect();
            let mut t = Vec::with_capacity(gh * gw * c);
            for gy in 0..gh {
                for _ in 0..gw {
                    let frac = (((gy + 1) * 14) as f32 - horizon as f32).clamp(0.0, 14.0) / 14.0;
                    t.push(2.0 * frac - 1.0);
                    t.extend((1..c).map(|_| noise()));
                }
            }
            Sample {
                tokens: t,
                mask: GroundMask::new(config.image_height, config.image_width, mask).unwrap(),
            }
        })
        .collect();
    let (train_set, val_set) = samples.split_at(300);
    let tc = if full {
        TrainConfig::default()
    } else {
        TrainConfig {
            epochs,
            patience: epochs,
            progress: true,
            ..TrainConfig::default()
        }
    };
    let load_before = load();
    let out = train(&config, train_set, val_set, &tc).unwrap();
    if full {
        println!(
            "training 300 samples C=2048, TrainConfig::default (max {} epochs, patience {}): {} epochs (best {}, stopped early: {}) in {:.1} s = {:.2} min ({:.1} s/epoch incl. validation on 30), val IoU {:.4}; load average before {load_before}, after {}",
            tc.epochs,
            tc.patience,
            out.history.len(),
            out.best_epoch,
            out.stopped_early,
            out.seconds,
            out.seconds / 60.0,
            out.seconds / out.history.len() as f64,
            out.best_val_iou,
            load()
        );
        return;
    }
    println!(
        "training 300 samples C=2048: {} epochs in {:.1} s ({:.1} s/epoch incl. validation on 30), val IoU {:.4}",
        out.history.len(),
        out.seconds,
        out.seconds / out.history.len() as f64,
        out.best_val_iou
    );
}
