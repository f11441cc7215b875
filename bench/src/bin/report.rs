//! `cargo run --release -p bench --bin report [-- --quick] [-- --no-demo]`
//!
//! Runs every measurement of `bench::measure` in its own child process (`report measure CASE
//! SIZE REPS DIR`), the Python peers (`bench/peers/peers.py`) on the same input files, in
//! alternating rounds (ours, peer, ours, peer, ...), takes medians of the per-call times, computes
//! the ratios ours/peer, draws the scaling curves (log-log PNGs with the fitted exponent), runs
//! `foundit demo` for its per-submap timing and peak memory, and writes `BENCHMARKS.md` (workspace
//! root) and `bench/report/*.png`. Every number written comes from this run; the paper's figures
//! and the issues' targets are constants labelled as such.
//!
//! `--quick`: small sizes and one round (a smoke test of the whole report, about a minute,
//! written to `target/bench-report/quick/` instead of the workspace).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use bench::inputs::{python, workspace_root};
use bench::stats::{loglog_fit, median};
use serde_json::{Value, json};

/// The paper's per-submap timing (FOUND-IT, RTX 3090), milliseconds: (our metrics key, label, ms).
const PAPER_TIMING_MS: &[(&str, &str, f64)] = &[
    ("gfm", "GFM (paper: VGGT)", 1333.0),
    ("geometric_mapping", "Geometric mapping", 159.0),
    ("object_memory", "Object visual memory", 393.0),
    ("places_regions", "Places and regions", 140.0),
];

/// The issues' targets for single figures (constants from the issues, not measurements).
const TARGETS_MS: &[(&str, f64)] = &[
    ("vmf_fit_batch", 20.0),
    ("minilm", 10.0),
    ("ground_head", 50.0),
    ("region_query", 5.0),
    ("region_query_prepared", 5.0),
    ("object_query", 5.0),
    ("segmented_keyframe", 2.0),
    ("places_integrate", 10.0),
    ("render", 1000.0 / 30.0),
];

#[derive(Debug, Clone, Default)]
struct Run {
    times: Vec<f64>,
    rss_kib: u64,
    info: serde_json::Map<String, Value>,
    versions: serde_json::Map<String, Value>,
    processes: usize,
}

impl Run {
    fn add(&mut self, v: &Value) {
        if let Some(t) = v["times_s"].as_array() {
            self.times.extend(t.iter().filter_map(Value::as_f64));
        }
        self.rss_kib = self.rss_kib.max(v["maxrss_kib"].as_u64().unwrap_or(0));
        if let Some(i) = v["info"].as_object() {
            self.info = i.clone();
        }
        if let Some(i) = v["versions"].as_object() {
            self.versions = i.clone();
        }
        self.processes += 1;
    }
    fn median(&self) -> f64 {
        median(&self.times)
    }
}

