//! The simulator as a source: [`SimFrames`] renders the trajectory, [`SimModels`] runs the GFM
//! oracle per submap (or, for posed input, takes the depth and pose as given) and embeds keyframes
//! with the encoder oracle. Also the adapters that let the `memory` crate call the simulator's
//! oracles through its model traits, and a writer of TUM RGB-D sequences from the simulator.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

use memory::{ModelError, RgbImage, ScoredMask};
use nalgebra::{Isometry3, Matrix4};
use sim::{EncoderOracle, GfmOracle, LabelEmbedder, SegmenterOracle};
use sim::{Frame, Intrinsics, TrajectoryPose, World};

use crate::pipeline::{Anchoring, PipelineError, Result};
use crate::source::{FrameGeometry, FrameSource, Models, SourceFrame, posed_geometry};

pub use crate::source::gray;

/// Intrinsics in the memory crate's type (the simulator uses integer pixel centres).
pub fn memory_intrinsics(k: &Intrinsics) -> memory::Intrinsics {
    memory::Intrinsics {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        width: k.width,
        height: k.height,
        pixel_centre: memory::PixelCentre::Integer,
    }
}

/// FNV-1a (64-bit) of the image bytes: stable across processes and Rust versions, so a pose book
/// saved with a map finds its images again.
fn image_key(data: &[u8]) -> u64 {
    data.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Instance ids of a rendered frame, run-length encoded (`(id, run)` over the row-major pixels):
/// a keyframe's ids take a few kilobytes instead of 4 bytes a pixel, so a pose book can keep them
/// for every keyframe of a map.
#[derive(Debug, Clone, PartialEq)]
struct InstanceRuns {
    runs: Vec<(u32, u32)>,
    pixels: usize,
}

impl InstanceRuns {
    fn encode(ids: &[u32]) -> Self {
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for &i in ids {
            match runs.last_mut() {
                Some((v, n)) if *v == i && *n < u32::MAX => *n += 1,
                _ => runs.push((i, 1)),
            }
        }
        runs.shrink_to_fit();
        Self {
            runs,
            pixels: ids.len(),
        }
    }

    fn decode(&self) -> Vec<u32> {
        let mut out = Vec::with_capacity(self.pixels);
        for &(v, n) in &self.runs {
            out.extend(std::iter::repeat_n(v, n as usize));
        }
        out
    }
}

/// What the book knows of one keyframe image.
#[derive(Debug, Clone)]
struct PoseEntry {
    world_from_camera: Isometry3<f64>,
    /// The rendered instance ids, when the frame was rendered in this process.
    instances: Option<Arc<InstanceRuns>>,
}

/// Remembers which camera pose produced each keyframe image, so that the segmenter oracle (which
/// needs ground-truth instance ids) can segment exactly the image it is given. Frames recorded
/// with [`Self::record_frame`] also keep their instance ids in RAM (run-length encoded, a few KB
/// a keyframe), so the oracle need not render them again; a saved book keeps only the poses.
#[derive(Debug, Default, Clone)]
pub struct PoseBook {
    poses: Arc<Mutex<HashMap<u64, PoseEntry>>>,
}

impl PoseBook {
    /// Records the pose of an image.
    pub fn record(&self, rgb: &[u8], world_from_camera: Isometry3<f64>) {
        self.insert(rgb, world_from_camera, None);
    }

    /// Records the pose of an image rendered as `frame`, and its instance ids.
    pub fn record_frame(&self, rgb: &[u8], world_from_camera: Isometry3<f64>, frame: &Frame) {
        let runs = Arc::new(InstanceRuns::encode(&frame.instance));
        self.insert(rgb, world_from_camera, Some(runs));
    }

    fn insert(&self, rgb: &[u8], pose: Isometry3<f64>, instances: Option<Arc<InstanceRuns>>) {
        if let Ok(mut m) = self.poses.lock() {
            m.insert(
                image_key(rgb),
                PoseEntry {
                    world_from_camera: pose,
                    instances,
                },
            );
        }
    }

    /// The pose of an image seen before.
    pub fn find(&self, rgb: &[u8]) -> Option<Isometry3<f64>> {
        Some(self.entry(rgb)?.world_from_camera)
    }

    fn entry(&self, rgb: &[u8]) -> Option<PoseEntry> {
        self.poses.lock().ok()?.get(&image_key(rgb)).cloned()
    }

    /// The instance ids kept for an image ([`Self::record_frame`]), decoded; `None` when only
    /// its pose is known.
    pub fn instances(&self, rgb: &[u8]) -> Option<Vec<u32>> {
        Some(self.entry(rgb)?.instances?.decode())
    }

    /// Number of images recorded.
    pub fn len(&self) -> usize {
        self.poses.lock().map(|m| m.len()).unwrap_or(0)
    }

    /// Whether no image is recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Writes the book as JSON (`[[key, [tx, ty, tz, qx, qy, qz, qw]], ...]`) atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut rows: Vec<(u64, [f64; 7])> = self
            .poses
            .lock()
            .map_err(|_| PipelineError::Input("pose book lock poisoned".into()))?
            .iter()
            .map(|(k, e)| {
                let p = &e.world_from_camera;
                let q = p.rotation.quaternion();
                let t = p.translation.vector;
                (*k, [t.x, t.y, t.z, q.i, q.j, q.k, q.w])
            })
            .collect();
        rows.sort_by_key(|r| r.0);
        let json = serde_json::to_vec(&rows).map_err(|e| PipelineError::Input(e.to_string()))?;
        crate::io::write_atomic(path, &json).map_err(|source| PipelineError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads a book written by [`Self::save`].
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| PipelineError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let rows: Vec<(u64, [f64; 7])> = serde_json::from_slice(&bytes)
            .map_err(|e| PipelineError::Input(format!("{}: {e}", path.display())))?;
        let book = Self::default();
        if let Ok(mut m) = book.poses.lock() {
            for (k, p) in rows {
                let entry = PoseEntry {
                    world_from_camera: crate::geometry::isometry_from_tq(&p),
                    instances: None,
                };
                m.insert(k, entry);
            }
        }
        Ok(book)
    }
}

/// `memory::TextEncoder` over the simulator's encoder oracle.
pub struct SimTextEncoder<'a, E: LabelEmbedder>(pub &'a EncoderOracle<E>);

