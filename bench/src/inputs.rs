//! Shared input builders: every criterion bench and every report measurement takes its inputs
//! from here, and the report writes the same inputs to files for the Python peers
//! (`bench/peers/peers.py`), so both sides see identical data.
//!
//! All builders are deterministic for their seed. File formats are raw little-endian arrays
//! (`f64`, `f32`, `u8`) or plain text, read on the Python side with `numpy.fromfile`/`loadtxt`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};
use nalgebra::{Matrix4, Point3, Rotation3, Translation3, Vector3};
use petgraph::graph::{NodeIndex, UnGraph};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// SplitMix64: a tiny generator that Python reproduces exactly (as in `regions/benches/common`).
#[derive(Debug, Clone)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// Next 64-bit value.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[0, 1)` with 53 bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }
    /// Standard normal (Box-Muller, one value per call).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// The Python interpreter of the peers: `FOUNDIT_PYTHON`, else `<workspace>/.venv/bin/python`.
pub fn python() -> PathBuf {
    std::env::var_os("FOUNDIT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(".venv/bin/python"))
}

/// The workspace root (the parent of this crate's folder).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from(".."))
}

/// A places-like graph: `side x side` tiles of 1 m on a grid, jittered by up to +-0.2 m, edges
/// between 8-neighbours closer than 1.5 m with weight `1 / distance`; node `r * side + c`.
/// With `walls`, rooms are blocks of `room x room` tiles and only one door per shared wall
/// segment connects them. Returns the graph and the room of each node.
pub fn places_like_graph(
    side: usize,
    room: usize,
    walls: bool,
    seed: u64,
) -> (UnGraph<[f64; 3], f64>, Vec<usize>) {
    let mut rng = SplitMix64(seed);
    let mut g = UnGraph::<[f64; 3], f64>::with_capacity(side * side, 4 * side * side);
    let mut room_of = Vec::with_capacity(side * side);
    for r in 0..side {
        for c in 0..side {
            let jx = (rng.uniform() - 0.5) * 0.4;
            let jy = (rng.uniform() - 0.5) * 0.4;
            g.add_node([c as f64 + jx, r as f64 + jy, 0.0]);
            room_of.push((r / room) * side.div_ceil(room) + c / room);
        }
    }
    let door = room / 2;
    for r in 0..side {
        for c in 0..side {
            let i = r * side + c;
            for (dr, dc) in [(0i64, 1i64), (1, -1), (1, 0), (1, 1)] {
                let (r2, c2) = (r as i64 + dr, c as i64 + dc);
                if r2 < 0 || c2 < 0 || r2 >= side as i64 || c2 >= side as i64 {
                    continue;
                }
                let j = r2 as usize * side + c2 as usize;
                let (a, b) = (g[NodeIndex::new(i)], g[NodeIndex::new(j)]);
                let d2 = (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
                if d2 >= 2.25 {
                    continue;
                }
                if walls && room_of[i] != room_of[j] {
                    let straight = dr == 0 || dc == 0;
                    let at_door = if dr == 0 {
                        r % room == door
                    } else {
                        c % room == door
                    };
                    if !(straight && at_door) {
                        continue;
                    }
                }
                g.add_edge(NodeIndex::new(i), NodeIndex::new(j), 1.0 / d2.sqrt());
            }
        }
    }
    (g, room_of)
}

/// Unit direction of category `c` in `dim` dimensions (a fixed pseudo-random unit vector).
pub fn category_direction(c: usize, dim: usize) -> Vec<f32> {
    let mut rng = SplitMix64(0xC0FFEE + c as u64);
    let v: Vec<f64> = (0..dim).map(|_| rng.normal()).collect();
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    v.iter().map(|x| (x / n) as f32).collect()
}

/// Place statistics for a places-like graph: each place's mean direction is its room category's
/// direction plus noise (std `noise / sqrt(dim)` per coordinate), renormalized; kappa in [5, 50).
pub fn place_stats(
    g: &UnGraph<[f64; 3], f64>,
    room_of: &[usize],
    room_category: &[usize],
    dim: usize,
    noise: f64,
    seed: u64,
) -> Vec<regions::PlaceStat> {
    let max_cat = room_category.iter().copied().max().unwrap_or(0);
    let dirs: Vec<Vec<f32>> = (0..=max_cat).map(|c| category_direction(c, dim)).collect();
    let mut rng = SplitMix64(seed);
    let s = noise / (dim as f64).sqrt();
    g.node_indices()
        .map(|n| {
            let room = room_of.get(n.index()).copied().unwrap_or(0);
            let cat = room_category.get(room).copied().unwrap_or(0);
            let d = &dirs[cat.min(max_cat)];
            let v: Vec<f64> = d.iter().map(|&x| f64::from(x) + s * rng.normal()).collect();
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            let kappa = 5.0 + 45.0 * rng.uniform();
            regions::PlaceStat::new(v.iter().map(|x| (x / norm) as f32).collect(), kappa, g[n])
        })
        .collect()
}

/// A region-query problem of about `n` places: a square places graph with 20 x 20-tile rooms
/// and doors, 5 room categories, `dim`-d place statistics, and the query direction of category 1.
pub struct RegionProblem {
    /// The places graph.
    pub graph: UnGraph<[f64; 3], f64>,
    /// Per-place vMF statistics.
    pub stats: Vec<regions::PlaceStat>,
    /// The query embedding.
    pub query: Vec<f32>,
}

/// Builds a [`RegionProblem`] with `side = round(sqrt(n))`.
pub fn region_problem(n: usize, dim: usize) -> RegionProblem {
    let side = ((n as f64).sqrt().round() as usize).max(2);
    let (graph, room_of) = places_like_graph(side, 20, true, 2);
    let rooms = side.div_ceil(20).pow(2);
    let room_category: Vec<usize> = (0..rooms).map(|r| (r * 3) % 5).collect();
    let stats = place_stats(&graph, &room_of, &room_category, dim, 1.0, 3);
    RegionProblem {
        graph,
        stats,
        query: category_direction(1, dim),
    }
}

/// Deterministic bimodal 1-D data (the GMM fixture): `n0` draws of N(0, 1), `n1` of N(4, 0.5^2).
pub fn bimodal(n0: usize, n1: usize, seed: u64) -> Vec<f64> {
    let mut rng = SplitMix64(seed);
    let mut v: Vec<f64> = (0..n0).map(|_| rng.normal()).collect();
    v.extend((0..n1).map(|_| 4.0 + 0.5 * rng.normal()));
    v
}

/// `n` samples (row-major `n x dim`, `f32`) of a vMF with concentration `kappa` around a random
/// mean direction.
pub fn vmf_samples(dim: usize, n: usize, kappa: f64, seed: u64) -> Result<Vec<f32>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mean: Vec<f32> = (0..dim).map(|_| rng.random::<f32>() * 2.0 - 1.0).collect();
    let v = vmf::Vmf::new(&mean, kappa).context("vMF sampler")?;
    Ok(v.sample(&mut rng, n))
}

