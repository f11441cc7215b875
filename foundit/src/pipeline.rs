//! The mapping pipeline (paper Fig. 1): submaps from a source -> SL(4) pose graph -> keyframe visual
//! memory -> places -> per-place vMF statistics; queries at any time.
//!
//! A *source* (the simulator with its GFM oracle, a posed RGB-D dataset, or an ONNX GFM on images)
//! turns frames into [`SubmapInput`]s: per keyframe the image, depth and confidence in the submap's
//! units, the ground mask, intrinsics, the projective `submap_from_camera` (a 4x4 that maps a camera
//! point `K^-1 (u, v, 1) d` to the GFM's point map), and an image embedding. [`Mapper::add_submap`]
//! then:
//! 1. keeps pixels above the submap's confidence percentile (VGGT-SLAM: 25th) on a pixel grid
//!    (stride [`crate::config::SubmapConfig::point_stride`]) and maps them to the submap frame;
//! 2. **geometric mapping**: the first submap is anchored gravity-aligned and metric (ground-plane
//!    fit, known camera height); every later one gets a between factor to its predecessor from the
//!    shared overlap frame ([`crate::config::AlignmentMethod`]), and every submap a weak shape
//!    prior ("metric up to a similarity", [`crate::config::GraphConfig::shape_sigma_affine`]) while
//!    the anchor holds only the first submap's similarity part, so the world's shape is not the
//!    first submap's distortion; then the SL(4) graph is re-optimized (Levenberg-Marquardt; the
//!    map driver defers this to the loop-closure step, [`Mapper::add_submap_deferred`]);
//! 3. **object visual memory**: inserts the new keyframes (node = submap, `node_from_camera` = the
//!    keyframe's projective pose) and moves every node whose transform changed;
//! 4. **places**: integrates the submap's ground points and deforms earlier submaps' places.
//!
//! Per-place vMF statistics are fitted from the embeddings of the keyframes that observed each
//! place ([`Mapper::place_stats`]), with the regularized estimator that the regions layer relies on.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use nalgebra::{Isometry3, Matrix4, Matrix6, Point3, Rotation3, Vector3};
use places::{GroundPoint, PlacesLayer, Route, SubmapId, SubmapObservation};
use regions::PlaceStat;
use serde::{Deserialize, Serialize};
use sl4_graph::{
    AutoFactor, BetweenFactor, FactorGraph, GaussianNoise, Key, LieGroup, LmParams, NoiseModel,
    Optimizer, PriorFactor, SE3, SL4, ShapeFactor, SimilarityPriorResidual, Values,
};

use crate::config::Config;
use crate::geometry::transform;

/// Errors of the pipeline.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The input is inconsistent (sizes, missing data).
    #[error("bad input: {0}")]
    Input(String),
    /// The object memory failed.
    #[error(transparent)]
    Memory(#[from] memory::MemoryError),
    /// The places layer failed.
    #[error(transparent)]
    Places(#[from] places::PlacesError),
    /// The pose graph failed.
    #[error(transparent)]
    Graph(#[from] sl4_graph::Error),
    /// The regions layer failed.
    #[error(transparent)]
    Regions(#[from] regions::RegionsError),
    /// A vMF fit failed.
    #[error(transparent)]
    Vmf(#[from] vmf::VmfError),
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] sim::SimError),
    /// The GFM runtime failed.
    #[error(transparent)]
    Gfm(#[from] gfm::GfmError),
    /// The ground head failed.
    #[error(transparent)]
    GroundHead(#[from] ground_head::GroundHeadError),
    /// A dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    /// A configuration was refused ([`Config::validate`]).
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// Another live process is writing the map (see [`Mapper::open_read_only`]).
    #[error(
        "{path} is being mapped by process {pid}; open it read-only (queries do), or remove the lock file if no such process runs"
    )]
    Locked {
        /// The lock file.
        path: String,
        /// The writer's process id.
        pid: u32,
    },
    /// A write to a map opened read-only.
    #[error("the map at {0} is open read-only")]
    ReadOnly(String),
    /// A file could not be written or read.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
}

/// Result of the pipeline.
pub type Result<T> = std::result::Result<T, PipelineError>;

/// One keyframe of a submap, as a source provides it.
#[derive(Debug, Clone)]
pub struct KeyframeInput {
    /// Index of the frame in the input sequence.
    pub frame_index: usize,
    /// RGB image.
    pub rgb: memory::RgbImage,
    /// Depth (z along the optical axis) in the submap's units, row-major; non-finite = none.
    pub depth: Vec<f32>,
    /// Confidence per pixel (higher is better).
    pub confidence: Vec<f32>,
    /// Traversable-ground mask per pixel (ground head, or the simulator's mask).
    pub ground: Vec<bool>,
    /// Intrinsics.
    pub intrinsics: memory::Intrinsics,
    /// Projective map from camera points (`K^-1 (u, v, 1) d`) to the submap frame.
    pub submap_from_camera: Matrix4<f64>,
    /// Image embedding (any norm; normalized by the memory).
    pub embedding: Vec<f32>,
    /// Ground-truth pose, when the source has one (for evaluation only).
    pub gt_world_from_camera: Option<Isometry3<f64>>,
}

/// One submap: 16 new keyframes, after the first submap preceded by the overlap frame.
#[derive(Debug, Clone)]
pub struct SubmapInput {
    /// Keyframes in order.
    pub keyframes: Vec<KeyframeInput>,
    /// Whether `keyframes[0]` is the previous submap's last keyframe (the overlap frame).
    pub shares_first: bool,
    /// Time the GFM (or its stand-in) took, in ms.
    pub gfm_ms: f64,
    /// Time the image encoder took for the submap's keyframes, in ms.
    pub encoder_ms: f64,
}

/// How submaps are placed in the world.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Anchoring {
    /// Uncalibrated monocular: each submap is an SL(4) node chained by overlap homographies.
    Projective,
    /// Posed RGB-D: `submap_from_camera` already is `world_from_camera`; submaps sit at the identity.
    Posed,
}

/// Per-submap timing, in milliseconds (the paper's timing table, Sec. IV).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SubmapTiming {
    /// GFM (oracle or model) inference.
    pub gfm: f64,
    /// Alignment, graph construction and optimization, with loop-closure retrieval and
    /// verification.
    pub geometric_mapping: f64,
    /// Keyframe visual-memory bookkeeping (store, node transforms).
    pub object_memory: f64,
    /// Places integration and deformation, and per-place vMF statistics.
    pub places_regions: f64,
    /// Image-encoder inference for the submap's keyframes (model time, like `gfm`).
    #[serde(default)]
    pub encoder: f64,
    /// Saving the map state after the submap ([`Mapper::save`]), including the wait for the
    /// keyframe store's background writes.
    #[serde(default)]
    pub persist: f64,
    /// Time the keyframe store's background writer spent committing this submap's keyframes
    /// (PNG encoding, raw depth and confidence, fsyncs). It runs beside mapping, not on the
    /// mapping thread; the part mapping waits for is in `persist`.
    #[serde(default)]
    pub keyframe_writes: f64,
}

/// The overlap-relevant data of one keyframe: per grid pixel its camera point and confidence, its
/// point in the submap frame, and its projective `submap_from_camera`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct FrameSamples {
    camera: PixelMap<(Vector3<f64>, f32)>,
    submap: PixelMap<Point3<f64>>,
    submap_from_camera: Matrix4<f64>,
    #[serde(with = "finite_or_neg_inf")]
    threshold: f32,
}

/// Values by pixel index, sorted by it (the overlap frames' samples come in pixel order, and a
/// sorted vector is built in one pass where a tree map allocates per node); saved as a map from
/// pixel index to value, as the `BTreeMap` it replaced was.
#[derive(Debug, Clone)]
struct PixelMap<T>(Vec<(usize, T)>);

impl<T> Default for PixelMap<T> {
    fn default() -> Self {
        Self(Vec::new())
    }
}

impl<T> PixelMap<T> {
    /// From `(pixel, value)` pairs in any order (sorted here; a later duplicate pixel wins).
    fn from_pairs(mut pairs: Vec<(usize, T)>) -> Self {
        if !pairs.is_sorted_by_key(|p| p.0) {
            pairs.sort_by_key(|p| p.0);
        }
        // keep the last of equal pixels, as a map's insertion would
        let mut out: Vec<(usize, T)> = Vec::with_capacity(pairs.len());
        for p in pairs {
            match out.last_mut() {
                Some(last) if last.0 == p.0 => *last = p,
                _ => out.push(p),
            }
        }
        Self(out)
    }

    fn get(&self, pixel: &usize) -> Option<&T> {
        self.0
            .binary_search_by_key(pixel, |p| p.0)
            .ok()
            .map(|k| &self.0[k].1)
    }

    fn iter(&self) -> impl Iterator<Item = (&usize, &T)> {
        self.0.iter().map(|(k, v)| (k, v))
    }

    fn values(&self) -> impl Iterator<Item = &T> {
        self.0.iter().map(|(_, v)| v)
    }
}

impl<T: Serialize> Serialize for PixelMap<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_map(self.0.iter().map(|(k, v)| (k, v)))
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for PixelMap<T> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let m = BTreeMap::<usize, T>::deserialize(d)?;
        Ok(Self(m.into_iter().collect()))
    }
}

