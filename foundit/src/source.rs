//! Frames in, submaps out: the part of the pipeline in front of [`Mapper::add_submap`].
//!
//! A [`FrameSource`] gives frames by index (the simulator renders them, a dataset reads them, a
//! live folder waits for them). A [`Models`] set turns a batch of keyframes into submap geometry
//! (a GFM, the simulator's GFM oracle, or a posed RGB-D dataset's own depth and poses) and embeds
//! keyframe images. [`drive`] runs keyframe selection (pyramidal Lucas-Kanade, DESIGN.md
//! "Geometric mapping") and batching (16 new keyframes + the overlap frame), adds each submap to
//! the mapper and saves the map after each one, once the keyframe store's background writer has
//! written its keyframes (checked between frames; before waiting for a live frame that has not
//! arrived; at the latest when the next batch's geometry is done, and at the end), so those writes
//! overlap with reading, tracking and the GFM, and a live map never waits for input unsaved.
//!
//! **Resuming.** The map folder is the state. A mapper reopened with [`Mapper::open`] knows the
//! frame index of its last keyframe (the next submap's overlap frame); [`drive`] restarts the
//! keyframe tracker on that frame (a keyframe re-seeds the tracker exactly as the first frame
//! does) and continues with the next frame of the same stride, so an interrupted run and an
//! uninterrupted one select the same keyframes and build the same submaps.

use std::sync::Arc;
use std::time::Instant;

use gfm::GrayImage;
use gfm::keyframe::KeyframeSelector;
use nalgebra::{Isometry3, Matrix4};

use crate::pipeline::{Anchoring, KeyframeInput, Mapper, PipelineError, Result, SubmapInput};

/// One input frame.
#[derive(Debug, Clone)]
pub struct SourceFrame {
    /// Index in the input sequence (the source's numbering; strides skip indices).
    pub index: usize,
    /// RGB image.
    pub rgb: memory::RgbImage,
    /// Metric depth along the optical axis, row-major (posed RGB-D input); non-finite = none.
    pub depth: Option<Vec<f32>>,
    /// Ground-truth (or dataset) `world_from_camera`.
    pub world_from_camera: Option<Isometry3<f64>>,
    /// Intrinsics, when the source knows them.
    pub intrinsics: Option<memory::Intrinsics>,
    /// The simulator's full frame (labels, ground mask), when the simulator rendered it.
    pub sim: Option<Arc<sim::Frame>>,
}

/// Per keyframe, what the geometry model gives.
#[derive(Debug, Clone)]
pub struct FrameGeometry {
    /// Depth in the submap's units.
    pub depth: Vec<f32>,
    /// Confidence per pixel (higher is better).
    pub confidence: Vec<f32>,
    /// Traversable-ground mask per pixel.
    pub ground: Vec<bool>,
    /// Intrinsics.
    pub intrinsics: memory::Intrinsics,
    /// Projective map from camera points to the submap frame.
    pub submap_from_camera: Matrix4<f64>,
}

impl SourceFrame {
    /// The mapper's keyframe: this frame's image and pose with the geometry model's output `g`
    /// and the image `embedding` (empty for an overlap frame already in the memory).
    pub fn keyframe(&self, g: FrameGeometry, embedding: Vec<f32>) -> KeyframeInput {
        KeyframeInput {
            frame_index: self.index,
            rgb: self.rgb.clone(),
            depth: g.depth,
            confidence: g.confidence,
            ground: g.ground,
            intrinsics: g.intrinsics,
            submap_from_camera: g.submap_from_camera,
            embedding,
            gt_world_from_camera: self.world_from_camera,
        }
    }
}

/// Frames by index.
pub trait FrameSource {
    /// Number of frames, when known (for progress).
    fn len_hint(&self) -> Option<usize>;
    /// The frame with this index; `None` past the end of the sequence. Indices are asked in
    /// increasing order, except that a resumed run first asks for its overlap frame again.
    fn frame(&mut self, index: usize) -> Result<Option<SourceFrame>>;
    /// Whether [`FrameSource::frame`] would answer for `index` (a frame or the end) without
    /// waiting for input. Sources that never wait (files, the simulator) are always ready; a live
    /// source is not while the frame's line has not arrived, and [`drive`] saves a finished
    /// submap before it blocks there.
    fn frame_ready(&mut self, index: usize) -> Result<bool> {
        let _ = index;
        Ok(true)
    }
}