/// A cloud for the plane fit: `n` points, 60 % on a floor `z = 0` (noise 5 mm) over 10 x 8 m,
/// the rest on walls, table tops and uniform clutter; returned in a tilted, shifted frame.
pub fn plane_cloud(n: usize, seed: u64) -> Vec<Point3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let h = se3(0.3, 0.2, Vector3::new(1.0, 0.5, 1.2));
    (0..n)
        .map(|_| {
            let r: f64 = rng.random();
            let p = if r < 0.6 {
                Point3::new(
                    rng.random_range(0.0..10.0),
                    rng.random_range(0.0..8.0),
                    rng.random_range(-0.005..0.005),
                )
            } else if r < 0.85 {
                let t = rng.random_range(0.0..18.0);
                let z = rng.random_range(0.0..2.6);
                if t < 10.0 {
                    Point3::new(t, 0.0, z)
                } else {
                    Point3::new(10.0, t - 10.0, z)
                }
            } else if r < 0.95 {
                Point3::new(
                    2.0 + rng.random_range(0.0..2.0),
                    2.0 + rng.random_range(0.0..1.0),
                    0.75,
                )
            } else {
                Point3::new(
                    rng.random_range(0.0..10.0),
                    rng.random_range(0.0..8.0),
                    rng.random_range(0.0..2.6),
                )
            };
            apply(&h, &p)
        })
        .collect()
}

