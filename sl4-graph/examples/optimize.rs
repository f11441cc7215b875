//! Optimizes a graph file (g2o SE3:QUAT, TORO EDGE3/VERTEX3, or SL(4)) and prints one JSON line.
//!
//! `cargo run --release -p sl4-graph --example optimize -- FILE [--out OUT] [--gauss-newton] [--init file|sync]`

use sl4_graph::io::{read_graph, write_graph};
use sl4_graph::problem::Problem;
use sl4_graph::{LmParams, Method, Optimizer};
use std::time::Instant;

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let mut file = None;
    let mut out = None;
    let mut params = LmParams::default();
    let mut sync = false;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = Some(args.next().ok_or("--out needs a file name")?),
            "--gauss-newton" => params.method = Method::GaussNewton,
            "--init" => match args.next().as_deref() {
                Some("sync") => sync = true,
                Some("file") => sync = false,
                _ => return Err("--init takes `file` or `sync`".into()),
            },
            "-h" | "--help" => {
                println!("usage: optimize FILE [--out OUT] [--gauss-newton] [--init file|sync]");
                return Ok(());
            }
            _ if file.is_none() => file = Some(a),
            _ => return Err(format!("unexpected argument `{a}`").into()),
        }
    }
    let file = file.ok_or("usage: optimize FILE [--out OUT]")?;
    let start = Instant::now();
    let mut problem = Problem::from_file(read_graph(&file)?)?;
    if sync {
        problem.initialize_by_sync()?;
    }
    let mut opt = Optimizer::new(params);
    let sol = opt.optimize(&problem.graph, problem.values.clone())?;
    let seconds = start.elapsed().as_secs_f64();
    println!(
        "{{\"nodes\":{},\"factors\":{},\"initial_error\":{},\"final_error\":{},\"iterations\":{},\"seconds\":{},\"termination\":\"{:?}\"}}",
        problem.values.len(),
        problem.graph.len(),
        sol.initial_error,
        sol.final_error,
        sol.iterations,
        seconds,
        sol.termination
    );
    if let Some(out) = out {
        write_graph(out, &problem.file_with_values(&sol.values))?;
    }
    Ok(())
}
