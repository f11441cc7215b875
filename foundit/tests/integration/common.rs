//! Helpers shared by the modules: the peer interpreter, the `foundit` binary, and mapping a
//! stretch of the simulator's trajectory with its oracles.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// The workspace root.
pub fn root() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The venv's Python (`FOUNDIT_PYTHON` overrides); run ./setup.sh to create it.
pub fn python() -> PathBuf {
    let p = std::env::var_os("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join(".venv/bin/python"));
    assert!(
        Path::new(&p).exists(),
        "Python peer interpreter {} not found: run ./setup.sh (or set FOUNDIT_PYTHON)",
        p.display()
    );
    p
}

/// The `foundit` binary of this build.
pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_foundit"))
}

/// Runs `foundit` with `args`.
pub fn run(args: &[&str]) -> Output {
    Command::new(bin()).args(args).output().unwrap()
}

/// Runs `foundit` with `args`, which must succeed, and parses the last line of its output.
pub fn run_json(args: &[&str]) -> Value {
    let out = run(args);
    assert!(
        out.status.success(),
        "foundit {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    serde_json::from_str(text.lines().last().unwrap()).unwrap()
}

/// Runs `foundit` with `args`, which must fail, and returns its standard error.
pub fn run_err(args: &[&str]) -> String {
    let out = run(args);
    assert!(!out.status.success(), "foundit {args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Maps `poses` of the simulated world with the GFM oracle and a hashing label embedder under
/// `config` (its camera height set to the trajectory's); returns the mapper, the drive's
/// counters and the map folder (removed when dropped).
pub fn map_sim(
    sw: &foundit::commands::SimWorld,
    poses: &[sim::TrajectoryPose],
    mut config: foundit::Config,
) -> (
    foundit::Mapper,
    foundit::source::DriveStats,
    tempfile::TempDir,
) {
    use sim::LabelEmbedder;
    let labels = sim::HashingEmbedder::new(sim::HashingEmbedder::DEFAULT_DIM).unwrap();
    let gfm = sim::GfmOracle::new(sim::GfmParams::default()).unwrap();
    let encoder = sim::EncoderOracle::new(labels.clone(), foundit::demo::demo_encoder_params(0));
    config.mapping.camera_height_m = sw.camera_height;
    let dir = tempfile::tempdir().unwrap();
    let mut mapper = foundit::Mapper::create(
        config,
        foundit::Anchoring::Projective,
        dir.path(),
        labels.dim(),
    )
    .unwrap();
    let run = foundit::sim_source::SimRun {
        world: &sw.world,
        intrinsics: sw.intrinsics,
        poses,
        gfm: Some(&gfm),
        encoder: &encoder,
        pose_book: foundit::sim_source::PoseBook::default(),
    };
    let stats = run.run(&mut mapper, |_, _| {}).unwrap();
    (mapper, stats, dir)
}
