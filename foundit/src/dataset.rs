//! Dataset readers: TUM RGB-D, Replica (NICE-SLAM layout) and plain image folders.
//!
//! Every reader yields [`DatasetFrame`]s in time order with an RGB image, and where the dataset has
//! them, metric depth and a ground-truth `world_from_camera` pose. Errors name the file and, for text
//! files, the line.
//!
//! - **TUM RGB-D** (`rgb.txt`, `depth.txt`, `groundtruth.txt`; lines `timestamp path` and
//!   `timestamp tx ty tz qx qy qz qw`; `#` comments): each RGB image is associated with the depth image
//!   and the pose nearest in time within [`TUM_MAX_DT`] (the TUM tools' `associate.py` default of 20 ms).
//!   Depth PNGs are 16-bit with scale 5000 (1 m = 5000). Intrinsics come from `intrinsics.json` in the
//!   folder when present (`{"width","height","fx","fy","cx","cy"}`), else the TUM ROS default
//!   (525, 525, 319.5, 239.5) for 640x480.
//! - **Replica, NICE-SLAM layout**: `results/frameNNNNNN.jpg`, `results/depthNNNNNN.png` (scale
//!   6553.5), `traj.txt` (one row-major 4x4 camera-to-world matrix per line), and `cam_params.json`
//!   (`{"camera": {"w","h","fx","fy","cx","cy","scale"}}`) in the folder or its parent; without it, the
//!   NICE-SLAM Replica defaults (1200x680, f = 600, c = (599.5, 339.5)).
//! - **Image folder**: every `.png`/`.jpg`/`.jpeg` in name order, no depth and no poses (a GFM model
//!   provides both).

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix4, Quaternion, Rotation3, Translation3, UnitQuaternion};
use serde::Deserialize;

/// Largest time difference (s) for associating TUM streams.
pub const TUM_MAX_DT: f64 = 0.02;
/// Depth scale of TUM RGB-D PNGs (units per metre).
pub const TUM_DEPTH_SCALE: f64 = 5000.0;
/// Depth scale of Replica (NICE-SLAM) PNGs (units per metre).
pub const REPLICA_DEPTH_SCALE: f64 = 6553.5;

/// Errors of the dataset readers.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// A line of a text file is malformed.
    #[error("{path}:{line}: {reason}")]
    Line {
        /// File.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// An image or JSON file is malformed.
    #[error("{path}: {reason}")]
    Format {
        /// File.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The folder holds no usable frames.
    #[error("{0}: no frames found")]
    Empty(PathBuf),
}

type Result<T> = std::result::Result<T, DatasetError>;

/// Intrinsics of a dataset: the memory crate's type, which carries its pixel-centre convention
/// (TUM and Replica publish integer-centre principal points, e.g. `cx = 319.5` for 640 columns).
pub type CameraIntrinsics = memory::Intrinsics;

/// An 8-bit RGB image, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgb8 {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// `3 * width * height` bytes.
    pub data: Vec<u8>,
}

/// One frame of a dataset.
#[derive(Debug, Clone)]
pub struct DatasetFrame {
    /// Timestamp in seconds (frame index for datasets without time).
    pub timestamp: f64,
    /// The RGB file.
    pub rgb_path: PathBuf,
    /// The depth file, if any.
    pub depth_path: Option<PathBuf>,
    /// Ground-truth pose, if any.
    pub world_from_camera: Option<Isometry3<f64>>,
}

/// A dataset: its frames, intrinsics and depth scale.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Frames in time order.
    pub frames: Vec<DatasetFrame>,
    /// Intrinsics (None for an image folder: the GFM estimates them).
    pub intrinsics: Option<CameraIntrinsics>,
    /// Depth units per metre.
    pub depth_scale: f64,
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Non-comment, non-empty lines with their 1-based numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

fn parse_f64(path: &Path, line: usize, s: &str) -> Result<f64> {
    s.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| DatasetError::Line {
            path: path.to_path_buf(),
            line,
            reason: format!("'{s}' is not a finite number"),
        })
}

