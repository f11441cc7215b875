//! Cross-check of the plane fit against open3d's `segment_plane` on the real RGB-D office frame
//! (`/work/shared/data/rgbd-office`, Debian mrpt-common `tests_rgbd.rawlog`). Tolerance: normals within
//! 1 degree.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::path::PathBuf;
use std::process::Command;

use nalgebra::{Point3, Vector3};
use places::{PlaneFitParams, fit_plane};

fn data_dir() -> PathBuf {
    std::env::var_os("FOUNDIT_RGBD_OFFICE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/work/shared/data/rgbd-office"))
}

fn python() -> PathBuf {
    let p = std::env::var_os("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"))
        });
    assert!(
        p.exists(),
        "python peer interpreter {} missing: run ./setup.sh",
        p.display()
    );
    p
}

fn num(json: &str, key: &str) -> f64 {
    let v: serde_json::Value = serde_json::from_str(json).unwrap();
    v[key].as_f64().unwrap()
}

/// Back-projects the uint16 depth PNG (mm) with the integer-pixel pinhole of intrinsics.json.
fn office_points() -> Vec<Point3<f64>> {
    let dir = data_dir();
    let k: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("intrinsics.json")).unwrap())
            .unwrap();
    let (fx, fy, cx, cy, scale) = (
        k["fx"].as_f64().unwrap(),
        k["fy"].as_f64().unwrap(),
        k["cx"].as_f64().unwrap(),
        k["cy"].as_f64().unwrap(),
        k["depth_scale"].as_f64().unwrap(),
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(dir.join("depth.png")).unwrap(),
    ));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0u8; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
    assert_eq!(info.color_type, png::ColorType::Grayscale);
    let (w, h) = (info.width as usize, info.height as usize);
    let mut pts = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let i = 2 * (v * w + u);
            let d = u16::from_be_bytes([buf[i], buf[i + 1]]);
            if d > 0 {
                let z = d as f64 / scale;
                pts.push(Point3::new(
                    (u as f64 - cx) * z / fx,
                    (v as f64 - cy) * z / fy,
                    z,
                ));
            }
        }
    }
    pts
}

#[test]
fn dominant_plane_matches_open3d_segment_plane() {
    let thr = 0.02;
    let pts = office_points();
    let params = PlaneFitParams {
        inlier_threshold: thr,
        min_inlier_fraction: 0.1,
        iterations: 500,
        ..PlaneFitParams::default()
    };
    let fit = fit_plane(&pts, &params).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peers/plane_open3d.py");
    let out = Command::new(python())
        .arg(script)
        .arg(data_dir())
        .arg(thr.to_string())
        .output()
        .expect("run the open3d peer (run ./setup.sh)");
    assert!(
        out.status.success(),
        "peer failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = String::from_utf8(out.stdout).unwrap();
    let line = json.lines().last().unwrap();
    let v: serde_json::Value = serde_json::from_str(line).unwrap();
    let n = v["normal"].as_array().unwrap();
    let peer = Vector3::new(
        n[0].as_f64().unwrap(),
        n[1].as_f64().unwrap(),
        n[2].as_f64().unwrap(),
    );
    assert_eq!(
        num(line, "points") as usize,
        pts.len(),
        "same back-projection"
    );
    let cos = fit.plane.normal.dot(&peer).abs().min(1.0);
    let deg = cos.acos().to_degrees();
    // offsets agree too (sign follows the normal)
    let peer_d = num(line, "offset") * fit.plane.normal.dot(&peer).signum();
    eprintln!(
        "office frame: {} points; ours n = {:?} d = {:.4} ({} / {} refine inliers, rms {:.4}); open3d n = {:?} d = {:.4} ({} inliers); angle {deg:.4} deg",
        pts.len(),
        fit.plane.normal.as_slice(),
        fit.plane.offset,
        fit.inliers,
        fit.checked,
        fit.rms,
        peer.as_slice(),
        peer_d,
        num(line, "inliers")
    );
    assert!(deg < 1.0, "normals differ by {deg} degrees");
    assert!(
        (fit.plane.offset - peer_d).abs() < 0.02,
        "offsets {} vs {peer_d}",
        fit.plane.offset
    );
}