/// The points of one segmented object: a 0.6 x 0.4 x 0.3 m box surface sampled with 5 mm noise
/// (`n` points), rotated and placed in the world, with 1 % far outliers removed (clean input for a
/// box fit).
pub fn object_cloud(n: usize, seed: u64) -> Vec<Point3<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let r = Rotation3::from_euler_angles(0.1, -0.05, 0.7);
    let t = Vector3::new(2.0, 1.0, 0.4);
    let e = [0.6, 0.4, 0.3];
    (0..n)
        .map(|_| {
            let face = rng.random_range(0..6usize);
            let mut p = [
                rng.random_range(-0.5..0.5) * e[0],
                rng.random_range(-0.5..0.5) * e[1],
                rng.random_range(-0.5..0.5) * e[2],
            ];
            let axis = face / 2;
            p[axis] = if face % 2 == 0 { 0.5 } else { -0.5 } * e[axis];
            let q = Vector3::new(
                p[0] + 0.005 * (rng.random::<f64>() - 0.5),
                p[1] + 0.005 * (rng.random::<f64>() - 0.5),
                p[2] + 0.005 * (rng.random::<f64>() - 0.5),
            );
            Point3::from(r * q + t)
        })
        .collect()
}

/// Two 8-bit textured frames (`w x h`, the second shifted by (6.3, -3.7) px) and 1000 points to
/// track (Shi-Tomasi corners of the first, topped up with a grid), as in `gfm/benches/tracking.rs`.
pub struct LkInput {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// First frame, row-major.
    pub a: Vec<u8>,
    /// Second frame.
    pub b: Vec<u8>,
    /// Points to track in the first frame.
    pub points: Vec<(f32, f32)>,
}

fn texture(w: usize, h: usize, dx: f32, dy: f32) -> Vec<u8> {
    let mut state = 777u64;
    let mut rnd = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 33) as f32 / (1u64 << 31) as f32
    };
    let blobs: Vec<(f32, f32, f32, f32)> = (0..1500)
        .map(|_| {
            (
                rnd() * w as f32,
                rnd() * h as f32,
                1.5 + 3.0 * rnd(),
                160.0 * rnd() - 80.0,
            )
        })
        .collect();
    let mut data = vec![128.0f32; w * h];
    for &(bx, by, r, a) in &blobs {
        let x0 = (bx - 4.0 * r).max(0.0) as usize;
        let x1 = ((bx + 4.0 * r) as usize).min(w - 1);
        let y0 = (by - 4.0 * r).max(0.0) as usize;
        let y1 = ((by + 4.0 * r) as usize).min(h - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let d2 = (x as f32 - dx - bx).powi(2) + (y as f32 - dy - by).powi(2);
                data[y * w + x] += a * (-d2 / (2.0 * r * r)).exp();
            }
        }
    }
    data.iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect()
}

/// Builds the [`LkInput`] at 518 x 294.
pub fn lk_input() -> Result<LkInput> {
    let (w, h) = (518, 294);
    let a = texture(w, h, 0.0, 0.0);
    let b = texture(w, h, 6.3, -3.7);
    let img = gfm::GrayImage::new(w, h, a.iter().map(|&v| f32::from(v)).collect())
        .context("gray image")?;
    let mut points = gfm::keyframe::good_features(&img, &gfm::keyframe::CornerParams::default());
    let mut i = 0;
    while points.len() < 1000 {
        points.push((20.0 + (i % 40) as f32 * 12.0, 20.0 + (i / 40) as f32 * 10.0));
        i += 1;
    }
    points.truncate(1000);
    Ok(LkInput {
        width: w,
        height: h,
        a,
        b,
        points,
    })
}

