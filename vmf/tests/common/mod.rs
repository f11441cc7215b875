//! Shared helpers of the integration tests: the Python peer runner and fixtures.
#![allow(dead_code, clippy::expect_used, clippy::unwrap_used)]

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use vmf::Vmf;

/// The peer interpreter: `$FOUNDIT_PYTHON`, else `<workspace>/.venv/bin/python`.
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("FOUNDIT_PYTHON") {
        return PathBuf::from(p);
    }
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"));
    assert!(
        p.exists(),
        "Python peer interpreter {} not found: run ./setup.sh (or set FOUNDIT_PYTHON)",
        p.display()
    );
    p
}

/// Path of a script in `tests/peers/`.
pub fn peer_script(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers")).join(name)
}

/// Runs a peer script with `stdin` and parses its JSON stdout.
pub fn run_peer(script: &str, stdin: &str) -> serde_json::Value {
    let mut child = Command::new(python())
        .arg(peer_script(script))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start the Python peer ({e}): run ./setup.sh"));
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(stdin.as_bytes())
        .expect("write peer stdin");
    let out = child.wait_with_output().expect("peer output");
    assert!(
        out.status.success(),
        "peer {script} failed (run ./setup.sh if a module is missing):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("peer JSON")
}

/// A unit mean direction with components of mixed signs (deterministic in `seed`).
pub fn mean_direction(dim: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let g: Vec<f32> = (0..dim)
        .map(|_| rand::RngExt::sample::<f32, _>(&mut rng, rand_distr::StandardNormal))
        .collect();
    let n = g.iter().map(|v| v * v).sum::<f32>().sqrt();
    g.iter().map(|v| v / n).collect()
}

/// `n` samples of vMF(mean_direction(dim, seed), kappa), row-major.
pub fn samples(dim: usize, kappa: f64, n: usize, seed: u64) -> (Vmf, Vec<f32>) {
    let truth = Vmf::new(&mean_direction(dim, seed), kappa).expect("valid vMF");
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let x = truth.sample(&mut rng, n);
    (truth, x)
}

/// `|a - b| <= tol * max(|b|, 1)`.
pub fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1.0)
}