/// `f32` thresholds that may be `-inf` (no confidence) in JSON, which has no infinities.
mod finite_or_neg_inf {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f32, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_some(v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f32, D::Error> {
        Ok(Option::<f32>::deserialize(d)?.unwrap_or(f32::NEG_INFINITY))
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct SubmapRecord {
    world_from_submap: Matrix4<f64>,
}

/// A factor of the pose graph as the map file keeps it (the graph is rebuilt from these on open).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SavedFactor {
    /// Prior on one submap.
    Prior {
        /// Submap.
        submap: usize,
        /// Prior value (row-major 4x4, det 1).
        value: [f64; 16],
        /// Isotropic sigma.
        sigma: f64,
    },
    /// Relative transform `from^-1 to` between two submaps.
    Between {
        /// First submap.
        from: usize,
        /// Second submap.
        to: usize,
        /// Measured relative transform (row-major 4x4, det 1).
        measured: [f64; 16],
        /// Sigma (of the similarity coordinates when `shape_sigma` is given, else of all 15).
        sigma: f64,
        /// Sigma of the 8 shape coordinates (`sl4_graph::between_noise`); `None` = `sigma`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        shape_sigma: Option<f64>,
        /// Huber threshold (whitened units) for loop closures; `None` = Gaussian.
        huber: Option<f64>,
    },
    /// Prior on the similarity part of one submap only (`sl4_graph::SimilarityPriorResidual`).
    SimilarityPrior {
        /// Submap.
        submap: usize,
        /// Prior value (row-major 4x4, det 1).
        value: [f64; 16],
        /// Isotropic sigma of the 7 similarity coordinates.
        sigma: f64,
    },
    /// "This submap is metric up to a similarity" (`sl4_graph::ShapeResidual`).
    Shape {
        /// Submap.
        submap: usize,
        /// Sigma of the 6 stretch / shear entries.
        sigma_affine: f64,
        /// Sigma of the 3 projective entries (1 / m).
        sigma_projective: f64,
    },
}

/// One accepted loop closure.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LoopClosure {
    /// Earlier submap.
    pub old_submap: usize,
    /// Current submap.
    pub new_submap: usize,
    /// Earlier keyframe (memory id).
    pub old_keyframe: memory::KeyframeId,
    /// Current keyframe (memory id).
    pub new_keyframe: memory::KeyframeId,
    /// Embedding cosine of the two keyframes.
    pub similarity: f32,
    /// Fraction of the current frame's pixels that the earlier frame sees at a consistent depth.
    pub overlap: f64,
}

/// A loop-closure candidate ([`Mapper::loop_candidates`]).
#[derive(Debug, Clone)]
pub struct LoopCandidate {
    /// Keyframe of the new submap.
    pub new: KeyframeRecord,
    /// Earlier keyframe.
    pub old: KeyframeRecord,
    /// Embedding cosine.
    pub similarity: f32,
}

/// Fraction of `a`'s confident pixels (stride 4) that land inside `b`'s image at a depth within
/// 5 % of `b`'s own depth there, both frames being in one pair frame.
fn pair_overlap(a: &crate::source::FrameGeometry, b: &crate::source::FrameGeometry) -> f64 {
    let (ka, kb) = (&a.intrinsics, &b.intrinsics);
    let Some(b_from_l) = b.submap_from_camera.try_inverse() else {
        return 0.0;
    };
    let m = b_from_l * a.submap_from_camera;
    let wa = ka.width as usize;
    // the percentile of the stride-4 grid that is tested (a uniform sample of the frame)
    let grid = (0..ka.height as usize).step_by(4).flat_map(|v| {
        a.confidence[v * wa..(v + 1) * wa]
            .iter()
            .step_by(4)
            .copied()
    });
    let thr = percentile(grid, 25.0).unwrap_or(f32::NEG_INFINITY);
    let (mut tried, mut good) = (0usize, 0usize);
    for v in (0..ka.height as usize).step_by(4) {
        for u in (0..wa).step_by(4) {
            let i = v * wa + u;
            let d = f64::from(a.depth[i]);
            if !(d.is_finite() && d > 0.0) || a.confidence[i] < thr {
                continue;
            }
            tried += 1;
            let Some(x) = transform(&m, &ka.backproject(u as u32, v as u32, d)) else {
                continue;
            };
            let Some((ub, vb)) = kb.project_to_pixel(&x.coords) else {
                continue;
            };
            let db = f64::from(b.depth[(vb as usize) * kb.width as usize + ub as usize]);
            if db.is_finite() && db > 0.0 && ((x.z - db) / db).abs() < 0.05 {
                good += 1;
            }
        }
    }
    if tried == 0 {
        0.0
    } else {
        good as f64 / tried as f64
    }
}

/// `map.json` format name and version.
pub const MAP_FORMAT: &str = "foundit-map";
/// Version of `map.json`.
pub const MAP_VERSION: u32 = 1;
const MAP_FILE: &str = "map.json";
const CACHE_FILE: &str = "cache.json";

#[derive(Serialize, Deserialize)]
struct MapFile {
    format: String,
    version: u32,
    config: Config,
    anchoring: Anchoring,
    dim: usize,
    source: serde_json::Value,
    finished: bool,
    submaps: Vec<SubmapRecord>,
    factors: Vec<SavedFactor>,
    loops: Vec<LoopClosure>,
    keyframes: Vec<KeyframeRecord>,
    timings: Vec<SubmapTiming>,
    last_samples: Option<FrameSamples>,
    /// File (in the map folder) with the places layer of this state.
    places_file: String,
}

/// What the mapper keeps per keyframe.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KeyframeRecord {
    /// Id in the object memory.
    pub memory_id: memory::KeyframeId,
    /// Submap (node) it belongs to.
    pub submap: usize,
    /// Index of the frame in the input sequence.
    pub frame_index: usize,
    /// Projective `submap_from_camera`, row-major.
    pub submap_from_camera: [f64; 16],
    /// Ground-truth pose (translation xyz + quaternion xyzw), if known.
    pub gt_pose: Option<[f64; 7]>,
}

/// The map under construction, queryable at any time. Its folder is its state:
///
/// ```text
/// MAP/map.json            format + version, config, source description, submap transforms, the
///                         pose graph's factors, loop closures, keyframe records, timings, the
///                         last overlap frame's samples, and the name of the places file
/// MAP/places-NNNNNN.json  the places layer of that state (crate `places`' JSON)
/// MAP/keyframes/          the keyframe visual memory (crate `memory`'s crash-safe store)
/// MAP/cache.json          the cached memory (resolved object queries)
/// ```
///
/// [`Mapper::save`] writes the places file, then `map.json` (the commit point, atomic), then
/// removes older places files. [`Mapper::open`] reads `map.json` and rolls the keyframe store
/// back to the keyframes it records, so a crash anywhere reopens as the last saved state.
pub struct Mapper {
    root: std::path::PathBuf,
    config: Config,
    anchoring: Anchoring,
    memory: memory::ObjectMemory,
    places: PlacesLayer,
    graph: FactorGraph,
    values: Values,
    optimizer: Optimizer,
    submaps: Vec<SubmapRecord>,
    factors: Vec<SavedFactor>,
    loops: Vec<LoopClosure>,
    last_samples: Option<FrameSamples>,
    keyframes: Vec<KeyframeRecord>,
    timings: Vec<SubmapTiming>,
    /// Background-writer milliseconds already attributed to earlier submaps.
    writer_ms_seen: f64,
    /// What the within-submap refinement did to the last submap (not saved).
    last_refine: RefineReport,
    /// Loop factors (or a submap, [`Mapper::add_submap_deferred`]) were added since the last
    /// optimization ([`Mapper::apply_loops`]).
    loops_pending: bool,
    dim: usize,
    source: serde_json::Value,
    finished: bool,
    read_only: bool,
    _lock: Option<WriterLock>,
}

const LOCK_FILE: &str = "writer.lock";

/// The map folder's writer lock: `writer.lock` holds the writing process's id. A lock whose
/// process no longer runs (a crash, `kill -9`) is stale and taken over.
#[derive(Debug)]
struct WriterLock {
    path: std::path::PathBuf,
}

fn pid_alive(pid: u32) -> bool {
    // Linux (and Jetson) expose /proc; elsewhere assume the writer runs.
    if !Path::new("/proc/self").exists() {
        return true;
    }
    Path::new("/proc").join(pid.to_string()).exists()
}

impl WriterLock {
    fn acquire(dir: &Path) -> Result<Self> {
        use std::io::Write;
        let path = dir.join(LOCK_FILE);
        let io = |source| PipelineError::Io {
            path: path.display().to_string(),
            source,
        };
        std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io {
            path: dir.display().to_string(),
            source,
        })?;
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    write!(f, "{}", std::process::id()).map_err(io)?;
                    f.sync_all().map_err(io)?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let pid = std::fs::read_to_string(&path)
                        .ok()
                        .and_then(|t| t.trim().parse::<u32>().ok());
                    match pid {
                        Some(p) if p != std::process::id() && pid_alive(p) => {
                            return Err(PipelineError::Locked {
                                path: path.display().to_string(),
                                pid: p,
                            });
                        }
                        // stale (or unreadable: a writer died while creating it)
                        _ => {
                            let _ = std::fs::remove_file(&path);
                        }
                    }
                }
                Err(e) => return Err(io(e)),
            }
        }
        Err(PipelineError::Locked {
            path: path.display().to_string(),
            pid: 0,
        })
    }
}

impl Drop for WriterLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

fn key(submap: usize) -> Key<SL4> {
    Key::new(submap as u64)
}

/// The `p`-th percentile (0..100) of the finite values, by nearest rank (linear-time selection:
/// a submap has 17 x 152k confidences).
pub fn percentile(values: impl Iterator<Item = f32>, p: f64) -> Option<f32> {
    let mut v: Vec<f32> = values.filter(|x| x.is_finite()).collect();
    percentile_in_place(&mut v, p)
}

/// [`percentile`] of finite `values`, reordering them (a selection, O(n)); repeated calls on the
/// same slice stay correct, since a selection keeps the multiset.
pub fn percentile_in_place(values: &mut [f32], p: f64) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let k = nearest_rank(values.len(), p);
    let (_, x, _) = values.select_nth_unstable_by(k, f32::total_cmp);
    Some(*x)
}

/// Sorted index of the `p`-th percentile (0..100) of `len > 0` values, by nearest rank.
fn nearest_rank(len: usize, p: f64) -> usize {
    let last = len - 1;
    (((p.clamp(0.0, 100.0) / 100.0) * last as f64).round() as usize).min(last)
}

/// [`percentile_in_place`] at `p` and at `q`, with the second selection on the part of `values`
/// that the first one left on the second rank's side (after a selection at rank `k` the `k`
/// smallest values lie before it): about `q / p` of the work of a second full selection when
/// `q < p`.
pub fn two_percentiles_in_place(values: &mut [f32], p: f64, q: f64) -> Option<(f32, f32)> {
    if values.is_empty() {
        return None;
    }
    let (kp, kq) = (nearest_rank(values.len(), p), nearest_rank(values.len(), q));
    let (lo, x, hi) = values.select_nth_unstable_by(kp, f32::total_cmp);
    let x = *x;
    let y = match kq.cmp(&kp) {
        std::cmp::Ordering::Equal => x,
        std::cmp::Ordering::Less => *lo.select_nth_unstable_by(kq, f32::total_cmp).1,
        std::cmp::Ordering::Greater => *hi.select_nth_unstable_by(kq - kp - 1, f32::total_cmp).1,
    };
    Some((x, y))
}

/// What [`refine_keyframe_poses`] did to one submap.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RefineReport {
    /// Consecutive keyframe pairs aligned (the others kept the GFM's relative pose).
    pub aligned: usize,
    /// Consecutive keyframe pairs in the submap.
    pub pairs: usize,
    /// Mean fraction of the source points associated, over the aligned pairs.
    pub mean_overlap: f64,
    /// Whether the submap's relative keyframe poses were rigid (refinable) at all.
    pub rigid: bool,
    /// Skip pairs (`j`, `j + k`) tried ([`crate::config::MappingConfig::refine_skips`]).
    pub skip_pairs: usize,
    /// Skip pairs aligned (they join the pose graph).
    pub skip_aligned: usize,
    /// Whether the pose graph over the consecutive and skip alignments was solved (else the
    /// consecutive alignments were chained).
    pub graph_solved: bool,
}

/// `a⁻¹ b` as a rigid transform, when it is one (a GFM's poses inside one submap differ by rigid
/// motions, its projective distortion being common to all of them).
fn rigid_between(a: &Matrix4<f64>, b: &Matrix4<f64>) -> Option<Isometry3<f64>> {
    let m = a.try_inverse()? * b;
    let w = m[(3, 3)];
    if w.is_nan() || w.abs() <= 1e-12 {
        return None;
    }
    let m = m / w;
    let bottom = m[(3, 0)].abs() + m[(3, 1)].abs() + m[(3, 2)].abs();
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    let scale = r.determinant().cbrt();
    if bottom > 1e-6
        || (scale - 1.0).abs() > 1e-4
        || (r.transpose() * r - nalgebra::Matrix3::identity()).norm() > 1e-4
    {
        return None;
    }
    Some(isometry(&r, &Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])))
}

/// The rigid transform of a (numerically) orthonormal rotation matrix and a translation.
fn isometry(r: &nalgebra::Matrix3<f64>, t: &Vector3<f64>) -> Isometry3<f64> {
    let rot = Rotation3::from_matrix_eps(r, 1e-12, 20, Rotation3::identity());
    Isometry3::from_parts(
        nalgebra::Translation3::from(*t),
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// `items.iter().map(f)` on up to `threads` scoped threads (contiguous chunks, order kept).
fn par_map<T: Sync, R: Send>(items: &[T], threads: usize, f: &(impl Fn(&T) -> R + Sync)) -> Vec<R> {
    if threads <= 1 || items.len() < 2 {
        return items.iter().map(f).collect();
    }
    let chunk = items.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .skip(1)
            .map(|c| scope.spawn(move || c.iter().map(f).collect::<Vec<R>>()))
            .collect();
        let mut out: Vec<R> = items[..chunk.min(items.len())].iter().map(f).collect();
        for h in handles {
            match h.join() {
                Ok(v) => out.extend(v),
                Err(e) => std::panic::resume_unwind(e),
            }
        }
        out
    })
}