/// One submap's points for the places layer: 16 keyframes of 518 x 294 points, 40 % ground (a
/// 10 x 8 m floor), the rest walls, two tables and a ceiling, in a rotated/shifted submap frame;
/// with the `world_from_submap`. As in `places/benches/places.rs`.
pub struct SubmapInput {
    /// Ground points (submap frame).
    pub ground: Vec<places::GroundPoint>,
    /// Other points (submap frame).
    pub other: Vec<Point3<f64>>,
    /// `world_from_submap`.
    pub world_from_submap: Matrix4<f64>,
}

/// Builds a [`SubmapInput`] (`keyframes` x 518 x 294 points).
pub fn submap_input(keyframes: usize, seed: u64) -> Result<SubmapInput> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let h = se3(0.3, 0.01, Vector3::new(1.0, 0.5, 1.2));
    let inv = h.try_inverse().context("invertible transform")?;
    let per_kf = 518 * 294;
    let mut ground = Vec::with_capacity(keyframes * per_kf * 2 / 5);
    let mut other = Vec::with_capacity(keyframes * per_kf * 3 / 5);
    for k in 0..keyframes {
        for _ in 0..per_kf {
            let r: f64 = rng.random();
            if r < 0.4 {
                let p = Point3::new(
                    rng.random_range(0.0..10.0),
                    rng.random_range(0.0..8.0),
                    rng.random_range(-0.005..0.005),
                );
                ground.push(places::GroundPoint {
                    position: apply(&inv, &p),
                    keyframe: places::KeyframeId(k as u64),
                });
            } else {
                let p = if r < 0.85 {
                    let t = rng.random_range(0.0..36.0);
                    let z = rng.random_range(0.0..2.6);
                    if t < 10.0 {
                        Point3::new(t, 0.0, z)
                    } else if t < 18.0 {
                        Point3::new(10.0, t - 10.0, z)
                    } else if t < 28.0 {
                        Point3::new(t - 18.0, 8.0, z)
                    } else {
                        Point3::new(0.0, t - 28.0, z)
                    }
                } else if r < 0.95 {
                    let x = rng.random_range(0.0..2.0);
                    let y = rng.random_range(0.0..1.0);
                    if rng.random::<bool>() {
                        Point3::new(2.0 + x, 2.0 + y, 0.75)
                    } else {
                        Point3::new(6.0 + x, 5.0 + y, 0.75)
                    }
                } else {
                    Point3::new(rng.random_range(0.0..10.0), rng.random_range(0.0..8.0), 2.6)
                };
                other.push(apply(&inv, &p));
            }
        }
    }
    Ok(SubmapInput {
        ground,
        other,
        world_from_submap: h,
    })
}

/// SE(3) as a 4x4: rotation about z by `yaw` and about x by `tilt`, then translation.
pub fn se3(yaw: f64, tilt: f64, t: Vector3<f64>) -> Matrix4<f64> {
    let r = Rotation3::from_euler_angles(tilt, 0.0, yaw);
    Translation3::from(t).to_homogeneous() * r.to_homogeneous()
}

/// Applies a 4x4 projectively.
pub fn apply(h: &Matrix4<f64>, p: &Point3<f64>) -> Point3<f64> {
    let v = h * p.to_homogeneous();
    Point3::from(v.xyz() / v.w)
}

/// xorshift in [-1, 1), for embeddings (as in `memory/benches/memory.rs`).
#[derive(Debug, Clone)]
pub struct XorShift(pub u64);

