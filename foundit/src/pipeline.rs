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
//!    shared overlap frame (full 15-DoF homography from 3D-3D matches of the same pixels, DLT +
//!    RANSAC, VGGT-SLAM 1.0), then the SL(4) graph is re-optimized (Levenberg-Marquardt);
//! 3. **object visual memory**: inserts the new keyframes (node = submap, `node_from_camera` = the
//!    keyframe's projective pose) and moves every node whose transform changed;
//! 4. **places**: integrates the submap's ground points and deforms earlier submaps' places.
//!
//! Per-place vMF statistics are fitted from the embeddings of the keyframes that observed each
//! place ([`Mapper::place_stats`]), with the regularized estimator that the regions layer relies on.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use nalgebra::{Isometry3, Matrix4, Point3, Rotation3, Vector3};
use places::{GroundPoint, PlacesLayer, Route, SubmapId, SubmapObservation};
use regions::PlaceStat;
use serde::{Deserialize, Serialize};
use sl4_graph::{
    BetweenFactor, FactorGraph, GaussianNoise, Key, LmParams, NoiseModel, Optimizer, PriorFactor,
    SL4, Values,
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
    /// Alignment, graph construction and optimization.
    pub geometric_mapping: f64,
    /// Keyframe visual-memory bookkeeping (store, node transforms).
    pub object_memory: f64,
    /// Places integration and deformation, and per-place vMF statistics.
    pub places_regions: f64,
}

/// The overlap-relevant data of one keyframe: per grid pixel its camera point and confidence, its
/// point in the submap frame, and its projective `submap_from_camera`.
#[derive(Debug, Clone, Default)]
struct FrameSamples {
    camera: BTreeMap<usize, (Vector3<f64>, f32)>,
    submap: BTreeMap<usize, Point3<f64>>,
    submap_from_camera: Matrix4<f64>,
    threshold: f32,
}

#[derive(Debug, Clone)]
struct SubmapRecord {
    world_from_submap: Matrix4<f64>,
    /// The last keyframe (the next submap's overlap frame).
    last: FrameSamples,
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

/// The map under construction, queryable at any time.
pub struct Mapper {
    config: Config,
    anchoring: Anchoring,
    memory: memory::ObjectMemory,
    places: PlacesLayer,
    graph: FactorGraph,
    values: Values,
    optimizer: Optimizer,
    submaps: Vec<SubmapRecord>,
    keyframes: Vec<KeyframeRecord>,
    timings: Vec<SubmapTiming>,
    dim: usize,
}

fn key(submap: usize) -> Key<SL4> {
    Key::new(submap as u64)
}

/// The `p`-th percentile (0..100) of the finite values, by nearest rank (linear-time selection:
/// a submap has 17 x 152k confidences).
pub fn percentile(values: impl Iterator<Item = f32>, p: f64) -> Option<f32> {
    let mut v: Vec<f32> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    let last = v.len() - 1;
    let k = (((p.clamp(0.0, 100.0) / 100.0) * last as f64).round() as usize).min(last);
    let (_, x, _) = v.select_nth_unstable_by(k, f32::total_cmp);
    Some(*x)
}

impl Mapper {
    /// A new, empty map whose keyframe store lives in `dir` (created), for embeddings of `dim`.
    pub fn create(config: Config, anchoring: Anchoring, dir: &Path, dim: usize) -> Result<Self> {
        let store = memory::KeyframeStore::create(dir.join("keyframes"), dim)?;
        let memory = memory::ObjectMemory::new(store, config.memory);
        let places = PlacesLayer::new(config.places.clone())?;
        let optimizer = Optimizer::new(LmParams {
            max_iterations: config.graph.max_iterations,
            ..LmParams::default()
        });
        Ok(Self {
            config,
            anchoring,
            memory,
            places,
            graph: FactorGraph::new(),
            values: Values::new(),
            optimizer,
            submaps: Vec::new(),
            keyframes: Vec::new(),
            timings: Vec::new(),
            dim,
        })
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
        let thr = percentile(
            input
                .keyframes
                .iter()
                .flat_map(|k| k.confidence.iter().copied()),
            self.config.submap.confidence_percentile,
        )
        .unwrap_or(f32::NEG_INFINITY);
        let object_thr = percentile(
            input
                .keyframes
                .iter()
                .flat_map(|k| k.confidence.iter().copied()),
            self.config.submap.object_confidence_percentile,
        )
        .unwrap_or(f32::NEG_INFINITY);
        let stride = self.config.submap.point_stride.max(1);
        let mut ground: Vec<GroundPoint> = Vec::new();
        let mut other: Vec<Point3<f64>> = Vec::new();
        let mut first = FrameSamples::default();
        let mut last = FrameSamples::default();
        let nk = input.keyframes.len();
        for (i, kf) in input.keyframes.iter().enumerate() {
            let k = &kf.intrinsics;
            let (w, h) = (k.width as usize, k.height as usize);
            if kf.depth.len() != w * h || kf.confidence.len() != w * h || kf.ground.len() != w * h {
                return Err(PipelineError::Input(format!(
                    "keyframe {} has depth/confidence/ground of {}/{}/{} pixels, expected {}",
                    kf.frame_index,
                    kf.depth.len(),
                    kf.confidence.len(),
                    kf.ground.len(),
                    w * h
                )));
            }
            // The memory id this keyframe will get (the overlap frame keeps its earlier one).
            let kf_id = if i == 0 && input.shares_first {
                self.keyframes.last().map(|r| r.memory_id).unwrap_or(0)
            } else {
                self.keyframes.len() as u32 + (i - usize::from(input.shares_first)) as u32
            };
            let off = k.pixel_centre.offset();
            for v in (0..h).step_by(stride) {
                for u in (0..w).step_by(stride) {
                    let idx = v * w + u;
                    let d = f64::from(kf.depth[idx]);
                    if !(d.is_finite() && d > 0.0) {
                        continue;
                    }
                    let xc = Point3::new(
                        (u as f64 + off - k.cx) / k.fx * d,
                        (v as f64 + off - k.cy) / k.fy * d,
                        d,
                    );
                    let Some(x) = transform(&kf.submap_from_camera, &xc) else {
                        continue;
                    };
                    // Every finite pixel of the overlap frames takes part in the scale estimate
                    // (its fall-backs use the unconfident ones); only confident pixels make points.
                    for (cond, fs) in [(i == 0, &mut first), (i + 1 == nk, &mut last)] {
                        if cond {
                            fs.camera.insert(idx, (xc.coords, kf.confidence[idx]));
                            fs.submap.insert(idx, x);
                        }
                    }
                    if kf.confidence[idx] <= thr {
                        continue;
                    }
                    // The overlap frame's points were integrated with the previous submap.
                    if i == 0 && input.shares_first {
                        continue;
                    }
                    if kf.ground[idx] {
                        ground.push(GroundPoint {
                            position: x,
                            keyframe: places::KeyframeId(u64::from(kf_id)),
                        });
                    } else {
                        other.push(x);
                    }
                }
            }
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
                let prev = &self.submaps[s - 1];
                let h = self.between(&prev.last, &first, input.shares_first)?;
                prev.world_from_submap * h
            }
        };
        let x0 = SL4::from_matrix(world_from_submap)?;
        self.values.insert(key(s), x0.clone());
        if s == 0 || self.anchoring == Anchoring::Posed {
            let noise = GaussianNoise::isotropic(15, self.config.graph.prior_sigma)?;
            self.graph
                .add(PriorFactor::new(key(s), x0, NoiseModel::gaussian(noise))?);
        } else {
            let prev = SL4::from_matrix(self.submaps[s - 1].world_from_submap)?;
            let measured = SL4::from_matrix(prev.inverse_matrix() * x0.matrix())?;
            let noise = GaussianNoise::isotropic(15, self.config.graph.between_sigma)?;
            self.graph.add(BetweenFactor::new(
                key(s - 1),
                key(s),
                measured,
                NoiseModel::gaussian(noise),
            )?);
        }
        self.submaps.push(SubmapRecord {
            world_from_submap,
            last,
        });
        let changed = self.optimize()?;
        let t1 = Instant::now();