/// One keyframe's share of a submap ([`frame_points`]).
#[derive(Default)]
struct FramePoints {
    ground: Vec<GroundPoint>,
    other: Vec<Point3<f64>>,
    /// `(pixel, camera-frame point, confidence, submap point)` of every finite pixel of the grid
    /// (only when asked for: the overlap frames' scale estimate).
    samples: Vec<(usize, Vector3<f64>, f32, Point3<f64>)>,
}

/// Threads for the per-keyframe work of one submap (two: the machine the targets name). Asked of
/// the system once per process: `available_parallelism` reads the cgroup's CPU quota files on
/// Linux, and a submap asks twice (about 1.5 % of the refinement's time in a profile of
/// `foundit demo`).
fn mapping_threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(|| {
        std::thread::available_parallelism()
            .map(|t| t.get())
            .unwrap_or(1)
            .clamp(1, 2)
    })
}

/// The points of keyframe `kf` on the `stride` grid in the submap frame: ground and other points
/// from the pixels with confidence above `thr` (when `points`), and every finite pixel as a
/// sample (when `samples`).
fn frame_points(
    kf: &KeyframeInput,
    kf_id: u32,
    stride: usize,
    thr: f32,
    samples: bool,
    points: bool,
) -> FramePoints {
    let mut out = FramePoints::default();
    let k = &kf.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    let off = k.pixel_centre.offset();
    // x_c = d (x_n, y_n, 1) with the normalized coordinates x_n = (u + off - c_x) / f_x;
    // the submap point is dehom(M [x_c; 1]) = dehom(d (M_0 x_n + M_1 y_n + M_2) + M_3)
    // for the columns M_j of `submap_from_camera`: per row the y_n part is shared.
    let m = &kf.submap_from_camera;
    let (m0, m1, m2, m3) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
        m.column(3).into_owned(),
    );
    let xn: Vec<f64> = (0..w)
        .step_by(stride)
        .map(|u| (u as f64 + off - k.cx) / k.fx)
        .collect();
    if points {
        let grid = xn.len() * h.div_ceil(stride);
        out.other.reserve(grid);
    }
    for v in (0..h).step_by(stride) {
        let yn = (v as f64 + off - k.cy) / k.fy;
        let row_ray = m1 * yn + m2;
        for (&xn, u) in xn.iter().zip((0..w).step_by(stride)) {
            let idx = v * w + u;
            let d = f64::from(kf.depth[idx]);
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let Some(x) = crate::geometry::dehomogenize(&((m0 * xn + row_ray) * d + m3)) else {
                continue;
            };
            let c = kf.confidence[idx];
            // (pixels come in increasing index order: the maps are bulk-built from them)
            if samples {
                out.samples
                    .push((idx, Vector3::new(xn * d, yn * d, d), c, x));
            }
            if !points || c <= thr {
                continue;
            }
            if kf.ground[idx] {
                out.ground.push(GroundPoint {
                    position: x,
                    keyframe: places::KeyframeId(u64::from(kf_id)),
                });
            } else {
                out.other.push(x);
            }
        }
    }
    out
}

/// Within-submap refinement of the keyframe poses (`submap_from_camera`): each keyframe's depth
/// (pixels with confidence above `threshold`) is aligned to its predecessor's by point-to-plane
/// ICP ([`sl4_graph::icp::align`], block points, a prior around the GFM's relative pose). The
/// depth maps of a GFM are far more self-consistent than its per-frame poses (which drift along
/// the batch), so this removes most of that drift. With
/// [`crate::config::MappingConfig::refine_photometric_weight`] > 0 (the default) each alignment
/// also uses the keyframes' images (`sl4_graph::icp`'s photometric term), which fixes what the
/// depth leaves weakly observed (a wall sliding along itself).
///
/// Chaining the consecutive alignments alone adds up their errors like a random walk (one weakly
/// observed pitch-and-lift direction per pair). With skip edges
/// ([`crate::config::MappingConfig::refine_skips`]) keyframe `j` is also aligned to `j + k` (for
/// each listed `k` and each `j` a multiple of `k`, starting from the chained estimate), and the
/// relative poses `X_j = C0_from_Cj` are the solution of a pose graph on SE(3): `X_0 = I` held,
/// one between factor `r = log(Z⁻¹ X_i⁻¹ X_j)` per alignment, where a consecutive pair's `Z` is
/// its ICP estimate with the information of data and prior together (the GFM's relative pose
/// with the prior's information alone where the ICP failed), and a skip pair's `Z` its ICP
/// estimate with the data's information only (its prior, the GFM's sigmas times `sqrt(k)` about
/// the chain, only steadies the solve). The ICP's information is for a left perturbation
/// `exp(ξ_L) Z` (target frame); the factor's chart is the right one, `Z exp(ξ_R)`, and since
/// `exp(ξ_L) Z = Z exp(Ad(Z⁻¹) ξ_L)` the information becomes `Λ_R = Ad(Z)ᵀ Λ_L Ad(Z)`. The graph
/// is solved by Levenberg-Marquardt from the chain (a failed solve keeps the chain). Then
/// `P'_j = P_0 X_j`: the first keyframe (the overlap frame the previous submap is aligned to)
/// keeps its pose. A submap whose relative poses are not rigid is left unchanged.
pub fn refine_keyframe_poses(
    keyframes: &mut [KeyframeInput],
    threshold: f32,
    config: &crate::config::MappingConfig,
) -> RefineReport {
    let frames: Vec<RefineFrame> = keyframes
        .iter()
        .map(|k| RefineFrame {
            depth: &k.depth,
            confidence: &k.confidence,
            intrinsics: &k.intrinsics,
            rgb: Some(&k.rgb),
        })
        .collect();
    let mut poses: Vec<Matrix4<f64>> = keyframes.iter().map(|k| k.submap_from_camera).collect();
    let report = refine_poses(&frames, &mut poses, threshold, config);
    for (k, p) in keyframes.iter_mut().zip(poses) {
        k.submap_from_camera = p;
    }
    report
}

/// One frame of [`refine_poses`].
struct RefineFrame<'a> {
    depth: &'a [f32],
    confidence: &'a [f32],
    intrinsics: &'a memory::Intrinsics,
    /// The image, for the photometric term (`None`: depth only).
    rgb: Option<&'a memory::RgbImage>,
}

/// The ICP parameters of [`refine_keyframe_poses`] from `config` (before each pair's prior
/// translation sigma is scaled by its median depth).
pub fn refine_icp_params(config: &crate::config::MappingConfig) -> sl4_graph::icp::IcpParams {
    sl4_graph::icp::IcpParams {
        block: config.refine_block.max(1),
        pixel_step: config.refine_pixel_step.max(1),
        source_step: config.refine_source_step.max(1),
        max_iterations: config.refine_iterations,
        point_sigma: config.refine_point_sigma,
        prior_rotation_sigma: config.refine_prior_rotation,
        photometric_weight: config.refine_photometric_weight,
        photo_min_gradient: config.refine_photometric_min_gradient,
        ..sl4_graph::icp::IcpParams::default()
    }
}

/// The ICP camera of a keyframe's intrinsics.
pub fn icp_camera(k: &memory::Intrinsics) -> sl4_graph::icp::Pinhole {
    sl4_graph::icp::Pinhole {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        width: k.width as usize,
        height: k.height as usize,
        offset: k.pixel_centre.offset(),
    }
}

/// [`refine_keyframe_poses`] on frames and their poses.
fn refine_poses(
    frames: &[RefineFrame],
    poses: &mut [Matrix4<f64>],
    threshold: f32,
    config: &crate::config::MappingConfig,
) -> RefineReport {
    use sl4_graph::icp::{BlockCloud, IcpParams, align};
    let n = frames.len().min(poses.len());
    let mut report = RefineReport {
        pairs: n.saturating_sub(1),
        ..RefineReport::default()
    };
    let rel: Option<Vec<Isometry3<f64>>> = (1..n)
        .map(|j| rigid_between(&poses[j - 1], &poses[j]))
        .collect();
    let Some(mut rel) = rel else {
        return report;
    };
    report.rigid = true;
    let params = refine_icp_params(config);
    let cloud = |f: &RefineFrame| {
        let (depth, conf, k) = (f.depth, f.confidence, f.intrinsics);
        let c = BlockCloud::new(depth, icp_camera(k), &params, |i| {
            conf.get(i).is_some_and(|c| *c > threshold)
        });
        match f.rgb.filter(|_| params.photometric_weight > 0.0) {
            Some(rgb) if rgb.width == k.width && rgb.height == k.height => {
                c.with_rgb8(&rgb.data, &params)
            }
            _ => c,
        }
    };
    // Both stages split into contiguous halves over two threads (the clouds, then the pairs).
    let threads = mapping_threads();
    let clouds: Vec<BlockCloud> = par_map(&frames[..n], threads, &cloud);
    // each pair's parameters: the prior's translation sigma is relative to its median depth
    let pair_params: Vec<Option<IcpParams>> = clouds[..n.saturating_sub(1)]
        .iter()
        .map(|c| {
            Some(IcpParams {
                prior_translation_sigma: config.refine_prior_translation * c.median_depth()?,
                ..params.clone()
            })
        })
        .collect();
    let pair = |j: usize, r: &Isometry3<f64>| {
        align(&clouds[j], &clouds[j + 1], r, pair_params[j].as_ref()?)
    };
    let indexed: Vec<(usize, Isometry3<f64>)> = rel.iter().copied().enumerate().collect();
    let results = par_map(&indexed, threads, &|(j, r)| pair(*j, r));
    let mut overlap = 0.0;
    let gfm_rel = rel.clone();
    let mut infos: Vec<Option<Matrix6<f64>>> = Vec::with_capacity(rel.len());
    for (r, res) in rel.iter_mut().zip(results) {
        infos.push(res.as_ref().map(|res| res.information));
        if let Some(res) = res {
            *r = res.target_from_source;
            report.aligned += 1;
            overlap += res.overlap;
        }
    }
    if report.aligned > 0 {
        report.mean_overlap = overlap / report.aligned as f64;
    }
    let skips: Vec<(usize, usize)> = config
        .refine_skips
        .iter()
        .filter(|&&k| k >= 2)
        .flat_map(|&k| {
            (0..n)
                .step_by(k)
                .filter(move |j| j + k < n)
                .map(move |j| (j, j + k))
        })
        .collect();
    if skips.is_empty() || report.aligned == 0 {
        for j in 1..n {
            poses[j] = poses[j - 1] * rel[j - 1].to_homogeneous();
        }
        return report;
    }
    let mut chain = vec![Isometry3::identity(); n];
    for j in 1..n {
        chain[j] = chain[j - 1] * rel[j - 1];
    }
    let skip = |&(a, b): &(usize, usize)| {
        let first = pair_params[a].as_ref()?;
        let spread = ((b - a) as f64).sqrt();
        let params = IcpParams {
            prior_rotation_sigma: first.prior_rotation_sigma * spread,
            prior_translation_sigma: first.prior_translation_sigma * spread,
            max_iterations: config.refine_skip_iterations.max(1),
            ..first.clone()
        };
        align(
            &clouds[a],
            &clouds[b],
            &(chain[a].inverse() * chain[b]),
            &params,
        )
        .map(|r| (a, b, r))
    };
    let skip_results: Vec<_> = par_map(&skips, threads, &skip)
        .into_iter()
        .flatten()
        .collect();
    report.skip_pairs = skips.len();
    report.skip_aligned = skip_results.len();
    let mut edges: Vec<(usize, usize, Isometry3<f64>, Matrix6<f64>)> =
        Vec::with_capacity(n + skips.len());
    for j in 0..n - 1 {
        // a frame without block points has no alignment: its GFM pose with the GFM's sigmas
        // (the translation's relative to a unit depth)
        let prior = pair_params[j]
            .as_ref()
            .unwrap_or(&IcpParams {
                prior_translation_sigma: config.refine_prior_translation,
                ..params.clone()
            })
            .prior_information();
        edges.push(match infos[j] {
            Some(h) => (j, j + 1, rel[j], h + prior),
            None => (j, j + 1, gfm_rel[j], prior),
        });
    }
    for (a, b, r) in skip_results {
        edges.push((a, b, r.target_from_source, r.information));
    }
    if let Some(solved) = solve_pose_chain(&chain, &edges) {
        chain = solved;
        report.graph_solved = true;
    }
    let p0 = poses[0];
    for j in 1..n {
        poses[j] = p0 * chain[j].to_homogeneous();
    }
    report
}