impl<E: LabelEmbedder> memory::TextEncoder for SimTextEncoder<'_, E> {
    fn dim(&self) -> usize {
        self.0.embedder().dim()
    }
    fn encode_text(&self, text: &str) -> std::result::Result<Vec<f32>, ModelError> {
        Ok(self.0.text_embedding(text))
    }
}

/// `memory::Segmenter` over the simulator's segmenter oracle: it looks up the image in the pose
/// book, takes the instance ids kept there (or re-renders them at the recorded pose) and asks the
/// oracle.
pub struct SimSegmenter<'a, E: LabelEmbedder> {
    /// The world.
    pub world: &'a World,
    /// Intrinsics of the keyframes.
    pub intrinsics: Intrinsics,
    /// The oracle.
    pub oracle: SegmenterOracle<E>,
    /// Poses of the keyframe images.
    pub poses: PoseBook,
}

impl<E: LabelEmbedder> memory::Segmenter for SimSegmenter<'_, E> {
    fn segment(
        &self,
        prompt: &str,
        image: &RgbImage,
    ) -> std::result::Result<Vec<ScoredMask>, ModelError> {
        let pose = self.poses.find(&image.data).ok_or_else(|| {
            ModelError::from("segmenter oracle: image is not a keyframe of this simulation")
        })?;
        let (w, h) = (self.intrinsics.width, self.intrinsics.height);
        let instances = match self.poses.instances(&image.data) {
            Some(ids) if ids.len() == w as usize * h as usize => ids,
            _ => sim::render(self.world, &self.intrinsics, &pose).instance,
        };
        self.oracle
            .segment_instances(self.world, &instances, prompt)
            .into_iter()
            .map(|s| {
                let mask =
                    memory::Mask::new(w, h, s.mask).map_err(|e| ModelError::from(e.to_string()))?;
                Ok(ScoredMask {
                    mask,
                    score: s.score,
                })
            })
            .collect()
    }
}