/// Reads a TUM `timestamp path` list.
fn tum_list(dir: &Path, name: &str) -> Result<Vec<(f64, PathBuf)>> {
    let path = dir.join(name);
    let text = read_text(&path)?;
    let mut out = Vec::new();
    for (line, l) in data_lines(&text) {
        let mut it = l.split_whitespace();
        let (Some(t), Some(file), None) = (it.next(), it.next(), it.next()) else {
            return Err(DatasetError::Line {
                path,
                line,
                reason: "expected 'timestamp filename'".into(),
            });
        };
        out.push((parse_f64(&path, line, t)?, dir.join(file)));
    }
    Ok(out)
}

/// Reads a TUM trajectory (`timestamp tx ty tz qx qy qz qw`).
pub fn read_tum_trajectory(path: &Path) -> Result<Vec<(f64, Isometry3<f64>)>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (line, l) in data_lines(&text) {
        let v: Vec<&str> = l.split_whitespace().collect();
        if v.len() != 8 {
            return Err(DatasetError::Line {
                path: path.to_path_buf(),
                line,
                reason: format!(
                    "expected 8 values 'timestamp tx ty tz qx qy qz qw', got {}",
                    v.len()
                ),
            });
        }
        let mut x = [0.0; 8];
        for (k, s) in v.iter().enumerate() {
            x[k] = parse_f64(path, line, s)?;
        }
        let q = Quaternion::new(x[7], x[4], x[5], x[6]);
        if q.norm() < 1e-9 {
            return Err(DatasetError::Line {
                path: path.to_path_buf(),
                line,
                reason: "zero quaternion".into(),
            });
        }
        let pose = Isometry3::from_parts(
            Translation3::new(x[1], x[2], x[3]),
            UnitQuaternion::from_quaternion(q),
        );
        out.push((x[0], pose));
    }
    Ok(out)
}

fn nearest<T>(items: &[(f64, T)], t: f64, max_dt: f64) -> Option<&T> {
    // `items` is sorted by time.
    let i = items.partition_point(|(ti, _)| *ti < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|k| items.get(k))
        .filter(|(ti, _)| (ti - t).abs() <= max_dt)
        .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
        .map(|(_, v)| v)
}