/// The models that turn keyframes into a submap.
pub trait Models {
    /// Image-embedding dimension.
    fn dim(&self) -> usize;
    /// How the geometry places submaps in the world.
    fn anchoring(&self) -> Anchoring;
    /// Geometry of one submap's keyframes (`frames[0]` is the overlap frame after the first
    /// submap); `submap` is the submap's index (seeds stochastic stand-ins).
    fn geometry(&self, frames: &[SourceFrame], submap: usize) -> Result<Vec<FrameGeometry>>;
    /// Image embedding of a keyframe.
    fn embed(&self, frame: &SourceFrame) -> Result<Vec<f32>>;
    /// Persists whatever state the models keep about the keyframes embedded so far; called
    /// before each map save, so a saved map never refers to state the models lost.
    fn checkpoint(&self) -> Result<()> {
        Ok(())
    }
}

/// What [`drive`] reports as it goes.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Frame index just read.
    pub frame: usize,
    /// Frames in the sequence, if known.
    pub of: Option<usize>,
    /// Keyframes in the map.
    pub keyframes: usize,
    /// Submaps in the map.
    pub submaps: usize,
}

/// Counters of one [`drive`] call.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct DriveStats {
    /// Frames read and tracked in this call.
    pub frames: usize,
    /// New keyframes selected in this call.
    pub keyframes: usize,
    /// Submaps added in this call.
    pub submaps: usize,
    /// Seconds spent reading or rendering frames.
    pub read_s: f64,
    /// Seconds spent in keyframe selection.
    pub keyframe_s: f64,
    /// Whether this call resumed an interrupted map.
    pub resumed: bool,
    /// Wall time of the call, seconds.
    pub wall_s: f64,
}

impl DriveStats {
    /// Frames per second of the whole call.
    pub fn fps(&self) -> f64 {
        if self.wall_s > 0.0 {
            self.frames as f64 / self.wall_s
        } else {
            0.0
        }
    }
}

/// Luminance in [0, 255] for the keyframe tracker ([`gfm::gray_from_rgb`]: its track-loss
/// threshold, [`gfm::keyframe::LkParams::min_eigen_threshold`], is OpenCV's, on 8-bit
/// intensities).
pub fn gray(width: u32, height: u32, rgb: &[u8]) -> GrayImage {
    gfm::gray_from_rgb(width as usize, height as usize, rgb)
}