/// The simulator's trajectory as a [`FrameSource`]: frame `i` is the rendering at pose `i`.
pub struct SimFrames<'a> {
    /// The world.
    pub world: &'a World,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera path.
    pub poses: &'a [TrajectoryPose],
}

impl FrameSource for SimFrames<'_> {
    fn len_hint(&self) -> Option<usize> {
        Some(self.poses.len())
    }

    fn frame(&mut self, index: usize) -> Result<Option<SourceFrame>> {
        let Some(p) = self.poses.get(index) else {
            return Ok(None);
        };
        let frame = sim::render(self.world, &self.intrinsics, &p.world_from_camera);
        Ok(Some(sim_source_frame(
            index,
            frame,
            p.world_from_camera,
            &self.intrinsics,
        )?))
    }
}

/// A rendered frame as a [`SourceFrame`] (depth and pose included, the full frame attached).
pub fn sim_source_frame(
    index: usize,
    frame: Frame,
    world_from_camera: Isometry3<f64>,
    k: &Intrinsics,
) -> Result<SourceFrame> {
    let rgb = RgbImage::new(frame.width, frame.height, frame.rgb.clone())?;
    Ok(SourceFrame {
        index,
        rgb,
        depth: Some(frame.depth.clone()),
        world_from_camera: Some(world_from_camera),
        intrinsics: Some(memory_intrinsics(k)),
        sim: Some(Arc::new(frame)),
    })
}

/// Frames `indices` of a simulator trajectory, rendered and run through the GFM oracle `gfm` as
/// submap `submap` (its noise, drift and distortion are drawn per submap): the source frames
/// (rendered metric depth, true pose) and the mapper's keyframes (no embeddings), for experiments
/// and benches on the geometric stages. An index past the trajectory is an input error.
pub fn oracle_submap(
    world: &World,
    poses: &[TrajectoryPose],
    intrinsics: &Intrinsics,
    gfm: &GfmOracle,
    indices: &[usize],
    submap: usize,
) -> Result<(Vec<SourceFrame>, Vec<crate::pipeline::KeyframeInput>)> {
    let frames = indices
        .iter()
        .map(|&i| {
            let p = poses.get(i).ok_or_else(|| {
                PipelineError::Input(format!(
                    "frame {i} is past the trajectory's {} poses",
                    poses.len()
                ))
            })?;
            let f = sim::render(world, intrinsics, &p.world_from_camera);
            sim_source_frame(i, f, p.world_from_camera, intrinsics)
        })
        .collect::<Result<Vec<_>>>()?;
    let encoder = EncoderOracle::new(sim::HashingEmbedder::default(), Default::default());
    let models = SimModels {
        world,
        intrinsics: *intrinsics,
        gfm: Some(gfm),
        encoder: &encoder,
        pose_book: PoseBook::default(),
        pose_book_file: None,
    };
    let geometry = models.geometry(&frames, submap)?;
    let keyframes = frames
        .iter()
        .zip(geometry)
        .map(|(f, g)| f.keyframe(g, Vec::new()))
        .collect();
    Ok((frames, keyframes))
}

/// The simulator's oracles as [`Models`]: the GFM oracle (projective submaps, as from VGGT) or,
/// with `gfm: None`, the frame's own depth and pose (posed RGB-D, e.g. a TUM sequence the
/// simulator wrote); ground masks and image embeddings from the simulator's ground truth at the
/// frame's pose (re-rendered when the frame came from files).
pub struct SimModels<'a, E: LabelEmbedder> {
    /// The world.
    pub world: &'a World,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// GFM stand-in; `None` = posed input.
    pub gfm: Option<&'a GfmOracle>,
    /// Encoder stand-in.
    pub encoder: &'a EncoderOracle<E>,
    /// Where keyframe poses are recorded for the segmenter oracle.
    pub pose_book: PoseBook,
    /// File the pose book is saved to at each checkpoint (a map's `sim-poses.json`).
    pub pose_book_file: Option<std::path::PathBuf>,
}

