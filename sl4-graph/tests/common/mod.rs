//! Shared test helpers: the peer interpreter and gtsam data paths.
#![allow(dead_code, clippy::expect_used, clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::Command;

/// The Python with gtsam: `FOUNDIT_PYTHON` or `<workspace>/.venv/bin/python`. Panics (failing the
/// test) when missing.
pub fn python() -> PathBuf {
    let p = std::env::var_os("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"))
        });
    assert!(
        p.exists(),
        "peer Python not found at {}: run ./setup.sh (or set FOUNDIT_PYTHON)",
        p.display()
    );
    p
}

/// Runs a peer script from `tests/peers/` and returns its stdout.
pub fn run_peer(script: &str, args: &[&str]) -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/").to_string() + script;
    let out = Command::new(python())
        .arg(&path)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {path}: {e} (run ./setup.sh)"));
    assert!(
        out.status.success(),
        "{script} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// gtsam's `Data` folder of the peer interpreter.
pub fn gtsam_data() -> PathBuf {
    let out = Command::new(python())
        .args([
            "-c",
            "import gtsam,os;print(os.path.join(os.path.dirname(gtsam.__file__),'Data'))",
        ])
        .output()
        .expect("python runs");
    assert!(
        out.status.success(),
        "gtsam is not importable: run ./setup.sh"
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}
