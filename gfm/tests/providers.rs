//! Execution-provider settings: builder order, config defaults, and (with the `cuda` / `tensorrt`
//! features) the fallback policy on a library without GPU providers, such as this machine's CPU build:
//! `ProviderFallback::Cpu` drops the provider with a warning and still runs a model on CPU;
//! `ProviderFallback::Error` is a typed error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gfm::{ExecutionProvider, GfmError, ProviderFallback, Runtime, RuntimeConfig};

#[test]
fn builder_orders_providers_and_config_defaults_to_cpu_fallback() {
    let c = RuntimeConfig::cpu()
        .with_cuda(0)
        .with_tensorrt(1)
        .with_provider_fallback(ProviderFallback::Error);
    assert_eq!(
        c.execution_providers,
        vec![
            ExecutionProvider::TensorRt { device_id: 1 },
            ExecutionProvider::Cuda { device_id: 0 },
            ExecutionProvider::Cpu
        ]
    );
    assert_eq!(c.provider_fallback, ProviderFallback::Error);
    // a config file that predates the setting (or leaves it out) gets the warn-and-fall-back default
    let parsed: RuntimeConfig = serde_json::from_str(
        r#"{"library_path": null, "execution_providers": [{"cuda": {"device_id": 0}}, "cpu"]}"#,
    )
    .unwrap();
    assert_eq!(parsed.provider_fallback, ProviderFallback::Cpu);
    assert_eq!(
        parsed.execution_providers[0],
        ExecutionProvider::Cuda { device_id: 0 }
    );
    let strict: RuntimeConfig = serde_json::from_str(r#"{"provider_fallback": "error"}"#).unwrap();
    assert_eq!(strict.provider_fallback, ProviderFallback::Error);
}

#[test]
fn cpu_runtime_reports_cpu_only() {
    let rt = common::runtime();
    assert_eq!(rt.active_providers(), &[ExecutionProvider::Cpu]);
    assert!(rt.provider_warnings().is_empty());
}

/// Without the feature, asking for the provider is an error whatever the policy.
#[cfg(not(feature = "cuda"))]
#[test]
fn cuda_without_the_feature_is_a_typed_error() {
    let c = RuntimeConfig {
        library_path: Some(common::ort_library()),
        ..RuntimeConfig::cpu().with_cuda(0)
    };
    assert!(matches!(
        Runtime::new(c),
        Err(GfmError::ProviderUnavailable("cuda"))
    ));
}

/// With the feature, on a CPU-only library (this machine): fall back with a warning, or fail.
#[cfg(feature = "cuda")]
#[test]
fn cuda_on_a_cpu_only_library_falls_back_or_fails_by_policy() {
    let lib = common::ort_library();
    let rt = Runtime::new(RuntimeConfig {
        library_path: Some(lib.clone()),
        ..RuntimeConfig::cpu().with_cuda(0)
    })
    .unwrap();
    if rt
        .active_providers()
        .contains(&ExecutionProvider::Cuda { device_id: 0 })
    {
        eprintln!("this library offers CUDA: the fallback path is not exercised here");
        return;
    }
    assert_eq!(rt.active_providers(), &[ExecutionProvider::Cpu]);
    assert_eq!(rt.provider_warnings().len(), 1);
    assert!(rt.provider_warnings()[0].contains("cuda"));
    // sessions still run (on CPU)
    let model = rt
        .load(&common::models_dir("providers").join("tiny_vit.onnx"))
        .unwrap();
    let x = common::det(&[2, 3, 28, 42], 0.5);
    let outs = model
        .run(&[("pixel_values", gfm::InputTensor::F32(x))], &[])
        .unwrap();
    assert!(!outs.is_empty());
    match Runtime::new(RuntimeConfig {
        library_path: Some(lib),
        ..RuntimeConfig::cpu()
            .with_cuda(0)
            .with_provider_fallback(ProviderFallback::Error)
    }) {
        Err(GfmError::ProviderNotAvailable { provider, reason }) => {
            assert_eq!(provider, "cuda");
            assert!(!reason.is_empty());
        }
        other => panic!("expected ProviderNotAvailable, got {other:?}"),
    }
}
