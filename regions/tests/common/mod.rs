//! Test helpers: locating the Python peer and running its scripts.
#![allow(dead_code, clippy::expect_used, clippy::unwrap_used)]

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

/// The peer interpreter: `$FOUNDIT_PYTHON`, else `<workspace>/.venv/bin/python`. Panics (test fails)
/// with a hint when it is missing.
pub fn python() -> PathBuf {
    let p = std::env::var_os("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"))
        });
    assert!(
        p.exists(),
        "Python peer interpreter {} not found: run ./setup.sh",
        p.display()
    );
    p
}

/// Run `tests/peers/<script>` with `args`, feeding `stdin`, and parse its JSON stdout.
pub fn run_peer(script: &str, args: &[&str], stdin: &str) -> serde_json::Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/").to_string() + script;
    let mut child = Command::new(python())
        .arg(&path)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn python peer (run ./setup.sh)");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(stdin.as_bytes())
        .expect("write stdin");
    let out = child.wait_with_output().expect("python peer");
    assert!(
        out.status.success(),
        "peer {script} failed (run ./setup.sh?): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("peer JSON")
}

/// A JSON array of numbers as `Vec<f64>`.
pub fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}
