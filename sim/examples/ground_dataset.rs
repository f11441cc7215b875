//! Exports a labelled traversable-ground dataset for the layer probe (`gfm::probe`, issue 9).
//!
//! ```text
//! cargo run --release -p sim --example ground_dataset -- --out out/ground [--train 1,2,3,4] [--val 5] \
//!     [--test 6,7] [--frames 50] [--width 518] [--height 294] [--mark-ground]
//! ```
//! One world per seed (`WorldParams { seed, .. }`); train, val and test worlds are disjoint by
//! construction (a seed in two lists is an error). From each world, `--frames` views evenly spaced along
//! its default trajectory are rendered. Writes
//! - `OUT/images/<name>.ppm`: RGB (binary P6),
//! - `OUT/masks/<name>.pgm`: traversable ground (binary P5, 255 = ground),
//! - `OUT/split.txt`: `<split> <scene> <name>` per frame.
//!
//! `--mark-ground` sets blue = 255 on ground pixels and caps it at 229 elsewhere: the marker that the
//! planted-signal test model of gfm (`gfm/tests/models/planted_vit.py`) decodes.

use std::collections::BTreeSet;
use std::io::Write;
use std::path::{Path, PathBuf};

use sim::{Intrinsics, TrajectoryParams, World, WorldParams, render};

struct Args {
    out: PathBuf,
    splits: Vec<(&'static str, Vec<u64>)>,
    frames: usize,
    width: u32,
    height: u32,
    mark: bool,
}

fn seeds(k: &str, v: &str) -> Result<Vec<u64>, String> {
    v.split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse().map_err(|e| format!("{k}: `{s}`: {e}")))
        .collect()
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        out: PathBuf::from("out/ground"),
        splits: vec![
            ("train", vec![1, 2, 3, 4]),
            ("val", vec![5]),
            ("test", vec![6, 7]),
        ],
        frames: 50,
        width: Intrinsics::DEFAULT_WIDTH,
        height: Intrinsics::DEFAULT_HEIGHT,
        mark: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{k} needs a value"));
        match k.as_str() {
            "--out" => a.out = PathBuf::from(val()?),
            "--train" => a.splits[0].1 = seeds(&k, &val()?)?,
            "--val" => a.splits[1].1 = seeds(&k, &val()?)?,
            "--test" => a.splits[2].1 = seeds(&k, &val()?)?,
            "--frames" => a.frames = val()?.parse().map_err(|e| format!("--frames: {e}"))?,
            "--width" => a.width = val()?.parse().map_err(|e| format!("--width: {e}"))?,
            "--height" => a.height = val()?.parse().map_err(|e| format!("--height: {e}"))?,
            "--mark-ground" => a.mark = true,
            "-h" | "--help" => {
                println!(
                    "usage: ground_dataset [--out DIR] [--train S,..] [--val S,..] [--test S,..] [--frames N] [--width W] [--height H] [--mark-ground]"
                );
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other} (try --help)")),
        }
    }
    let mut seen = BTreeSet::new();
    for (_, list) in &a.splits {
        for s in list {
            if !seen.insert(*s) {
                return Err(format!(
                    "seed {s} is in two splits: train, val and test worlds must be disjoint"
                ));
            }
        }
    }
    if a.splits[0].1.is_empty() || a.splits[2].1.is_empty() || a.frames == 0 {
        return Err("need at least one train world, one test world and --frames >= 1".into());
    }
    Ok(a)
}

fn write_pnm(path: &Path, magic: &str, w: u32, h: u32, data: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp)?;
    write!(f, "{magic}\n{w} {h}\n255\n")?;
    f.write_all(data)?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}

fn run(a: &Args) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(a.out.join("images"))?;
    std::fs::create_dir_all(a.out.join("masks"))?;
    let k = Intrinsics::from_hfov(a.width, a.height, Intrinsics::DEFAULT_HFOV_DEG)?;
    let mut split =
        String::from("# <split> <scene> <name>; written by sim/examples/ground_dataset.rs\n");
    let mut ground_px = 0usize;
    let mut total_px = 0usize;
    for (name, list) in &a.splits {
        for &seed in list {
            let world = World::generate(&WorldParams {
                seed,
                ..WorldParams::default()
            })?;
            let poses = world.trajectory(&TrajectoryParams::default())?;
            let step = (poses.len() / a.frames).max(1);
            for (i, pose) in poses.iter().step_by(step).take(a.frames).enumerate() {
                let f = render(&world, &k, &pose.world_from_camera);
                let mut rgb = f.rgb.clone();
                if a.mark {
                    for (px, &g) in rgb.chunks_exact_mut(3).zip(&f.traversable) {
                        px[2] = if g { 255 } else { px[2].min(229) };
                    }
                }
                let frame = format!("world{seed}_{i:04}");
                write_pnm(
                    &a.out.join(format!("images/{frame}.ppm")),
                    "P6",
                    a.width,
                    a.height,
                    &rgb,
                )?;
                let mask: Vec<u8> = f
                    .traversable
                    .iter()
                    .map(|&t| if t { 255 } else { 0 })
                    .collect();
                ground_px += f.traversable.iter().filter(|&&t| t).count();
                total_px += mask.len();
                write_pnm(
                    &a.out.join(format!("masks/{frame}.pgm")),
                    "P5",
                    a.width,
                    a.height,
                    &mask,
                )?;
                split.push_str(&format!("{name} world{seed} {frame}\n"));
            }
            println!("{name}: world {seed} done");
        }
    }
    std::fs::write(a.out.join("split.txt"), split)?;
    println!(
        "wrote {} ({:.1}% ground pixels)",
        a.out.display(),
        100.0 * ground_px as f64 / total_px.max(1) as f64
    );
    Ok(())
}

fn main() {
    let code = match parse_args() {
        Ok(a) => match run(&a) {
            Ok(()) => 0,
            Err(e) => {
                eprintln!("error: {e}");
                1
            }
        },
        Err(e) => {
            eprintln!("error: {e}");
            2
        }
    };
    std::process::exit(code);
}
