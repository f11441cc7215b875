//! Tiny ONNX models built with the Python `onnx` package load, validate and run, and agree with Python
//! onnxruntime on the same inputs (1e-5). Manifests that promise missing things fail with clear errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gfm::geometric::run_with_tokens;
use gfm::manifest::{Dim, ModelManifest, OutputSpec};
use gfm::{GfmError, InputTensor};

const TAG: &str = "runtime";
const TOL: f64 = 1e-5;

#[test]
fn tiny_vit_matches_python_onnxruntime() {
    let rt = common::runtime();
    let model = rt
        .load(&common::models_dir(TAG).join("tiny_vit.onnx"))
        .unwrap();
    let x = common::det(&[2, 3, 28, 42], 0.5);
    let outs = model
        .run(&[("pixel_values", InputTensor::F32(x.clone()))], &[])
        .unwrap();
    let reference = common::reference(TAG);
    assert_eq!(outs.len(), 3);
    for (name, v) in &outs {
        let d = common::max_abs_diff(v, &reference["tiny_vit"][name]);
        assert!(d < TOL, "{name}: max diff {d}");
    }
    // the token API: 1 special (class) token, grid 2 x 3
    let x4 = x.into_dimensionality::<ndarray::Ix4>().unwrap();
    let (tokens, _) = run_with_tokens(&model, &x4, &[0, 2], &[]).unwrap();
    assert_eq!(tokens.len(), 2);
    assert_eq!(tokens[1].grid, (2, 3));
    assert_eq!(tokens[1].tokens.dim(), (2, 6, 8));
    assert_eq!(tokens[1].special.dim(), (2, 1, 8));
    let full = &outs["hidden_2"];
    assert_eq!(tokens[1].tokens[[1, 4, 3]], full[[1, 5, 3]]);
    // a layer beyond the manifest's count is an error
    assert!(matches!(
        run_with_tokens(&model, &x4, &[3], &[]),
        Err(GfmError::InvalidInput(_))
    ));
}

#[test]
fn tiny_gfm_matches_python_onnxruntime() {
    let rt = common::runtime();
    let model = rt
        .load(&common::models_dir(TAG).join("tiny_gfm.onnx"))
        .unwrap();
    let x = common::det(&[3, 3, 28, 56], 1.5);
    let outs = model.run(&[("images", InputTensor::F32(x))], &[]).unwrap();
    let reference = common::reference(TAG);
    for name in [
        "depth",
        "depth_conf",
        "pose_enc",
        "world_points",
        "tokens_0",
        "tokens_3",
    ] {
        let d = common::max_abs_diff(&outs[name], &reference["tiny_gfm"][name]);
        assert!(d < TOL, "{name}: max diff {d}");
    }
    assert_eq!(outs["tokens_3"].shape(), &[3, 5 + 8, 16]);
    assert_eq!(outs["pose_enc"].shape(), &[3, 9]);
}

#[test]
fn sessions_are_reused() {
    let rt = common::runtime();
    let path = common::models_dir(TAG).join("tiny_vit.onnx");
    let a = rt.load(&path).unwrap();
    let b = rt.load(&path).unwrap();
    assert!(std::sync::Arc::ptr_eq(&a, &b));
}

#[test]
fn manifest_promising_a_missing_output_fails_with_its_name() {
    let rt = common::runtime();
    let path = common::models_dir(TAG).join("tiny_gfm.onnx");
    let (mut manifest, _) = ModelManifest::beside(&path).unwrap();
    manifest.outputs.push(OutputSpec {
        name: "camera_tokens".into(),
        shape: vec![Dim::Symbol("S".into()), Dim::Fixed(9)],
        role: None,
        optional: false,
    });
    let err = rt.load_with_manifest(&path, manifest).unwrap_err();
    match &err {
        GfmError::MissingOutput { name, .. } => assert_eq!(name, "camera_tokens"),
        other => panic!("unexpected error {other}"),
    }
    assert!(err.to_string().contains("camera_tokens"));
}

#[test]
fn manifest_with_missing_input_or_layer_or_bad_shape_fails() {
    let rt = common::runtime();
    let path = common::models_dir(TAG).join("tiny_gfm.onnx");
    let (base, _) = ModelManifest::beside(&path).unwrap();

    let mut m = base.clone();
    m.inputs[0].name = "pixel_values".into();
    match rt.load_with_manifest(&path, m).unwrap_err() {
        GfmError::MissingInput {
            name, available, ..
        } => {
            assert_eq!(name, "pixel_values");
            assert_eq!(available, vec!["images".to_string()]);
        }
        other => panic!("unexpected error {other}"),
    }

    let mut m = base.clone();
    m.layer_count = 6; // the model has tokens_0..tokens_3
    match rt.load_with_manifest(&path, m).unwrap_err() {
        GfmError::MissingOutput { name, .. } => assert_eq!(name, "tokens_4"),
        other => panic!("unexpected error {other}"),
    }

    let mut m = base.clone();
    m.outputs[2].shape = vec![Dim::Symbol("S".into()), Dim::Fixed(7)]; // pose_enc is [S, 9]
    match rt.load_with_manifest(&path, m).unwrap_err() {
        GfmError::ShapeMismatch { name, .. } => assert_eq!(name, "pose_enc"),
        other => panic!("unexpected error {other}"),
    }

    let mut m = base;
    m.token_dim = Some(2048);
    assert!(matches!(
        rt.load_with_manifest(&path, m),
        Err(GfmError::ShapeMismatch { .. })
    ));
}

#[test]
fn bad_inputs_are_typed_errors() {
    let rt = common::runtime();
    let model = rt
        .load(&common::models_dir(TAG).join("tiny_vit.onnx"))
        .unwrap();
    let x = common::det(&[2, 4, 28, 28], 0.0); // 4 channels
    assert!(matches!(
        model.run(&[("pixel_values", InputTensor::F32(x))], &[]),
        Err(GfmError::BadTensor { .. })
    ));
    assert!(matches!(
        model.run(&[], &[]),
        Err(GfmError::BadTensor { .. })
    ));
    let x = common::det(&[1, 3, 28, 28], 0.0);
    assert!(matches!(
        model.run(&[("pixel_values", InputTensor::F32(x))], &["nope"]),
        Err(GfmError::MissingOutput { .. })
    ));
}