fn se3_of(t: &Isometry3<f64>) -> SE3 {
    SE3::new(
        t.rotation.to_rotation_matrix().into_inner(),
        t.translation.vector,
    )
}

/// The information `Λ_L` of a left perturbation `exp(ξ_L) Z` as that of the right perturbation
/// `Z exp(ξ_R)` that [`BetweenFactor`] linearizes: `ξ_L = Ad(Z) ξ_R`, so `Λ_R = Ad(Z)ᵀ Λ_L Ad(Z)`.
fn right_information(z: &Isometry3<f64>, left: &Matrix6<f64>) -> nalgebra::DMatrix<f64> {
    let ad = se3_of(z).adjoint();
    let l = nalgebra::DMatrix::from_column_slice(6, 6, left.as_slice());
    ad.transpose() * l * ad
}

/// Solves the pose graph of [`refine_keyframe_poses`]: nodes `X_j` from `initial` (`X_0` held),
/// one SE(3) between factor per edge `(i, j, Z ≈ X_i⁻¹ X_j, left information)`. `None` when a
/// factor cannot be built or the optimizer fails.
fn solve_pose_chain(
    initial: &[Isometry3<f64>],
    edges: &[(usize, usize, Isometry3<f64>, Matrix6<f64>)],
) -> Option<Vec<Isometry3<f64>>> {
    let node = |j: usize| Key::<SE3>::new(j as u64);
    let mut graph = FactorGraph::new();
    let mut values = Values::new();
    for (j, x) in initial.iter().enumerate() {
        values.insert(node(j), se3_of(x));
    }
    graph.fix(0);
    for (i, j, z, info) in edges {
        let noise = GaussianNoise::from_information(&right_information(z, info)).ok()?;
        graph.add(BetweenFactor::new(node(*i), node(*j), se3_of(z), noise).ok()?);
    }
    let solution = sl4_graph::optimize(&graph, values, LmParams::default()).ok()?;
    (0..initial.len())
        .map(|j| {
            let x = solution.values.get(node(j)).ok()?;
            Some(isometry(&x.rotation, &x.translation))
        })
        .collect()
}

impl Mapper {
    /// A new, empty map in the folder `dir` (created; it must not hold a map yet), for embeddings
    /// of `dim`. The empty state is saved at once, so the folder is a map from the start. A
    /// configuration with a setting out of range ([`Config::validate`]) is refused.
    pub fn create(config: Config, anchoring: Anchoring, dir: &Path, dim: usize) -> Result<Self> {
        config.validate()?;
        if dir.join(MAP_FILE).exists() {
            return Err(PipelineError::Input(format!(
                "{} already holds a map (open it, or choose another folder)",
                dir.display()
            )));
        }
        let lock = WriterLock::acquire(dir)?;
        let mut store = memory::KeyframeStore::create(dir.join("keyframes"), dim)?;
        // Keyframe files are written by the store's background thread; `save` flushes them
        // before `map.json`, the commit point, refers to them.
        store.set_background_writes(true)?;
        let memory = memory::ObjectMemory::new(store, config.memory);
        let places = PlacesLayer::new(config.places.clone())?;
        let mapper = Self {
            root: dir.to_path_buf(),
            optimizer: optimizer_for(&config),
            config,
            anchoring,
            memory,
            places,
            graph: FactorGraph::new(),
            values: Values::new(),
            submaps: Vec::new(),
            factors: Vec::new(),
            loops: Vec::new(),
            last_samples: None,
            keyframes: Vec::new(),
            timings: Vec::new(),
            writer_ms_seen: 0.0,
            last_refine: RefineReport::default(),
            loops_pending: false,
            dim,
            source: serde_json::Value::Null,
            finished: false,
            read_only: false,
            _lock: Some(lock),
        };
        mapper.save()?;
        Ok(mapper)
    }

    /// Reopens a map folder written by [`Mapper::save`] (see the type's doc for the layout). The
    /// keyframe store is rolled back to the keyframes `map.json` records (a crash after a submap's
    /// keyframes were stored but before the submap was saved); the pose graph is rebuilt from the
    /// saved factors and the cached memory reloaded with the saved node transforms.
    pub fn open(dir: &Path) -> Result<Self> {
        let lock = WriterLock::acquire(dir)?;
        let mut m = Self::open_impl(dir, false)?;
        m._lock = Some(lock);
        Ok(m)
    }

