//! Public-API tests of the ground head: weights I/O, shape errors, determinism, learning a planted signal.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{Device, Tensor};
use ground_head::{
    GroundHead, GroundHeadError, GroundMask, HeadConfig, Sample, TrainConfig, UpsampleMode,
    evaluate, loss, train, upsample2x,
};

fn small_config() -> HeadConfig {
    HeadConfig {
        in_channels: 16,
        hidden: vec![16, 8, 8],
        upsample: UpsampleMode::Bilinear,
        patch_size: 4,
        image_height: 24,
        image_width: 32,
        special_tokens: 1,
    }
}

fn lcg(seed: &mut u64) -> f32 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5
}

/// A frame whose ground is everything below a random horizon row; channel 0 of each patch token carries the
/// patch's ground fraction (scaled), the other channels are noise.
fn planted_sample(config: &HeadConfig, seed: &mut u64) -> Sample {
    let (h, w, p) = (config.image_height, config.image_width, config.patch_size);
    let horizon = 4 + ((lcg(seed) + 0.5) * (h as f32 - 8.0)) as usize;
    let tilt = lcg(seed) * 0.4;
    let data: Vec<bool> = (0..h * w)
        .map(|i| {
            let (y, x) = ((i / w) as f32, (i % w) as f32);
            y > horizon as f32 + tilt * (x - w as f32 / 2.0)
        })
        .collect();
    let mask = GroundMask::new(h, w, data).unwrap();
    let c = config.in_channels;
    let mut tokens = Vec::with_capacity(config.frame_len());
    for _ in 0..config.special_tokens * c {
        tokens.push(lcg(seed));
    }
    for gy in 0..config.grid_height() {
        for gx in 0..config.grid_width() {
            let mut frac = 0.0;
            for y in gy * p..(gy + 1) * p {
                for x in gx * p..(gx + 1) * p {
                    frac += f32::from(u8::from(mask.data[y * w + x]));
                }
            }
            frac /= (p * p) as f32;
            tokens.push(4.0 * (frac - 0.5));
            for _ in 1..c {
                tokens.push(0.3 * lcg(seed));
            }
        }
    }
    Sample { tokens, mask }
}

fn batch(config: &HeadConfig, samples: &[Sample]) -> Tensor {
    let flat: Vec<f32> = samples
        .iter()
        .flat_map(|s| s.tokens.iter().copied())
        .collect();
    Tensor::from_vec(
        flat,
        (samples.len(), config.tokens_per_frame(), config.in_channels),
        &Device::Cpu,
    )
    .unwrap()
}

#[test]
fn save_load_gives_identical_outputs() {
    let config = small_config();
    let head = GroundHead::new(config.clone(), 7).unwrap();
    let mut seed = 1;
    let samples: Vec<Sample> = (0..3).map(|_| planted_sample(&config, &mut seed)).collect();
    let t = batch(&config, &samples);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    head.save(&path).unwrap();
    let loaded = GroundHead::load(&path).unwrap();
    assert_eq!(loaded.config(), &config);
    let a = head
        .predict_logits(&t)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let b = loaded
        .predict_logits(&t)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(a.len(), 3 * 24 * 32);
    assert_eq!(a, b, "outputs must be bitwise identical after save -> load");
    // The config travels in the safetensors metadata.
    let bytes = std::fs::read(&path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let json = meta
        .metadata()
        .as_ref()
        .unwrap()
        .get(ground_head::CONFIG_METADATA_KEY)
        .unwrap();
    assert_eq!(serde_json::from_str::<HeadConfig>(json).unwrap(), config);
}

#[test]
fn truncated_or_foreign_weights_are_rejected() {
    let head = GroundHead::new(small_config(), 7).unwrap();
    let bytes = head.to_bytes().unwrap();
    assert!(GroundHead::from_bytes(&bytes[..bytes.len() / 2]).is_err());
    // A safetensors file without the embedded config.
    let data = [0u8; 4];
    let view =
        safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1], &data).unwrap();
    let foreign = safetensors::serialize([("x", view)], None).unwrap();
    assert!(matches!(
        GroundHead::from_bytes(&foreign),
        Err(GroundHeadError::Metadata(_))
    ));
}

#[test]
fn mismatched_tokens_are_a_typed_error() {
    let config = small_config();
    let head = GroundHead::new(config.clone(), 0).unwrap();
    let n = config.tokens_per_frame();
    for shape in [vec![2, n, 8], vec![2, n - 1, 16], vec![n, 16]] {
        let t = Tensor::zeros(shape.as_slice(), candle_core::DType::F32, &Device::Cpu).unwrap();
        match head.predict_logits(&t) {
            Err(GroundHeadError::TokenShape { .. }) => {}
            other => panic!("shape {shape:?}: expected TokenShape error, got {other:?}"),
        }
    }
    // A training sample with the wrong token count or mask size.
    let mut seed = 3;
    let mut s = planted_sample(&config, &mut seed);
    s.tokens.pop();
    assert!(matches!(
        train(
            &config,
            &[s],
            &[],
            &TrainConfig {
                epochs: 1,
                progress: false,
                ..Default::default()
            }
        ),
        Err(GroundHeadError::TokenShape { .. })
    ));
    let bad_config = HeadConfig {
        image_height: 25,
        ..config
    };
    assert!(matches!(
        GroundHead::new(bad_config, 0),
        Err(GroundHeadError::Config(_))
    ));
}

