//! Shared helpers of gfm's integration tests: the venv python, the ONNX Runtime library, the tiny models.
#![allow(clippy::unwrap_used, clippy::expect_used, dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use gfm::{Runtime, RuntimeConfig};

/// Workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// `FOUNDIT_PYTHON` or `<root>/.venv/bin/python`; panics with "run ./setup.sh" if missing.
pub fn python() -> PathBuf {
    let p = std::env::var_os("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"));
    assert!(
        p.exists(),
        "python peer not found at {} (run ./setup.sh)",
        p.display()
    );
    p
}

/// Runs a python script with arguments, returns stdout (panics on failure with stderr).
pub fn run_python(script: &Path, args: &[&str]) -> String {
    let out = Command::new(python())
        .arg(script)
        .args(args)
        .output()
        .expect("run python");
    assert!(
        out.status.success(),
        "{} failed: {}\n(run ./setup.sh if a module is missing)",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// `ORT_DYLIB_PATH` or `<root>/.local/onnxruntime/libonnxruntime.so`.
pub fn ort_library() -> PathBuf {
    let p = std::env::var_os("ORT_DYLIB_PATH")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".local/onnxruntime/libonnxruntime.so"));
    assert!(
        p.is_file(),
        "ONNX Runtime library not found at {} (run ./setup.sh)",
        p.display()
    );
    p
}

/// A runtime on the test library (2 intra-op threads).
pub fn runtime() -> Runtime {
    Runtime::new(RuntimeConfig {
        library_path: Some(ort_library()),
        intra_threads: 2,
        ..RuntimeConfig::default()
    })
    .expect("runtime")
}

/// Directory with the tiny models (built once per test binary by tests/models/make_tiny.py).
pub fn models_dir(tag: &str) -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("gfm-models-{tag}"));
        let script = root().join("gfm/tests/models/make_tiny.py");
        run_python(&script, &[dir.to_str().unwrap()]);
        dir
    })
}

/// The deterministic input of make_tiny.py: `sin(0.37 i + seed)` as f32.
pub fn det(shape: &[usize], seed: f64) -> ndarray::ArrayD<f32> {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|i| (0.37 * i as f64 + seed).sin() as f32)
        .collect();
    ndarray::ArrayD::from_shape_vec(shape.to_vec(), v).unwrap()
}

/// Reference outputs written by make_tiny.py.
pub fn reference(tag: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(models_dir(tag).join("reference.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// Max |a - b| of an array against a reference entry `{shape, data}`.
pub fn max_abs_diff(a: &ndarray::ArrayD<f32>, r: &serde_json::Value) -> f64 {
    let shape: Vec<usize> = r["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(a.shape(), shape.as_slice(), "shape");
    let data = r["data"].as_array().unwrap();
    a.iter()
        .zip(data)
        .map(|(x, y)| (f64::from(*x) - y.as_f64().unwrap()).abs())
        .fold(0.0, f64::max)
}
