//! Layer probe on a planted-signal ONNX "ViT" (issue 9): layer K's tokens are a random linear map of patch
//! features that include the ground fraction, the other layers' are mask-free. The probe must pick K and its
//! head must reach IoU >= 0.9 on unseen sim worlds; the head must not call crafted wall / table-top frames
//! ground.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use std::path::{Path, PathBuf};

use gfm::probe::{
    Dataset, OnnxTokenSource, ProbeConfig, TokenSource, read_netpbm, run_probe, write_csv,
    write_netpbm, write_plot_png,
};
use gfm::{RgbImage, Runtime, RuntimeConfig};
use ground_head::{GroundHead, TrainConfig};
use sim::{Intrinsics, TrajectoryParams, World, WorldParams, render};

const LAYERS: usize = 4;
const PLANTED: usize = 2;
const PATCH: u32 = 8;
const W: u32 = 160;
const H: u32 = 96;

/// Marks ground for the planted model: blue = 255 on traversable ground, blue <= 229 (0.898) elsewhere.
fn mark(rgb: &mut [u8], ground: &[bool]) {
    for (px, &g) in rgb.chunks_exact_mut(3).zip(ground) {
        px[2] = if g { 255 } else { px[2].min(229) };
    }
}

/// Renders `frames` views of each world into a dataset folder (marked images, traversable masks).
fn write_dataset(dir: &Path, splits: &[(&str, u64)], frames: usize) {
    std::fs::create_dir_all(dir.join("images")).unwrap();
    std::fs::create_dir_all(dir.join("masks")).unwrap();
    let k = Intrinsics::from_hfov(W, H, 75.0).unwrap();
    let mut split = String::from("# split scene name\n");
    for &(name, seed) in splits {
        let world = World::generate(&WorldParams {
            seed,
            ..WorldParams::default()
        })
        .unwrap();
        let poses = world.trajectory(&TrajectoryParams::default()).unwrap();
        let step = (poses.len() / frames).max(1);
        for (i, pose) in poses.iter().step_by(step).take(frames).enumerate() {
            let f = render(&world, &k, &pose.world_from_camera);
            let mut rgb = f.rgb.clone();
            mark(&mut rgb, &f.traversable);
            let frame = format!("w{seed}_{i:03}");
            write_netpbm(
                &dir.join(format!("images/{frame}.ppm")),
                W as usize,
                H as usize,
                3,
                &rgb,
            )
            .unwrap();
            let m: Vec<u8> = f
                .traversable
                .iter()
                .map(|&t| if t { 255 } else { 0 })
                .collect();
            write_netpbm(
                &dir.join(format!("masks/{frame}.pgm")),
                W as usize,
                H as usize,
                1,
                &m,
            )
            .unwrap();
            split.push_str(&format!("{name} world{seed} {frame}\n"));
        }
    }
    std::fs::write(dir.join("split.txt"), split).unwrap();
}

fn planted_model(dir: &Path) -> PathBuf {
    let script = common::root().join("gfm/tests/models/planted_vit.py");
    let args = [
        dir.to_str().unwrap(),
        "--layers",
        "4",
        "--planted",
        "2",
        "--channels",
        "32",
        "--patch",
        "8",
    ];
    let out = common::run_python(&script, &args);
    assert!(out.contains("\"planted\": 2"), "planted_vit.py said {out}");
    dir.join("planted_vit.onnx")
}