/// Runs `source` through keyframe selection, batching, `models` and `mapper` to the end of the
/// sequence (or until `stop` says so between frames, given the current progress), saving the map
/// after every submap; see the module doc for resuming. Returns this call's counters. A stopped
/// run leaves the map unfinished: the keyframes after its last submap are selected again by the
/// next run.
pub fn drive(
    mapper: &mut Mapper,
    source: &mut dyn FrameSource,
    models: &dyn Models,
    mut progress: impl FnMut(Progress),
    mut stop: impl FnMut(&Progress) -> bool,
) -> Result<DriveStats> {
    let start = Instant::now();
    let mut stats = DriveStats::default();
    if mapper.is_finished() {
        return Ok(stats);
    }
    if models.dim() != mapper.dim() {
        return Err(PipelineError::Input(format!(
            "the models embed in {} dimensions, the map in {}",
            models.dim(),
            mapper.dim()
        )));
    }
    if models.anchoring() != mapper.anchoring() {
        return Err(PipelineError::Input(format!(
            "the models give {:?} geometry, the map is {:?}",
            models.anchoring(),
            mapper.anchoring()
        )));
    }
    let config = mapper.config().clone();
    let mut selector = KeyframeSelector::new(config.keyframes.selector_params());
    let size = config.submap.keyframes.max(1);
    let stride = config.keyframes.frame_stride.max(1);
    // `min_disparity_px <= 0`: every processed frame is a keyframe, whatever its tracks; the
    // tracker is not run.
    let every_frame = config.keyframes.min_disparity_px <= 0.0;
    let mut overlap: Option<SourceFrame> = None;
    let mut pending: Vec<SourceFrame> = Vec::new();
    // A submap added but not saved yet (see the module docs).
    let mut unsaved = false;
    let mut next = 0usize;
    if let Some(last) = mapper.keyframes().last() {
        let index = last.frame_index;
        let f = source.frame(index)?.ok_or_else(|| {
            PipelineError::Input(format!(
                "the map ends with frame {index}, which the input no longer has"
            ))
        })?;
        if !every_frame {
            selector.process(&gray(f.rgb.width, f.rgb.height, &f.rgb.data))?;
        }
        overlap = Some(f);
        next = index + stride;
        stats.resumed = true;
    }
    let of = source.len_hint();
    loop {
        let now = Progress {
            frame: next,
            of,
            keyframes: mapper.keyframes().len(),
            submaps: mapper.submap_count(),
        };
        if stop(&now) {
            return finish(mapper, models, stats, start, false);
        }
        // Commit the last submap as soon as its keyframe files are written (a live reader sees it
        // at once), or before waiting for a live frame that has not arrived (the save waits for
        // those writes; the input may not grow for a long time); at the latest, the next
        // submap's batch commits it.
        if unsaved && (mapper.memory().store().queued_writes() == 0 || !source.frame_ready(next)?) {
            commit(mapper, models)?;
            unsaved = false;
        }
        let t = Instant::now();
        let Some(frame) = source.frame(next)? else {
            break;
        };
        stats.read_s += t.elapsed().as_secs_f64();
        stats.frames += 1;
        let t = Instant::now();
        let is_keyframe = every_frame || {
            let g = gray(frame.rgb.width, frame.rgb.height, &frame.rgb.data);
            selector.process(&g)?.is_keyframe()
        };
        stats.keyframe_s += t.elapsed().as_secs_f64();
        next += stride;
        progress(Progress {
            frame: frame.index,
            of,
            keyframes: mapper.keyframes().len() + pending.len(),
            submaps: mapper.submap_count(),
        });
        if !is_keyframe {
            continue;
        }
        stats.keyframes += 1;
        pending.push(frame);
        if pending.len() >= size {
            emit_or_save(
                mapper,
                source,
                models,
                &mut overlap,
                &mut pending,
                &mut unsaved,
            )?;
            stats.submaps += 1;
        }
    }
    if !pending.is_empty() {
        emit_or_save(
            mapper,
            source,
            models,
            &mut overlap,
            &mut pending,
            &mut unsaved,
        )?;
        stats.submaps += 1;
    }
    finish(mapper, models, stats, start, true)
}

fn finish(
    mapper: &mut Mapper,
    models: &dyn Models,
    mut stats: DriveStats,
    start: Instant,
    finished: bool,
) -> Result<DriveStats> {
    mapper.set_finished(finished);
    commit(mapper, models)?;
    stats.wall_s = start.elapsed().as_secs_f64();
    Ok(stats)
}

/// Saves the map (after the models' own state) and records the time with the last submap.
fn commit(mapper: &mut Mapper, models: &dyn Models) -> Result<()> {
    let t = Instant::now();
    models.checkpoint()?;
    let ms = mapper.save()? + t.elapsed().as_secs_f64() * 1e3;
    mapper.record_persist_ms(ms);
    Ok(())
}

/// [`emit`]; when it fails, the previous submap (added, not saved yet) is still saved.
fn emit_or_save(
    mapper: &mut Mapper,
    source: &mut dyn FrameSource,
    models: &dyn Models,
    overlap: &mut Option<SourceFrame>,
    pending: &mut Vec<SourceFrame>,
    unsaved: &mut bool,
) -> Result<()> {
    let r = emit(mapper, source, models, overlap, pending, unsaved);
    if r.is_err() && *unsaved {
        // best effort: the error being reported matters more than a failure to save
        let _ = commit(mapper, models);
        *unsaved = false;
    }
    r
}