impl<E: LabelEmbedder> SimModels<'_, E> {
    fn sim_frame(&self, f: &SourceFrame) -> Result<(Arc<Frame>, Isometry3<f64>)> {
        let pose = f.world_from_camera.ok_or_else(|| {
            PipelineError::Input(format!(
                "frame {}: the simulator's oracles need the frame's pose",
                f.index
            ))
        })?;
        let frame = match &f.sim {
            Some(s) => s.clone(),
            None => Arc::new(sim::render(self.world, &self.intrinsics, &pose)),
        };
        Ok((frame, pose))
    }
}

impl<E: LabelEmbedder> Models for SimModels<'_, E> {
    fn dim(&self) -> usize {
        self.encoder.embedder().dim()
    }

    fn anchoring(&self) -> Anchoring {
        if self.gfm.is_some() {
            Anchoring::Projective
        } else {
            Anchoring::Posed
        }
    }

    fn geometry(&self, frames: &[SourceFrame], submap: usize) -> Result<Vec<FrameGeometry>> {
        let mut sims = Vec::with_capacity(frames.len());
        for f in frames {
            sims.push(self.sim_frame(f)?);
        }
        let Some(gfm) = self.gfm else {
            return frames
                .iter()
                .zip(&sims)
                .map(|(f, (s, _))| posed_geometry(f, s.ground.clone()))
                .collect();
        };
        let rendered: Vec<Frame> = sims.iter().map(|(s, _)| (**s).clone()).collect();
        let poses: Vec<Isometry3<f64>> = sims.iter().map(|(_, p)| *p).collect();
        let out = gfm.submap(&rendered, &poses, &self.intrinsics, submap as u64)?;
        let k = &self.intrinsics;
        let mut geometry = Vec::with_capacity(frames.len());
        for (j, f) in frames.iter().enumerate() {
            // The oracle's point map is projective in the camera points: fit that map (exact up to
            // rounding) on a pixel grid, as a GFM's depth + point-map heads are reconciled.
            let (mut src, mut dst) = (Vec::new(), Vec::new());
            for v in (0..k.height).step_by(8) {
                for u in (0..k.width).step_by(8) {
                    let idx = (v * k.width + u) as usize;
                    if out.confidence[j][idx] <= 0.0 {
                        continue;
                    }
                    let d = f64::from(out.depth[j][idx]);
                    if let Some(x) = out.point(j, u, v) {
                        src.push(k.backproject(f64::from(u), f64::from(v), d));
                        dst.push(x);
                    }
                }
            }
            if src.len() < 20 {
                return Err(PipelineError::Input(format!(
                    "keyframe {} sees almost nothing (< 20 confident pixels)",
                    f.index
                )));
            }
            let submap_from_camera: Matrix4<f64> = crate::align::fit_projective(&src, &dst)?;
            geometry.push(FrameGeometry {
                depth: out.depth[j].clone(),
                confidence: out.confidence[j].clone(),
                ground: sims[j].0.ground.clone(),
                intrinsics: memory_intrinsics(k),
                submap_from_camera,
            });
        }
        Ok(geometry)
    }

    fn embed(&self, f: &SourceFrame) -> Result<Vec<f32>> {
        let (frame, pose) = self.sim_frame(f)?;
        self.pose_book.record_frame(&f.rgb.data, pose, &frame);
        Ok(self
            .encoder
            .image_embedding(self.world, &frame, &pose, f.index as u64))
    }

    fn checkpoint(&self) -> Result<()> {
        match &self.pose_book_file {
            Some(p) => self.pose_book.save(p),
            None => Ok(()),
        }
    }
}

/// Counters of a run (kept for the demo's report).
pub type RunStats = crate::source::DriveStats;

