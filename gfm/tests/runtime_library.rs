//! A missing or wrong ONNX Runtime library is a typed error, never a panic (its own process: the
//! library is loaded once per process).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use gfm::{GfmError, Runtime, RuntimeConfig};

#[test]
fn missing_wrong_then_right_library() {
    let cfg = |p: PathBuf| RuntimeConfig {
        library_path: Some(p),
        ..RuntimeConfig::default()
    };
    match Runtime::new(cfg(PathBuf::from("/nonexistent/libonnxruntime.so"))) {
        Err(GfmError::LibraryNotFound { path }) => assert!(path.ends_with("libonnxruntime.so")),
        other => panic!("expected LibraryNotFound, got {other:?}"),
    }
    // a file that is not a shared library
    let dir = tempfile::tempdir().unwrap();
    let fake = dir.path().join("libonnxruntime.so");
    std::fs::write(&fake, b"not a library").unwrap();
    match Runtime::new(cfg(fake)) {
        Err(GfmError::LibraryLoad { message, .. }) => assert!(!message.is_empty()),
        other => panic!("expected LibraryLoad, got {other:?}"),
    }
    // a provider that is not compiled in
    #[cfg(not(feature = "cuda"))]
    {
        let c = RuntimeConfig {
            execution_providers: vec![gfm::ExecutionProvider::Cuda { device_id: 0 }],
            ..cfg(PathBuf::new())
        };
        assert!(matches!(
            Runtime::new(c),
            Err(GfmError::ProviderUnavailable("cuda"))
        ));
    }
    // and the real one still loads afterwards
    let lib = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../.local/onnxruntime/libonnxruntime.so"
    ));
    assert!(lib.is_file(), "run ./setup.sh");
    let rt = Runtime::new(cfg(lib)).unwrap();
    assert!(rt.library().ends_with("libonnxruntime.so"));
}
