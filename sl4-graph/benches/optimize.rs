//! Criterion benches: Levenberg-Marquardt on gtsam's sphere2500 (odometry-chain start) and on a
//! 2000-node SL(4) ring (generated with gtsam.SL4, fastSyncSL4 start). The gtsam 4.3 peer is timed
//! in the same run (`tests/peers/gtsam_optimize.py`, best of 3) and the ratio printed.
//!
//! `cargo bench -p sl4-graph --bench optimize -- --warm-up-time 1 --measurement-time 3`

#![allow(clippy::expect_used, clippy::unwrap_used, missing_docs)]

use criterion::{Criterion, criterion_group, criterion_main};
use sl4_graph::Optimizer;
use sl4_graph::io::read_graph;
use sl4_graph::problem::Problem;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn python() -> PathBuf {
    std::env::var_os("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"))
        })
}

fn peer(script: &str, args: &[&str]) -> String {
    let path = format!("{}/tests/peers/{script}", env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(python())
        .arg(path)
        .args(args)
        .output()
        .expect("run ./setup.sh: python missing");
    assert!(
        out.status.success(),
        "{script}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn inputs() -> Vec<(&'static str, PathBuf)> {
    let out = Command::new(python())
        .args([
            "-c",
            "import gtsam,os;print(os.path.join(os.path.dirname(gtsam.__file__),'Data'))",
        ])
        .output()
        .expect("python");
    let data = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    let ring = std::env::temp_dir().join("sl4-graph-bench-ring2000.sl4");
    if !ring.exists() {
        peer(
            "make_sl4_ring.py",
            &["2000", ring.to_str().unwrap(), "--seed", "3"],
        );
    }
    vec![
        ("sphere2500", data.join("sphere2500.txt")),
        ("sl4_ring2000", ring),
    ]
}

fn ours_once(path: &Path) -> (f64, f64) {
    let problem = Problem::from_file(read_graph(path).unwrap()).unwrap();
    let t = Instant::now();
    let sol = Optimizer::default()
        .optimize(&problem.graph, problem.values.clone())
        .unwrap();
    (t.elapsed().as_secs_f64(), sol.final_error)
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("lm");
    group.sample_size(10);
    for (name, path) in inputs() {
        let problem = Problem::from_file(read_graph(&path).unwrap()).unwrap();
        group.bench_function(name, |b| {
            b.iter(|| {
                Optimizer::default()
                    .optimize(&problem.graph, problem.values.clone())
                    .unwrap()
            })
        });
        // peer in the same run
        let g: serde_json::Value = serde_json::from_str(
            peer(
                "gtsam_optimize.py",
                &[path.to_str().unwrap(), "--repeat", "3"],
            )
            .trim(),
        )
        .unwrap();
        let best_ours = (0..3)
            .map(|_| ours_once(&path))
            .fold((f64::INFINITY, 0.0), |a, b| if b.0 < a.0 { b } else { a });
        let gs = g["seconds"].as_f64().unwrap();
        println!(
            "{name}: ours {:.3} s (final error {:.6}), gtsam {:.3} s (final error {:.6}), ratio ours/gtsam = {:.3}",
            best_ours.0,
            best_ours.1,
            gs,
            g["final_error"].as_f64().unwrap(),
            best_ours.0 / gs
        );
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