/// Builds the submap `overlap + pending` (after saving the previous one, once this batch's
/// geometry is done), adds it and closes loops; the caller saves it later.
fn emit(
    mapper: &mut Mapper,
    source: &mut dyn FrameSource,
    models: &dyn Models,
    overlap: &mut Option<SourceFrame>,
    pending: &mut Vec<SourceFrame>,
    unsaved: &mut bool,
) -> Result<()> {
    let shares_first = overlap.is_some();
    let mut batch: Vec<SourceFrame> = Vec::with_capacity(pending.len() + 1);
    batch.extend(overlap.take());
    batch.append(pending);
    let s = mapper.submap_count();
    let t = Instant::now();
    let geometry = models.geometry(&batch, s)?;
    let gfm_ms = t.elapsed().as_secs_f64() * 1e3;
    // The previous submap is committed now rather than right after it was added: the keyframe
    // store wrote its files in the background while this batch was read and the GFM ran, so the
    // save does not wait for them. An interruption before this point redoes that submap.
    if *unsaved {
        commit(mapper, models)?;
        *unsaved = false;
    }
    if geometry.len() != batch.len() {
        return Err(PipelineError::Input(format!(
            "the geometry model returned {} frames for a submap of {}",
            geometry.len(),
            batch.len()
        )));
    }
    let t = Instant::now();
    let mut keyframes = Vec::with_capacity(batch.len());
    for (j, (f, g)) in batch.iter().zip(geometry).enumerate() {
        // the overlap frame is already in the memory: no embedding needed
        let embedding = if j == 0 && shares_first {
            Vec::new()
        } else {
            models.embed(f)?
        };
        keyframes.push(f.keyframe(g, embedding));
    }
    let encoder_ms = t.elapsed().as_secs_f64() * 1e3;
    // optimized once, with its loop closures (`close_loops` ends in `apply_loops`)
    mapper.add_submap_deferred(SubmapInput {
        keyframes,
        shares_first,
        gfm_ms,
        encoder_ms,
    })?;
    close_loops(mapper, source, models, &batch, s)?;
    *unsaved = true;
    *overlap = batch.pop();
    Ok(())
}

/// Range (m) at which [`posed_geometry`]'s confidence halves.
pub const POSED_CONFIDENCE_RANGE_M: f32 = 10.0;

/// Geometry of a posed RGB-D frame: its own depth and its pose as `submap_from_camera` (the
/// submap frame is the world). `ground` comes from the caller.
///
/// The confidence of a valid depth `d` (finite, > 0) falls with range,
/// `c = 1 / (1 + d / d_half)` with `d_half` = [`POSED_CONFIDENCE_RANGE_M`], and is 0 elsewhere:
/// the range term of the GFM oracle's confidence, without its edge term. The submap's confidence
/// percentiles ([`crate::config::SubmapConfig`]) depend only on the order of the confidences, so
/// they drop a posed frame's farthest pixels as they drop a GFM's least confident (mostly far)
/// ones. A constant confidence would keep every pixel; then the keyframes in one room that see
/// the floor of the next through a doorway are among that floor's observers, and their embeddings
/// pull its places' statistics (and labels) towards their own room. On the posed demo
/// (`foundit demo --posed`, seeds 0 / 1 / 2) that held room recall at 0.835 / 0.779 / 0.828;
/// with this confidence it is 0.901 / 0.927 / 0.929.
pub fn posed_geometry(frame: &SourceFrame, ground: Vec<bool>) -> Result<FrameGeometry> {
    let (Some(depth), Some(pose), Some(k)) =
        (&frame.depth, &frame.world_from_camera, frame.intrinsics)
    else {
        return Err(PipelineError::Input(format!(
            "frame {}: posed RGB-D input needs depth, a pose and intrinsics",
            frame.index
        )));
    };
    let n = k.pixel_count();
    if depth.len() != n || ground.len() != n {
        return Err(PipelineError::Input(format!(
            "frame {}: depth/ground of {}/{} pixels, intrinsics say {n}",
            frame.index,
            depth.len(),
            ground.len()
        )));
    }
    let confidence = depth
        .iter()
        .map(|&d| {
            if d.is_finite() && d > 0.0 {
                1.0 / (1.0 + d / POSED_CONFIDENCE_RANGE_M)
            } else {
                0.0
            }
        })
        .collect();
    Ok(FrameGeometry {
        depth: depth.clone(),
        confidence,
        ground,
        intrinsics: k,
        submap_from_camera: pose.to_homogeneous(),
    })
}

/// Offset of the seeds given to the geometry model for loop pairs (submap indices stay below).
const LOOP_SEED_BASE: usize = 1 << 20;

