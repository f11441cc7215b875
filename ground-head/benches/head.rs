//! Inference of the default (VGGT-sized) head: 17 frames of 37x21 tokens at C = 2048 -> 518x294 logits.
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use candle_core::{Device, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use ground_head::{GroundHead, HeadConfig};

fn bench_head(c: &mut Criterion) {
    let config = HeadConfig::default();
    let head = GroundHead::new(config.clone(), 0).unwrap();
    let frames = 17;
    let tokens = Tensor::randn(
        0f32,
        1.0,
        (frames, config.tokens_per_frame(), config.in_channels),
        &Device::Cpu,
    )
    .unwrap();
    let mut g = c.benchmark_group("ground_head");
    g.sample_size(20);
    g.bench_function("infer_17x37x21_c2048_image_res", |b| {
        b.iter(|| head.predict_logits(&tokens).unwrap());
    });
    g.bench_function("forward_native_17x37x21_c2048", |b| {
        b.iter(|| head.forward_inference(&tokens).unwrap());
    });
    g.finish();
}

criterion_group!(benches, bench_head);
criterion_main!(benches);