impl XorShift {
    /// Next value in [-1, 1).
    pub fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

/// A keyframe store of `n` keyframes (4 x 3 px images, `dim`-d random embeddings, identity
/// poses) under `dir`, non-durable bulk import, and a query embedding.
pub fn keyframe_store(
    dir: &Path,
    n: usize,
    dim: usize,
) -> Result<(memory::ObjectMemory, Vec<f32>)> {
    use memory::store::{KeyframeStore, NewKeyframe};
    use memory::{FloatImage, Intrinsics, PixelCentre, QueryConfig, RgbImage};
    let mut s = KeyframeStore::create(dir, dim)?;
    s.set_durable(false);
    let mut rng = XorShift(0x9E37_79B9_7F4A_7C15);
    let (w, h) = (4u32, 3u32);
    for i in 0..n {
        s.insert(NewKeyframe {
            image: RgbImage::new(w, h, vec![(i % 251) as u8; (w * h * 3) as usize])?,
            depth: FloatImage::new(w, h, vec![2.0; (w * h) as usize])?,
            confidence: None,
            intrinsics: Intrinsics {
                fx: 5.0,
                fy: 5.0,
                cx: 2.0,
                cy: 1.5,
                width: w,
                height: h,
                pixel_centre: PixelCentre::Integer,
            },
            node: i as u64,
            node_from_camera: Matrix4::identity(),
            confidence_threshold: None,
            embedding: (0..dim).map(|_| rng.next_f32()).collect(),
        })?;
    }
    let nodes: Vec<(u64, Matrix4<f64>)> = (0..n as u64).map(|k| (k, Matrix4::identity())).collect();
    s.set_world_from_nodes(&nodes)?;
    let q: Vec<f32> = (0..dim).map(|_| rng.next_f32()).collect();
    Ok((memory::ObjectMemory::new(s, QueryConfig::default()), q))
}

/// Where to build a throw-away keyframe store: `/dev/shm` (tmpfs) when it exists, else
/// `fallback`. On this machine's disk, creating 100k keyframe folders takes many minutes
/// (metadata-bound); on tmpfs seconds. The store's files are then read from RAM, as the page
/// cache would serve them on a warm machine.
pub fn store_parent(fallback: &Path) -> PathBuf {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() {
        shm.to_path_buf()
    } else {
        fallback.to_path_buf()
    }
}

/// gtsam's data folder (`<site-packages>/gtsam/Data`), asked of the venv's Python.
pub fn gtsam_data_dir() -> Result<PathBuf> {
    let out = Command::new(python())
        .args([
            "-c",
            "import gtsam,os;print(os.path.join(os.path.dirname(gtsam.__file__),'Data'))",
        ])
        .output()
        .context("run ./setup.sh: the venv python is missing")?;
    if !out.status.success() {
        bail!(
            "run ./setup.sh: gtsam missing ({})",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    Ok(PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()))
}

/// An SL(4) ring of `n` nodes with loop closures every 10 nodes (gtsam.SL4, noise 0.05, seed 3,
/// fastSyncSL4 start), generated by `sl4-graph/tests/peers/make_sl4_ring.py` into `dir` once.
pub fn sl4_ring(dir: &Path, n: usize) -> Result<PathBuf> {
    let path = dir.join(format!("sl4_ring{n}.sl4"));
    if path.exists() {
        return Ok(path);
    }
    let script = workspace_root().join("sl4-graph/tests/peers/make_sl4_ring.py");
    let tmp = dir.join(format!(".sl4_ring{n}.tmp"));
    let out = Command::new(python())
        .arg(&script)
        .arg(n.to_string())
        .arg(&tmp)
        .args(["--seed", "3"])
        .output()
        .context("run ./setup.sh: the venv python is missing")?;
    if !out.status.success() {
        bail!("make_sl4_ring.py: {}", String::from_utf8_lossy(&out.stderr));
    }
    std::fs::rename(&tmp, &path)?;
    Ok(path)
}

/// Writes `f64`s little-endian.
pub fn write_f64(path: &Path, v: &[f64]) -> Result<()> {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).with_context(|| format!("write {}", path.display()))
}

/// Writes `f32`s little-endian.
pub fn write_f32(path: &Path, v: &[f32]) -> Result<()> {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).with_context(|| format!("write {}", path.display()))
}

/// Writes points as `n x 3` little-endian `f64`.
pub fn write_points(path: &Path, pts: &[Point3<f64>]) -> Result<()> {
    let flat: Vec<f64> = pts.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    write_f64(path, &flat)
}

