//! Ground-truth export: Clio task YAML, HOV-SG-style room point sets, traversable-area PNG, TUM
//! trajectories, frame PNGs and a top-down map. Every writer writes a temporary file in the target
//! folder and renames it into place, so a reader never sees a half-written file.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::floor::FloorGrid;
use crate::geometry::{OrientedBox, Rect};
use crate::render::Frame;
use crate::trajectory::TrajectoryPose;
use crate::world::{Doorway, Object, Room, World, WorldParams};

/// Quaternion as Clio writes it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuatWxyz {
    /// Scalar part.
    pub w: f64,
    /// i part.
    pub x: f64,
    /// j part.
    pub y: f64,
    /// k part.
    pub z: f64,
}

/// One ground-truth box of a Clio task: centre, full extents, rotation `{w, x, y, z}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClioBox {
    /// Centre `[x, y, z]` (m).
    pub center: [f64; 3],
    /// Full side lengths `[x, y, z]` (m) along the box axes.
    pub extents: [f64; 3],
    /// `world_from_box` rotation.
    pub rotation: QuatWxyz,
}

impl From<&OrientedBox> for ClioBox {
    fn from(b: &OrientedBox) -> Self {
        let q = b.rotation.quaternion();
        ClioBox {
            center: [b.center.x, b.center.y, b.center.z],
            extents: [b.extents.x, b.extents.y, b.extents.z],
            rotation: QuatWxyz {
                w: q.w,
                x: q.i,
                y: q.j,
                z: q.k,
            },
        }
    }
}

impl From<&ClioBox> for OrientedBox {
    fn from(b: &ClioBox) -> Self {
        OrientedBox {
            center: Point3::new(b.center[0], b.center[1], b.center[2]),
            extents: Vector3::new(b.extents[0], b.extents[1], b.extents[2]),
            rotation: UnitQuaternion::from_quaternion(Quaternion::new(
                b.rotation.w,
                b.rotation.x,
                b.rotation.y,
                b.rotation.z,
            )),
        }
    }
}

/// Clio tasks: query text -> ground-truth boxes.
pub type ClioTasks = BTreeMap<String, Vec<ClioBox>>;

/// One task per object class (the query is the class label, e.g. "keyboard" with 5 boxes; "stove"
/// and its parts' "knob" are separate tasks), boxes in instance-id order.
pub fn clio_tasks(world: &World) -> ClioTasks {
    let mut t = ClioTasks::new();
    for o in world.objects() {
        t.entry(o.label.clone())
            .or_default()
            .push(ClioBox::from(&o.obb));
    }
    t
}

/// Writes `tasks` as Clio's `tasks_<scene>.yaml`.
pub fn write_clio_tasks(path: &Path, tasks: &ClioTasks) -> Result<(), SimError> {
    let text = serde_norway::to_string(tasks)?;
    write_atomic(path, text.as_bytes())
}

/// Reads a Clio `tasks_<scene>.yaml`.
pub fn read_clio_tasks(path: &Path) -> Result<ClioTasks, SimError> {
    let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
    let tasks: ClioTasks = serde_norway::from_str(&text)?;
    for (q, boxes) in &tasks {
        for b in boxes {
            let ok = b
                .center
                .iter()
                .chain(b.extents.iter())
                .all(|v| v.is_finite())
                && b.extents.iter().all(|&e| e >= 0.0);
            if !ok {
                return Err(SimError::Parse {
                    path: path.to_path_buf(),
                    reason: format!("task `{q}` has a box with non-finite or negative values"),
                });
            }
        }
    }
    Ok(tasks)
}

/// A room as HOV-SG evaluates it: its label and its floor flattened to points on a square grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoomPoints {
    /// Room id.
    pub id: u16,
    /// Label ("kitchen", ...).
    pub label: String,
    /// Grid step (m).
    pub resolution: f64,
    /// Points `[x, y, z]` at grid cell centres inside the room footprint, at floor height.
    pub points: Vec<[f64; 3]>,
}

/// Rooms as labelled floor-plane point sets on a `resolution` grid (HOV-SG uses 0.05 m).
pub fn room_points(world: &World, resolution: f64) -> Vec<RoomPoints> {
    let g = world.floor_grid(resolution);
    let mut out: Vec<RoomPoints> = world
        .rooms()
        .iter()
        .map(|r| RoomPoints {
            id: r.id.0,
            label: r.name.clone(),
            resolution: g.resolution,
            points: Vec::new(),
        })
        .collect();
    for j in 0..g.height {
        for i in 0..g.width {
            if let Some(r) = g.room[j * g.width + i] {
                let c = g.cell_center(i, j);
                let z = world.room(r).map(|r| r.floor_z).unwrap_or(0.0);
                out[r.index()].points.push([c.x, c.y, z]);
            }
        }
    }
    out
}

