//! Generates the built-in apartment world, renders its trajectory and writes the ground truth.
//!
//! ```text
//! cargo run --release -p sim --example world -- --seed 0 --out out/sim [--every 15] [--pngs 6]
//! ```
//!
//! Writes into `--out`: `world.json` (summary: rooms, doorways, objects with boxes, classes),
//! `tasks_apartment.yaml` (Clio format), `rooms_gt.json` (HOV-SG-style room point sets, 0.05 m),
//! `traversable.png` + `traversable.png.json`, `trajectory.tum`, `map.png` (top-down), and for a few
//! frames `frame_NNNNN_rgb.png`, `frame_NNNNN_depth_mm.png` (16-bit), `frame_NNNNN_labels.png`.

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Instant;

use sim::export::{
    WorldSummary, clio_tasks, room_points, write_clio_tasks, write_depth_png_mm, write_json,
    write_label_png, write_rgb_png, write_room_points, write_topdown_png, write_traversable_png,
    write_tum,
};
use sim::{Intrinsics, TrajectoryParams, World, WorldParams, render};

struct Args {
    seed: u64,
    out: PathBuf,
    every: usize,
    pngs: usize,
}

fn parse_args() -> Result<Args, String> {
    let mut a = Args {
        seed: 0,
        out: PathBuf::from("out/sim"),
        every: 15,
        pngs: 6,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{k} needs a value"));
        match k.as_str() {
            "--seed" => a.seed = val()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--out" => a.out = PathBuf::from(val()?),
            "--every" => {
                a.every = val()?.parse().map_err(|e| format!("--every: {e}"))?;
                if a.every == 0 {
                    return Err("--every must be >= 1".into());
                }
            }
            "--pngs" => a.pngs = val()?.parse().map_err(|e| format!("--pngs: {e}"))?,
            "-h" | "--help" => {
                println!("usage: world [--seed N] [--out DIR] [--every K] [--pngs N]");
                std::process::exit(0);
            }
            other => return Err(format!("unknown argument {other} (try --help)")),
        }
    }
    Ok(a)
}

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args = parse_args()?;
    std::fs::create_dir_all(&args.out)?;
    let t0 = Instant::now();
    let params = WorldParams {
        seed: args.seed,
        ..WorldParams::default()
    };
    let world = World::generate(&params)?;
    let traj = world.trajectory(&TrajectoryParams::default())?;
    let k = Intrinsics::default();
    let summary = WorldSummary::of(&world);
    write_json(&args.out.join("world.json"), &summary)?;
    write_clio_tasks(&args.out.join("tasks_apartment.yaml"), &clio_tasks(&world))?;
    write_room_points(&args.out.join("rooms_gt.json"), &room_points(&world, 0.05))?;
    write_traversable_png(&args.out.join("traversable.png"), &world.floor_grid(0.05))?;
    write_tum(&args.out.join("trajectory.tum"), &traj)?;
    write_topdown_png(&args.out.join("map.png"), &world, 0.025, &traj)?;
    write_json(&args.out.join("intrinsics.json"), &k)?;

    let picks: Vec<usize> = (0..traj.len()).step_by(args.every).collect();
    let png_every = (picks.len() / args.pngs.max(1)).max(1);
    let mut seen = BTreeSet::new();
    let mut rooms_seen = BTreeSet::new();
    let tr = Instant::now();
    for (n, &i) in picks.iter().enumerate() {
        let f = render(&world, &k, &traj[i].world_from_camera);
        seen.extend(f.instance.iter().copied().filter(|&x| x != 0));
        if let Some(r) = traj[i].room {
            rooms_seen.insert(r);
        }
        if args.pngs > 0 && n % png_every == 0 && n / png_every < args.pngs {
            let stem = format!("frame_{i:05}");
            write_rgb_png(&args.out.join(format!("{stem}_rgb.png")), &f)?;
            write_depth_png_mm(&args.out.join(format!("{stem}_depth_mm.png")), &f)?;
            write_label_png(&args.out.join(format!("{stem}_labels.png")), &f)?;
        }
    }
    let render_s = tr.elapsed().as_secs_f64();
    let path_len: f64 = traj
        .windows(2)
        .map(|w| {
            (w[1].world_from_camera.translation.vector - w[0].world_from_camera.translation.vector)
                .norm()
        })
        .sum();
    println!("sim world (seed {}) -> {}", args.seed, args.out.display());
    println!(
        "  rooms: {}",
        world
            .rooms()
            .iter()
            .map(|r| r.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "  objects: {} instances of {} classes; primitives: {}; traversable area: {:.1} m^2",
        world.objects().len(),
        world.classes().len(),
        world.primitives().len(),
        summary.traversable_area_m2
    );
    println!(
        "  trajectory: {} poses, {:.1} s, {:.1} m, rooms visited {}/{}",
        traj.len(),
        traj.last().map(|p| p.t).unwrap_or(0.0),
        path_len,
        rooms_seen.len(),
        world.rooms().len()
    );
    println!(
        "  rendered {} frames ({}x{}) in {:.1} s = {:.1} frames/s; objects seen {}/{}",
        picks.len(),
        k.width,
        k.height,
        render_s,
        picks.len() as f64 / render_s.max(1e-9),
        seen.len(),
        world.objects().len()
    );
    println!("  total {:.1} s", t0.elapsed().as_secs_f64());
    Ok(())
}