#[test]
fn bilinear_stage_matches_candle_bilinear_resize() {
    // Cross-check of our differentiable 2x bilinear against candle's own (align_corners = false) kernel.
    let mut seed = 11;
    let vals: Vec<f32> = (0..2 * 3 * 5 * 7).map(|_| lcg(&mut seed)).collect();
    let x = Tensor::from_vec(vals, (2, 3, 5, 7), &Device::Cpu).unwrap();
    let ours = upsample2x(&x, UpsampleMode::Bilinear)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let theirs = x
        .upsample_bilinear2d(10, 14, false)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let max = ours
        .iter()
        .zip(&theirs)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(max < 1e-5, "max abs diff {max} (tolerance 1e-5)");
}

#[test]
fn loss_matches_hand_computation() {
    let z = [2.0f32, -1.0, 0.5, -3.0];
    let y = [1.0f32, 0.0, 0.25, 1.0];
    let zt = Tensor::from_vec(z.to_vec(), (1, 1, 2, 2), &Device::Cpu).unwrap();
    let yt = Tensor::from_vec(y.to_vec(), (1, 1, 2, 2), &Device::Cpu).unwrap();
    let got = f64::from(
        loss(&zt, &yt, 0.7, 0.3)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap(),
    );
    let mut bce = 0.0;
    let (mut inter, mut sp, mut sy) = (0.0, 0.0, 0.0);
    for (&z, &y) in z.iter().zip(&y) {
        let (z, y) = (f64::from(z), f64::from(y));
        bce += -(y * (1.0 / (1.0 + (-z).exp())).ln()
            + (1.0 - y) * (1.0 - 1.0 / (1.0 + (-z).exp())).ln());
        let p = 1.0 / (1.0 + (-z).exp());
        inter += p * y;
        sp += p;
        sy += y;
    }
    let want = 0.7 * bce / 4.0 + 0.3 * (1.0 - (2.0 * inter + 1.0) / (sp + sy + 1.0));
    assert!(
        (got - want).abs() < 1e-5,
        "loss {got} vs {want} (tolerance 1e-5)"
    );
}

#[test]
fn training_is_deterministic_and_learns_a_planted_signal() {
    let config = small_config();
    let mut seed = 42;
    let train_set: Vec<Sample> = (0..24)
        .map(|_| planted_sample(&config, &mut seed))
        .collect();
    let val_set: Vec<Sample> = (0..8).map(|_| planted_sample(&config, &mut seed)).collect();
    let dir = tempfile::tempdir().unwrap();
    let ckpt = dir.path().join("best.safetensors");
    let tc = TrainConfig {
        epochs: 25,
        batch_size: 8,
        learning_rate: 1e-2,
        patience: 25,
        seed: 5,
        progress: false,
        checkpoint: Some(ckpt.clone()),
        ..Default::default()
    };
    let a = train(&config, &train_set, &val_set, &tc).unwrap();
    let b = train(
        &config,
        &train_set,
        &val_set,
        &TrainConfig {
            checkpoint: None,
            ..tc.clone()
        },
    )
    .unwrap();
    assert_eq!(
        a.head.weights().unwrap(),
        b.head.weights().unwrap(),
        "same seed must give the same weights"
    );
    let c = train(
        &config,
        &train_set,
        &val_set,
        &TrainConfig {
            seed: 6,
            checkpoint: None,
            epochs: 1,
            ..tc
        },
    )
    .unwrap();
    assert_ne!(a.head.weights().unwrap(), c.head.weights().unwrap());
    // The checkpoint holds the best head.
    let from_ckpt = GroundHead::load(&ckpt).unwrap();
    assert_eq!(from_ckpt.weights().unwrap(), a.head.weights().unwrap());
    let iou = evaluate(&a.head, &val_set, 8).unwrap().iou();
    assert!((iou - a.best_val_iou).abs() < 1e-12);
    assert!(
        iou > 0.9,
        "validation IoU {iou} on the planted signal (want > 0.9); history {:?}",
        a.history
    );
}

#[test]
fn inference_path_matches_the_training_graph() {
    for (upsample, hidden, special) in [
        (UpsampleMode::Bilinear, vec![16, 8, 8], 1),
        (UpsampleMode::Nearest, vec![16, 8, 8], 0),
        (UpsampleMode::Bilinear, vec![12], 0),
        (UpsampleMode::Bilinear, vec![8, 6, 4, 4], 2),
    ] {
        let config = HeadConfig {
            upsample,
            hidden,
            special_tokens: special,
            ..small_config()
        };
        let head = GroundHead::new(config.clone(), 11).unwrap();
        // non-zero biases, so that every term of the inference path is exercised
        for v in head.vars() {
            let t = v.as_tensor();
            if t.rank() == 1 {
                v.set(&(t.ones_like().unwrap() * 0.05).unwrap()).unwrap();
            }
        }
        let mut seed = 5u64;
        let samples: Vec<Sample> = (0..3).map(|_| planted_sample(&config, &mut seed)).collect();
        let x = batch(&config, &samples);
        let graph = head.forward(&x).unwrap().detach();
        let fast = head.forward_inference(&x).unwrap();
        assert_eq!(graph.dims(), fast.dims());
        let d = (&graph - &fast)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-4, "{upsample:?}: native max |diff| {d}");
        let want = graph
            .upsample_bilinear2d(config.image_height, config.image_width, false)
            .unwrap();
        let got = head.predict_logits(&x).unwrap();
        let d = (&want - &got)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-4, "{upsample:?}: image-resolution max |diff| {d}");
    }
}