/// Writes a weighted edge list as text lines `i j w` (first line: `nodes edges`).
pub fn write_edges(path: &Path, g: &UnGraph<[f64; 3], f64>) -> Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(f, "{} {}", g.node_count(), g.edge_count())?;
    for e in g.raw_edges() {
        writeln!(
            f,
            "{} {} {:e}",
            e.source().index(),
            e.target().index(),
            e.weight
        )?;
    }
    f.flush()?;
    Ok(())
}

/// One segmented keyframe as the object query back-projects it: a real object's mask, the GFM
/// oracle's noisy depth and confidence, and the confidence threshold `foundit` uses.
pub struct SegmentedKeyframe {
    /// The mask: every pixel of the instance covering the most of the frame.
    pub mask: memory::Mask,
    /// Noisy depth (the sim's GFM oracle, 1 % per pixel).
    pub depth: memory::FloatImage,
    /// The oracle's confidence.
    pub confidence: memory::FloatImage,
    /// The frame's 5th confidence percentile (`foundit`'s `object_confidence_percentile`).
    pub threshold: f32,
    /// Intrinsics.
    pub intrinsics: memory::Intrinsics,
    /// World from camera.
    pub world_from_camera: Matrix4<f64>,
}

/// `count` keyframes spread evenly along the sim apartment's trajectory (518 x 294), each with
/// the mask of the object instance that covers the most of it (the largest masks a query cuts).
pub fn segmented_keyframes(count: usize, seed: u64) -> Result<Vec<SegmentedKeyframe>> {
    let world = sim::World::generate(&sim::WorldParams::default())?;
    let traj = world.trajectory(&sim::TrajectoryParams::default())?;
    let k = sim::Intrinsics::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::with_capacity(count);
    for i in 0..count {
        let pose = traj[i * traj.len() / count.max(1)].world_from_camera;
        let f = sim::render(&world, &k, &pose);
        let mut per: std::collections::HashMap<u32, usize> = std::collections::HashMap::new();
        for &id in &f.instance {
            if id != 0 {
                *per.entry(id).or_default() += 1;
            }
        }
        let Some((&id, _)) = per.iter().max_by_key(|&(id, n)| (*n, *id)) else {
            continue;
        };
        let (depth, conf) = sim::oracle::noisy_depth_and_confidence(
            &f,
            1.0,
            &sim::oracle::GfmParams::default(),
            &mut rng,
        );
        let mut sorted = conf.clone();
        sorted.sort_by(f32::total_cmp);
        let threshold = sorted[sorted.len() / 20];
        let (w, h) = (f.width, f.height);
        out.push(SegmentedKeyframe {
            mask: memory::Mask::new(w, h, f.instance.iter().map(|&x| x == id).collect())?,
            depth: memory::FloatImage::new(w, h, depth)?,
            confidence: memory::FloatImage::new(w, h, conf)?,
            threshold,
            intrinsics: memory::Intrinsics {
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
                width: w,
                height: h,
                pixel_centre: memory::PixelCentre::Integer,
            },
            world_from_camera: pose.to_homogeneous(),
        });
    }
    if out.is_empty() {
        bail!("no keyframe shows an object");
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_matches_reference() {
        // the first output of SplitMix64(0) (reference value of the published algorithm)
        assert_eq!(SplitMix64(0).next_u64(), 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn places_graph_shape() {
        let (g, rooms) = places_like_graph(10, 5, true, 1);
        assert_eq!(g.node_count(), 100);
        assert_eq!(rooms.len(), 100);
        assert!(g.edge_count() > 150 && g.edge_count() < 400);
    }

    #[test]
    fn region_problem_sizes() {
        let p = region_problem(1000, 16);
        assert_eq!(p.stats.len(), p.graph.node_count());
        assert_eq!(p.query.len(), 16);
        assert!((p.graph.node_count() as i64 - 1000).abs() < 40);
    }

    #[test]
    fn clouds_are_deterministic() {
        assert_eq!(plane_cloud(100, 1), plane_cloud(100, 1));
        assert_eq!(object_cloud(50, 2).len(), 50);
        let b = bimodal(3, 2, 1);
        assert_eq!(b.len(), 5);
    }
}