        // 3. Object visual memory.
        for (i, kf) in input.keyframes.iter().enumerate() {
            if i == 0 && input.shares_first {
                continue;
            }
            let depth = memory::FloatImage::new(
                kf.intrinsics.width,
                kf.intrinsics.height,
                kf.depth.clone(),
            )?;
            let conf = memory::FloatImage::new(
                kf.intrinsics.width,
                kf.intrinsics.height,
                kf.confidence.clone(),
            )?;
            let id = self.memory.store_mut().insert(memory::NewKeyframe {
                image: kf.rgb.clone(),
                depth,
                confidence: Some(conf),
                intrinsics: kf.intrinsics,
                node: s as u64,
                node_from_camera: kf.submap_from_camera,
                confidence_threshold: Some(object_thr),
                embedding: kf.embedding.clone(),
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
        let updates: Vec<(SubmapId, Matrix4<f64>)> = changed
            .iter()
            .filter(|&&j| j != s)
            .map(|&j| (SubmapId(j as u64), self.submaps[j].world_from_submap))
            .filter(|(id, _)| self.places.world_from_submap(*id).is_some())
            .collect();
        if !updates.is_empty() {
            self.places.update_transforms(updates)?;
        }
        let t3 = Instant::now();
        let timing = SubmapTiming {
            gfm: input.gfm_ms,
            geometric_mapping: (t1 - t0).as_secs_f64() * 1e3,
            object_memory: (t2 - t1).as_secs_f64() * 1e3,
            places_regions: (t3 - t2).as_secs_f64() * 1e3,
        };
        self.timings.push(timing);
        Ok(timing)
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

    /// Re-optimizes the graph; returns the submaps whose transform changed.
    fn optimize(&mut self) -> Result<Vec<usize>> {
        if self.anchoring == Anchoring::Posed {
            return Ok(Vec::new());
        }
        let sol = self.optimizer.optimize(&self.graph, self.values.clone())?;
        let mut changed = Vec::new();
        for (j, rec) in self.submaps.iter_mut().enumerate() {
            let m = *sol.values.get(key(j))?.matrix();
            // Same projective transform up to the SL(4) normalization?
            if (m - rec.world_from_submap).norm() > 1e-9 * (1.0 + m.norm()) {
                rec.world_from_submap = m;
                changed.push(j);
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

    /// A path on the places graph between two world points (nearest places).
    pub fn plan(&self, from: &Point3<f64>, to: &Point3<f64>) -> Route {
        self.places.shortest_path_between_points(from, to)
    }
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
    use super::percentile;

    #[test]
    fn percentile_by_nearest_rank() {
        let v = [5.0f32, f32::NAN, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(percentile(v.iter().copied(), 0.0), Some(1.0));
        assert_eq!(percentile(v.iter().copied(), 25.0), Some(2.0));
        assert_eq!(percentile(v.iter().copied(), 50.0), Some(3.0));
        assert_eq!(percentile(v.iter().copied(), 100.0), Some(5.0));
        assert_eq!(percentile([f32::NAN].into_iter(), 50.0), None);
    }
}