/// Writes room point sets as JSON.
pub fn write_room_points(path: &Path, rooms: &[RoomPoints]) -> Result<(), SimError> {
    write_atomic(path, serde_json::to_string(rooms)?.as_bytes())
}

/// Metadata of a grid PNG: PNG row 0 is the grid's top row (largest y).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridImageMeta {
    /// World x of the grid's left edge.
    pub origin_x: f64,
    /// World y of the grid's bottom edge.
    pub origin_y: f64,
    /// Cell side (m).
    pub resolution: f64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Traversable area (m^2) of the grid.
    pub traversable_area_m2: f64,
    /// How to read the image.
    pub note: String,
}

/// Writes the traversable area as an 8-bit PNG (255 traversable, 0 not; row 0 = largest y) and a JSON
/// sidecar `<path>.json` with the georeference.
pub fn write_traversable_png(path: &Path, grid: &FloorGrid) -> Result<(), SimError> {
    let (w, h) = (grid.width, grid.height);
    let mut img = vec![0u8; w * h];
    for j in 0..h {
        for i in 0..w {
            if grid.traversable[j * w + i] {
                img[(h - 1 - j) * w + i] = 255;
            }
        }
    }
    write_png(
        path,
        w as u32,
        h as u32,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &img,
    )?;
    let meta = GridImageMeta {
        origin_x: grid.origin.x,
        origin_y: grid.origin.y,
        resolution: grid.resolution,
        width: w,
        height: h,
        traversable_area_m2: grid.traversable_area(),
        note: "pixel (col i, row r) is the cell with centre (origin_x + (i + 0.5) res, origin_y + (height - r - 0.5) res); 255 = traversable".into(),
    };
    let mut side = path.as_os_str().to_owned();
    side.push(".json");
    write_atomic(
        Path::new(&side),
        serde_json::to_string_pretty(&meta)?.as_bytes(),
    )
}

/// Writes a trajectory in TUM format: `t tx ty tz qx qy qz qw` of `world_from_camera`, one per line.
pub fn write_tum(path: &Path, poses: &[TrajectoryPose]) -> Result<(), SimError> {
    let mut s =
        String::from("# timestamp tx ty tz qx qy qz qw (world_from_camera, OpenCV camera axes)\n");
    for p in poses {
        let t = p.world_from_camera.translation.vector;
        let q = p.world_from_camera.rotation.quaternion();
        s.push_str(&format!(
            "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
            p.t, t.x, t.y, t.z, q.i, q.j, q.k, q.w
        ));
    }
    write_atomic(path, s.as_bytes())
}

/// Reads a TUM trajectory (`#` comments allowed).
pub fn read_tum(path: &Path) -> Result<Vec<(f64, Isometry3<f64>)>, SimError> {
    let text = std::fs::read_to_string(path).map_err(|e| SimError::io(path, e))?;
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let v = match v {
            Ok(v) if v.len() == 8 && v.iter().all(|x| x.is_finite()) => v,
            _ => {
                return Err(SimError::Parse {
                    path: path.to_path_buf(),
                    reason: format!("line {} is not 8 finite numbers", ln + 1),
                });
            }
        };
        let q = UnitQuaternion::from_quaternion(Quaternion::new(v[7], v[4], v[5], v[6]));
        out.push((
            v[0],
            Isometry3::from_parts(Translation3::new(v[1], v[2], v[3]), q),
        ));
    }
    Ok(out)
}

/// Writes the frame's RGB as an 8-bit RGB PNG.
pub fn write_rgb_png(path: &Path, f: &Frame) -> Result<(), SimError> {
    write_png(
        path,
        f.width,
        f.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &f.rgb,
    )
}

/// Writes depth as a 16-bit grayscale PNG in millimetres (0 = no hit or beyond 65.535 m).
pub fn write_depth_png_mm(path: &Path, f: &Frame) -> Result<(), SimError> {
    let mut buf = Vec::with_capacity(f.depth.len() * 2);
    for &d in &f.depth {
        let mm = if d.is_finite() && d > 0.0 {
            let v = (d as f64 * 1000.0).round();
            if v <= 65535.0 { v as u16 } else { 0 }
        } else {
            0
        };
        buf.extend_from_slice(&mm.to_be_bytes());
    }
    write_png(
        path,
        f.width,
        f.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &buf,
    )
}

/// A deterministic, well-spread colour per label value (0 maps to black).
pub fn label_color(id: u32) -> [u8; 3] {
    if id == 0 {
        return [0, 0, 0];
    }
    let mut h = id.wrapping_mul(0x9E37_79B9);
    h ^= h >> 16;
    h = h.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 13;
    [
        (h & 0xff) as u8 | 0x30,
        ((h >> 8) & 0xff) as u8 | 0x30,
        ((h >> 16) & 0xff) as u8 | 0x30,
    ]
}

