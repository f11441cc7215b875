//! Times the parts of the default head's forward pass (17 frames, 37x21 tokens, C = 2048).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Instant;

use candle_core::{Device, Tensor};
use ground_head::{GroundHead, HeadConfig};

fn time<T>(label: &str, f: impl Fn() -> T) {
    let _ = f();
    let t = Instant::now();
    let n = 5;
    for _ in 0..n {
        let _ = f();
    }
    println!(
        "{label}: {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
}

fn main() {
    if std::env::var_os("PARTS").is_some() {
        parts();
    }
    let mut config = HeadConfig::default();
    if let Some(h) = std::env::args().nth(1) {
        config.hidden = h.split(',').map(|v| v.parse().unwrap()).collect();
    }
    println!("hidden {:?}", config.hidden);
    let head = GroundHead::new(config.clone(), 0).unwrap();
    let tokens = Tensor::randn(
        0f32,
        1.0,
        (17, config.tokens_per_frame(), config.in_channels),
        &Device::Cpu,
    )
    .unwrap();
    let x2 = tokens.reshape((17 * 777, 2048)).unwrap();
    let w = Tensor::randn(0f32, 1.0, (2048, config.hidden[0]), &Device::Cpu).unwrap();
    time(&format!("proj matmul 2048->{}", config.hidden[0]), || {
        x2.matmul(&w).unwrap()
    });
    time("forward native", || {
        head.forward_inference(&tokens).unwrap()
    });
    time("predict image res", || {
        head.predict_logits(&tokens).unwrap()
    });
}

#[allow(dead_code)]
fn parts() {
    let f = Tensor::randn(0f32, 1.0, (17, 23, 39, 64), &Device::Cpu).unwrap();
    time("9 narrows cat @21x37x64", || {
        let cols: Vec<Tensor> = (0..9)
            .map(|k| {
                f.narrow(1, k / 3, 21)
                    .unwrap()
                    .narrow(2, k % 3, 37)
                    .unwrap()
                    .contiguous()
                    .unwrap()
            })
            .collect();
        Tensor::cat(&cols, 3).unwrap()
    });
    let g = Tensor::randn(0f32, 1.0, (17 * 777, 576), &Device::Cpu).unwrap();
    let w = Tensor::randn(0f32, 1.0, (576, 32), &Device::Cpu).unwrap();
    time("im2col matmul 576->32", || g.matmul(&w).unwrap());
    let u = Tensor::randn(0f32, 1.0, (17, 84, 148, 16), &Device::Cpu).unwrap();
    time("affine @84x148x16", || (&u * 0.75).unwrap());
    time("relu @84x148x16", || u.relu().unwrap());
    time("stack+reshape @84x148x16", || {
        Tensor::stack(&[&u, &u], 3)
            .unwrap()
            .reshape((17, 84, 296, 16))
            .unwrap()
    });
}