/// Who runs a measurement: our child process, or a Python peer.
#[derive(Debug, Clone)]
enum Who {
    Ours(&'static str),
    Peer(&'static str),
}

struct Ctx {
    exe: PathBuf,
    dir: PathBuf,
    t0: Instant,
    load: Vec<[f64; 3]>,
    log: Vec<String>,
}

impl Ctx {
    fn note(&mut self, msg: &str) {
        let line = format!("[{:7.1} s] {msg}", self.t0.elapsed().as_secs_f64());
        eprintln!("{line}");
        self.log.push(line);
        if let Some(l) = loadavg() {
            self.load.push(l);
        }
    }

    fn run_once(&mut self, who: &Who, case: &str, size: usize, reps: usize) -> Result<Value> {
        let out = match who {
            Who::Ours(_) => Command::new(&self.exe)
                .args(["measure", case, &size.to_string(), &reps.to_string()])
                .arg(&self.dir)
                .output()
                .context("spawn the measure child")?,
            Who::Peer(_) => {
                let args = bench::measure::prepare_peer(case, size, &self.dir)?
                    .with_context(|| format!("{case} has no peer"))?;
                Command::new(python())
                    .arg(workspace_root().join("bench/peers/peers.py"))
                    .arg(case)
                    .arg(reps.to_string())
                    .args(args)
                    .output()
                    .context("run ./setup.sh: the venv python is missing")?
            }
        };
        if !out.status.success() {
            bail!(
                "{case} ({who:?}) failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let last = text
            .lines()
            .rev()
            .find(|l| l.starts_with('{'))
            .unwrap_or("");
        serde_json::from_str(last).with_context(|| format!("{case}: bad output {text}"))
    }

    /// Runs every contender `rounds` times, cycling through them (ours, peer, ours, peer, ...).
    fn compare(
        &mut self,
        case: &str,
        size: usize,
        reps: usize,
        rounds: usize,
        who: &[Who],
    ) -> Result<Vec<Run>> {
        let mut runs = vec![Run::default(); who.len()];
        for r in 0..rounds {
            for (k, w) in who.iter().enumerate() {
                let case_k = match w {
                    Who::Ours(c) => *c,
                    Who::Peer(_) => case,
                };
                self.note(&format!(
                    "{case_k} size {size} ({w:?}) round {}/{rounds}",
                    r + 1
                ));
                let v = self.run_once(w, case_k, size, reps)?;
                runs[k].add(&v);
            }
        }
        Ok(runs)
    }
}

fn loadavg() -> Option<[f64; 3]> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    let v: Vec<f64> = s
        .split_whitespace()
        .take(3)
        .filter_map(|x| x.parse().ok())
        .collect();
    (v.len() == 3).then(|| [v[0], v[1], v[2]])
}

fn hardware() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpu
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map_or("unknown CPU".to_string(), |s| s.trim().to_string());
    let n = cpu.lines().filter(|l| l.starts_with("processor")).count();
    let mem = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find(|l| l.starts_with("MemTotal"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or("unknown".to_string(), |kib| {
            format!("{:.1} GiB", kib / 1024.0 / 1024.0)
        });
    format!("{model}, {n} logical CPUs (/proc/cpuinfo), {mem} RAM (/proc/meminfo), no GPU used")
}

fn cmd_out(cmd: &str, args: &[&str]) -> String {
    Command::new(cmd)
        .args(args)
        .current_dir(workspace_root())
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map_or("unknown".into(), |o| {
            String::from_utf8_lossy(&o.stdout).trim().to_string()
        })
}

/// Formats seconds with a unit.
fn fmt_s(s: f64) -> String {
    if !s.is_finite() {
        "n/a".into()
    } else if s >= 1.0 {
        format!("{s:.3} s")
    } else if s >= 1e-3 {
        format!("{:.3} ms", s * 1e3)
    } else if s >= 1e-6 {
        format!("{:.2} µs", s * 1e6)
    } else {
        format!("{:.0} ns", s * 1e9)
    }
}

fn fmt_mib(kib: u64) -> String {
    format!("{:.0} MiB", kib as f64 / 1024.0)
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// The agreement line of a comparison: do both sides compute the same thing?
fn agreement(case: &str, ours: &Run, peer: &Run) -> String {
    let (o, p) = (&ours.info, &peer.info);
    match case {
        "sl4_lm" => {
            let (a, b) = (f(&o["final_error"]), f(&p["final_error"]));
            format!(
                "final error (lower is better) {a:.6} vs {b:.6} (rel. diff {:.1e}); {} vs {} iterations",
                (a - b).abs() / b.abs().max(1e-300),
                o["iterations"],
                p["iterations"]
            )
        }
        "gmm" => format!("means {} vs {}", fmt_arr(&o["means"]), fmt_arr(&p["means"])),
        "louvain" => format!(
            "modularity {:.4} vs {:.4}; {} vs {} communities",
            f(&o["modularity"]),
            f(&p["modularity"]),
            o["communities"],
            p["communities"]
        ),
        "dijkstra" => format!(
            "length {:.6} vs {:.6}; {} vs {} nodes",
            f(&o["length"]),
            f(&p["length"]),
            o["path_nodes"],
            p["path_nodes"]
        ),
        "vmf_fit" => format!("kappa {:.4} vs {:.4}", f(&o["kappa"]), f(&p["kappa"])),
        "plane" => {
            let vec3 = |v: &Value| -> Vec<f64> {
                v.as_array().map_or(vec![], |a| a.iter().map(f).collect())
            };
            let (a, b) = (vec3(&o["normal"]), vec3(&p["normal"]));
            if a.len() == 3 && b.len() == 3 {
                let d: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum::<f64>().abs();
                format!("normals {:.3}° apart", d.min(1.0).acos().to_degrees())
            } else {
                "n/a".into()
            }
        }
        "obb_pca" | "obb_min" => {
            format!("volume {:.5} vs {:.5} m³", f(&o["volume"]), f(&p["volume"]))
        }
        "lk" => {
            let pts = |v: &Value| -> Vec<[f64; 2]> {
                v.as_array()
                    .map_or(vec![], |a| a.iter().map(|q| [f(&q[0]), f(&q[1])]).collect())
            };
            let (a, b) = (pts(&o["next"]), pts(&p["next"]));
            let st: Vec<i64> = p["status"].as_array().map_or(vec![], |s| {
                s.iter().map(|x| x.as_i64().unwrap_or(0)).collect()
            });
            let d: Vec<f64> = a
                .iter()
                .zip(&b)
                .zip(&st)
                .filter(|(_, s)| **s == 1)
                .map(|((x, y), _)| ((x[0] - y[0]).powi(2) + (x[1] - y[1]).powi(2)).sqrt())
                .collect();
            format!(
                "median end-point distance {:.4} px over {} points OpenCV tracked; ours tracked {}",
                median(&d),
                d.len(),
                o["ok"]
            )
        }
        "gmm_linfa" => format!("means {} vs {}", fmt_arr(&o["means"]), fmt_arr(&p["means"])),
        _ => String::new(),
    }
}

fn fmt_arr(v: &Value) -> String {
    v.as_array().map_or("n/a".into(), |a| {
        let s: Vec<String> = a.iter().map(|x| format!("{:.4}", f(x))).collect();
        format!("[{}]", s.join(", "))
    })
}

struct Comparison {
    name: String,
    input: String,
    peer_name: String,
    case: String,
    ours: Run,
    peer: Run,
}

/// One series of a curve: label, sizes, seconds, fit `(b, a)`.
type Series = (String, Vec<f64>, Vec<f64>, Option<(f64, f64)>);

/// One planned comparison: name, input (`{n}` = size), case, size, repetitions, contenders.
type Planned = (
    &'static str,
    &'static str,
    &'static str,
    usize,
    usize,
    Vec<Who>,
);

struct Curve {
    title: String,
    png: String,
    xlabel: String,
    series: Vec<Series>,
    note: String,
}

struct Opts {
    quick: bool,
    demo: bool,
    out_md: PathBuf,
    png_dir: PathBuf,
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("measure") {
        return child(&args[2..]);
    }
    let quick = args.iter().any(|a| a == "--quick");
    let root = workspace_root();
    let (out_md, png_dir) = if quick {
        let d = root.join("target/bench-report/quick");
        (d.join("BENCHMARKS.md"), d.join("report"))
    } else {
        (root.join("BENCHMARKS.md"), root.join("bench/report"))
    };
    let opts = Opts {
        quick,
        demo: !args.iter().any(|a| a == "--no-demo"),
        out_md,
        png_dir,
    };
    report(&opts)
}

/// Child mode: `measure CASE SIZE REPS DIR` prints one JSON line.
fn child(a: &[String]) -> Result<()> {
    if a.len() != 4 {
        bail!("usage: report measure CASE SIZE REPS DIR");
    }
    let size: usize = a[1].parse().context("SIZE")?;
    let reps: usize = a[2].parse().context("REPS")?;
    let m = bench::measure::run_case(&a[0], size, reps, Path::new(&a[3]))?;
    println!(
        "{}",
        json!({
            "times_s": m.times_s,
            "maxrss_kib": bench::peak_rss_kib().unwrap_or(0),
            "info": m.info,
        })
    );
    Ok(())
}

fn report(opts: &Opts) -> Result<()> {
    let root = workspace_root();
    let dir = root.join("target/bench-report/inputs");
    std::fs::create_dir_all(&dir)?;
    std::fs::create_dir_all(&opts.png_dir)?;
    let mut ctx = Ctx {
        exe: std::env::current_exe()?,
        dir: dir.clone(),
        t0: Instant::now(),
        load: Vec::new(),
        log: Vec::new(),
    };
    let started = cmd_out("date", &["-u", "+%Y-%m-%d %H:%M:%S UTC"]);
    let load_start = loadavg();
    ctx.note("start");
    let q = opts.quick;
    let rounds = if q { 1 } else { 3 };
    let sz = |full: usize, small: usize| if q { small } else { full };

    // ---- comparisons with the peers ------------------------------------------------------
    let mut comps: Vec<Comparison> = Vec::new();
    let plan: Vec<Planned> = vec![
        (
            "sl4-graph LM vs gtsam (Pose3)",
            "gtsam's sphere2500.txt (2500 Pose3 nodes, odometry start)",
            "sl4_lm",
            0,
            1,
            vec![Who::Ours("sl4_lm"), Who::Peer("gtsam 4.3 LM (Pose3)")],
        ),
        (
            "sl4-graph LM vs gtsam (SL(4))",
            "SL(4) ring, {n} nodes, a loop closure every 10 (gtsam.SL4, fastSyncSL4 start)",
            "sl4_lm",
            sz(2000, 200),
            2,
            vec![Who::Ours("sl4_lm"), Who::Peer("gtsam 4.3 LM (SL4)")],
        ),
        (
            "GMM split vs scikit-learn",
            "1-D bimodal, {n} points",
            "gmm",
            sz(10_000, 2000),
            20,
            vec![Who::Ours("gmm"), Who::Peer("scikit-learn GaussianMixture")],
        ),
        (
            "GMM split vs linfa",
            "1-D bimodal, {n} points",
            "gmm",
            sz(10_000, 2000),
            20,
            vec![Who::Ours("gmm"), Who::Ours("gmm_linfa")],
        ),
        (
            "Louvain vs networkx",
            "places-like graph, {n} nodes (no walls)",
            "louvain",
            sz(10_000, 900),
            5,
            vec![
                Who::Ours("louvain"),
                Who::Peer("networkx louvain_communities"),
            ],
        ),
        (
            "Dijkstra vs networkx",
            "places-like graph of about {n} nodes in rooms of 20 x 20 with doors, corner to corner",
            "dijkstra",
            sz(20_000, 900),
            20,
            vec![
                Who::Ours("dijkstra"),
                Who::Peer("networkx single_source_dijkstra"),
            ],
        ),
        (
            "vMF fit vs scipy",
            "1000 samples, d = 64, kappa 40",
            "vmf_fit",
            64,
            20,
            vec![Who::Ours("vmf_fit"), Who::Peer("scipy vonmises_fisher.fit")],
        ),
        (
            "Plane RANSAC vs open3d",
            "{n} points, 60 % floor",
            "plane",
            sz(100_000, 10_000),
            10,
            vec![Who::Ours("plane"), Who::Peer("open3d segment_plane")],
        ),
        (
            "Oriented box (PCA) vs open3d",
            "{n} points on a box surface",
            "obb_pca",
            sz(20_000, 2000),
            10,
            vec![
                Who::Ours("obb_pca"),
                Who::Peer("open3d get_oriented_bounding_box"),
            ],
        ),
        (
            "Oriented box (minimal) vs open3d",
            "{n} points on a box surface",
            "obb_min",
            sz(20_000, 2000),
            10,
            vec![
                Who::Ours("obb_min"),
                Who::Peer("open3d get_minimal_oriented_bounding_box"),
            ],
        ),
        (
            "LK tracker vs OpenCV",
            "1000 points, 518 x 294, pyramids built in the call",
            "lk",
            0,
            10,
            vec![Who::Ours("lk"), Who::Peer("OpenCV calcOpticalFlowPyrLK")],
        ),
    ];
    for (name, input, case, size, reps, who) in plan {
        let mut runs = ctx.compare(case, size, reps, rounds, &who)?;
        let peer = runs.pop().unwrap_or_default();
        let ours = runs.pop().unwrap_or_default();
        let peer_name = match &who[1] {
            Who::Peer(n) => (*n).to_string(),
            Who::Ours(_) => "linfa-clustering 0.8.1 GaussianMixtureModel (Rust)".to_string(),
        };
        let case_for_agreement = match &who[1] {
            Who::Ours(c) => (*c).to_string(),
            Who::Peer(_) => case.to_string(),
        };
        comps.push(Comparison {
            name: name.to_string(),
            input: input.replace("{n}", &size.to_string()),
            peer_name,
            case: case_for_agreement,
            ours,
            peer,
        });
    }

    // ---- single figures against the issues' targets ----------------------------------------
    let mut figures: Vec<(String, String, Run)> = Vec::new();
    let fig_plan: Vec<(&str, usize, usize)> = vec![
        ("vmf_fit_batch", sz(10_000, 500), 5),
        ("minilm", 0, 20),
        ("ground_head", 0, if q { 1 } else { 3 }),
        ("region_query", sz(10_000, 1000), 10),
        ("region_query_prepared", sz(10_000, 1000), 10),
        ("object_query", sz(10_000, 500), 10),
        ("segmented_keyframe", sz(32, 4), 10),
        ("places_integrate", 0, if q { 1 } else { 5 }),
        ("render", 0, 20),
    ];
    for (case, size, reps) in fig_plan {
        ctx.note(&format!("{case} size {size}"));
        let v = ctx.run_once(&Who::Ours(case), case, size, reps)?;
        let mut r = Run::default();
        r.add(&v);
        let desc = bench::measure::CASES
            .iter()
            .find(|c| c.0 == case)
            .map_or("", |c| c.1)
            .replace("SIZE", &size.to_string());
        figures.push((case.to_string(), desc, r));
    }

    // ---- scaling curves ---------------------------------------------------------------------
    let mut curves: Vec<Curve> = Vec::new();
    let mut scale_rss: Vec<(String, usize, u64)> = Vec::new();
    // region query vs places
    {
        let sizes: Vec<usize> = if q {
            vec![1000, 3000]
        } else {
            vec![1000, 3000, 10_000, 30_000, 100_000]
        };
        let mut x = Vec::new();
        let mut y = Vec::new();
        for &n in &sizes {
            ctx.note(&format!("scaling region_query {n}"));
            let reps = if n >= 30_000 { 3 } else { 10 };
            let v = ctx.run_once(&Who::Ours("region_query"), "region_query", n, reps)?;
            let mut r = Run::default();
            r.add(&v);
            x.push(f(&r.info["places"]));
            y.push(r.median());
            scale_rss.push(("region_query".into(), n, r.rss_kib));
        }
        let fit = loglog_fit(&x, &y);
        curves.push(Curve {
            title: "Region query vs number of places (d = 512)".into(),
            png: "region_query_scaling.png".into(),
            xlabel: "places".into(),
            series: vec![("ours: regions::query".into(), x, y, fit)],
            note: "one process per size; median of 10 repetitions (3 from 30k places)".into(),
        });
    }
    // object query vs keyframes
    {
        let sizes: Vec<usize> = if q {
            vec![500, 1000]
        } else {
            vec![1000, 3000, 10_000, 30_000, 100_000]
        };
        let mut x = Vec::new();
        let mut y = Vec::new();
        for &n in &sizes {
            ctx.note(&format!("scaling object_query {n}"));
            let reps = if n >= 30_000 { 5 } else { 10 };
            let v = ctx.run_once(&Who::Ours("object_query"), "object_query", n, reps)?;
            let mut r = Run::default();
            r.add(&v);
            x.push(n as f64);
            y.push(r.median());
            scale_rss.push(("object_query".into(), n, r.rss_kib));
        }
        let fit = loglog_fit(&x, &y);
        curves.push(Curve {
            title: "Object query (cache miss) vs keyframes (d = 1024)".into(),
            png: "object_query_scaling.png".into(),
            xlabel: "keyframes".into(),
            series: vec![("ours: ObjectMemory::query, empty segmenter".into(), x, y, fit)],
            note: "one process per size (its store built first on tmpfs, /dev/shm, not timed); median of 10 repetitions (5 from 30k)".into(),
        });
    }
    // SL(4) optimization vs nodes, ours and gtsam alternately per size
    {
        let sizes: Vec<usize> = if q {
            vec![100, 300]
        } else {
            vec![100, 300, 1000, 3000, 10_000]
        };
        let (mut x, mut yo, mut yg) = (Vec::new(), Vec::new(), Vec::new());
        let mut errs = Vec::new();
        for &n in &sizes {
            let reps = sl4_reps(n);
            ctx.note(&format!("scaling sl4_lm {n}"));
            let runs = ctx.compare(
                "sl4_lm",
                n,
                reps,
                1,
                &[Who::Ours("sl4_lm"), Who::Peer("gtsam")],
            )?;
            x.push(n as f64);
            yo.push(runs[0].median());
            yg.push(runs[1].median());
            scale_rss.push(("sl4_lm (ours)".into(), n, runs[0].rss_kib));
            scale_rss.push(("sl4_lm (gtsam)".into(), n, runs[1].rss_kib));
            errs.push(format!("{n}: {}", agreement("sl4_lm", &runs[0], &runs[1])));
        }
        let (fo, fg) = (loglog_fit(&x, &yo), loglog_fit(&x, &yg));
        curves.push(Curve {
            title: "SL(4) Levenberg-Marquardt vs nodes (ring, loop closure every 10 nodes)".into(),
            png: "sl4_scaling.png".into(),
            xlabel: "nodes".into(),
            series: vec![
                ("ours: sl4-graph".into(), x.clone(), yo, fo),
                ("gtsam 4.3 (SL4)".into(), x, yg, fg),
            ],
            note: format!(
                "one process per size and side, ours then gtsam, each after one warm-up call; repetitions per size: {}. Final errors: {}",
                sizes.iter().map(|&n| format!("{n} nodes: {}", sl4_reps(n))).collect::<Vec<_>>().join(", "),
                errs.join("; ")
            ),
        });
    }
    // vMF fit vs dimension (scipy for d <= 64)
    {
        let dims_ours: Vec<usize> = if q {
            vec![4, 16, 64]
        } else {
            vec![4, 16, 64, 256, 1024, 4096]
        };
        let dims_scipy: Vec<usize> = if q { vec![4, 64] } else { vec![4, 16, 64] };
        let (mut xo, mut yo, mut xs, mut ys) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &d in &dims_ours {
            ctx.note(&format!("scaling vmf_fit d={d}"));
            let who: Vec<Who> = if dims_scipy.contains(&d) {
                vec![Who::Ours("vmf_fit"), Who::Peer("scipy")]
            } else {
                vec![Who::Ours("vmf_fit")]
            };
            let runs = ctx.compare("vmf_fit", d, 10, 1, &who)?;
            xo.push(d as f64);
            yo.push(runs[0].median());
            if runs.len() > 1 {
                xs.push(d as f64);
                ys.push(runs[1].median());
            }
        }
        let (fo, fs) = (loglog_fit(&xo, &yo), loglog_fit(&xs, &ys));
        curves.push(Curve {
            title: "vMF fit (1000 samples, kappa 40) vs dimension".into(),
            png: "vmf_fit_scaling.png".into(),
            xlabel: "dimension d".into(),
            series: vec![
                ("ours: vmf::Vmf::fit".into(), xo, yo, fo),
                ("scipy vonmises_fisher.fit (d <= 64)".into(), xs, ys, fs),
            ],
            note: "one process per dimension and side; median of 10 repetitions".into(),
        });
    }

    // ---- the demo -----------------------------------------------------------------------------
    let mut demo: Option<(Value, Value)> = None;
    let mut demo_bin = root.join("target/release/foundit");
    if opts.demo {
        ctx.note("cargo build --release -p foundit");
        let st = Command::new("cargo")
            .args(["build", "--release", "-p", "foundit", "--bin", "foundit"])
            .current_dir(&root)
            .status()
            .context("cargo")?;
        let bin = std::env::var_os("CARGO_TARGET_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(|| root.join("target"))
            .join("release/foundit");
        if !st.success() {
            if !bin.exists() {
                bail!(
                    "cargo build --release -p foundit failed and there is no {}",
                    bin.display()
                );
            }
            ctx.note(&format!(
                "cargo build --release -p foundit FAILED: the demo runs the existing {}",
                bin.display()
            ));
        }
        let out = root.join("target/bench-report/demo");
        let _ = std::fs::remove_dir_all(&out);
        ctx.note("foundit demo --seed 0");
        let o = Command::new(python())
            .arg(root.join("bench/peers/rss.py"))
            .arg(root.join("target/bench-report/demo.log"))
            .arg("--")
            .arg(&bin)
            .args(["demo", "--seed", "0", "--out"])
            .arg(&out)
            .output()
            .context("run the demo")?;
        let rss: Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim())
            .context("rss.py output")?;
        if rss["rc"].as_i64() != Some(0) {
            bail!("foundit demo failed: see target/bench-report/demo.log");
        }
        let metrics: Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("metrics.json")).context("demo metrics.json")?,
        )?;
        demo = Some((rss, metrics));
        demo_bin = bin;
    }
    ctx.note("plots");

    // ---- plots ----------------------------------------------------------------------------------
    for c in &curves {
        let series: Vec<Value> = c
            .series
            .iter()
            .filter(|s| !s.1.is_empty())
            .map(|(label, x, y, fit)| {
                let label = match fit {
                    Some((b, _)) => format!("{label} (exponent {b:.2})"),
                    None => label.clone(),
                };
                json!({"label": label, "x": x, "y": y.iter().map(|v| v * 1e3).collect::<Vec<_>>(),
                       "fit": fit.map(|(b, a)| vec![b, a * 1e3])})
            })
            .collect();
        let spec = json!({
            "out": opts.png_dir.join(&c.png),
            "title": c.title, "xlabel": c.xlabel, "ylabel": "time per call (ms)",
            "series": series,
        });
        let spec_path = dir.join(format!("{}.json", c.png));
        std::fs::write(&spec_path, spec.to_string())?;
        let st = Command::new(python())
            .arg(root.join("bench/peers/plot.py"))
            .arg(&spec_path)
            .status()?;
        if !st.success() {
            bail!(
                "plot.py failed for {} (is matplotlib installed? run ./setup.sh)",
                c.png
            );
        }
    }

    // ---- BENCHMARKS.md ----------------------------------------------------------------------------
    let total_s = ctx.t0.elapsed().as_secs_f64();
    let load_end = loadavg();
    let mut md = String::new();
    let w = &mut md;
    let _ = writeln!(w, "# Benchmarks\n");
    let _ = writeln!(
        w,
        "Generated by `cargo run --release -p bench --bin report`{} on {started}, commit `{}`{}. \
         Every number below comes from that run; nothing was edited by hand. The paper's figures and \
         the issues' targets are constants, labelled as such.\n",
        if q {
            " -- --quick (SMOKE TEST: small sizes, one round)"
        } else {
            ""
        },
        cmd_out("git", &["rev-parse", "--short", "HEAD"]),
        git_state()
    );
    let _ = writeln!(w, "- Machine: {}.", hardware());
    let _ = writeln!(
        w,
        "- `{}`; Python peers from `.venv` ({}).",
        cmd_out("rustc", &["-V"]),
        versions_line(&comps)
    );
    let maxload = ctx.load.iter().map(|l| l[0]).fold(0.0, f64::max);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let sharing = if maxload > cores as f64 + 0.2 {
        format!(
            "The 1-min load went above the machine's {cores} cores: other work shared it during the run, so absolute times are noisy"
        )
    } else {
        format!(
            "The 1-min load stayed within the machine's {cores} cores (the report runs one measurement process at a time, beside its own driver)"
        )
    };
    let _ = writeln!(
        w,
        "- Load average (1 / 5 / 15 min) at start {}, at end {}; the highest 1-min value sampled between measurements: {maxload:.2}. \
         {sharing}; the ratios pair ours and the peer within the same minutes.",
        fmt_load(load_start),
        fmt_load(load_end)
    );
    let _ = writeln!(w, "- The whole report took {:.1} min.\n", total_s / 60.0);
    let _ = writeln!(w, "## Method\n");
    let _ = writeln!(
        w,
        "Each measurement runs in its own process: `report measure CASE SIZE REPS DIR` for ours (release build), \
         `bench/peers/peers.py CASE REPS FILES` for a peer, both on the same input files that `bench::measure::prepare_peer` \
         writes from the shared builders of `bench/src/inputs.rs`. A process does one warm-up call, then REPS repetitions; \
         calls shorter than 5 ms are batched so that a repetition lasts at least 5 ms. A comparison runs {rounds} rounds, \
         ours then the peer in each, so the two alternate; the table gives the median per-call time over all repetitions \
         of all rounds and the ratio of the medians, **ours / peer (below 1: ours is faster)**. Building the inputs and \
         importing Python modules is not timed. Peak memory is the process's resident-set high-water mark (`VmHWM` for ours, \
         `getrusage` `ru_maxrss` for Python, which includes the interpreter and the imported libraries), input building included.\n"
    );
    let _ = writeln!(w, "## Ours vs the peers\n");
    let _ = writeln!(
        w,
        "| comparison | input | peer | ours (median) | peer (median) | **ours / peer** | same result? | peak RSS ours / peer | repetitions ours / peer |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|---|---|---|---|");
    for c in &comps {
        let _ = writeln!(
            w,
            "| {} | {} | {} | {} | {} | **{:.3}** | {} | {} / {} | {} / {} |",
            c.name,
            c.input,
            c.peer_name,
            fmt_s(c.ours.median()),
            fmt_s(c.peer.median()),
            c.ours.median() / c.peer.median(),
            agreement(&c.case, &c.ours, &c.peer),
            fmt_mib(c.ours.rss_kib),
            fmt_mib(c.peer.rss_kib),
            c.ours.times.len(),
            c.peer.times.len(),
        );
    }
    if let Some(lk) = comps.iter().find(|c| c.case == "lk") {
        let t = f(&lk.ours.info["track_only_median_s"]);
        let _ = writeln!(
            w,
            "\nLK: OpenCV builds its pyramids inside `calcOpticalFlowPyrLK`, so ours is timed with both pyramids built in the call; \
             our tracking alone on prebuilt pyramids takes {} (the issue's target for tracking 1000 corners: 3 ms).",
            fmt_s(t)
        );
    }
    let _ = writeln!(
        w,
        "\nNotes: gtsam and sl4-graph run Levenberg-Marquardt with their default parameters from the same initial values \
         (sl4-graph holds the first node fixed; gtsam gets a 1e-6 prior on it). scikit-learn and networkx are pure \
         Python/NumPy around compiled kernels; open3d and OpenCV are C++ and may use both cores, as may ours (rayon). \
         The plane fits use the same inlier threshold and 200 RANSAC iterations; ours scores hypotheses on a subsample \
         of 2048 points and refines by least squares, open3d scores every point.\n"
    );
    let _ = writeln!(w, "## Single figures against the issues' targets\n");
    let _ = writeln!(
        w,
        "| measurement | ours (median) | issue target | peak RSS | details |"
    );
    let _ = writeln!(w, "|---|---|---|---|---|");
    for (case, desc, r) in &figures {
        let target = TARGETS_MS
            .iter()
            .find(|t| t.0 == case)
            .map_or("—".to_string(), |t| format!("< {:.1} ms", t.1));
        let mut details: Vec<String> = r
            .info
            .iter()
            .filter(|(k, _)| k.as_str() != "next")
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        details.push(format!("{} repetitions", r.times.len()));
        let _ = writeln!(
            w,
            "| {desc} | {} | {target} | {} | {} |",
            fmt_s(r.median()),
            fmt_mib(r.rss_kib),
            details.join(", ")
        );
    }
    let _ = writeln!(w, "\n## Scaling curves\n");
    let _ = writeln!(
        w,
        "Exponent `b` of the least-squares fit `t = a n^b` in log-log space (`bench::stats::loglog_fit`).\n"
    );
    let _ = writeln!(w, "| curve | series | sizes | times | fitted exponent |");
    let _ = writeln!(w, "|---|---|---|---|---|");
    for c in &curves {
        for (label, x, y, fit) in &c.series {
            if x.is_empty() {
                continue;
            }
            let xs: Vec<String> = x.iter().map(|v| format!("{v:.0}")).collect();
            let ys: Vec<String> = y.iter().map(|v| fmt_s(*v)).collect();
            let _ = writeln!(
                w,
                "| {} | {label} | {} | {} | {} |",
                c.title,
                xs.join(", "),
                ys.join(", "),
                fit.map_or("n/a".into(), |(b, _)| format!("**{b:.2}**"))
            );
        }
    }
    for c in &curves {
        let rel = opts
            .png_dir
            .join(&c.png)
            .strip_prefix(opts.out_md.parent().unwrap_or(&root))
            .map(|p| p.display().to_string())
            .unwrap_or_else(|_| opts.png_dir.join(&c.png).display().to_string());
        let _ = writeln!(
            w,
            "\n### {}\n\n![{}]({rel})\n\n{}.",
            c.title, c.title, c.note
        );
    }
    let _ = writeln!(
        w,
        "\n## Pipeline timing per submap: the demo beside the paper\n"
    );
    match &demo {
        Some((rss, metrics)) => {
            let t = &metrics["timing_ms_per_submap"];
            let _ = writeln!(
                w,
                "`{} demo --seed 0` (the sim apartment with the oracles: its GFM stage is the sim's GFM oracle \
                 reading ground-truth depth, not VGGT) on this machine ({}) vs the paper's table (FOUND-IT, **RTX 3090**; \
                 constants from the paper):\n",
                demo_bin.strip_prefix(&root).unwrap_or(&demo_bin).display(),
                hardware()
            );
            let _ = writeln!(
                w,
                "| component | ours, per submap (this run) | paper, per submap (RTX 3090) | ours / paper |"
            );
            let _ = writeln!(w, "|---|---|---|---|");
            let (mut so, mut sp) = (0.0, 0.0);
            for (key, label, paper) in PAPER_TIMING_MS {
                let ours = f(&t[*key]);
                so += ours;
                sp += paper;
                let _ = writeln!(
                    w,
                    "| {label} (`{key}`) | {ours:.1} ms | {paper:.0} ms | {:.3} |",
                    ours / paper
                );
            }
            let _ = writeln!(w, "| total | {so:.1} ms | {sp:.0} ms | {:.3} |", so / sp);
            let _ = writeln!(
                w,
                "\nDemo wall time {:.1} s, peak RSS {} (getrusage of the demo process). Demo metrics of the same run: objects strict recall {:.3}, \
                 rooms precision / recall {:.3} / {:.3}, ATE {:.3} m.",
                f(&rss["wall_s"]),
                fmt_mib(rss["maxrss_kib"].as_u64().unwrap_or(0)),
                f(&metrics["objects"]["strict_recall"]),
                f(&metrics["rooms"]["precision"]),
                f(&metrics["rooms"]["recall"]),
                f(&metrics["trajectory"]["ate_rmse_m"]),
            );
        }
        None => {
            let _ = writeln!(w, "The demo was not run (`--no-demo`).");
        }
    }
    let _ = writeln!(w, "\n## Peak memory of every benchmark\n");
    let _ = writeln!(w, "| benchmark | size | peak RSS |");
    let _ = writeln!(w, "|---|---|---|");
    for c in &comps {
        let _ = writeln!(
            w,
            "| {} (ours) | {} | {} |",
            c.name,
            c.input,
            fmt_mib(c.ours.rss_kib)
        );
        let _ = writeln!(
            w,
            "| {} ({}) | {} | {} |",
            c.name,
            c.peer_name,
            c.input,
            fmt_mib(c.peer.rss_kib)
        );
    }
    for (case, desc, r) in &figures {
        let _ = writeln!(w, "| {case} | {desc} | {} |", fmt_mib(r.rss_kib));
    }
    for (name, n, kib) in &scale_rss {
        let _ = writeln!(w, "| {name} (scaling) | {n} | {} |", fmt_mib(*kib));
    }
    if let Some((rss, _)) = &demo {
        let _ = writeln!(
            w,
            "| foundit demo --seed 0 | whole run | {} |",
            fmt_mib(rss["maxrss_kib"].as_u64().unwrap_or(0))
        );
    }
    let _ = writeln!(w, "\n## Run log\n\n```");
    for l in &ctx.log {
        let _ = writeln!(w, "{l}");
    }
    let _ = writeln!(w, "```");
    if let Some(p) = opts.out_md.parent() {
        std::fs::create_dir_all(p)?;
    }
    std::fs::write(&opts.out_md, md)?;
    eprintln!(
        "wrote {} ({:.1} min)",
        opts.out_md.display(),
        total_s / 60.0
    );
    Ok(())
}

/// Repetitions of the SL(4) scaling run at `n` nodes (a single one at 10k nodes).
fn sl4_reps(n: usize) -> usize {
    match n {
        0..=1000 => 3,
        1001..=3000 => 2,
        _ => 1,
    }
}

/// Whether `bench/` (the code of this report) matches the commit, and how many other files of the
/// shared working tree differ from it.
fn git_state() -> String {
    let ours = cmd_out(
        "git",
        &[
            "status",
            "--porcelain",
            "--untracked-files=no",
            "--",
            "bench",
            // the report's own plots are rewritten by this run before this check
            ":(exclude)bench/report",
        ],
    );
    let ours = if ours.is_empty() {
        "`bench/` as committed".to_string()
    } else {
        "`bench/` WITH UNCOMMITTED CHANGES".to_string()
    };
    let all = cmd_out("git", &["status", "--porcelain", "--untracked-files=no"]);
    let others = all
        .lines()
        .filter(|l| !l.contains("bench/") && !l.ends_with("BENCHMARKS.md"))
        .count();
    if others == 0 {
        format!(" ({ours})")
    } else {
        format!(
            " ({ours}; {others} other tracked files of the shared working tree had uncommitted changes, built as they were)"
        )
    }
}

fn fmt_load(l: Option<[f64; 3]>) -> String {
    l.map_or("n/a".into(), |l| {
        format!("{:.2} / {:.2} / {:.2}", l[0], l[1], l[2])
    })
}

fn versions_line(comps: &[Comparison]) -> String {
    let mut all = std::collections::BTreeMap::new();
    for c in comps {
        for (k, v) in &c.peer.versions {
            all.insert(k.clone(), v.as_str().unwrap_or("?").to_string());
        }
    }
    all.iter()
        .map(|(k, v)| format!("{k} {v}"))
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_are_formatted_with_units() {
        assert_eq!(fmt_s(2.5), "2.500 s");
        assert_eq!(fmt_s(0.0125), "12.500 ms");
        assert_eq!(fmt_s(3.2e-5), "32.00 µs");
        assert_eq!(fmt_s(4e-8), "40 ns");
        assert_eq!(fmt_s(f64::NAN), "n/a");
    }

    #[test]
    fn agreement_of_plane_normals() {
        let mut a = Run::default();
        let mut b = Run::default();
        a.info.insert("normal".into(), json!([0.0, 0.0, 1.0]));
        b.info.insert("normal".into(), json!([0.0, 0.0, -1.0]));
        assert_eq!(agreement("plane", &a, &b), "normals 0.000° apart");
    }

    #[test]
    fn runs_pool_times_and_keep_the_peak() {
        let mut r = Run::default();
        r.add(&json!({"times_s": [1.0, 3.0], "maxrss_kib": 10}));
        r.add(&json!({"times_s": [2.0], "maxrss_kib": 5}));
        assert_eq!(r.median(), 2.0);
        assert_eq!(r.rss_kib, 10);
        assert_eq!(r.processes, 2);
    }
}