/// Renders the trajectory and feeds the mapper submap by submap (the simulator with its oracles).
pub struct SimRun<'a, E: LabelEmbedder> {
    /// The world.
    pub world: &'a World,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera path.
    pub poses: &'a [TrajectoryPose],
    /// GFM stand-in (`None`: posed, ground-truth depth and poses).
    pub gfm: Option<&'a GfmOracle>,
    /// Encoder stand-in.
    pub encoder: &'a EncoderOracle<E>,
    /// Where keyframe poses are recorded for the segmenter oracle.
    pub pose_book: PoseBook,
}

impl<E: LabelEmbedder> SimRun<'_, E> {
    /// Runs (or resumes) the whole trajectory through `mapper`; `progress(frame, of)` per frame.
    pub fn run(
        &self,
        mapper: &mut crate::pipeline::Mapper,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<RunStats> {
        let mut frames = SimFrames {
            world: self.world,
            intrinsics: self.intrinsics,
            poses: self.poses,
        };
        let models = SimModels {
            world: self.world,
            intrinsics: self.intrinsics,
            gfm: self.gfm,
            encoder: self.encoder,
            pose_book: self.pose_book.clone(),
            pose_book_file: None,
        };
        let n = self.poses.len();
        let stats = crate::source::drive(
            mapper,
            &mut frames,
            &models,
            |p| progress(p.frame, n),
            |_| false,
        )?;
        progress(n, n);
        Ok(stats)
    }
}