/// Loop closure after submap `s`: candidates by retrieval, the geometry model on each pair,
/// verification and a robust factor ([`Mapper::loop_candidates`], [`Mapper::add_loop`]).
fn close_loops(
    mapper: &mut Mapper,
    source: &mut dyn FrameSource,
    models: &dyn Models,
    batch: &[SourceFrame],
    s: usize,
) -> Result<usize> {
    let t = Instant::now();
    let cands = mapper.loop_candidates(s);
    mapper.record_loop_ms(0.0, t.elapsed().as_secs_f64() * 1e3);
    let mut added = 0usize;
    for (k, c) in cands.iter().enumerate() {
        let Some(new) = batch.iter().find(|f| f.index == c.new.frame_index) else {
            continue;
        };
        let t = Instant::now();
        let Some(old) = source.frame(c.old.frame_index)? else {
            continue;
        };
        let pair = [new.clone(), old];
        let geometry = models.geometry(&pair, LOOP_SEED_BASE + s * 16 + k)?;
        let gfm_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        if mapper.add_loop(c, &geometry)?.is_some() {
            added += 1;
        }
        mapper.record_loop_ms(gfm_ms, t.elapsed().as_secs_f64() * 1e3);
    }
    mapper.apply_loops()?;
    Ok(added)
}

/// Frames as they arrive: one line per frame, `RGB [DEPTH] [tx ty tz qx qy qz qw]` (paths relative
/// to `base` unless absolute; depth a 16-bit PNG with `depth_scale` units per metre; the pose
/// `world_from_camera` as in a TUM trajectory), read from stdin or a file being written. A call
/// for a frame not seen yet blocks until its line arrives; the end of the input (EOF, or a line
/// `END`) ends the sequence. Lines of earlier frames are kept, so loop closure can re-read any
/// frame from its files.
pub struct LiveFrames {
    lines: std::sync::mpsc::Receiver<std::io::Result<Option<String>>>,
    base: std::path::PathBuf,
    intrinsics: memory::Intrinsics,
    depth_scale: f64,
    seen: Vec<String>,
    ended: bool,
}

impl LiveFrames {
    /// A live source over `lines`, read by a thread of its own (so that [`drive`] can tell
    /// whether the next frame has arrived without blocking). The thread ends at the end of the
    /// input or when the source is dropped and another line arrives.
    pub fn new(
        mut lines: Box<dyn std::io::BufRead + Send>,
        base: std::path::PathBuf,
        intrinsics: memory::Intrinsics,
        depth_scale: f64,
    ) -> Self {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            loop {
                let mut line = String::new();
                let msg = match lines.read_line(&mut line) {
                    Ok(0) => Ok(None),
                    Ok(_) if line.trim() == "END" => Ok(None),
                    Ok(_) => Ok(Some(line)),
                    Err(e) => Err(e),
                };
                let last = !matches!(msg, Ok(Some(_)));
                if tx.send(msg).is_err() || last {
                    return;
                }
            }
        });
        Self {
            lines: rx,
            base,
            intrinsics,
            depth_scale,
            seen: Vec::new(),
            ended: false,
        }
    }

    /// Takes one message of the reader thread.
    fn take(&mut self, msg: std::io::Result<Option<String>>) -> Result<()> {
        match msg.map_err(|source| PipelineError::Io {
            path: "live input".into(),
            source,
        })? {
            None => self.ended = true,
            Some(line) => {
                let t = line.trim();
                if !t.is_empty() && !t.starts_with('#') {
                    self.seen.push(t.to_string());
                }
            }
        }
        Ok(())
    }

    fn parse(&self, index: usize, line: &str) -> Result<SourceFrame> {
        let bad = |reason: String| {
            PipelineError::Input(format!("live input line {}: {reason}", index + 1))
        };
        let fields: Vec<&str> = line.split_whitespace().collect();
        let path = |s: &str| {
            let p = std::path::Path::new(s);
            if p.is_absolute() {
                p.to_path_buf()
            } else {
                self.base.join(p)
            }
        };
        let (rgb_path, depth_path, pose) = match fields.len() {
            1 => (path(fields[0]), None, None),
            2 => (path(fields[0]), Some(path(fields[1])), None),
            8 | 9 => {
                let (depth, nums) = if fields.len() == 9 {
                    (Some(path(fields[1])), &fields[2..])
                } else {
                    (None, &fields[1..])
                };
                let mut v = [0.0f64; 7];
                for (k, t) in nums.iter().enumerate() {
                    v[k] = t
                        .parse::<f64>()
                        .ok()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| bad(format!("'{t}' is not a finite number")))?;
                }
                (
                    path(fields[0]),
                    depth,
                    Some(crate::geometry::isometry_from_tq(&v)),
                )
            }
            n => {
                return Err(bad(format!(
                    "expected 'RGB [DEPTH] [tx ty tz qx qy qz qw]', got {n} fields"
                )));
            }
        };
        let rgb = crate::dataset::read_rgb(&rgb_path)?;
        let k = self.intrinsics;
        if (rgb.width, rgb.height) != (k.width, k.height) {
            return Err(bad(format!(
                "{} is {}x{}, the intrinsics say {}x{}",
                rgb_path.display(),
                rgb.width,
                rgb.height,
                k.width,
                k.height
            )));
        }
        let depth = match depth_path {
            Some(p) => {
                let (w, h, d) = crate::dataset::read_depth(&p, self.depth_scale)?;
                if (w, h) != (k.width, k.height) {
                    return Err(bad(format!("{} is {w}x{h}", p.display())));
                }
                Some(d)
            }
            None => None,
        };
        Ok(SourceFrame {
            index,
            rgb: memory::RgbImage::new(rgb.width, rgb.height, rgb.data)?,
            depth,
            world_from_camera: pose,
            intrinsics: Some(k),
            sim: None,
        })
    }
}

