//! The simulator as a source: render the trajectory, select keyframes by optical flow, run the GFM
//! oracle per submap, and embed keyframes with the encoder oracle. Also the adapters that let the
//! `memory` crate call the simulator's oracles through its model traits.

use std::collections::HashMap;
use std::hash::{Hash, Hasher};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use gfm::GrayImage;
use gfm::keyframe::{KeyframeParams, KeyframeSelector, SubmapBatcher};
use memory::{ModelError, RgbImage, ScoredMask};
use nalgebra::{Isometry3, Matrix4};
use sim::{EncoderOracle, GfmOracle, LabelEmbedder, SegmenterOracle};
use sim::{Frame, Intrinsics, TrajectoryPose, World};

use crate::config::Config;
use crate::pipeline::{KeyframeInput, Mapper, PipelineError, Result, SubmapInput};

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

/// Luminance in [0, 1] (Rec. 601 weights) for the keyframe tracker.
pub fn gray(width: u32, height: u32, rgb: &[u8]) -> GrayImage {
    let data = rgb
        .chunks_exact(3)
        .map(|p| {
            (0.299 * f32::from(p[0]) + 0.587 * f32::from(p[1]) + 0.114 * f32::from(p[2])) / 255.0
        })
        .collect();
    GrayImage {
        width: width as usize,
        height: height as usize,
        data,
    }
}

fn image_key(data: &[u8]) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    data.hash(&mut h);
    h.finish()
}

/// Remembers which camera pose produced each keyframe image, so that the segmenter oracle (which
/// needs ground-truth instance ids) can re-render exactly the image it is given.
#[derive(Debug, Default, Clone)]
pub struct PoseBook {
    poses: Arc<Mutex<HashMap<u64, Isometry3<f64>>>>,
}

impl PoseBook {
    /// Records the pose of an image.
    pub fn record(&self, rgb: &[u8], world_from_camera: Isometry3<f64>) {
        if let Ok(mut m) = self.poses.lock() {
            m.insert(image_key(rgb), world_from_camera);
        }
    }

    /// The pose of an image seen before.
    pub fn find(&self, rgb: &[u8]) -> Option<Isometry3<f64>> {
        self.poses.lock().ok()?.get(&image_key(rgb)).copied()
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

/// `memory::Segmenter` over the simulator's segmenter oracle: it looks up the pose of the image,
/// re-renders it (instance ids) and asks the oracle.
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
        let frame = sim::render(self.world, &self.intrinsics, &pose);
        self.oracle
            .segment(self.world, &frame, prompt)
            .into_iter()
            .map(|s| {
                let mask = memory::Mask::new(frame.width, frame.height, s.mask)
                    .map_err(|e| ModelError::from(e.to_string()))?;
                Ok(ScoredMask {
                    mask,
                    score: s.score,
                })
            })
            .collect()
    }
}

#[derive(Clone)]
struct KeyframeFrame {
    index: usize,
    frame: Arc<Frame>,
}

/// Renders the trajectory and feeds the mapper submap by submap.
pub struct SimRun<'a, E: LabelEmbedder> {
    /// The world.
    pub world: &'a World,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// The camera path.
    pub poses: &'a [TrajectoryPose],
    /// GFM stand-in.
    pub gfm: &'a GfmOracle,
    /// Encoder stand-in.
    pub encoder: &'a EncoderOracle<E>,
    /// Where keyframe poses are recorded for the segmenter oracle.
    pub pose_book: PoseBook,
}

/// Counters of a run.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct RunStats {
    /// Frames rendered and tracked.
    pub frames: usize,
    /// Keyframes selected.
    pub keyframes: usize,
    /// Submaps mapped.
    pub submaps: usize,
    /// Seconds spent rendering.
    pub render_s: f64,
    /// Seconds spent in keyframe selection.
    pub keyframe_s: f64,
}

impl<E: LabelEmbedder> SimRun<'_, E> {
    /// Runs the whole trajectory through `mapper`; `progress(frame, of)` is called per frame.
    pub fn run(
        &self,
        mapper: &mut Mapper,
        config: &Config,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<RunStats> {
        let mut selector = KeyframeSelector::new(KeyframeParams {
            min_disparity: config.keyframes.min_disparity_px as f32,
            min_tracks: config.keyframes.min_tracks,
            ..KeyframeParams::default()
        });
        let mut batcher = SubmapBatcher::new(config.submap.keyframes)?;
        let mut stats = RunStats::default();
        let stride = config.keyframes.frame_stride.max(1);
        let n = self.poses.len();
        for i in (0..n).step_by(stride) {
            progress(i, n);
            let t = Instant::now();
            let frame = sim::render(
                self.world,
                &self.intrinsics,
                &self.poses[i].world_from_camera,
            );
            stats.render_s += t.elapsed().as_secs_f64();
            stats.frames += 1;
            let t = Instant::now();
            let g = gray(frame.width, frame.height, &frame.rgb);
            let decision = selector.process(&g)?;
            stats.keyframe_s += t.elapsed().as_secs_f64();
            if !decision.is_keyframe() {
                continue;
            }
            stats.keyframes += 1;
            let kf = KeyframeFrame {
                index: i,
                frame: Arc::new(frame),
            };
            if let Some(batch) = batcher.push(kf) {
                let input = self.submap(&batch, stats.submaps)?;
                mapper.add_submap(input)?;
                stats.submaps += 1;
            }
        }
        if let Some(batch) = batcher.flush() {
            // The remainder has at least one new keyframe besides the overlap frame.
            let min = if stats.submaps > 0 { 2 } else { 1 };
            if batch.len() >= min {
                let input = self.submap(&batch, stats.submaps)?;
                mapper.add_submap(input)?;
                stats.submaps += 1;
            }
        }
        progress(n, n);
        Ok(stats)
    }

    fn submap(&self, batch: &[KeyframeFrame], index: usize) -> Result<SubmapInput> {
        let t = Instant::now();
        let frames: Vec<Frame> = batch.iter().map(|k| (*k.frame).clone()).collect();
        let poses: Vec<Isometry3<f64>> = batch
            .iter()
            .map(|k| self.poses[k.index].world_from_camera)
            .collect();
        let out = self
            .gfm
            .submap(&frames, &poses, &self.intrinsics, index as u64)?;
        let gfm_ms = t.elapsed().as_secs_f64() * 1e3;
        let k = &self.intrinsics;
        let mut keyframes = Vec::with_capacity(batch.len());
        for (j, kf) in batch.iter().enumerate() {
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
                    kf.index
                )));
            }
            let submap_from_camera: Matrix4<f64> = crate::align::fit_projective(&src, &dst)?;
            let pose = self.poses[kf.index].world_from_camera;
            let embedding =
                self.encoder
                    .image_embedding(self.world, &kf.frame, &pose, kf.index as u64);
            self.pose_book.record(&kf.frame.rgb, pose);
            let rgb = RgbImage::new(kf.frame.width, kf.frame.height, kf.frame.rgb.clone())?;
            keyframes.push(KeyframeInput {
                frame_index: kf.index,
                rgb,
                depth: out.depth[j].clone(),
                confidence: out.confidence[j].clone(),
                ground: kf.frame.ground.clone(),
                intrinsics: memory_intrinsics(k),
                submap_from_camera,
                embedding,
                gt_world_from_camera: Some(pose),
            });
        }
        Ok(SubmapInput {
            keyframes,
            shares_first: index > 0,
            gfm_ms,
        })
    }
}