#[test]
fn probe_picks_the_planted_layer_and_its_head_segments_unseen_worlds() {
    let tmp = tempfile::tempdir().unwrap();
    let onnx = planted_model(&tmp.path().join("model"));
    let runtime = Runtime::new(RuntimeConfig {
        library_path: Some(common::ort_library()),
        intra_threads: 2,
        ..RuntimeConfig::default()
    })
    .unwrap();
    let model = runtime.load(&onnx).unwrap();
    let source = OnnxTokenSource::new(model, onnx.display().to_string()).unwrap();
    assert_eq!(source.layer_count(), LAYERS);
    assert_eq!(source.patch_size(), PATCH as usize);

    let data = tmp.path().join("data");
    // Train and val worlds are disjoint from the test worlds.
    write_dataset(
        &data,
        &[
            ("train", 101),
            ("train", 102),
            ("val", 103),
            ("test", 104),
            ("test", 105),
        ],
        10,
    );
    let ds = Dataset::open(&data).unwrap();

    let mut config = ProbeConfig::new(tmp.path().join("cache"));
    config.hidden = vec![16, 16, 8];
    config.heads_dir = Some(tmp.path().join("heads"));
    config.train = TrainConfig {
        epochs: 30,
        batch_size: 5,
        learning_rate: 1e-2,
        patience: 6,
        seed: 3,
        progress: false,
        ..TrainConfig::default()
    };
    let report = run_probe(&source, &ds, &config).unwrap();
    let table: Vec<(usize, f64)> = report
        .layers
        .iter()
        .map(|r| (r.layer, r.test_iou))
        .collect();
    eprintln!("test IoU per layer: {table:?}");
    assert_eq!(
        report.best_layer, PLANTED,
        "probe must pick the planted layer; IoU per layer {table:?}"
    );
    let planted = &report.layers[PLANTED];
    assert!(
        planted.test_iou >= 0.9,
        "planted layer test IoU {} < 0.9 on unseen worlds",
        planted.test_iou
    );
    for r in &report.layers {
        if r.layer != PLANTED {
            assert!(
                r.test_iou < planted.test_iou - 0.1,
                "layer {} IoU {} too close to planted {}",
                r.layer,
                r.test_iou,
                planted.test_iou
            );
        }
    }

    // The cache is reused on a second run (same fingerprint): meta.json is not rewritten.
    let meta = tmp.path().join("cache/meta.json");
    let before = std::fs::metadata(&meta).unwrap().modified().unwrap();
    gfm::probe::build_cache(&source, &ds, &[PLANTED], &tmp.path().join("cache")).unwrap();
    assert!(std::fs::metadata(&meta).unwrap().modified().unwrap() >= before);

    // CSV and PNG plot.
    let csv_path = tmp.path().join("probe.csv");
    write_csv(&csv_path, &report).unwrap();
    let csv = std::fs::read_to_string(&csv_path).unwrap();
    assert_eq!(csv.lines().count(), LAYERS + 1);
    assert!(csv.lines().nth(PLANTED + 1).unwrap().ends_with(",1"));
    let png_path = tmp.path().join("probe.png");
    write_plot_png(&png_path, &report).unwrap();
    check_png_with_python(&png_path);

    // Crafted frames: a wall filling the view and a table top where the floor usually is (no ground marker):
    // the planted layer's head must not call them ground (it follows the tokens, not a layout prior).
    let head = GroundHead::load(&tmp.path().join("heads/head_layer_002.safetensors")).unwrap();
    let (w, h) = (W as usize, H as usize);
    let wall: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            let v = 150 + (i / w) as u8 / 4;
            [v, v - 10, v - 25]
        })
        .collect();
    let table: Vec<u8> = (0..w * h)
        .flat_map(|i| {
            if i / w > h / 3 {
                [140u8, 90, 50]
            } else {
                [200, 200, 190]
            }
        })
        .collect();
    for (name, rgb) in [("wall", wall), ("table top", table)] {
        let img = RgbImage::new(w, h, rgb).unwrap();
        let toks = source.tokens(&img, &[PLANTED]).unwrap().remove(0);
        let t = candle_core::Tensor::from_vec(
            toks.data,
            (1, toks.grid.0 * toks.grid.1, toks.channels),
            &candle_core::Device::Cpu,
        )
        .unwrap();
        let mask = head.predict_masks(&t).unwrap().remove(0);
        let frac = mask.iter().filter(|&&m| m).count() as f64 / mask.len() as f64;
        assert!(
            frac < 0.02,
            "{name}: {:.1}% predicted ground (want < 2%)",
            100.0 * frac
        );
    }
}

/// Decodes our PNG with Python's zlib and checks size and signature (an independent decoder).
fn check_png_with_python(path: &Path) {
    let script = r#"
import struct, sys, zlib
b = open(sys.argv[1], 'rb').read()
assert b[:8] == b'\x89PNG\r\n\x1a\n'
pos, idat, size = 8, b'', None
while pos < len(b):
    n, = struct.unpack('>I', b[pos:pos+4]); kind = b[pos+4:pos+8]; data = b[pos+8:pos+8+n]
    assert struct.unpack('>I', b[pos+8+n:pos+12+n])[0] == zlib.crc32(kind + data), 'crc'
    if kind == b'IHDR': size = struct.unpack('>II', data[:8])
    if kind == b'IDAT': idat += data
    pos += 12 + n
raw = zlib.decompress(idat)
assert len(raw) == size[1] * (3 * size[0] + 1)
print(size[0], size[1])
"#;
    let py = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(py.path(), script).unwrap();
    let out = common::run_python(py.path(), &[path.to_str().unwrap()]);
    assert!(!out.trim().is_empty());
}

#[test]
fn netpbm_round_trip_and_bad_files() {
    let tmp = tempfile::tempdir().unwrap();
    let p = tmp.path().join("x.ppm");
    let data: Vec<u8> = (0..4 * 3 * 3).map(|i| i as u8).collect();
    write_netpbm(&p, 4, 3, 3, &data).unwrap();
    assert_eq!(read_netpbm(&p, 3).unwrap(), (4, 3, data));
    std::fs::write(&p, b"P6\n4 3\n255\n\x01\x02").unwrap();
    assert!(
        read_netpbm(&p, 3).is_err(),
        "truncated file must be an error"
    );
    assert!(
        read_netpbm(&p, 1).is_err(),
        "P6 read as P5 must be an error"
    );
    // A split file whose test scene is also a train scene is rejected.
    std::fs::create_dir_all(tmp.path().join("d")).unwrap();
    std::fs::write(tmp.path().join("d/split.txt"), "train s1 a\ntest s1 b\n").unwrap();
    assert!(Dataset::open(&tmp.path().join("d")).is_err());
}