impl FrameSource for LiveFrames {
    fn len_hint(&self) -> Option<usize> {
        None
    }

    fn frame(&mut self, index: usize) -> Result<Option<SourceFrame>> {
        while self.seen.len() <= index && !self.ended {
            // a reader thread that is gone has sent its last message (the end or an error)
            let msg = self.lines.recv().unwrap_or(Ok(None));
            self.take(msg)?;
        }
        match self.seen.get(index) {
            Some(l) => Ok(Some(self.parse(index, &l.clone())?)),
            None => Ok(None),
        }
    }

    fn frame_ready(&mut self, index: usize) -> Result<bool> {
        while self.seen.len() <= index && !self.ended {
            match self.lines.try_recv() {
                Ok(msg) => self.take(msg)?,
                Err(std::sync::mpsc::TryRecvError::Empty) => return Ok(false),
                Err(std::sync::mpsc::TryRecvError::Disconnected) => self.ended = true,
            }
        }
        Ok(true)
    }
}

/// A file that another process appends to, read like `tail -f`: at its current end, reading
/// waits (polling every `poll`) for more, and reports the end only after `idle` without growth.
pub struct TailReader {
    file: std::fs::File,
    poll: std::time::Duration,
    idle: std::time::Duration,
}

impl TailReader {
    /// Opens `path` for tailing.
    pub fn open(
        path: &std::path::Path,
        poll: std::time::Duration,
        idle: std::time::Duration,
    ) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|source| PipelineError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Ok(Self { file, poll, idle })
    }
}

impl std::io::Read for TailReader {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let start = Instant::now();
        loop {
            let n = self.file.read(buf)?;
            if n > 0 || buf.is_empty() || start.elapsed() >= self.idle {
                return Ok(n);
            }
            std::thread::sleep(self.poll);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc;

    /// Bytes that arrive when the test sends them (reading blocks until then, like a pipe).
    struct Arriving {
        rx: mpsc::Receiver<std::io::Result<Vec<u8>>>,
    }

    impl std::io::Read for Arriving {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            match self.rx.recv() {
                Ok(Ok(b)) => {
                    buf[..b.len()].copy_from_slice(&b);
                    Ok(b.len())
                }
                Ok(Err(e)) => Err(e),
                Err(_) => Ok(0),
            }
        }
    }

