//! Dataset readers: a TUM sequence written and read back, the real RGB-D office frame, and errors
//! that name the file and line.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code: a panic is a failed test

use std::path::Path;

use foundit::dataset::{
    CameraIntrinsics, DatasetError, open_images, open_replica, open_tum, read_depth, read_rgb,
    read_tum_trajectory, write_tum_index,
};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

fn write_png_rgb(path: &Path, w: u32, h: u32, data: &[u8]) {
    let f = std::fs::File::create(path).unwrap();
    let mut e = png::Encoder::new(std::io::BufWriter::new(f), w, h);
    e.set_color(png::ColorType::Rgb);
    e.set_depth(png::BitDepth::Eight);
    e.write_header().unwrap().write_image_data(data).unwrap();
}

fn write_png_depth(path: &Path, w: u32, h: u32, mm: &[u16]) {
    let f = std::fs::File::create(path).unwrap();
    let mut e = png::Encoder::new(std::io::BufWriter::new(f), w, h);
    e.set_color(png::ColorType::Grayscale);
    e.set_depth(png::BitDepth::Sixteen);
    let bytes: Vec<u8> = mm.iter().flat_map(|v| v.to_be_bytes()).collect();
    e.write_header().unwrap().write_image_data(&bytes).unwrap();
}

#[test]
fn tum_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let k = CameraIntrinsics {
        width: 4,
        height: 3,
        fx: 5.0,
        fy: 5.0,
        cx: 1.5,
        cy: 1.0,
        pixel_centre: memory::PixelCentre::Integer,
    };
    let mut frames = Vec::new();
    for i in 0..3 {
        let rgb = format!("rgb/{i}.png");
        let depth = format!("depth/{i}.png");
        std::fs::create_dir_all(dir.path().join("rgb")).unwrap();
        std::fs::create_dir_all(dir.path().join("depth")).unwrap();
        write_png_rgb(&dir.path().join(&rgb), 4, 3, &[i as u8 * 10; 36]);
        // 5000 units per metre: 1.0 m, and one missing pixel.
        let mut d = vec![5000u16; 12];
        d[0] = 0;
        write_png_depth(&dir.path().join(&depth), 4, 3, &d);
        let pose = Isometry3::from_parts(
            Translation3::new(i as f64, 0.5, -0.25),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.2 * i as f64, -0.3)),
        );
        frames.push((0.1 * i as f64, rgb, depth, pose));
    }
    write_tum_index(dir.path(), &frames, &k).unwrap();
    let ds = open_tum(dir.path()).unwrap();
    assert_eq!(ds.frames.len(), 3);
    assert_eq!(ds.intrinsics, Some(k));
    for (f, (_, _, _, pose)) in ds.frames.iter().zip(&frames) {
        let p = f.world_from_camera.expect("pose");
        assert!((p.translation.vector - pose.translation.vector).norm() < 1e-8);
        assert!(p.rotation.angle_to(&pose.rotation) < 1e-8);
        let (w, h, d) = read_depth(f.depth_path.as_ref().unwrap(), ds.depth_scale).unwrap();
        assert_eq!((w, h), (4, 3));
        assert!(d[0].is_nan());
        assert!((d[1] - 1.0).abs() < 1e-6);
    }
    let img = read_rgb(&ds.frames[2].rgb_path).unwrap();
    assert_eq!((img.width, img.height, img.data[0]), (4, 3, 20));
}