fn read_intrinsics_json(path: &Path) -> Result<CameraIntrinsics> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|e| DatasetError::Format {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Opens a TUM RGB-D sequence folder.
pub fn open_tum(dir: &Path) -> Result<Dataset> {
    let mut rgb = tum_list(dir, "rgb.txt")?;
    let mut depth = tum_list(dir, "depth.txt")?;
    let gt_path = dir.join("groundtruth.txt");
    let mut gt = if gt_path.exists() {
        read_tum_trajectory(&gt_path)?
    } else {
        Vec::new()
    };
    rgb.sort_by(|a, b| a.0.total_cmp(&b.0));
    depth.sort_by(|a, b| a.0.total_cmp(&b.0));
    gt.sort_by(|a, b| a.0.total_cmp(&b.0));
    let frames: Vec<DatasetFrame> = rgb
        .into_iter()
        .filter_map(|(t, rgb_path)| {
            let depth_path = nearest(&depth, t, TUM_MAX_DT).cloned();
            // A frame without depth is useless for posed RGB-D mapping.
            depth_path.as_ref()?;
            Some(DatasetFrame {
                timestamp: t,
                rgb_path,
                depth_path,
                world_from_camera: nearest(&gt, t, TUM_MAX_DT).copied(),
            })
        })
        .collect();
    if frames.is_empty() {
        return Err(DatasetError::Empty(dir.to_path_buf()));
    }
    let ipath = dir.join("intrinsics.json");
    let intrinsics = if ipath.exists() {
        read_intrinsics_json(&ipath)?
    } else {
        CameraIntrinsics {
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
            pixel_centre: memory::PixelCentre::Integer,
        }
    };
    Ok(Dataset {
        frames,
        intrinsics: Some(intrinsics),
        depth_scale: TUM_DEPTH_SCALE,
    })
}

/// Writes a TUM RGB-D sequence index (the images are written by the caller): `rgb.txt`, `depth.txt`,
/// `groundtruth.txt` and `intrinsics.json`. Paths are relative to `dir`.
pub fn write_tum_index(
    dir: &Path,
    frames: &[(f64, String, String, Isometry3<f64>)],
    intrinsics: &CameraIntrinsics,
) -> Result<()> {
    let mut rgb = String::from("# timestamp filename\n");
    let mut depth = String::from("# timestamp filename\n");
    let mut gt = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for (t, r, d, pose) in frames {
        rgb.push_str(&format!("{t:.6} {r}\n"));
        depth.push_str(&format!("{t:.6} {d}\n"));
        let q = pose.rotation.quaternion();
        let p = pose.translation.vector;
        gt.push_str(&format!(
            "{t:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
            p.x, p.y, p.z, q.i, q.j, q.k, q.w
        ));
    }
    let json = serde_json::to_string_pretty(intrinsics).map_err(|e| DatasetError::Format {
        path: dir.join("intrinsics.json"),
        reason: e.to_string(),
    })?;
    for (name, text) in [
        ("rgb.txt", rgb),
        ("depth.txt", depth),
        ("groundtruth.txt", gt),
        ("intrinsics.json", json),
    ] {
        crate::io::write_atomic(&dir.join(name), text.as_bytes()).map_err(|source| {
            DatasetError::Io {
                path: dir.join(name),
                source,
            }
        })?;
    }
    Ok(())
}

/// Opens a Replica sequence in the NICE-SLAM layout.
pub fn open_replica(dir: &Path) -> Result<Dataset> {
    let traj_path = dir.join("traj.txt");
    let text = read_text(&traj_path)?;
    let mut poses = Vec::new();
    for (line, l) in data_lines(&text) {
        let v: Vec<&str> = l.split_whitespace().collect();
        if v.len() != 16 {
            return Err(DatasetError::Line {
                path: traj_path,
                line,
                reason: format!("expected 16 values of a 4x4 matrix, got {}", v.len()),
            });
        }
        let mut m = Matrix4::zeros();
        for (k, s) in v.iter().enumerate() {
            m[(k / 4, k % 4)] = parse_f64(&traj_path, line, s)?;
        }
        let r = m.fixed_view::<3, 3>(0, 0).into_owned();
        let rot = Rotation3::from_matrix_eps(&r, 1e-9, 100, Rotation3::identity());
        let pose = Isometry3::from_parts(
            Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
            UnitQuaternion::from_rotation_matrix(&rot),
        );
        poses.push(pose);
    }
    let results = dir.join("results");
    let mut frames = Vec::new();
    for (i, pose) in poses.iter().enumerate() {
        let rgb_path = results.join(format!("frame{i:06}.jpg"));
        let depth_path = results.join(format!("depth{i:06}.png"));
        if !rgb_path.exists() {
            break;
        }
        frames.push(DatasetFrame {
            timestamp: i as f64,
            rgb_path,
            depth_path: depth_path.exists().then_some(depth_path),
            world_from_camera: Some(*pose),
        });
    }
    if frames.is_empty() {
        return Err(DatasetError::Empty(dir.to_path_buf()));
    }
    let mut intrinsics = CameraIntrinsics {
        width: 1200,
        height: 680,
        fx: 600.0,
        fy: 600.0,
        cx: 599.5,
        cy: 339.5,
        pixel_centre: memory::PixelCentre::Integer,
    };
    let mut depth_scale = REPLICA_DEPTH_SCALE;
    for p in [dir.join("cam_params.json"), dir.join("../cam_params.json")] {
        if p.exists() {
            #[derive(Deserialize)]
            struct Cam {
                w: u32,
                h: u32,
                fx: f64,
                fy: f64,
                cx: f64,
                cy: f64,
                scale: f64,
            }
            #[derive(Deserialize)]
            struct File {
                camera: Cam,
            }
            let f: File =
                serde_json::from_str(&read_text(&p)?).map_err(|e| DatasetError::Format {
                    path: p.clone(),
                    reason: e.to_string(),
                })?;
            intrinsics = CameraIntrinsics {
                width: f.camera.w,
                height: f.camera.h,
                fx: f.camera.fx,
                fy: f.camera.fy,
                cx: f.camera.cx,
                cy: f.camera.cy,
                pixel_centre: memory::PixelCentre::Integer,
            };
            if !(f.camera.scale.is_finite() && f.camera.scale > 0.0) {
                return Err(DatasetError::Format {
                    path: p.clone(),
                    reason: format!(
                        "camera.scale (depth units per metre) must be finite and > 0, got {}",
                        f.camera.scale
                    ),
                });
            }
            depth_scale = f.camera.scale;
            break;
        }
    }
    Ok(Dataset {
        frames,
        intrinsics: Some(intrinsics),
        depth_scale,
    })
}

/// Opens a folder of images (no depth, no poses).
pub fn open_images(dir: &Path) -> Result<Dataset> {
    let rd = std::fs::read_dir(dir).map_err(|source| DatasetError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut paths: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(DatasetError::Empty(dir.to_path_buf()));
    }
    Ok(Dataset {
        frames: paths
            .into_iter()
            .enumerate()
            .map(|(i, rgb_path)| DatasetFrame {
                timestamp: i as f64,
                rgb_path,
                depth_path: None,
                world_from_camera: None,
            })
            .collect(),
        intrinsics: None,
        depth_scale: 1.0,
    })
}

/// Decodes a PNG (optionally expanded to 8-bit colour) into its frame info and pixel buffer.
fn decode_png(path: &Path, bytes: &[u8], color8: bool) -> Result<(png::OutputInfo, Vec<u8>)> {
    let fmt = |reason: String| DatasetError::Format {
        path: path.to_path_buf(),
        reason,
    };
    let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
    if color8 {
        dec.set_transformations(png::Transformations::normalize_to_color8());
    }
    let mut reader = dec.read_info().map_err(|e| fmt(e.to_string()))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| fmt("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| fmt(e.to_string()))?;
    Ok((info, buf))
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads an 8-bit RGB image (PNG: gray, gray+alpha, RGB, RGBA; JPEG: gray or RGB).
pub fn read_rgb(path: &Path) -> Result<Rgb8> {
    let bytes = read_bytes(path)?;
    let fmt = |reason: String| DatasetError::Format {
        path: path.to_path_buf(),
        reason,
    };
    let is_png = bytes.starts_with(&[0x89, b'P', b'N', b'G']);
    if is_png {
        let (info, buf) = decode_png(path, &bytes, true)?;
        let (w, h) = (info.width, info.height);
        let n = (w * h) as usize;
        let data = match info.color_type {
            png::ColorType::Rgb => buf[..3 * n].to_vec(),
            png::ColorType::Rgba => buf[..4 * n]
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
            png::ColorType::Grayscale => buf[..n].iter().flat_map(|&g| [g, g, g]).collect(),
            png::ColorType::GrayscaleAlpha => buf[..2 * n]
                .chunks_exact(2)
                .flat_map(|p| [p[0], p[0], p[0]])
                .collect(),
            other => return Err(fmt(format!("unsupported PNG colour type {other:?}"))),
        };
        return Ok(Rgb8 {
            width: w,
            height: h,
            data,
        });
    }
    let mut dec = jpeg_decoder::Decoder::new(std::io::Cursor::new(&bytes));
    let pixels = dec
        .decode()
        .map_err(|e| fmt(format!("not a PNG or JPEG image: {e}")))?;
    let info = dec
        .info()
        .ok_or_else(|| fmt("JPEG without header".into()))?;
    let n = info.width as usize * info.height as usize;
    let data = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => pixels,
        jpeg_decoder::PixelFormat::L8 => pixels.iter().flat_map(|&g| [g, g, g]).collect(),
        other => return Err(fmt(format!("unsupported JPEG pixel format {other:?}"))),
    };
    if data.len() != 3 * n {
        return Err(fmt("JPEG size mismatch".into()));
    }
    Ok(Rgb8 {
        width: u32::from(info.width),
        height: u32::from(info.height),
        data,
    })
}

/// Reads a 16-bit depth PNG into metres (`value / scale`; 0 = no depth -> NaN).
pub fn read_depth(path: &Path, scale: f64) -> Result<(u32, u32, Vec<f32>)> {
    let fmt = |reason: String| DatasetError::Format {
        path: path.to_path_buf(),
        reason,
    };
    let (info, buf) = decode_png(path, &read_bytes(path)?, false)?;
    if info.color_type != png::ColorType::Grayscale || info.bit_depth != png::BitDepth::Sixteen {
        return Err(fmt(format!(
            "depth must be a 16-bit grayscale PNG, got {:?} {:?}",
            info.color_type, info.bit_depth
        )));
    }
    let n = (info.width * info.height) as usize;
    let depth = buf[..2 * n]
        .chunks_exact(2)
        .map(|b| {
            let v = u16::from_be_bytes([b[0], b[1]]);
            if v == 0 {
                f32::NAN
            } else {
                (f64::from(v) / scale) as f32
            }
        })
        .collect();
    Ok((info.width, info.height, depth))
}

/// Writes a 16-bit grayscale PNG (e.g. TUM depth, 5000 units per metre) atomically.
pub fn write_depth_png16(path: &Path, width: u32, height: u32, values: &[u16]) -> Result<()> {
    let fmt = |reason: String| DatasetError::Format {
        path: path.to_path_buf(),
        reason,
    };
    if values.len() != (width as usize) * (height as usize) {
        return Err(fmt(format!(
            "{} values for a {width}x{height} image",
            values.len()
        )));
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, width, height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        let mut w = enc.write_header().map_err(|e| fmt(e.to_string()))?;
        let data: Vec<u8> = values.iter().flat_map(|v| v.to_be_bytes()).collect();
        w.write_image_data(&data).map_err(|e| fmt(e.to_string()))?;
    }
    crate::io::write_atomic(path, &bytes).map_err(|source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// A dataset as a [`crate::source::FrameSource`]: frame `i` is `frames[i]` with its RGB image, its
/// depth in metres (when the dataset has depth) and its pose.
pub struct DatasetFrames {
    /// The dataset.
    pub dataset: Dataset,
}

impl crate::source::FrameSource for DatasetFrames {
    fn len_hint(&self) -> Option<usize> {
        Some(self.dataset.frames.len())
    }

    fn frame(
        &mut self,
        index: usize,
    ) -> crate::pipeline::Result<Option<crate::source::SourceFrame>> {
        let Some(f) = self.dataset.frames.get(index) else {
            return Ok(None);
        };
        let rgb = read_rgb(&f.rgb_path)?;
        let depth = match &f.depth_path {
            Some(p) => {
                let (w, h, d) = read_depth(p, self.dataset.depth_scale)?;
                if (w, h) != (rgb.width, rgb.height) {
                    return Err(DatasetError::Format {
                        path: p.clone(),
                        reason: format!(
                            "depth is {w}x{h}, its RGB image {}x{}",
                            rgb.width, rgb.height
                        ),
                    }
                    .into());
                }
                Some(d)
            }
            None => None,
        };
        if let Some(k) = &self.dataset.intrinsics
            && (k.width, k.height) != (rgb.width, rgb.height)
        {
            return Err(DatasetError::Format {
                path: f.rgb_path.clone(),
                reason: format!(
                    "image is {}x{}, the intrinsics say {}x{}",
                    rgb.width, rgb.height, k.width, k.height
                ),
            }
            .into());
        }
        Ok(Some(crate::source::SourceFrame {
            index,
            rgb: memory::RgbImage::new(rgb.width, rgb.height, rgb.data)?,
            depth,
            world_from_camera: f.world_from_camera,
            intrinsics: self.dataset.intrinsics,
            sim: None,
        }))
    }
}
