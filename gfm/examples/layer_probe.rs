//! Layer probe: trains one ground head per GFM layer and plots test IoU per layer (paper Fig. places_layers).
//!
//! ```text
//! cargo run --release -p gfm --example layer_probe -- --model M.onnx --data DIR --layers all \
//!     [--out out/layer_probe] [--epochs 30] [--batch 8] [--lr 1e-3] [--hidden 64,32,16] [--seed 0] \
//!     [--ort /path/libonnxruntime.so] [--no-progress]
//! ```
//! `M.onnx` needs a manifest beside it (`M.toml`) with `layer_count`, `layer_outputs`, `patch_size`,
//! `special_tokens`; `DIR` is a dataset as described in `gfm::probe` (e.g. written by
//! `cargo run --release -p sim --example ground_dataset`). Writes `OUT/probe.csv`, `OUT/probe.png`,
//! `OUT/report.json`, `OUT/heads/head_layer_LLL.safetensors` and the token cache `OUT/cache/`.

use std::path::PathBuf;

use gfm::probe::{Dataset, OnnxTokenSource, ProbeConfig, run_probe, write_csv, write_plot_png};
use gfm::{Runtime, RuntimeConfig};

/// Errors of this binary (the gfm crate has no `anyhow`): messages.
type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn num<T: std::str::FromStr>(k: &str, v: String) -> Result<T>
where
    T::Err: std::fmt::Display,
{
    v.trim()
        .parse()
        .map_err(|e| format!("{k}: `{v}`: {e}").into())
}

struct Args {
    model: PathBuf,
    data: PathBuf,
    layers: Option<Vec<usize>>,
    out: PathBuf,
    epochs: usize,
    batch: usize,
    lr: f64,
    hidden: Vec<usize>,
    seed: u64,
    ort: Option<PathBuf>,
    progress: bool,
}

fn parse() -> Result<Args> {
    let mut a = Args {
        model: PathBuf::new(),
        data: PathBuf::new(),
        layers: None,
        out: PathBuf::from("out/layer_probe"),
        epochs: 30,
        batch: 8,
        lr: 1e-3,
        hidden: ground_head::HeadConfig::default().hidden,
        seed: 0,
        ort: None,
        progress: true,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{k} needs a value"));
        match k.as_str() {
            "--model" => a.model = PathBuf::from(val()?),
            "--data" => a.data = PathBuf::from(val()?),
            "--layers" => {
                let v = val()?;
                a.layers = if v == "all" {
                    None
                } else {
                    Some(
                        v.split(',')
                            .map(|s| num("--layers (all or a list like 0,5,17)", s.to_string()))
                            .collect::<Result<_>>()?,
                    )
                };
            }
            "--out" => a.out = PathBuf::from(val()?),
            "--epochs" => a.epochs = num(&k, val()?)?,
            "--batch" => a.batch = num(&k, val()?)?,
            "--lr" => a.lr = num(&k, val()?)?,
            "--hidden" => {
                a.hidden = val()?
                    .split(',')
                    .map(|s| num("--hidden", s.to_string()))
                    .collect::<Result<_>>()?
            }
            "--seed" => a.seed = num(&k, val()?)?,
            "--ort" => a.ort = Some(PathBuf::from(val()?)),
            "--no-progress" => a.progress = false,
            "-h" | "--help" => {
                println!(
                    "usage: layer_probe --model M.onnx --data DIR [--layers all|0,1,..] [--out DIR] [--epochs N] [--batch N] [--lr X] [--hidden 64,32,16] [--seed N] [--ort LIB] [--no-progress]"
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other} (try --help)").into()),
        }
    }
    if a.model.as_os_str().is_empty() || a.data.as_os_str().is_empty() {
        return Err("--model and --data are required (try --help)".into());
    }
    Ok(a)
}

fn main() -> Result<()> {
    let a = parse()?;
    let runtime = Runtime::new(RuntimeConfig {
        library_path: a.ort.clone(),
        ..RuntimeConfig::default()
    })
    .map_err(|e| {
        format!("ONNX Runtime: {e} (set ORT_DYLIB_PATH or --ort; ./setup.sh installs one)")
    })?;
    let model = runtime
        .load(&a.model)
        .map_err(|e| format!("loading {}: {e}", a.model.display()))?;
    let len = std::fs::metadata(&a.model).map(|m| m.len()).unwrap_or(0);
    let source = OnnxTokenSource::new(model, format!("{}:{len}", a.model.display()))?;
    let ds = Dataset::open(&a.data)?;
    std::fs::create_dir_all(&a.out)?;
    let mut config = ProbeConfig::new(a.out.join("cache"));
    config.layers = a.layers;
    config.hidden = a.hidden;
    config.heads_dir = Some(a.out.join("heads"));
    config.train.epochs = a.epochs;
    config.train.batch_size = a.batch;
    config.train.learning_rate = a.lr;
    config.train.seed = a.seed;
    config.train.progress = a.progress;
    let report = run_probe(&source, &ds, &config)?;
    for r in &report.layers {
        let star = if r.layer == report.best_layer {
            " *"
        } else {
            ""
        };
        println!(
            "layer {:3}  C {:5}  test IoU {:.4}  val IoU {:.4}  epochs {:3}  {:.1} s{star}",
            r.layer, r.channels, r.test_iou, r.val_iou, r.epochs, r.train_seconds
        );
    }
    write_csv(&a.out.join("probe.csv"), &report)?;
    write_plot_png(&a.out.join("probe.png"), &report)?;
    std::fs::write(
        a.out.join("report.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    println!("best layer {} -> {}", report.best_layer, a.out.display());
    Ok(())
}