/// Writes a label visualization: objects in their instance colour, traversable ground green,
/// other ground dark green, everything else grey (sky black).
pub fn write_label_png(path: &Path, f: &Frame) -> Result<(), SimError> {
    let mut buf = Vec::with_capacity(f.len() * 3);
    for i in 0..f.len() {
        let c = if f.instance[i] != 0 {
            label_color(f.instance[i])
        } else if f.traversable[i] {
            [40, 200, 60]
        } else if f.ground[i] {
            [20, 90, 30]
        } else if f.depth[i].is_finite() {
            [110, 110, 110]
        } else {
            [0, 0, 0]
        };
        buf.extend_from_slice(&c);
    }
    write_png(
        path,
        f.width,
        f.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &buf,
    )
}

/// Writes a top-down map (`resolution` m per pixel, row 0 = largest y): rooms tinted by id,
/// obstacles dark, object boxes in their instance colour, and `path` (if any) in red.
pub fn write_topdown_png(
    path: &Path,
    world: &World,
    resolution: f64,
    trajectory: &[TrajectoryPose],
) -> Result<(), SimError> {
    let g = world.floor_grid(resolution);
    let (w, h) = (g.width, g.height);
    let mut img = vec![255u8; w * h * 3];
    for j in 0..h {
        for i in 0..w {
            let k = j * w + i;
            let px = ((h - 1 - j) * w + i) * 3;
            let c = match (g.room[k], g.traversable[k]) {
                (Some(r), true) => {
                    let c = label_color(r.0 as u32 * 7 + 3);
                    [
                        (c[0] as u16 / 2 + 127) as u8,
                        (c[1] as u16 / 2 + 127) as u8,
                        (c[2] as u16 / 2 + 127) as u8,
                    ]
                }
                (Some(_), false) => [90, 90, 90],
                (None, _) => [235, 235, 235],
            };
            img[px..px + 3].copy_from_slice(&c);
        }
    }
    let put = |x: f64, y: f64, c: [u8; 3], img: &mut Vec<u8>| {
        if let Some((i, j)) = g.cell_of(x, y) {
            let px = ((h - 1 - j) * w + i) * 3;
            img[px..px + 3].copy_from_slice(&c);
        }
    };
    for o in world.objects() {
        // Outline of the box footprint.
        let cs = o.obb.corners();
        let c = label_color(o.id.0);
        for (a, b) in [(0, 1), (1, 3), (3, 2), (2, 0)] {
            let (p, q) = (cs[a], cs[b]);
            let n = (((q - p).norm() / resolution).ceil() as usize).max(1);
            for s in 0..=n {
                let t = s as f64 / n as f64;
                put(p.x + (q.x - p.x) * t, p.y + (q.y - p.y) * t, c, &mut img);
            }
        }
    }
    for p in trajectory {
        let t = p.world_from_camera.translation.vector;
        put(t.x, t.y, [220, 20, 20], &mut img);
    }
    write_png(
        path,
        w as u32,
        h as u32,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &img,
    )
}

/// World summary written as JSON by the example.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct WorldSummary {
    /// Generation parameters.
    pub params: WorldParams,
    /// Rooms.
    pub rooms: Vec<Room>,
    /// Doorways.
    pub doorways: Vec<Doorway>,
    /// Objects (parts included).
    pub objects: Vec<Object>,
    /// Class labels (`ClassId(k)` is entry `k - 1`).
    pub classes: Vec<String>,
    /// Bounds of the floor grid.
    pub bounds: Rect,
    /// Traversable area (m^2, 2 cm grid).
    pub traversable_area_m2: f64,
    /// Number of primitives.
    pub primitive_count: usize,
}

impl WorldSummary {
    /// Summary of `world`.
    pub fn of(world: &World) -> Self {
        WorldSummary {
            params: world.params().clone(),
            rooms: world.rooms().to_vec(),
            doorways: world.doorways().to_vec(),
            objects: world.objects().to_vec(),
            classes: world.classes().to_vec(),
            bounds: world.bounds(),
            traversable_area_m2: world.traversable_area(),
            primitive_count: world.primitives().len(),
        }
    }
}

/// Writes any serializable value as pretty JSON (atomically).
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SimError> {
    write_atomic(path, serde_json::to_string_pretty(value)?.as_bytes())
}

fn write_png(
    path: &Path,
    w: u32,
    h: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
) -> Result<(), SimError> {
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w, h);
        enc.set_color(color);
        enc.set_depth(depth);
        let mut wr = enc.write_header()?;
        wr.write_image_data(data)?;
        wr.finish()?;
    }
    write_atomic(path, &bytes)
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SimError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let tmp: PathBuf = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let res = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    res.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        SimError::io(path, e)
    })
}