    #[test]
    fn posed_confidence_falls_with_range_and_is_zero_without_depth() {
        let k = memory::Intrinsics {
            fx: 10.0,
            fy: 10.0,
            cx: 2.0,
            cy: 1.0,
            width: 4,
            height: 2,
            pixel_centre: Default::default(),
        };
        let depth = vec![0.5, 1.0, 4.0, 10.0, f32::NAN, 0.0, -2.0, f32::INFINITY];
        let pose = Isometry3::translation(1.0, 2.0, 3.0);
        let frame = SourceFrame {
            index: 7,
            rgb: memory::RgbImage::new(4, 2, vec![0; 24]).unwrap(),
            depth: Some(depth.clone()),
            world_from_camera: Some(pose),
            intrinsics: Some(k),
            sim: None,
        };
        let g = posed_geometry(&frame, vec![false; 8]).unwrap();
        // 1 / (1 + d / 10): strictly falling over the valid depths, one half at 10 m
        let c = &g.confidence;
        assert!(
            c[0] > c[1] && c[1] > c[2] && c[2] > c[3] && c[3] > 0.0,
            "{c:?}"
        );
        assert!(
            (c[3] - 0.5).abs() < 1e-6 && (c[1] - 1.0 / 1.1).abs() < 1e-6,
            "{c:?}"
        );
        assert_eq!(&c[4..], &[0.0; 4], "no depth, no confidence");
        assert_eq!(g.submap_from_camera, pose.to_homogeneous());
        assert_eq!(g.depth[..4], depth[..4]);
        // depth of the wrong size is refused
        let short = SourceFrame {
            depth: Some(vec![1.0; 7]),
            ..frame
        };
        assert!(posed_geometry(&short, vec![false; 8]).is_err());
    }

    fn live() -> (mpsc::Sender<std::io::Result<Vec<u8>>>, LiveFrames) {
        let (tx, rx) = mpsc::channel();
        let k = memory::Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 32.0,
            cy: 24.0,
            width: 64,
            height: 48,
            pixel_centre: Default::default(),
        };
        let reader = Box::new(std::io::BufReader::new(Arriving { rx }));
        (
            tx,
            LiveFrames::new(reader, "/nonexistent".into(), k, 5000.0),
        )
    }

    /// Polls `frame_ready` for up to 5 s (the reader thread needs a moment).
    fn becomes_ready(f: &mut LiveFrames, index: usize) -> bool {
        let t = Instant::now();
        while t.elapsed() < std::time::Duration::from_secs(5) {
            if f.frame_ready(index).unwrap() {
                return true;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        false
    }

    #[test]
    fn a_live_frame_is_ready_once_its_line_arrives_and_the_end_is_ready_at_end() {
        let (tx, mut f) = live();
        assert!(!f.frame_ready(0).unwrap(), "nothing sent yet");
        tx.send(Ok(b"a.png\n# a comment\n\nb.png\n".to_vec()))
            .unwrap();
        assert!(becomes_ready(&mut f, 1));
        assert_eq!(
            f.seen,
            ["a.png", "b.png"],
            "comments and blank lines are skipped"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
        assert!(!f.frame_ready(2).unwrap(), "the third line has not arrived");
        tx.send(Ok(b"END\nc.png\n".to_vec())).unwrap();
        assert!(becomes_ready(&mut f, 2));
        assert!(f.ended);
        assert!(f.frame(2).unwrap().is_none(), "END ends the sequence");
        assert_eq!(f.seen.len(), 2, "nothing after END is read");
        // a listed frame whose file is missing is an error naming it, not a panic
        let e = f.frame(0).unwrap_err().to_string();
        assert!(e.contains("a.png"), "{e}");
    }

    #[test]
    fn a_live_read_error_is_an_io_error_and_then_the_end() {
        let (tx, mut f) = live();
        tx.send(Err(std::io::Error::other("pipe broke"))).unwrap();
        let t = Instant::now();
        let e = loop {
            match f.frame_ready(0) {
                Err(e) => break e,
                Ok(false) if t.elapsed().as_secs() < 5 => {
                    std::thread::sleep(std::time::Duration::from_millis(5));
                }
                Ok(r) => panic!("no error seen (ready = {r})"),
            }
        };
        assert!(matches!(e, PipelineError::Io { .. }), "{e}");
        assert!(e.to_string().contains("live input"), "{e}");
        assert!(
            f.frame(0).unwrap().is_none(),
            "the reader thread is gone: the input ended"
        );
    }
}
