//! The VGGT adapter on the tiny GFM: a 16 + 1 batch in, depth / confidence / poses / intrinsics /
//! tokens out, mapped back to the original image size; checked against a direct run of the model.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gfm::geometric::{GeometricModel, GfmConfig, ResizeMode, decode_pose_encoding, preprocess};
use gfm::{InputTensor, RgbImage};

const TAG: &str = "geometric";

fn frame(w: usize, h: usize, seed: usize) -> RgbImage {
    let data = (0..w * h * 3)
        .map(|i| ((i * 7 + seed * 31 + (i / (w * 3)) * 3) % 251) as u8)
        .collect();
    RgbImage::new(w, h, data).unwrap()
}

#[test]
fn batch_of_17_maps_back_to_the_original_size() {
    let rt = common::runtime();
    let model = rt
        .load(&common::models_dir(TAG).join("tiny_gfm.onnx"))
        .unwrap();
    let gfm = GeometricModel::new(model.clone(), GfmConfig::default()).unwrap();
    let (w, h) = (64, 48);
    let frames: Vec<RgbImage> = (0..17).map(|i| frame(w, h, i)).collect();
    let out = gfm.infer(&frames, &[0, 3]).unwrap();
    // 64x48 -> 518 x round(388.5 / 14) * 14 = 518 x 392, grid 28 x 37
    assert_eq!(
        (out.transform.model_width, out.transform.model_height),
        (518, 392)
    );
    assert_eq!(out.frames.len(), 17);
    assert_eq!(out.tokens.len(), 2);
    assert_eq!(out.tokens[1].tokens.dim(), (17, 28 * 37, 16));
    assert_eq!(out.tokens[1].special.dim(), (17, 5, 16));
    assert_eq!(out.tokens[1].grid, (28, 37));

    // direct run of the model on the same preprocessed batch
    let pre = gfm.preprocess(&frames).unwrap();
    let raw = model
        .run(
            &[("images", InputTensor::F32(pre.images.clone().into_dyn()))],
            &[],
        )
        .unwrap();
    let tok = &raw["tokens_3"];
    assert_eq!(out.tokens[1].tokens[[4, 100, 7]], tok[[4, 105, 7]]);
    assert_eq!(out.tokens[1].special[[16, 0, 2]], tok[[16, 0, 2]]);

    for (i, f) in out.frames.iter().enumerate() {
        assert_eq!((f.width, f.height), (w, h));
        assert_eq!(f.depth.len(), w * h);
        // the crop keeps the whole 64x48 frame: every pixel is seen
        assert!(
            f.depth
                .iter()
                .all(|d| d.is_finite() && *d > 1.0 && *d < 2.0)
        );
        assert!(f.confidence.iter().all(|c| *c >= 1.0));
        // pose and intrinsics: the decoding of the model's pose_enc, rescaled by 64/518 and 48/392
        let enc: Vec<f32> = (0..9).map(|k| raw["pose_enc"][[i, k]]).collect();
        let (pose, k) = decode_pose_encoding(&enc, 518, 392).unwrap();
        assert!(
            (f.camera_from_world.to_homogeneous() - pose.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
        assert!((f.intrinsics.fx - k.fx * 64.0 / 518.0).abs() < 1e-9);
        assert!((f.intrinsics.fy - k.fy * 48.0 / 392.0).abs() < 1e-9);
        assert!((f.intrinsics.cx - 32.0).abs() < 1e-9 && (f.intrinsics.cy - 24.0).abs() < 1e-9);
        let tan = (f64::from(enc[8]) / 2.0).tan();
        assert!((k.fx - 259.0 / tan).abs() < 1e-9);
        assert!(f.world_points.as_ref().is_some_and(|p| p.len() == w * h));
    }
    // depth mapped back: pixel (10, 20) of frame 2 is the bilinear sample of the model depth at
    // x' = (10.5) * 518/64, y' = (20.5) * 392/48 (continuous coordinates)
    let d = &raw["depth"];
    let (x, y): (f64, f64) = (10.5 * 518.0 / 64.0 - 0.5, 20.5 * 392.0 / 48.0 - 0.5);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (ax, ay) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let v = |yy: usize, xx: usize| d[[2, yy, xx, 0]];
    let expect = (v(y0, x0) * (1.0 - ax) + v(y0, x0 + 1) * ax) * (1.0 - ay)
        + (v(y0 + 1, x0) * (1.0 - ax) + v(y0 + 1, x0 + 1) * ax) * ay;
    assert!((out.frames[2].depth[20 * w + 10] - expect).abs() < 1e-5);
}

#[test]
fn crop_of_a_portrait_frame_leaves_unseen_rows_nan_and_pad_mode_sees_all() {
    let rt = common::runtime();
    let model = rt
        .load(&common::models_dir(TAG).join("tiny_gfm.onnx"))
        .unwrap();
    let frames = vec![frame(30, 60, 1), frame(30, 60, 2)];
    let gfm = GeometricModel::new(model.clone(), GfmConfig::default()).unwrap();
    let out = gfm.infer(&frames, &[1]).unwrap();
    // 30x60 -> 518 x 1036 -> centre crop 518 rows: the top and bottom quarters are unseen
    assert_eq!(out.transform.model_height, 518);
    let f = &out.frames[0];
    assert!(f.depth[0].is_nan() && f.confidence[0] == 0.0);
    assert!(f.depth[30 * 30 + 15].is_finite());
    // principal point moves with the crop: c_y = (259 + 259) / (1036 / 60) = 30
    assert!((f.intrinsics.cy - 30.0).abs() < 1e-9);

    let pad = GeometricModel::new(
        model,
        GfmConfig {
            resize_mode: ResizeMode::Pad,
            ..GfmConfig::default()
        },
    )
    .unwrap();
    let out = pad.infer(&frames, &[]).unwrap();
    assert_eq!(
        (out.transform.model_width, out.transform.model_height),
        (518, 518)
    );
    assert!(out.frames[0].depth.iter().all(|d| d.is_finite()));
    // padding is white: (1 - mean) / std in every channel outside the image
    let pre = preprocess(
        &frames,
        ResizeMode::Pad,
        [0.485, 0.456, 0.406],
        [0.229, 0.224, 0.225],
    )
    .unwrap();
    assert!((pre.images[[0, 0, 10, 2]] - (1.0 - 0.485) / 0.229).abs() < 1e-6);
}

#[test]
fn mixed_sizes_and_empty_batches_are_errors() {
    let rt = common::runtime();
    let model = rt
        .load(&common::models_dir(TAG).join("tiny_gfm.onnx"))
        .unwrap();
    let gfm = GeometricModel::new(model, GfmConfig::default()).unwrap();
    assert!(gfm.infer(&[], &[0]).is_err());
    assert!(
        gfm.infer(&[frame(30, 20, 0), frame(32, 20, 0)], &[0])
            .is_err()
    );
    assert!(gfm.infer(&[frame(30, 20, 0)], &[9]).is_err());
}