#[test]
fn tum_errors_name_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("rgb.txt"), "# c\n0.0 rgb/0.png\n0.1\n").unwrap();
    std::fs::write(dir.path().join("depth.txt"), "0.0 d/0.png\n").unwrap();
    let err = open_tum(dir.path()).unwrap_err();
    assert!(matches!(err, DatasetError::Line { line: 3, .. }), "{err}");
    assert!(err.to_string().contains("rgb.txt:3"), "{err}");
    std::fs::write(dir.path().join("gt.txt"), "0.0 1 2 3 0 0 0\n").unwrap();
    let err = read_tum_trajectory(&dir.path().join("gt.txt")).unwrap_err();
    assert!(
        err.to_string().contains("gt.txt:1") && err.to_string().contains("8 values"),
        "{err}"
    );
    std::fs::write(dir.path().join("gt.txt"), "0.0 1 2 nan 0 0 0 1\n").unwrap();
    assert!(read_tum_trajectory(&dir.path().join("gt.txt")).is_err());
    std::fs::write(dir.path().join("gt.txt"), "0.0 1 2 3 0 0 0 0\n").unwrap();
    let err = read_tum_trajectory(&dir.path().join("gt.txt")).unwrap_err();
    assert!(err.to_string().contains("zero quaternion"), "{err}");
    // Missing depth list.
    std::fs::write(dir.path().join("rgb.txt"), "0.0 rgb/0.png\n").unwrap();
    std::fs::remove_file(dir.path().join("depth.txt")).unwrap();
    assert!(matches!(
        open_tum(dir.path()).unwrap_err(),
        DatasetError::Io { .. }
    ));
}

#[test]
fn replica_layout() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("results")).unwrap();
    let m = "1 0 0 0.5 0 1 0 0 0 0 1 2 0 0 0 1\n";
    std::fs::write(dir.path().join("traj.txt"), format!("{m}{m}")).unwrap();
    write_png_depth(
        &dir.path().join("results/depth000000.png"),
        2,
        2,
        &[6553, 0, 13107, 0],
    );
    // A frame file must exist; its decoding is checked by read_rgb.
    std::fs::write(dir.path().join("results/frame000000.jpg"), b"not a jpeg").unwrap();
    std::fs::write(
        dir.path().join("cam_params.json"),
        r#"{"camera": {"w": 2, "h": 2, "fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5, "scale": 6553.5}}"#,
    )
    .unwrap();
    let ds = open_replica(dir.path()).unwrap();
    // Only frame 0 exists on disk.
    assert_eq!(ds.frames.len(), 1);
    assert_eq!(ds.intrinsics.unwrap().width, 2);
    let p = ds.frames[0].world_from_camera.unwrap();
    assert!((p.translation.vector - Vector3::new(0.5, 0.0, 2.0)).norm() < 1e-12);
    let (_, _, d) = read_depth(ds.frames[0].depth_path.as_ref().unwrap(), ds.depth_scale).unwrap();
    assert!((d[0] - 6553.0 / 6553.5).abs() < 1e-6 && d[1].is_nan());
    let err = read_rgb(&ds.frames[0].rgb_path).unwrap_err();
    assert!(err.to_string().contains("frame000000.jpg"), "{err}");
    // A depth scale that is not a positive number is an error naming the file.
    for bad in ["0.0", "-5000.0"] {
        std::fs::write(
            dir.path().join("cam_params.json"),
            format!(
                r#"{{"camera": {{"w": 2, "h": 2, "fx": 1.0, "fy": 1.0, "cx": 0.5, "cy": 0.5, "scale": {bad}}}}}"#
            ),
        )
        .unwrap();
        let err = open_replica(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("cam_params.json") && err.contains("camera.scale"),
            "{err}"
        );
    }
    // A short matrix row is an error with its line.
    std::fs::write(dir.path().join("traj.txt"), format!("{m}1 0 0\n")).unwrap();
    let err = open_replica(dir.path()).unwrap_err();
    assert!(err.to_string().contains("traj.txt:2"), "{err}");
}

#[test]
fn the_real_office_frame_reads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/rgbd-office");
    let rgb = read_rgb(&dir.join("rgb.png")).unwrap();
    assert_eq!((rgb.width, rgb.height), (640, 480));
    let (w, h, d) = read_depth(&dir.join("depth.png"), 1000.0).unwrap();
    assert_eq!((w, h), (640, 480));
    let valid: Vec<f32> = d.into_iter().filter(|v| v.is_finite()).collect();
    assert!(valid.len() > 100_000, "most pixels have depth");
    let mean = valid.iter().sum::<f32>() / valid.len() as f32;
    assert!(
        (0.5..5.0).contains(&mean),
        "an office is metres deep, got {mean}"
    );
    // A depth PNG is not an RGB image and vice versa.
    assert!(read_depth(&dir.join("rgb.png"), 1000.0).is_err());
    let imgs = open_images(&dir).unwrap();
    assert_eq!(imgs.frames.len(), 2);
}