/// Writes frames `0, stride, 2 stride, ...` of a simulated trajectory as a TUM RGB-D sequence in
/// `dir`: `rgb/NNNNNN.png`, `depth/NNNNNN.png` (16-bit, 5000 units per metre as TUM), `rgb.txt`,
/// `depth.txt`, `groundtruth.txt` and `intrinsics.json`. Timestamps are the trajectory's.
pub fn write_tum_sequence(
    world: &World,
    intrinsics: &Intrinsics,
    poses: &[TrajectoryPose],
    stride: usize,
    dir: &Path,
) -> Result<usize> {
    let io = |p: &Path| {
        let path = p.display().to_string();
        move |source| PipelineError::Io { path, source }
    };
    for sub in ["rgb", "depth"] {
        std::fs::create_dir_all(dir.join(sub)).map_err(io(&dir.join(sub)))?;
    }
    let mut index = Vec::new();
    for (i, p) in poses.iter().enumerate().step_by(stride.max(1)) {
        let f = sim::render(world, intrinsics, &p.world_from_camera);
        let (r, d) = (format!("rgb/{i:06}.png"), format!("depth/{i:06}.png"));
        sim::export::write_rgb_png(&dir.join(&r), &f)?;
        let depth: Vec<u16> = f
            .depth
            .iter()
            .map(|z| {
                if z.is_finite() && *z > 0.0 {
                    (f64::from(*z) * 5000.0).round().clamp(0.0, 65535.0) as u16
                } else {
                    0
                }
            })
            .collect();
        crate::dataset::write_depth_png16(&dir.join(&d), f.width, f.height, &depth)?;
        index.push((p.t, r, d, p.world_from_camera));
    }
    crate::dataset::write_tum_index(dir, &index, &memory_intrinsics(intrinsics))?;
    Ok(index.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use memory::Segmenter;
    use sim::{HashingEmbedder, SegmenterParams, TrajectoryParams, WorldParams};

    #[test]
    fn instance_runs_round_trip_and_are_compact_on_a_rendered_frame() {
        for ids in [vec![], vec![7], vec![1, 1, 2, 2, 2, 0, 1, 1], vec![0; 1000]] {
            let r = InstanceRuns::encode(&ids);
            assert_eq!(r.decode(), ids);
        }
        let world = World::generate(&WorldParams::default()).unwrap();
        let poses = world.trajectory(&TrajectoryParams::default()).unwrap();
        let k = Intrinsics::default();
        let f = sim::render(&world, &k, &poses[400].world_from_camera);
        let r = InstanceRuns::encode(&f.instance);
        assert_eq!(r.decode(), f.instance);
        // a frame's ids are large uniform regions: far fewer runs than pixels
        assert!(
            r.runs.len() * 20 < f.instance.len(),
            "{} runs",
            r.runs.len()
        );
    }

    /// The oracle submap's keyframes carry their frames' true poses and the GFM oracle's depth
    /// (the true depth times the submap's scale, up to the oracle's 1 % noise); an index past
    /// the trajectory is an input error, not a panic.
    #[test]
    fn oracle_submap_keyframes_and_a_bad_index() {
        let world = World::generate(&WorldParams::default()).unwrap();
        let poses = world.trajectory(&TrajectoryParams::default()).unwrap();
        let k = Intrinsics::default();
        let gfm = GfmOracle::new(sim::GfmParams::default()).unwrap();
        let (frames, kfs) = oracle_submap(&world, &poses, &k, &gfm, &[400, 402, 404], 2).unwrap();
        assert_eq!((frames.len(), kfs.len()), (3, 3));
        for (f, kf) in frames.iter().zip(&kfs) {
            assert_eq!(kf.frame_index, f.index);
            assert_eq!(
                kf.gt_world_from_camera,
                Some(poses[f.index].world_from_camera)
            );
            let truth = f.depth.as_ref().unwrap();
            let mut r: Vec<f64> = truth
                .iter()
                .zip(&kf.depth)
                .filter(|(t, d)| t.is_finite() && **t > 0.0 && d.is_finite())
                .map(|(t, d)| f64::from(*d) / f64::from(*t))
                .collect();
            r.sort_by(f64::total_cmp);
            let (lo, mid, hi) = (r[r.len() / 10], r[r.len() / 2], r[9 * r.len() / 10]);
            // 1 % noise: the 10th and 90th percentiles of the ratio lie within 1.3 sigma
            assert!(
                hi / mid - 1.0 < 0.02 && 1.0 - lo / mid < 0.02,
                "{lo} {mid} {hi}"
            );
        }
        let err = oracle_submap(&world, &poses, &k, &gfm, &[poses.len()], 0).unwrap_err();
        assert!(matches!(err, PipelineError::Input(_)), "{err}");
    }

    /// The segmenter's answer from the ids kept with the pose equals the answer from a fresh
    /// render at that pose, and an image the book does not know is an error.
    #[test]
    fn kept_instance_ids_segment_like_a_render_at_the_recorded_pose() {
        let world = World::generate(&WorldParams::default()).unwrap();
        let poses = world.trajectory(&TrajectoryParams::default()).unwrap();
        let k = Intrinsics::default();
        let kept = PoseBook::default();
        let posed_only = PoseBook::default();
        let mut images = Vec::new();
        for i in [0, 400, 900, 1500] {
            let pose = poses[i].world_from_camera;
            let f = sim::render(&world, &k, &pose);
            kept.record_frame(&f.rgb, pose, &f);
            posed_only.record(&f.rgb, pose);
            images.push(RgbImage::new(f.width, f.height, f.rgb.clone()).unwrap());
        }
        assert!(kept.instances(&images[0].data).is_some());
        assert!(posed_only.instances(&images[0].data).is_none());
        let seg = |poses: PoseBook| SimSegmenter {
            world: &world,
            intrinsics: k,
            oracle: SegmenterOracle::new(HashingEmbedder::default(), SegmenterParams::default()),
            poses,
        };
        let (a, b) = (seg(kept), seg(posed_only));
        let mut masks = 0;
        for image in &images {
            for prompt in ["sofa", "chair", "washer", "bed", "table"] {
                let (x, y) = (
                    a.segment(prompt, image).unwrap(),
                    b.segment(prompt, image).unwrap(),
                );
                assert_eq!(x.len(), y.len(), "{prompt}");
                for (p, q) in x.iter().zip(&y) {
                    assert_eq!(p.score, q.score);
                    assert_eq!(p.mask, q.mask);
                }
                masks += x.len();
            }
        }
        assert!(masks > 0, "the prompts find something in these views");
        let other = RgbImage::new(
            k.width,
            k.height,
            vec![0; 3 * (k.width * k.height) as usize],
        )
        .unwrap();
        assert!(a.segment("sofa", &other).is_err());
    }
}