    /// Opens a map that another process may be writing at its last saved state, changing no
    /// file: keyframes stored after that state are ignored, node transforms come from `map.json`,
    /// and [`Self::save`] fails ([`Self::save_cache`] keeps results in RAM). A writer replacing
    /// the state meanwhile is retried a few times.
    pub fn open_read_only(dir: &Path) -> Result<Self> {
        let mut last = None;
        for _ in 0..5 {
            match Self::open_impl(dir, true) {
                Ok(m) => return Ok(m),
                Err(e) => last = Some(e),
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        Err(last.unwrap_or_else(|| PipelineError::ReadOnly(dir.display().to_string())))
    }

    /// Opens for writing, or read-only when another live process writes the map.
    pub fn open_or_read_only(dir: &Path) -> Result<Self> {
        match Self::open(dir) {
            Err(PipelineError::Locked { .. }) => Self::open_read_only(dir),
            other => other,
        }
    }

    /// Whether the map was opened read-only.
    pub fn is_read_only(&self) -> bool {
        self.read_only
    }

    fn open_impl(dir: &Path, read_only: bool) -> Result<Self> {
        let path = dir.join(MAP_FILE);
        let bytes = std::fs::read(&path).map_err(|source| PipelineError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let file: MapFile = serde_json::from_slice(&bytes)
            .map_err(|e| PipelineError::Input(format!("{}: {e}", path.display())))?;
        if file.format != MAP_FORMAT || file.version != MAP_VERSION {
            return Err(PipelineError::Input(format!(
                "{}: format {} version {}, expected {MAP_FORMAT} {MAP_VERSION}",
                path.display(),
                file.format,
                file.version
            )));
        }
        let ppath = dir.join(&file.places_file);
        let pjson = std::fs::read_to_string(&ppath).map_err(|source| PipelineError::Io {
            path: ppath.display().to_string(),
            source,
        })?;
        let places = PlacesLayer::from_json(&pjson)
            .map_err(|e| PipelineError::Input(format!("{}: {e}", ppath.display())))?;
        let mut store = if read_only {
            memory::KeyframeStore::open_read_only(
                dir.join("keyframes"),
                Some(file.keyframes.len()),
            )?
        } else {
            memory::KeyframeStore::open(dir.join("keyframes"))?
        };
        if store.dim() != file.dim {
            return Err(PipelineError::Input(format!(
                "{}: embedding dimension {} but the keyframe store has {}",
                path.display(),
                file.dim,
                store.dim()
            )));
        }
        if store.len() < file.keyframes.len() {
            return Err(PipelineError::Input(format!(
                "{}: records {} keyframes but the store holds only {}",
                path.display(),
                file.keyframes.len(),
                store.len()
            )));
        }
        if !read_only {
            store.truncate(file.keyframes.len())?;
            store.set_background_writes(true)?;
        }
        for (i, k) in file.keyframes.iter().enumerate() {
            if k.memory_id as usize != i || k.submap >= file.submaps.len() {
                return Err(PipelineError::Input(format!(
                    "{}: keyframe record {i} is inconsistent",
                    path.display()
                )));
            }
        }
        let mut memory = memory::ObjectMemory::new(store, file.config.memory);
        let nodes: Vec<(u64, Matrix4<f64>)> = file
            .submaps
            .iter()
            .enumerate()
            .map(|(j, r)| (j as u64, r.world_from_submap))
            .collect();
        if !nodes.is_empty() {
            memory.set_world_from_nodes(&nodes)?;
        }
        let cache = dir.join(CACHE_FILE);
        if cache.exists() {
            memory.load_cache(&cache)?;
        }
        let mut graph = FactorGraph::new();
        for f in &file.factors {
            add_factor(&mut graph, f, file.submaps.len())?;
        }
        let mut values = Values::new();
        for (j, r) in file.submaps.iter().enumerate() {
            values.insert(key(j), SL4::from_matrix(r.world_from_submap)?);
        }
        // drop places files of other (older or unfinished) states
        if let (false, Ok(rd)) = (read_only, std::fs::read_dir(dir)) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with("places-") && name != file.places_file {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        Ok(Self {
            root: dir.to_path_buf(),
            optimizer: optimizer_for(&file.config),
            config: file.config,
            anchoring: file.anchoring,
            memory,
            places,
            graph,
            values,
            submaps: file.submaps,
            factors: file.factors,
            loops: file.loops,
            last_samples: file.last_samples,
            keyframes: file.keyframes,
            timings: file.timings,
            writer_ms_seen: 0.0,
            last_refine: RefineReport::default(),
            loops_pending: false,
            dim: file.dim,
            source: file.source,
            finished: file.finished,
            read_only,
            _lock: None,
        })
    }

    /// Saves the state (see the type's doc): places file, then `map.json` atomically, then the
    /// cached memory; returns the time it took in ms.
    pub fn save(&self) -> Result<f64> {
        if self.read_only {
            return Err(PipelineError::ReadOnly(self.root.display().to_string()));
        }
        let t = Instant::now();
        // Every keyframe that map.json will list is on disk first.
        self.memory.store().flush()?;
        let io = |p: &Path| {
            let path = p.display().to_string();
            move |source| PipelineError::Io { path, source }
        };
        let places_file = format!("places-{:06}.json", self.submaps.len());
        let ppath = self.root.join(&places_file);
        crate::io::write_atomic(&ppath, self.places.to_json()?.as_bytes()).map_err(io(&ppath))?;
        let file = MapFileRef {
            format: MAP_FORMAT,
            version: MAP_VERSION,
            config: &self.config,
            anchoring: self.anchoring,
            dim: self.dim,
            source: &self.source,
            finished: self.finished,
            submaps: &self.submaps,
            factors: &self.factors,
            loops: &self.loops,
            keyframes: &self.keyframes,
            timings: &self.timings,
            last_samples: self.last_samples.as_ref(),
            places_file: &places_file,
        };
        let json = serde_json::to_vec(&file)
            .map_err(|e| PipelineError::Input(format!("serializing the map: {e}")))?;
        let mpath = self.root.join(MAP_FILE);
        crate::io::write_atomic(&mpath, &json).map_err(io(&mpath))?;
        if let Ok(rd) = std::fs::read_dir(&self.root) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.starts_with("places-") && name.ends_with(".json") && name != places_file {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        self.save_cache()?;
        Ok(t.elapsed().as_secs_f64() * 1e3)
    }

    /// Saves only the cached memory (after queries).
    pub fn save_cache(&self) -> Result<()> {
        if self.read_only {
            return Ok(());
        }
        Ok(self.memory.save_cache(&self.root.join(CACHE_FILE))?)
    }

    /// The map folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// How the map was made (set by the caller, saved with the map; e.g. the input format and
    /// the models), so that a later process can resume it or answer queries with the same models.
    pub fn source(&self) -> &serde_json::Value {
        &self.source
    }

    /// Sets the source description (see [`Self::source`]).
    pub fn set_source(&mut self, source: serde_json::Value) {
        self.source = source;
    }

    /// Whether the source was mapped to its end.
    pub fn is_finished(&self) -> bool {
        self.finished
    }

    /// Marks the map as complete (or not).
    pub fn set_finished(&mut self, finished: bool) {
        self.finished = finished;
    }

    /// Anchoring of the map.
    pub fn anchoring(&self) -> Anchoring {
        self.anchoring
    }

    /// Accepted loop closures.
    pub fn loop_closures(&self) -> &[LoopClosure] {
        &self.loops
    }

    /// Replaces the query-time settings (object queries, region queries) of the map's
    /// configuration and drops the cached object queries, which were answered with the old ones.
    /// The mapping-time sections stay as the map was made. [`Self::save`] writes the new
    /// configuration.
    pub fn set_query_config(&mut self, memory: memory::QueryConfig, regions: regions::Params) {
        self.config.memory = memory;
        self.config.regions = regions;
        self.memory.set_config(memory);
    }

    /// The object memory, mutably (queries).
    pub fn memory_mut(&mut self) -> &mut memory::ObjectMemory {
        &mut self.memory
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The object memory (keyframes + cache).
    pub fn memory(&self) -> &memory::ObjectMemory {
        &self.memory
    }

    /// The places layer.
    pub fn places(&self) -> &PlacesLayer {
        &self.places
    }

    /// Keyframes in insertion order.
    pub fn keyframes(&self) -> &[KeyframeRecord] {
        &self.keyframes
    }

    /// Per-submap timings.
    pub fn timings(&self) -> &[SubmapTiming] {
        &self.timings
    }

    /// Records the save time of the last submap (see [`SubmapTiming::persist`]).
    pub fn record_persist_ms(&mut self, ms: f64) {
        let (_, busy) = self.memory.store().background_stats();
        let writes = (busy - self.writer_ms_seen).max(0.0);
        self.writer_ms_seen = busy;
        if let Some(t) = self.timings.last_mut() {
            t.persist = ms;
            t.keyframe_writes = writes;
        }
    }

    /// Adds loop-closure time to the last submap's timing (the pair GFM run to `gfm`; candidate
    /// retrieval and verification to geometric mapping; the re-optimization is timed by
    /// [`Self::apply_loops`]).
    pub fn record_loop_ms(&mut self, gfm_ms: f64, geometric_ms: f64) {
        if let Some(t) = self.timings.last_mut() {
            t.gfm += gfm_ms;
            t.geometric_mapping += geometric_ms;
        }
    }

    /// What the within-submap keyframe refinement did to the last submap added in this process
    /// ([`refine_keyframe_poses`]).
    pub fn last_refine(&self) -> RefineReport {
        self.last_refine
    }

    /// Number of submaps.
    pub fn submap_count(&self) -> usize {
        self.submaps.len()
    }

    /// Current `world_from_submap` of every submap.
    pub fn world_from_submaps(&self) -> Vec<Matrix4<f64>> {
        self.submaps.iter().map(|s| s.world_from_submap).collect()
    }

    /// Embedding dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Estimated `world_from_camera` (projective) of a keyframe.
    pub fn world_from_camera(&self, k: &KeyframeRecord) -> Matrix4<f64> {
        self.submaps[k.submap].world_from_submap * Matrix4::from_row_slice(&k.submap_from_camera)
    }

    /// Estimated camera centre of a keyframe in the world.
    pub fn camera_centre(&self, k: &KeyframeRecord) -> Option<Point3<f64>> {
        transform(&self.world_from_camera(k), &Point3::origin())
    }

    /// Adds one submap: mapping, memory, places (see the module doc).
    pub fn add_submap(&mut self, input: SubmapInput) -> Result<SubmapTiming> {
        self.add_submap_with(input, true)
    }

    /// [`Self::add_submap`] without its pose-graph optimization, which waits for the next
    /// [`Self::apply_loops`]: for a caller that closes loops right after adding a submap (the
    /// map driver), so that a submap with closures is optimized once rather than twice. Until
    /// then the new submap sits where its between factor puts it (the optimization moves it by
    /// the shape prior's millimetres) and the earlier submaps where they were; call
    /// [`Self::apply_loops`] before saving or querying. On `foundit demo` (seed 0) 59 of 98
    /// submaps closed loops; geometric mapping per submap, runs back to back: 27.6 and 30.3 ms
    /// with `add_submap`, 25.3 and 25.8 ms with this.
    pub fn add_submap_deferred(&mut self, input: SubmapInput) -> Result<SubmapTiming> {
        self.add_submap_with(input, false)
    }

    fn add_submap_with(&mut self, mut input: SubmapInput, optimize: bool) -> Result<SubmapTiming> {
        if input.keyframes.is_empty() {
            return Err(PipelineError::Input(
                "a submap needs at least one keyframe".into(),
            ));
        }
        if input.shares_first && self.submaps.is_empty() {
            return Err(PipelineError::Input(
                "the first submap cannot share an overlap frame".into(),
            ));
        }
        let s = self.submaps.len();
        let t0 = Instant::now();
        // 1. Confident points in the submap frame.
        for kf in &input.keyframes {
            let n = kf.intrinsics.width as usize * kf.intrinsics.height as usize;
            if kf.depth.len() != n || kf.confidence.len() != n || kf.ground.len() != n {
                return Err(PipelineError::Input(format!(
                    "keyframe {} has depth/confidence/ground of {}/{}/{} pixels, expected {n}",
                    kf.frame_index,
                    kf.depth.len(),
                    kf.confidence.len(),
                    kf.ground.len(),
                )));
            }
        }
        // Confidence thresholds: percentiles of the finite confidences on the point grid (every
        // `point_stride`-th pixel in both directions), the pixels that make the submap's points.
        // For the object threshold, which applies to every pixel, the grid is a uniform sample of
        // 1 / stride^2 of them: with n grid values the rank error of a percentile estimate is about
        // sqrt(p (1 - p) / n) (under 0.1 % of the rank for the 16 x 130 x 74 grid of a submap).
        let stride = self.config.submap.point_stride.max(1);
        let mut grid: Vec<f32> = Vec::with_capacity(
            input
                .keyframes
                .iter()
                .map(|k| {
                    (k.intrinsics.width as usize).div_ceil(stride)
                        * (k.intrinsics.height as usize).div_ceil(stride)
                })
                .sum(),
        );
        for kf in &input.keyframes {
            let (w, h) = (kf.intrinsics.width as usize, kf.intrinsics.height as usize);
            for v in (0..h).step_by(stride) {
                grid.extend(
                    kf.confidence[v * w..(v + 1) * w]
                        .iter()
                        .step_by(stride)
                        .copied()
                        .filter(|c| c.is_finite()),
                );
            }
        }
        let max_conf = grid.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let (thr, object_thr) = two_percentiles_in_place(
            &mut grid,
            self.config.submap.confidence_percentile,
            self.config.submap.object_confidence_percentile,
        )
        .unwrap_or((f32::NEG_INFINITY, f32::NEG_INFINITY));
        // A confidence without spread (a constant one, as a source without confidence gives)
        // keeps every pixel rather than none.
        let thr = if thr >= max_conf {
            f32::NEG_INFINITY
        } else {
            thr
        };
        // Keyframe poses inside the submap, refined on the depth (before anything uses them).
        if self.anchoring == Anchoring::Projective && self.config.mapping.refine_keyframes {
            self.last_refine =
                refine_keyframe_poses(&mut input.keyframes, thr, &self.config.mapping);
        }
        let mut first = FrameSamples::default();
        let mut last = FrameSamples::default();
        let nk = input.keyframes.len();
        // The memory id each keyframe will get (the overlap frame keeps its earlier one).
        let ids: Vec<u32> = (0..nk)
            .map(|i| {
                if i == 0 && input.shares_first {
                    self.keyframes.last().map(|r| r.memory_id).unwrap_or(0)
                } else {
                    self.keyframes.len() as u32 + (i - usize::from(input.shares_first)) as u32
                }
            })
            .collect();
        let jobs: Vec<(usize, &KeyframeInput)> = input.keyframes.iter().enumerate().collect();
        let per_frame = par_map(&jobs, mapping_threads(), &|&(i, kf)| {
            frame_points(
                kf,
                ids[i],
                stride,
                thr,
                // Every finite pixel of the overlap frames takes part in the scale estimate (its
                // fall-backs use the unconfident ones); only confident pixels make points. The
                // overlap frame's points were integrated with the previous submap.
                i == 0 || i + 1 == nk,
                !(i == 0 && input.shares_first),
            )
        });
        let (n_ground, n_other) = per_frame
            .iter()
            .fold((0, 0), |(g, o), f| (g + f.ground.len(), o + f.other.len()));
        let mut ground: Vec<GroundPoint> = Vec::with_capacity(n_ground);
        let mut other: Vec<Point3<f64>> = Vec::with_capacity(n_other);
        let (mut first_px, mut last_px) = (Vec::new(), Vec::new());
        for (i, f) in per_frame.into_iter().enumerate() {
            ground.extend(f.ground);
            other.extend(f.other);
            // (one frame is both overlap frames: its samples are copied once)
            match (i == 0, i + 1 == nk) {
                (true, true) => {
                    last_px = f.samples.clone();
                    first_px = f.samples;
                }
                (true, false) => first_px = f.samples,
                (false, true) => last_px = f.samples,
                (false, false) => {}
            }
        }

        for (fs, px) in [(&mut first, first_px), (&mut last, last_px)] {
            fs.camera = PixelMap::from_pairs(px.iter().map(|&(i, c, w, _)| (i, (c, w))).collect());
            fs.submap = PixelMap::from_pairs(px.into_iter().map(|(i, _, _, x)| (i, x)).collect());
        }
        first.submap_from_camera = input.keyframes[0].submap_from_camera;
        first.threshold = thr;
        last.submap_from_camera = input.keyframes[nk - 1].submap_from_camera;
        last.threshold = thr;

        // 2. Geometric mapping.
        let world_from_submap = match (self.anchoring, s) {
            (Anchoring::Posed, _) => Matrix4::identity(),
            (Anchoring::Projective, 0) => self.anchor(&input, &ground),
            (Anchoring::Projective, _) => {
                let prev_last = self.last_samples.as_ref().ok_or_else(|| {
                    PipelineError::Input("the previous submap's overlap frame is missing".into())
                })?;
                let h = self.between(prev_last, &first, input.shares_first)?;
                self.submaps[s - 1].world_from_submap * h
            }
        };
        let x0 = SL4::from_matrix(world_from_submap)?;
        self.values.insert(key(s), x0.clone());
        let g = &self.config.graph;
        let shape = self.anchoring == Anchoring::Projective
            && g.shape_sigma_affine > 0.0
            && g.shape_sigma_projective > 0.0;
        let factor = if s == 0 && shape {
            SavedFactor::SimilarityPrior {
                submap: s,
                value: row_major(x0.matrix()),
                sigma: g.prior_sigma,
            }
        } else if s == 0 || self.anchoring == Anchoring::Posed {
            SavedFactor::Prior {
                submap: s,
                value: row_major(x0.matrix()),
                sigma: self.config.graph.prior_sigma,
            }
        } else {
            let prev = SL4::from_matrix(self.submaps[s - 1].world_from_submap)?;
            let measured = SL4::from_matrix(prev.inverse_matrix() * x0.matrix())?;
            SavedFactor::Between {
                from: s - 1,
                to: s,
                measured: row_major(measured.matrix()),
                sigma: self.config.graph.between_sigma,
                shape_sigma: self.config.graph.shape_sigma(),
                huber: None,
            }
        };
        self.submaps.push(SubmapRecord { world_from_submap });
        add_factor(&mut self.graph, &factor, self.submaps.len())?;
        self.factors.push(factor);
        if shape {
            let f = SavedFactor::Shape {
                submap: s,
                sigma_affine: self.config.graph.shape_sigma_affine,
                sigma_projective: self.config.graph.shape_sigma_projective,
            };
            add_factor(&mut self.graph, &f, self.submaps.len())?;
            self.factors.push(f);
        }
        self.last_samples = Some(last);
        let changed = if optimize {
            self.optimize()?
        } else {
            self.loops_pending = true;
            Vec::new()
        };
        let t1 = Instant::now();

        // 3. Object visual memory (the keyframes' images move into the store).
        let (gfm_ms, encoder_ms, shares_first) =
            (input.gfm_ms, input.encoder_ms, input.shares_first);
        for (i, kf) in input.keyframes.into_iter().enumerate() {
            if i == 0 && shares_first {
                continue;
            }
            let depth =
                memory::FloatImage::new(kf.intrinsics.width, kf.intrinsics.height, kf.depth)?;
            let conf =
                memory::FloatImage::new(kf.intrinsics.width, kf.intrinsics.height, kf.confidence)?;
            let id = self.memory.store_mut().insert(memory::NewKeyframe {
                image: kf.rgb,
                depth,
                confidence: Some(conf),
                intrinsics: kf.intrinsics,
                node: s as u64,
                node_from_camera: kf.submap_from_camera,
                confidence_threshold: Some(object_thr),
                embedding: kf.embedding,
            })?;
            let gt_pose = kf.gt_world_from_camera.map(|p| {
                let q = p.rotation.quaternion();
                let t = p.translation.vector;
                [t.x, t.y, t.z, q.i, q.j, q.k, q.w]
            });
            self.keyframes.push(KeyframeRecord {
                memory_id: id,
                submap: s,
                frame_index: kf.frame_index,
                submap_from_camera: row_major(&kf.submap_from_camera),
                gt_pose,
            });
        }
        let mut node_updates: Vec<(u64, Matrix4<f64>)> = changed
            .iter()
            .map(|&j| (j as u64, self.submaps[j].world_from_submap))
            .collect();
        node_updates.push((s as u64, self.submaps[s].world_from_submap));
        self.memory.set_world_from_nodes(&node_updates)?;
        let t2 = Instant::now();

        // 4. Places.
        let obs = SubmapObservation {
            ground: &ground,
            other: &other,
            world_from_submap: self.submaps[s].world_from_submap,
            up_hint: None,
        };
        match self.places.integrate_submap(SubmapId(s as u64), &obs) {
            Ok(_) => {}
            // A submap that sees no usable ground (a wall close up) adds no places; that is normal.
            Err(
                places::PlacesError::TooFewPoints { .. }
                | places::PlacesError::NoConsensus { .. }
                | places::PlacesError::Collinear { .. },
            ) => {}
            Err(e) => return Err(e.into()),
        }
        self.move_places(changed.iter().copied().filter(|&j| j != s))?;
        let t3 = Instant::now();
        let timing = SubmapTiming {
            gfm: gfm_ms,
            geometric_mapping: (t1 - t0).as_secs_f64() * 1e3,
            object_memory: (t2 - t1).as_secs_f64() * 1e3,
            places_regions: (t3 - t2).as_secs_f64() * 1e3,
            encoder: encoder_ms,
            persist: 0.0,
            keyframe_writes: 0.0,
        };
        self.timings.push(timing);
        Ok(timing)
    }

    /// Loop-closure candidates for submap `s` (DESIGN.md "Geometric mapping"): pairs of a keyframe
    /// of `s` and an earlier keyframe outside submaps `s` and `s - 1`, retrieved by image-embedding
    /// cosine (at least `graph.loop_min_similarity`) and gated by the camera-centre distance in the
    /// current estimate (at most `graph.loop_max_distance_m`); best first, at most
    /// `graph.loops_per_submap`, one per earlier submap. Empty for posed maps (no drift to close).
    pub fn loop_candidates(&self, s: usize) -> Vec<LoopCandidate> {
        let g = &self.config.graph;
        if self.anchoring == Anchoring::Posed || s < 2 || g.loops_per_submap == 0 {
            return Vec::new();
        }
        let store = self.memory.store();
        // the submap's keyframes with an embedding and a camera centre
        let current: Vec<(&KeyframeRecord, &[f32], Point3<f64>)> = self
            .keyframes
            .iter()
            .filter(|k| k.submap == s)
            .filter_map(|c| {
                Some((
                    c,
                    store.embedding(c.memory_id).ok()?,
                    self.camera_centre(c)?,
                ))
            })
            .collect();
        let old: Vec<&KeyframeRecord> = self
            .keyframes
            .iter()
            .take_while(|k| k.submap + 1 < s)
            .collect();
        // (new index, old index, cosine). The earlier keyframes are the outer loop: each
        // embedding is read once and scored against the submap's (which stay in cache), instead
        // of the whole matrix once per new keyframe; an old camera centre is computed once, for
        // the first pair that passes the similarity.
        let mut pairs: Vec<(usize, usize, f32)> = Vec::new();
        for (oi, o) in old.iter().enumerate() {
            let Ok(eo) = store.embedding(o.memory_id) else {
                continue;
            };
            let mut centre: Option<Option<Point3<f64>>> = None;
            for (ci, (_, ec, pc)) in current.iter().enumerate() {
                let sim = memory::score::dot(ec, eo);
                if sim < g.loop_min_similarity {
                    continue;
                }
                let Some(po) = *centre.get_or_insert_with(|| self.camera_centre(o)) else {
                    continue;
                };
                if (pc - po).norm() > g.loop_max_distance_m {
                    continue;
                }
                pairs.push((ci, oi, sim));
            }
        }
        // best first; equal cosines by new keyframe, then earlier keyframe
        pairs.sort_by(|a, b| b.2.total_cmp(&a.2).then(a.0.cmp(&b.0)).then(a.1.cmp(&b.1)));
        let mut out: Vec<LoopCandidate> = Vec::new();
        for (ci, oi, similarity) in pairs {
            if out.len() >= g.loops_per_submap {
                break;
            }
            let o = old[oi];
            if out.iter().all(|q| q.old.submap != o.submap) {
                out.push(LoopCandidate {
                    new: current[ci].0.clone(),
                    old: o.clone(),
                    similarity,
                });
            }
        }
        out
    }

    /// Verifies a loop candidate with the geometry model's output for the pair `[new, old]` (both
    /// frames in one pair frame `L`) and, if it holds, adds a robust between factor; the graph is
    /// re-optimized (memory nodes and places follow) by [`Self::apply_loops`], once for all the
    /// closures of a submap. Returns the accepted closure, or `None`.
    ///
    /// For each frame `f` the pair run and the frame's own submap see the same pixels: the scale
    /// between them is the median ratio of camera-point norms (VGGT-SLAM 2.0's overlap alignment),
    /// so `H_{S_f <- L} = P^S_f diag(s_f, s_f, s_f, 1) (P^L_f)^-1`, and the factor measures
    /// `old_from_new = H_{S_old <- L} H_{S_new <- L}^-1`. Verification: the fraction of the new
    /// frame's confident pixels that, moved through `L` into the old camera, land inside its image
    /// at a depth within 5 % of the old frame's own (pair-run) depth must reach
    /// `graph.loop_min_inlier_ratio`.
    pub fn add_loop(
        &mut self,
        cand: &LoopCandidate,
        pair: &[crate::source::FrameGeometry],
    ) -> Result<Option<LoopClosure>> {
        if pair.len() != 2 {
            return Err(PipelineError::Input(format!(
                "a loop pair needs 2 frames, got {}",
                pair.len()
            )));
        }
        let (gn, mut go) = (&pair[0], &pair[1]);
        // The pair run's relative pose, refined on the two depth maps like a submap's keyframes.
        let refined;
        if self.config.graph.loop_refine_pair {
            let thr = percentile(
                gn.confidence.iter().chain(&go.confidence).copied(),
                self.config.submap.confidence_percentile,
            )
            .unwrap_or(f32::NEG_INFINITY);
            let frames = [gn, go].map(|g| RefineFrame {
                depth: &g.depth,
                confidence: &g.confidence,
                intrinsics: &g.intrinsics,
                rgb: None,
            });
            let mut poses = [gn.submap_from_camera, go.submap_from_camera];
            if refine_poses(&frames, &mut poses, thr, &self.config.mapping).aligned == 1 {
                refined = crate::source::FrameGeometry {
                    submap_from_camera: poses[1],
                    ..go.clone()
                };
                go = &refined;
            }
        }
        let overlap = pair_overlap(gn, go);
        if overlap < self.config.graph.loop_min_inlier_ratio {
            return Ok(None);
        }
        let hn = self.frame_to_pair(&cand.new, gn)?;
        let ho = self.frame_to_pair(&cand.old, go)?;
        let (Some(hn), Some(ho)) = (hn, ho) else {
            return Ok(None);
        };
        let Some(hn_inv) = hn.try_inverse() else {
            return Ok(None);
        };
        let measured = SL4::from_matrix(ho * hn_inv)?;
        // Reject closures that would move the new submap implausibly far from its estimate.
        let est = SL4::from_matrix(
            self.submaps[cand.old.submap]
                .world_from_submap
                .try_inverse()
                .unwrap_or_else(Matrix4::identity)
                * self.submaps[cand.new.submap].world_from_submap,
        )?;
        let probe = |m: &Matrix4<f64>| {
            transform(
                &(m * Matrix4::from_row_slice(&cand.new.submap_from_camera)),
                &Point3::origin(),
            )
        };
        match (probe(measured.matrix()), probe(est.matrix())) {
            (Some(a), Some(b)) if (a - b).norm() <= self.config.graph.loop_max_distance_m => {}
            _ => return Ok(None),
        }
        let factor = SavedFactor::Between {
            from: cand.old.submap,
            to: cand.new.submap,
            measured: row_major(measured.matrix()),
            sigma: self.config.graph.between_sigma,
            shape_sigma: self.config.graph.shape_sigma(),
            huber: Some(self.config.graph.loop_huber),
        };
        add_factor(&mut self.graph, &factor, self.submaps.len())?;
        self.factors.push(factor);
        self.loops_pending = true;
        let closure = LoopClosure {
            old_submap: cand.old.submap,
            new_submap: cand.new.submap,
            old_keyframe: cand.old.memory_id,
            new_keyframe: cand.new.memory_id,
            similarity: cand.similarity,
            overlap,
        };
        self.loops.push(closure.clone());
        Ok(Some(closure))
    }

    /// Re-optimizes after the loop closures added since the last call ([`Self::add_loop`]), or
    /// after a submap added by [`Self::add_submap_deferred`], and moves the memory nodes and
    /// places of every submap that moved; a no-op when neither was added.
    /// One optimization for all of a submap's closures: each closure's own would move the same
    /// submaps again. The time goes to the last submap's timing, split like a submap's: the
    /// optimization under geometric mapping, the node moves under object memory, the place
    /// deformation under places and regions.
    pub fn apply_loops(&mut self) -> Result<()> {
        if !self.loops_pending {
            return Ok(());
        }
        self.loops_pending = false;
        let t0 = Instant::now();
        let changed = self.optimize()?;
        let t1 = Instant::now();
        let updates: Vec<(u64, Matrix4<f64>)> = changed
            .iter()
            .map(|&j| (j as u64, self.submaps[j].world_from_submap))
            .collect();
        if !updates.is_empty() {
            self.memory.set_world_from_nodes(&updates)?;
        }
        let t2 = Instant::now();
        self.move_places(changed.iter().copied())?;
        let t3 = Instant::now();
        if let Some(t) = self.timings.last_mut() {
            t.geometric_mapping += (t1 - t0).as_secs_f64() * 1e3;
            t.object_memory += (t2 - t1).as_secs_f64() * 1e3;
            t.places_regions += (t3 - t2).as_secs_f64() * 1e3;
        }
        Ok(())
    }

    /// `H_{S_f <- L}` for keyframe `k` (see [`Self::add_loop`]), from its stored depth.
    fn frame_to_pair(
        &self,
        k: &KeyframeRecord,
        g: &crate::source::FrameGeometry,
    ) -> Result<Option<Matrix4<f64>>> {
        let store = self.memory.store();
        let meta = store.keyframe(k.memory_id)?;
        let depth = store.load_depth(k.memory_id)?;
        let intr = meta.intrinsics;
        if depth.data.len() != g.depth.len() || intr.pixel_count() != g.depth.len() {
            return Err(PipelineError::Input(format!(
                "loop pair frame {} has {} pixels, the stored keyframe {}",
                k.frame_index,
                g.depth.len(),
                depth.data.len()
            )));
        }
        let w = intr.width as usize;
        let stride = self.config.submap.point_stride.max(1);
        // the percentile of the pixel grid that is used (a uniform sample of the frame)
        let grid = (0..intr.height as usize).step_by(stride).flat_map(|v| {
            g.confidence[v * w..(v + 1) * w]
                .iter()
                .step_by(stride)
                .copied()
        });
        let thr_pair =
            percentile(grid, self.config.submap.confidence_percentile).unwrap_or(f32::NEG_INFINITY);
        let mut pixels = Vec::new();
        for v in (0..intr.height as usize).step_by(stride) {
            for u in (0..w).step_by(stride) {
                let i = v * w + u;
                let (ds, dl) = (f64::from(depth.data[i]), f64::from(g.depth[i]));
                if !(ds.is_finite() && ds > 0.0 && dl.is_finite() && dl > 0.0) {
                    continue;
                }
                if g.confidence[i] <= thr_pair {
                    continue;
                }
                pixels.push(sl4_graph::align::OverlapPixel {
                    p_prev: intr.backproject(u as u32, v as u32, ds).coords,
                    p_curr: intr.backproject(u as u32, v as u32, dl).coords,
                    conf_prev: 1.0,
                    conf_curr: 1.0,
                });
            }
        }
        if pixels.len() < 20 {
            return Ok(None);
        }
        let eye = nalgebra::Matrix3::identity();
        let sa = sl4_graph::align::scale_only_alignment(
            &eye,
            &eye,
            &pixels,
            0.0,
            0.0,
            None,
            &sl4_graph::align::ScaleAlignConfig::default(),
        )?;
        let Some(inv_l) = g.submap_from_camera.try_inverse() else {
            return Ok(None);
        };
        let sc = sa.scale;
        let scale = Matrix4::from_diagonal(&nalgebra::Vector4::new(sc, sc, sc, 1.0));
        Ok(Some(
            Matrix4::from_row_slice(&k.submap_from_camera) * scale * inv_l,
        ))
    }

    /// Gravity-aligned, metric anchor of the first submap: the ground plane becomes `z = 0`, the
    /// first camera stands at the origin's vertical, and the camera height above the plane sets
    /// the scale (`config.mapping.camera_height_m`). Without usable ground, the identity.
    fn anchor(&self, input: &SubmapInput, ground: &[GroundPoint]) -> Matrix4<f64> {
        let pts: Vec<Point3<f64>> = ground.iter().map(|g| g.position).collect();
        let Ok(fit) = places::fit_plane(&pts, &places::PlaneFitParams::default()) else {
            return Matrix4::identity();
        };
        let Some(c0) = transform(&input.keyframes[0].submap_from_camera, &Point3::origin()) else {
            return Matrix4::identity();
        };
        let mut n = fit.plane.normal.into_inner();
        let mut dist = n.dot(&c0.coords) + fit.plane.offset;
        if dist < 0.0 {
            n = -n;
            dist = -dist;
        }
        if dist < 1e-6 {
            return Matrix4::identity();
        }
        let scale = self.config.mapping.camera_height_m / dist;
        let r = Rotation3::rotation_between(&n, &Vector3::z()).unwrap_or_else(|| {
            Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        let foot = c0.coords - dist * n;
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(r.matrix() * scale));
        m.fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&(-(r.matrix() * foot) * scale));
        m
    }

    /// `prev_from_cur` from the overlap frame as seen by both submaps ([`crate::config::AlignmentMethod`]).
    fn between(
        &self,
        prev: &FrameSamples,
        cur: &FrameSamples,
        shares: bool,
    ) -> Result<Matrix4<f64>> {
        if !shares {
            return Err(PipelineError::Input(
                "a projective submap needs the overlap frame of its predecessor".into(),
            ));
        }
        match self.config.graph.alignment {
            crate::config::AlignmentMethod::ScaleOnly => {
                let pixels: Vec<sl4_graph::align::OverlapPixel> = cur
                    .camera
                    .iter()
                    .filter_map(|(idx, (pc, cc))| {
                        prev.camera
                            .get(idx)
                            .map(|(pp, cp)| sl4_graph::align::OverlapPixel {
                                p_prev: *pp,
                                p_curr: *pc,
                                conf_prev: f64::from(*cp),
                                conf_curr: f64::from(*cc),
                            })
                    })
                    .collect();
                let eye = nalgebra::Matrix3::identity();
                let sa = sl4_graph::align::scale_only_alignment(
                    &eye,
                    &eye,
                    &pixels,
                    f64::from(prev.threshold),
                    f64::from(cur.threshold),
                    None,
                    &sl4_graph::align::ScaleAlignConfig::default(),
                )?;
                let inv_cur = cur.submap_from_camera.try_inverse().ok_or_else(|| {
                    PipelineError::Input("singular submap_from_camera of the overlap frame".into())
                })?;
                let s = sa.scale;
                let scale = Matrix4::from_diagonal(&nalgebra::Vector4::new(s, s, s, 1.0));
                let pts: Vec<Vector3<f64>> = cur.submap.values().map(|p| p.coords).collect();
                Ok(crate::align::positive_w(
                    prev.submap_from_camera * scale * inv_cur,
                    &pts,
                ))
            }
            crate::config::AlignmentMethod::Homography => {
                let (src, dst): (Vec<Point3<f64>>, Vec<Point3<f64>>) = cur
                    .submap
                    .iter()
                    .filter_map(|(idx, c)| prev.submap.get(idx).map(|p| (*c, *p)))
                    .unzip();
                crate::align::overlap_homography(&src, &dst)
            }
        }
    }

    /// The new transforms of those `changed` submaps whose places would move by more than
    /// [`PLACES_MOVE_M`] (largest tile-centre displacement; a submap without tiles always
    /// counts): the places layer keeps its own transform of each submap, so a submap skipped now
    /// is moved once its accumulated change is over the threshold. Each update re-prunes and
    /// re-links around the submap's tiles; the shape prior moves every submap by a little at
    /// each optimization, and those millimetres need no re-linking.
    fn places_updates(
        &self,
        changed: impl Iterator<Item = usize>,
    ) -> Vec<(SubmapId, Matrix4<f64>)> {
        let mut out = Vec::new();
        for j in changed {
            let id = SubmapId(j as u64);
            let (Some(old), Some(tiles)) = (
                self.places.world_from_submap(id),
                self.places.submap_tile_frames(id),
            ) else {
                continue;
            };
            let new = self.submaps[j].world_from_submap;
            let far = match old.try_inverse() {
                None => true,
                Some(inv) => {
                    let delta = new * inv;
                    let moved = |c: &Point3<f64>| {
                        transform(&delta, c).is_none_or(|p| (p - c).norm() > PLACES_MOVE_M)
                    };
                    let mut tiles = tiles.peekable();
                    tiles.peek().is_none() || tiles.any(|t| moved(&t.centre))
                }
            };
            if far {
                out.push((id, new));
            }
        }
        out
    }

    /// Moves the places of those `changed` submaps that [`Self::places_updates`] selects.
    fn move_places(&mut self, changed: impl Iterator<Item = usize>) -> Result<()> {
        let updates = self.places_updates(changed);
        if !updates.is_empty() {
            self.places.update_transforms(updates)?;
        }
        Ok(())
    }

    /// Re-optimizes the graph; returns the submaps whose transform changed by more than
    /// [`MOVE_TOLERANCE`] (relative Frobenius norm, about a millimetre); smaller moves are
    /// discarded (the graph keeps the old value too, so the map file and the graph agree and a
    /// resumed run continues from the same state). The shape prior nudges every submap a little
    /// at each optimization (older submaps by 1e-6 to 1e-4, the last few by 1e-3 and more);
    /// without the tolerance each nudge moved every keyframe node and deformed every submap's
    /// places.
    fn optimize(&mut self) -> Result<Vec<usize>> {
        if self.anchoring == Anchoring::Posed {
            return Ok(Vec::new());
        }
        let mut sol = self.optimizer.optimize(&self.graph, self.values.clone())?;
        let mut changed = Vec::new();
        for (j, rec) in self.submaps.iter_mut().enumerate() {
            let m = *sol.values.get(key(j))?.matrix();
            if (m - rec.world_from_submap).norm() > MOVE_TOLERANCE * (1.0 + m.norm()) {
                rec.world_from_submap = m;
                changed.push(j);
            } else {
                // keep the value the graph had (the one `rec` was taken from)
                sol.values
                    .insert(key(j), self.values.get::<SL4>(key(j))?.clone());
            }
        }
        self.values = sol.values;
        Ok(changed)
    }

    /// Per-place vMF statistics, indexed like the places graph's nodes (`node_bound` entries; holes
    /// hold kappa 0). Each place's distribution is fitted to the embeddings of the keyframes that
    /// observed it, with `vmf::VmfPrior::default()` (one pseudo-view of zero resultant) so that
    /// places seen once still get a finite kappa.
    pub fn place_stats(&self) -> Result<Vec<PlaceStat>> {
        use petgraph::visit::NodeIndexable;
        let g = self.places.graph();
        let bound = g.node_bound();
        let prior = vmf::VmfPrior::default();
        let mut out = vec![PlaceStat::new(vec![0.0; self.dim], 0.0, [0.0; 3]); bound];
        let store = self.memory.store();
        for idx in g.node_indices() {
            let place = &g[idx];
            let mut stats = vmf::VmfStats::new(self.dim);
            for kc in &place.keyframes {
                if let Ok(e) = store.embedding(kc.keyframe.0 as u32) {
                    stats.push(e)?;
                }
            }
            let c = place.centre;
            out[idx.index()] = if stats.is_empty() {
                PlaceStat::new(vec![0.0; self.dim], 0.0, [c.x, c.y, c.z])
            } else {
                let v = stats.fit_regularized(&prior)?;
                PlaceStat::new(v.mean().to_vec(), v.kappa(), [c.x, c.y, c.z])
            };
        }
        Ok(out)
    }

    /// An object query (cache first, then the visual memory with the segmenter in the loop).
    pub fn query_objects(
        &mut self,
        text: &str,
        encoder: &impl memory::TextEncoder,
        segmenter: &impl memory::Segmenter,
    ) -> Result<memory::QueryOutcome> {
        Ok(self.memory.query(text, encoder, segmenter)?)
    }

    /// A region query with a (unit) text embedding.
    pub fn query_regions(
        &self,
        stats: &[PlaceStat],
        text_embedding: &[f32],
    ) -> Result<Vec<regions::Region<places::petgraph::stable_graph::NodeIndex>>> {
        Ok(regions::query(
            self.places.graph(),
            stats,
            text_embedding,
            &self.config.regions,
        )?)
    }

    /// The places graph and `stats` prepared for many region queries (adjacency, checks and the
    /// propagated confidence once; see [`regions::RegionIndex`]): each query then costs about half
    /// of [`Mapper::query_regions`]. The index owns `stats`; rebuild it when the places change.
    pub fn region_index(
        &self,
        stats: Vec<PlaceStat>,
    ) -> Result<regions::RegionIndex<'static, places::petgraph::stable_graph::NodeIndex>> {
        Ok(regions::RegionIndex::new_owned(
            self.places.graph(),
            stats,
            &self.config.regions,
        )?)
    }

    /// A path on the places graph between two world points (nearest places).
    pub fn plan(&self, from: &Point3<f64>, to: &Point3<f64>) -> Route {
        self.places.shortest_path_between_points(from, to)
    }
}

/// Relative change of a submap's transform below which an optimization's move is discarded
/// (see `Mapper::optimize`).
const MOVE_TOLERANCE: f64 = 1e-4;

/// A submap's places follow an optimization once a tile centre would move by more than this
/// (metres; see `Mapper::places_updates`; skipped moves accumulate, so a place is never more than
/// this behind its submap). 2 cm, 4 % of a 0.5 m tile and about the trajectory error: on the
/// demo's apartment (seed 0, every frame) 5 mm re-linked 1.7 submaps' places per submap and 9.2
/// per loop optimization (places 12.4 ms per submap), 2 cm 0.23 and 3.8 (9.6 ms).
const PLACES_MOVE_M: f64 = 0.02;

fn optimizer_for(config: &Config) -> Optimizer {
    Optimizer::new(LmParams {
        max_iterations: config.graph.max_iterations,
        ..LmParams::default()
    })
}

/// Adds a saved factor to the graph (checking its submap indices against `submaps`).
fn add_factor(graph: &mut FactorGraph, f: &SavedFactor, submaps: usize) -> Result<()> {
    // the one-submap factors name a submap that must exist
    let on = |submap: usize, what: &str| {
        if submap >= submaps {
            return Err(PipelineError::Input(format!(
                "{what} on unknown submap {submap}"
            )));
        }
        Ok(key(submap))
    };
    match f {
        SavedFactor::Prior {
            submap,
            value,
            sigma,
        } => {
            let k = on(*submap, "prior")?;
            let noise = GaussianNoise::isotropic(15, *sigma)?;
            graph.add(PriorFactor::new(
                k,
                SL4::from_matrix(Matrix4::from_row_slice(value))?,
                NoiseModel::gaussian(noise),
            )?);
        }
        SavedFactor::SimilarityPrior {
            submap,
            value,
            sigma,
        } => {
            let k = on(*submap, "similarity prior")?;
            let prior = SL4::from_matrix(Matrix4::from_row_slice(value))?;
            graph.add(AutoFactor::new(
                &[k],
                SimilarityPriorResidual::new(&prior),
                NoiseModel::gaussian(GaussianNoise::isotropic(7, *sigma)?),
            )?);
        }
        SavedFactor::Shape {
            submap,
            sigma_affine,
            sigma_projective,
        } => {
            let k = on(*submap, "shape factor")?;
            let mut sigmas = [*sigma_affine; 9];
            sigmas[6..].fill(*sigma_projective);
            graph.add(ShapeFactor::new(
                k,
                NoiseModel::gaussian(GaussianNoise::diagonal(&sigmas)?),
            )?);
        }
        SavedFactor::Between {
            from,
            to,
            measured,
            sigma,
            shape_sigma,
            huber,
        } => {
            if *from >= submaps || *to >= submaps || from == to {
                return Err(PipelineError::Input(format!(
                    "between factor {from} -> {to} with {submaps} submaps"
                )));
            }
            let noise = match shape_sigma {
                Some(shape) => sl4_graph::between_noise(*sigma, *shape)?,
                None => GaussianNoise::isotropic(15, *sigma)?,
            };
            let model = match huber {
                Some(k) => NoiseModel::robust(noise, sl4_graph::RobustKernel::Huber(*k)),
                None => NoiseModel::gaussian(noise),
            };
            graph.add(BetweenFactor::new(
                key(*from),
                key(*to),
                SL4::from_matrix(Matrix4::from_row_slice(measured))?,
                model,
            )?);
        }
    }
    Ok(())
}

#[derive(Serialize)]
struct MapFileRef<'a> {
    format: &'a str,
    version: u32,
    config: &'a Config,
    anchoring: Anchoring,
    dim: usize,
    source: &'a serde_json::Value,
    finished: bool,
    submaps: &'a [SubmapRecord],
    factors: &'a [SavedFactor],
    loops: &'a [LoopClosure],
    keyframes: &'a [KeyframeRecord],
    timings: &'a [SubmapTiming],
    last_samples: Option<&'a FrameSamples>,
    places_file: &'a str,
}

fn row_major(m: &Matrix4<f64>) -> [f64; 16] {
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::{
        PixelMap, percentile, right_information, se3_of, solve_pose_chain, two_percentiles_in_place,
    };
    use nalgebra::{DVector, Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3};
    use sl4_graph::{LieGroup, SE3};

    fn iso(t: [f64; 3], w: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(w[0], w[1], w[2])),
        )
    }

    /// `exp(ξ_L) Z = Z exp(ξ_R)` with `ξ_L = log(Z exp(ξ_R) Z⁻¹)` computed in the group (not
    /// from the adjoint): both quadratic forms agree.
    #[test]
    fn right_information_is_the_same_quadratic_form() {
        let z = iso([0.3, -0.2, 0.5], [0.2, -0.4, 0.1]);
        let a = Matrix6::from_fn(|i, j| {
            ((i * 7 + j * 3) % 5) as f64 - 2.0 + if i == j { 9.0 } else { 0.0 }
        });
        let left = a * a.transpose();
        let right = right_information(&z, &left);
        let zg = se3_of(&z);
        for xi in [
            [1e-3, -2e-3, 5e-4, 3e-3, 1e-3, -2e-3],
            [0.0, 0.0, 0.01, 0.0, 0.0, 0.0],
            [0.0, 0.0, 0.0, -0.02, 0.01, 0.0],
        ] {
            let xr = DVector::from_column_slice(&xi);
            let moved = zg.compose(&SE3::exp(&xr)).compose(&zg.inverse());
            let xl = moved.log6();
            let ql = (xl.transpose() * left * xl)[0];
            let qr = (xr.transpose() * &right * &xr)[0];
            assert!(
                (ql - qr).abs() <= 1e-9 * ql.abs().max(1e-12),
                "{ql} vs {qr}"
            );
        }
    }

    /// A submap without keyframes, or with one, has no pair to refine (and does not panic).
    #[test]
    fn refinement_of_an_empty_or_single_keyframe_submap() {
        let config = crate::config::MappingConfig::default();
        let r = super::refine_keyframe_poses(&mut [], 0.5, &config);
        assert_eq!((r.pairs, r.aligned, r.skip_pairs), (0, 0, 0));
    }

    /// Three nodes, two confident exact edges (0-1, 0-2) and a wrong consecutive edge (1-2, off
    /// by 10 mrad and 1 cm) of little weight: the graph, started from the chain through the wrong
    /// edge, lands on the confident edges' poses (their information is 1e6 times the wrong one's).
    #[test]
    fn pose_chain_prefers_the_confident_edges() {
        let x1 = iso([0.1, 0.0, 0.02], [0.0, 0.01, 0.0]);
        let x2 = iso([0.2, 0.01, 0.03], [0.005, 0.02, 0.0]);
        let wrong = x1.inverse() * x2 * iso([0.01, 0.0, 0.0], [0.0, 0.0, 0.01]);
        let strong = Matrix6::identity() * 1e8;
        let weak = Matrix6::identity() * 1e2;
        let edges = [(0, 1, x1, strong), (1, 2, wrong, weak), (0, 2, x2, strong)];
        let initial = [Isometry3::identity(), x1, x1 * wrong];
        let solved = solve_pose_chain(&initial, &edges).unwrap();
        assert_eq!(solved[0], Isometry3::identity());
        for (got, want) in solved.iter().zip([Isometry3::identity(), x1, x2]) {
            let d = want.inverse() * got;
            assert!(
                d.translation.vector.norm() < 1e-5 && d.rotation.angle() < 1e-5,
                "{d:?}"
            );
        }
    }

    #[test]
    fn percentile_by_nearest_rank() {
        let v = [5.0f32, f32::NAN, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(percentile(v.iter().copied(), 0.0), Some(1.0));
        assert_eq!(percentile(v.iter().copied(), 25.0), Some(2.0));
        assert_eq!(percentile(v.iter().copied(), 50.0), Some(3.0));
        assert_eq!(percentile(v.iter().copied(), 100.0), Some(5.0));
        assert_eq!(percentile([f32::NAN].into_iter(), 50.0), None);
    }

    /// A `PixelMap` is saved exactly as the `BTreeMap` of the same pairs (maps written before it
    /// reopen), reads back equal, and keeps the last of duplicate pixels as a map insertion does.
    #[test]
    fn pixel_map_reads_and_writes_as_a_tree_map() {
        let pairs = vec![(7usize, 1.5f64), (2, -3.0), (9, 0.25), (2, 4.0)];
        let tree: std::collections::BTreeMap<usize, f64> = pairs.iter().copied().collect();
        let map = PixelMap::from_pairs(pairs);
        let json = serde_json::to_string(&map).unwrap();
        assert_eq!(json, serde_json::to_string(&tree).unwrap());
        let back: PixelMap<f64> = serde_json::from_str(&json).unwrap();
        assert_eq!(back.0, map.0);
        assert_eq!(map.get(&2), Some(&4.0));
        assert_eq!(map.get(&3), None);
        assert_eq!(
            map.values().copied().collect::<Vec<_>>(),
            vec![4.0, 1.5, 0.25]
        );
    }

    /// Both ranks of `two_percentiles_in_place` equal the sorted array's, for a second rank below, equal
    /// to and above the first, with ties and negative values.
    #[test]
    fn two_percentiles_equal_the_sorted_ranks() {
        let base: Vec<f32> = (0..1001u32)
            .map(|i| ((i * 7919) % 613) as f32 * 0.5 - 100.0)
            .collect();
        let mut sorted = base.clone();
        sorted.sort_by(f32::total_cmp);
        let at = |p: f64| sorted[((p / 100.0) * 1000.0).round() as usize];
        for (p, q) in [
            (25.0, 5.0),
            (25.0, 25.0),
            (25.0, 90.0),
            (0.0, 100.0),
            (100.0, 0.0),
        ] {
            assert_eq!(
                two_percentiles_in_place(&mut base.clone(), p, q),
                Some((at(p), at(q))),
                "{p} {q}"
            );
        }
        assert_eq!(two_percentiles_in_place(&mut [], 25.0, 5.0), None);
    }
}
