//! Criterion benches of the vmf crate (issue 4 targets) and the timing comparison with scipy.
//!
//! - `push/1024`: one 1024-d view into a place's statistics (target < 1 us).
//! - `fit_batch/10000x1024`: `fit_batch` of 10,000 places of 1024 dims from streaming statistics
//!   on all cores (target < 20 ms); also sequential and regularized variants.
//! - `solve_kappa/1024`: one kappa solve.
//! - `fit_d64/ours`: `Vmf::fit` of 1000 samples x 64 dims from the raw `f32` buffer; then the same
//!   data is timed with `scipy.stats.vonmises_fisher.fit` (`tests/peers/time_scipy_fit.py`) and
//!   the ratio is printed.
//!
//! Run: `cargo bench -p vmf --bench vmf -- --warm-up-time 1 --measurement-time 3`.

use std::hint::black_box;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use criterion::{BatchSize, Criterion, criterion_group};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vmf::{Vmf, VmfPrior, VmfStats, fit_batch, fit_batch_into, fit_batch_regularized, solve_kappa};

const DIM: usize = 1024;
const PLACES: usize = 10_000;
const SCIPY_DIM: usize = 64;
const SCIPY_N: usize = 1000;
const SCIPY_KAPPA: f64 = 40.0;

/// A random unit-ish vector with entries in [-1, 1).
fn random_vector(rng: &mut ChaCha8Rng, dim: usize) -> Vec<f32> {
    (0..dim).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect()
}

/// 10,000 places, each with 2-8 views scattered around a place direction.
fn build_places() -> Vec<VmfStats> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    (0..PLACES)
        .map(|i| {
            let base = random_vector(&mut rng, DIM);
            let mut s = VmfStats::new(DIM);
            let spread = 0.2 + 0.1 * (i % 7) as f32;
            for _ in 0..(2 + i % 7) {
                let v: Vec<f32> = base
                    .iter()
                    .map(|b| b + spread * (rng.random::<f32>() * 2.0 - 1.0))
                    .collect();
                if s.push(&v).is_err() {
                    unreachable!("random views are finite and non-zero");
                }
            }
            s
        })
        .collect()
}

fn bench_push(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let view = random_vector(&mut rng, DIM);
    let mut stats = VmfStats::new(DIM);
    c.bench_function("push/1024", |b| b.iter(|| stats.push(black_box(&view))));
    let mut stats = VmfStats::new(DIM);
    for _ in 0..10 {
        let _ = stats.push(&view);
    }
    c.bench_function("push_then_remove/1024", |b| {
        b.iter(|| {
            let _ = stats.push(black_box(&view));
            stats.remove(black_box(&view))
        })
    });
}

fn bench_fit(c: &mut Criterion) {
    let places = build_places();
    let prior = VmfPrior::default();
    let mut group = c.benchmark_group("fit_batch");
    group.sample_size(20);
    group.bench_function("10000x1024", |b| b.iter(|| fit_batch(black_box(&places))));
    let mut out = fit_batch(&places);
    group.bench_function("10000x1024_into", |b| {
        b.iter(|| fit_batch_into(black_box(&places), &mut out))
    });
    // The memory floor: one read of the same 80 MB of f64 resultants, no fit.
    group.bench_function("10000x1024_read_floor", |b| {
        b.iter(|| {
            black_box(&places)
                .iter()
                .map(|p| p.resultant().iter().sum::<f64>())
                .sum::<f64>()
        })
    });
    group.bench_function("10000x1024_regularized", |b| {
        b.iter(|| fit_batch_regularized(black_box(&places), &prior))
    });
    group.bench_function("10000x1024_sequential", |b| {
        b.iter(|| {
            black_box(&places)
                .iter()
                .map(VmfStats::fit)
                .collect::<Vec<_>>()
        })
    });
    group.finish();
    let r_bars: Vec<f64> = places
        .iter()
        .filter_map(VmfStats::mean_resultant_length)
        .collect();
    let mut i = 0;
    c.bench_function("solve_kappa/1024", |b| {
        b.iter(|| {
            i = (i + 1) % r_bars.len();
            solve_kappa(DIM, black_box(r_bars[i]))
        })
    });
}

fn scipy_data() -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mean = random_vector(&mut rng, SCIPY_DIM);
    match Vmf::new(&mean, SCIPY_KAPPA) {
        Ok(v) => v.sample(&mut rng, SCIPY_N),
        Err(e) => unreachable!("valid vMF: {e}"),
    }
}

fn bench_fit_d64(c: &mut Criterion) {
    let data = scipy_data();
    c.bench_function("fit_d64/ours", |b| {
        b.iter(|| Vmf::fit(SCIPY_DIM, black_box(&data)))
    });
    let stats = VmfStats::from_samples(SCIPY_DIM, &data);
    c.bench_function("fit_d64/ours_from_stats", |b| {
        b.iter_batched(
            || stats.clone(),
            |s| s.map(|s| s.fit()),
            BatchSize::SmallInput,
        )
    });
}

/// Times our `Vmf::fit` (median of repeated runs) and scipy's on the same 1000 x 64 data and
/// prints both and the ratio.
fn scipy_comparison() {
    let data = scipy_data();
    // ours: median of 200 timed runs of 20 fits each
    let mut times = Vec::new();
    let mut kappa = f64::NAN;
    for _ in 0..200 {
        let t0 = Instant::now();
        for _ in 0..20 {
            if let Ok(v) = Vmf::fit(SCIPY_DIM, black_box(&data)) {
                kappa = v.kappa();
            }
        }
        times.push(t0.elapsed() / 20);
    }
    times.sort();
    let ours = times[times.len() / 2];
    let python = std::env::var("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|_| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"))
        });
    let script = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/peers/time_scipy_fit.py"
    ));
    let path = std::env::temp_dir().join(format!("vmf_bench_{}.f32", std::process::id()));
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    if let Err(e) = std::fs::write(&path, bytes) {
        println!("scipy comparison: cannot write {}: {e}", path.display());
        return;
    }
    let out = Command::new(&python)
        .arg(&script)
        .arg(&path)
        .arg(SCIPY_DIM.to_string())
        .arg("200")
        .output();
    let _ = std::fs::remove_file(&path);
    match out {
        Ok(o) if o.status.success() => {
            let text = String::from_utf8_lossy(&o.stdout);
            let median = text
                .split("\"median_s\": ")
                .nth(1)
                .and_then(|s| s.split([',', '}']).next())
                .and_then(|s| s.trim().parse::<f64>().ok());
            match median {
                Some(s) => {
                    let theirs = Duration::from_secs_f64(s);
                    println!(
                        "scipy comparison (d = {SCIPY_DIM}, n = {SCIPY_N}, kappa = {SCIPY_KAPPA}): \
                         ours {ours:?} (kappa {kappa:.6}), scipy {theirs:?} ({}), \
                         scipy / ours = {:.1}x",
                        text.trim(),
                        theirs.as_secs_f64() / ours.as_secs_f64()
                    );
                }
                None => println!("scipy comparison: unexpected output {text}"),
            }
        }
        Ok(o) => println!(
            "scipy comparison FAILED (run ./setup.sh): {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => println!(
            "scipy comparison FAILED: cannot run {} ({e}): run ./setup.sh",
            python.display()
        ),
    }
}

criterion_group!(benches, bench_push, bench_fit, bench_fit_d64);

fn main() {
    benches();
    scipy_comparison();
    Criterion::default().configure_from_args().final_summary();
}
