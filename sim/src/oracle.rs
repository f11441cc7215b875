//! Oracles: stand-ins for the foundation models, built from the renderer's ground truth.
//!
//! None of these is a model. They give the downstream crates (memory, regions, places, sl4-graph)
//! inputs with the same shape and the same failure modes as the real models, with known ground truth:
//! - [`GfmOracle`] stands in for a geometric foundation model (VGGT, Depth Anything 3): per-submap
//!   depth with noise and edge-aware confidence, camera poses in a submap frame with drift, and a
//!   projective (SL(4)) distortion of the whole submap;
//! - [`EncoderOracle`] stands in for a CLIP-like image/text encoder;
//! - [`SegmenterOracle`] stands in for a text-prompted instance segmenter (SAM3-like), including the
//!   "not present" answer;
//! - [`LabelEmbedder`] turns text into unit vectors; [`HashingEmbedder`] is a deterministic one for
//!   tests (a real sentence encoder plugs in behind the same trait).

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Matrix4, Point3, Translation3, UnitQuaternion, Vector3, Vector4};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::SimError;
use crate::camera::Intrinsics;
use crate::ids::InstanceId;
use crate::render::Frame;
use crate::world::World;

// -------------------------------------------------------------------------------------------------
// Label embeddings
// -------------------------------------------------------------------------------------------------

/// Text label -> unit `f32` vector of a fixed dimension.
pub trait LabelEmbedder: Send + Sync {
    /// Output dimension.
    fn dim(&self) -> usize;
    /// L2-normalized embedding of `text`.
    fn embed(&self, text: &str) -> Vec<f32>;
}

/// Deterministic feature-hashing embedder (for tests; no model).
///
/// Text is lower-cased and split into words on non-alphanumeric characters; a few stop words
/// ("a", "the", "of", "photo", ...) are dropped. Each word contributes a whole-word feature (weight
/// 0.5) and its `n` character trigrams of `#word#` (weight `1/sqrt(n)` each, unit norm together).
/// Features are hashed (64-bit FNV-1a + splitmix64 finalizer) to an index and a sign, summed, and
/// L2-normalized. So a label matches itself
/// exactly (cosine 1), texts sharing words or trigrams are similar ("keyboard" vs "keyboards"), and
/// unrelated labels ("kitchen" vs "bedroom") are nearly orthogonal.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HashingEmbedder {
    dim: usize,
}

impl HashingEmbedder {
    /// Default dimension.
    pub const DEFAULT_DIM: usize = 256;

    /// An embedder of dimension `dim` (at least 8).
    pub fn new(dim: usize) -> Result<Self, SimError> {
        if dim < 8 {
            return Err(SimError::BadParameter {
                name: "dim",
                value: dim as f64,
                reason: "embedding dimension must be at least 8",
            });
        }
        Ok(HashingEmbedder { dim })
    }
}

impl Default for HashingEmbedder {
    fn default() -> Self {
        HashingEmbedder {
            dim: Self::DEFAULT_DIM,
        }
    }
}

/// Weight of a whole-word feature; a word's trigrams together have unit norm.
const WORD_WEIGHT: f32 = 0.5;

const STOP_WORDS: &[&str] = &[
    "a", "an", "the", "of", "in", "on", "at", "to", "with", "and", "or", "is", "are", "this",
    "that", "photo", "picture", "image", "some", "please",
];

/// 64-bit FNV-1a followed by the splitmix64 finalizer (so low bits and the sign bit are well mixed).
fn feature_hash(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h ^= h >> 30;
    h = h.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h ^= h >> 27;
    h = h.wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

impl LabelEmbedder for HashingEmbedder {
    fn dim(&self) -> usize {
        self.dim
    }

    fn embed(&self, text: &str) -> Vec<f32> {
        let mut v = vec![0f32; self.dim];
        let mut add = |feature: &str, w: f32| {
            let h = feature_hash(feature.as_bytes());
            let idx = (h % self.dim as u64) as usize;
            let sign = if h >> 63 == 1 { -1.0 } else { 1.0 };
            v[idx] += sign * w;
        };
        let lower = text.to_lowercase();
        let words: Vec<&str> = lower
            .split(|c: char| !c.is_alphanumeric())
            .filter(|w| !w.is_empty() && !STOP_WORDS.contains(w))
            .collect();
        for w in &words {
            add(&format!("w:{w}"), WORD_WEIGHT);
            let padded: Vec<char> = format!("#{w}#").chars().collect();
            let n = padded.len().saturating_sub(2).max(1);
            let wt = 1.0 / (n as f32).sqrt();
            for tri in padded.windows(3) {
                let s: String = tri.iter().collect();
                add(&format!("t:{s}"), wt);
            }
        }
        if words.is_empty() {
            add("<empty>", 1.0);
        }
        normalize(&mut v);
        v
    }
}

/// Normalizes `v` to unit length in place (left unchanged when its norm is 0).
pub fn normalize(v: &mut [f32]) {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 0.0 {
        for x in v.iter_mut() {
            *x /= n;
        }
    }
}

/// Dot product (the cosine for unit vectors).
pub fn cosine(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// For every instance, itself and its ancestors (`part_of` chain), innermost first.
fn ancestry(world: &World) -> Vec<Vec<InstanceId>> {
    world
        .objects()
        .iter()
        .map(|o| {
            let mut v = vec![o.id];
            let mut p = o.part_of;
            while let Some(id) = p {
                v.push(id);
                p = world.object(id).and_then(|o| o.part_of);
            }
            v
        })
        .collect()
}

fn frame_seed(seed: u64, index: u64) -> u64 {
    seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17)
}

// -------------------------------------------------------------------------------------------------
// Encoder oracle
// -------------------------------------------------------------------------------------------------

/// Parameters of [`EncoderOracle`].
#[derive(Clone, Debug, PartialEq)]
pub struct EncoderOracleParams {
    /// Norm of the Gaussian noise vector added before normalization (the clean mix has norm <= 1).
    pub noise: f32,
    /// Weight of the room label per structure pixel (walls, floor, ceiling, sky) relative to one
    /// object pixel.
    pub room_weight: f32,
    /// Seed of the noise (combined with the frame index, so a frame always gets the same noise).
    pub seed: u64,
    /// Which room names the structure pixels carry (default [`RoomLabel::Visible`]).
    pub room_label: RoomLabel,
}

impl Default for EncoderOracleParams {
    fn default() -> Self {
        EncoderOracleParams {
            noise: 0.05,
            room_weight: 1.0,
            seed: 0,
            room_label: RoomLabel::default(),
        }
    }
}

/// The room name that [`EncoderOracle`] mixes in for structure pixels.
///
/// The default is [`RoomLabel::Visible`]: an image encoder only sees pixels, so a view from the
/// kitchen into the living room is a living-room view (the paper's argument for attaching views
/// to the places they observe rather than to the room the camera is in). [`RoomLabel::Camera`]
/// was the oracle's only behaviour before; it ties every view to the camera's room.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RoomLabel {
    /// The room the camera stands in (a view from the kitchen into the living room reads
    /// "kitchen").
    Camera,
    /// The rooms whose floor the frame shows, in proportion to their visible floor pixels (the
    /// camera's room when no floor is visible): the view from the kitchen into the living room
    /// reads mostly "living room", as an image encoder that only sees the pixels would.
    #[default]
    Visible,
}

/// Stand-in for a CLIP-like image/text encoder (not a model).
///
/// Image embedding of a frame: `normalize(sum_c a_c e(label_c) + w a_room e(room) + n)`, where `a_c`
/// is the number of pixels showing class `c` (a part's pixels count for its own class and for every
/// class it is part of: a washer pixel counts for "washer" and "heart"), `a_room` the number of
/// structure pixels (no object) labelled with a room ([`RoomLabel`]: the camera's, or the rooms whose
/// floor is visible weighted by their share of the visible floor), `w = room_weight`, and `n`
/// Gaussian noise of norm about `noise`. Text embedding = `e(text)`.
pub struct EncoderOracle<E: LabelEmbedder> {
    embedder: E,
    params: EncoderOracleParams,
}

impl<E: LabelEmbedder> EncoderOracle<E> {
    /// New oracle.
    pub fn new(embedder: E, params: EncoderOracleParams) -> Self {
        EncoderOracle { embedder, params }
    }

    /// The label embedder.
    pub fn embedder(&self) -> &E {
        &self.embedder
    }

    /// Text embedding (unit).
    pub fn text_embedding(&self, text: &str) -> Vec<f32> {
        self.embedder.embed(text)
    }

    /// Image embedding (unit) of `frame` seen from `world_from_camera`; `frame_index` seeds the noise.
    pub fn image_embedding(
        &self,
        world: &World,
        frame: &Frame,
        world_from_camera: &Isometry3<f64>,
        frame_index: u64,
    ) -> Vec<f32> {
        let anc = ancestry(world);
        let mut per_class: BTreeMap<u16, f64> = BTreeMap::new();
        let mut structure = 0f64;
        let mut per_inst: BTreeMap<u32, f64> = BTreeMap::new();
        for &i in &frame.instance {
            if i == 0 {
                structure += 1.0;
            } else {
                *per_inst.entry(i).or_insert(0.0) += 1.0;
            }
        }
        for (&i, &n) in &per_inst {
            if let Some(chain) = anc.get(i as usize - 1) {
                for id in chain {
                    if let Some(o) = world.object(*id) {
                        *per_class.entry(o.class.0).or_insert(0.0) += n;
                    }
                }
            }
        }
        let d = self.embedder.dim();
        let mut v = vec![0f32; d];
        let total: f64 =
            per_class.values().sum::<f64>() + structure * self.params.room_weight as f64;
        let total = total.max(1.0);
        for (&c, &n) in &per_class {
            if let Some(label) = world.class_name(crate::ids::ClassId(c)) {
                let e = self.embedder.embed(label);
                let w = (n / total) as f32;
                for (a, b) in v.iter_mut().zip(&e) {
                    *a += w * b;
                }
            }
        }
        // Room names of the structure pixels, with their shares.
        let mut shares: Vec<(crate::ids::RoomId, f64)> = Vec::new();
        if self.params.room_label == RoomLabel::Visible {
            let mut floor: BTreeMap<u16, f64> = BTreeMap::new();
            for (&r, &i) in frame.room.iter().zip(&frame.instance) {
                if r != 0 && i == 0 {
                    *floor.entry(r).or_insert(0.0) += 1.0;
                }
            }
            let n: f64 = floor.values().sum();
            shares.extend(
                floor
                    .into_iter()
                    .map(|(r, c)| (crate::ids::RoomId(r), c / n)),
            );
        }
        if shares.is_empty() {
            let t = world_from_camera.translation.vector;
            shares.extend(world.room_at(t.x, t.y).map(|r| (r, 1.0)));
        }
        for (r, share) in shares {
            if let Some(room) = world.room(r) {
                let e = self.embedder.embed(&room.name);
                let w = (structure * self.params.room_weight as f64 * share / total) as f32;
                for (a, b) in v.iter_mut().zip(&e) {
                    *a += w * b;
                }
            }
        }
        if self.params.noise > 0.0 {
            let mut rng = ChaCha8Rng::seed_from_u64(frame_seed(self.params.seed, frame_index));
            let s = self.params.noise / (d as f32).sqrt();
            for a in v.iter_mut() {
                let z: f32 = rng.sample(StandardNormal);
                *a += s * z;
            }
        }
        normalize(&mut v);
        v
    }
}

// -------------------------------------------------------------------------------------------------
// Segmenter oracle
// -------------------------------------------------------------------------------------------------

/// Parameters of [`SegmenterOracle`].
#[derive(Clone, Debug, PartialEq)]
pub struct SegmenterParams {
    /// Minimum cosine between the prompt's and a class label's embeddings for the class to match.
    pub threshold: f32,
    /// Minimum visible pixels for an instance to be reported.
    pub min_pixels: usize,
}

impl Default for SegmenterParams {
    fn default() -> Self {
        SegmenterParams {
            threshold: 0.75,
            min_pixels: 20,
        }
    }
}

/// One instance mask returned by [`SegmenterOracle::segment`].
#[derive(Clone, Debug, PartialEq)]
pub struct Segment {
    /// Ground-truth instance (for evaluation; a real segmenter has no ids).
    pub instance: InstanceId,
    /// Its class label.
    pub label: String,
    /// Score in (0, 1]: `cos * (0.75 + 0.25 min(1, pixels / 400))`.
    pub score: f32,
    /// Row-major mask (`v * width + u`): the instance's pixels and those of all its parts.
    pub mask: Vec<bool>,
    /// Number of mask pixels.
    pub pixels: usize,
}

/// Stand-in for a text-prompted instance segmenter (not a model).
///
/// For prompt `p`, every class whose label embedding has cosine >= `threshold` with `e(p)` matches;
/// each visible instance of a matching class with at least `min_pixels` pixels (its own and its
/// parts') gives a mask. Nothing matching in view gives an empty answer ("not present"). Results are
/// sorted by score, best first.
pub struct SegmenterOracle<E: LabelEmbedder> {
    embedder: E,
    params: SegmenterParams,
}

impl<E: LabelEmbedder> SegmenterOracle<E> {
    /// New oracle.
    pub fn new(embedder: E, params: SegmenterParams) -> Self {
        SegmenterOracle { embedder, params }
    }

    /// Instance masks for `prompt` in `frame`.
    pub fn segment(&self, world: &World, frame: &Frame, prompt: &str) -> Vec<Segment> {
        self.segment_instances(world, &frame.instance, prompt)
    }

    /// [`Self::segment`] given only the frame's instance ids (row-major, as [`Frame::instance`]):
    /// the oracle reads nothing else, so a caller that kept a keyframe's ids need not render it
    /// again. Masks have `instance.len()` pixels.
    pub fn segment_instances(&self, world: &World, instance: &[u32], prompt: &str) -> Vec<Segment> {
        let q = self.embedder.embed(prompt);
        let sims: Vec<f32> = world
            .classes()
            .iter()
            .map(|c| cosine(&q, &self.embedder.embed(c)))
            .collect();
        let matching = |class: crate::ids::ClassId| -> Option<f32> {
            sims.get(class.index())
                .copied()
                .filter(|&s| s >= self.params.threshold)
        };
        if !world.objects().iter().any(|o| matching(o.class).is_some()) {
            return Vec::new();
        }
        let anc = ancestry(world);
        // Pixels per matching instance (a pixel of a part belongs to every matching ancestor).
        let mut masks: BTreeMap<u32, Vec<bool>> = BTreeMap::new();
        for (k, &i) in instance.iter().enumerate() {
            if i == 0 {
                continue;
            }
            let Some(chain) = anc.get(i as usize - 1) else {
                continue;
            };
            for id in chain {
                let Some(o) = world.object(*id) else { continue };
                if matching(o.class).is_some() {
                    masks
                        .entry(id.0)
                        .or_insert_with(|| vec![false; instance.len()])[k] = true;
                }
            }
        }
        let mut out: Vec<Segment> = masks
            .into_iter()
            .filter_map(|(id, mask)| {
                let pixels = mask.iter().filter(|&&m| m).count();
                let o = world.object(InstanceId(id))?;
                let sim = matching(o.class)?;
                (pixels >= self.params.min_pixels).then(|| Segment {
                    instance: o.id,
                    label: o.label.clone(),
                    score: sim.clamp(0.0, 1.0) * (0.75 + 0.25 * (pixels as f32 / 400.0).min(1.0)),
                    mask,
                    pixels,
                })
            })
            .collect();
        out.sort_by(|a, b| {
            b.score
                .total_cmp(&a.score)
                .then(a.instance.cmp(&b.instance))
        });
        out
    }
}

// -------------------------------------------------------------------------------------------------
// GFM oracle
// -------------------------------------------------------------------------------------------------

/// Parameters of [`GfmOracle`].
#[derive(Clone, Debug, PartialEq)]
pub struct GfmParams {
    /// Relative depth noise: `depth = s d (1 + sigma z)`, `z ~ N(0, 1)`.
    pub depth_noise: f64,
    /// Relative depth jump (to a 4-neighbour) at which confidence falls to `exp(-1)` of its value.
    pub edge_jump: f64,
    /// Per-frame standard deviation of the translation drift random walk (m, before scaling).
    pub drift_translation: f64,
    /// Per-frame standard deviation of the rotation drift random walk (rad).
    pub drift_rotation: f64,
    /// Standard deviation of the affine entries of the sl(4) generator of the distortion.
    pub distortion_affine: f64,
    /// Standard deviation of the projective (bottom-row) entries of the generator.
    pub distortion_projective: f64,
    /// Range of the per-submap scale `s` (the GFM's arbitrary unit), `s ~ U(lo, hi)`.
    pub scale_range: (f64, f64),
    /// Seed (combined with the submap index).
    pub seed: u64,
}

impl Default for GfmParams {
    fn default() -> Self {
        GfmParams {
            depth_noise: 0.01,
            edge_jump: 0.05,
            drift_translation: 0.003,
            drift_rotation: 0.001,
            distortion_affine: 0.01,
            distortion_projective: 0.002,
            scale_range: (0.7, 1.4),
            seed: 0,
        }
    }
}

impl GfmParams {
    /// Checks that every value is finite and non-negative and the scale range is positive.
    pub fn validate(&self) -> Result<(), SimError> {
        for (name, v) in [
            ("depth_noise", self.depth_noise),
            ("edge_jump", self.edge_jump),
            ("drift_translation", self.drift_translation),
            ("drift_rotation", self.drift_rotation),
            ("distortion_affine", self.distortion_affine),
            ("distortion_projective", self.distortion_projective),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(SimError::BadParameter {
                    name,
                    value: v,
                    reason: "must be finite and >= 0",
                });
            }
        }
        if self.edge_jump <= 0.0 {
            return Err(SimError::BadParameter {
                name: "edge_jump",
                value: self.edge_jump,
                reason: "must be > 0",
            });
        }
        let (lo, hi) = self.scale_range;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi >= lo) {
            return Err(SimError::BadParameter {
                name: "scale_range",
                value: lo,
                reason: "needs 0 < lo <= hi",
            });
        }
        Ok(())
    }
}

/// Depth (in submap units) the oracle reports where the renderer saw nothing (confidence 0 there).
pub const GFM_FAR_DEPTH: f64 = 100.0;

/// Output of [`GfmOracle::submap`] for one batch of frames.
///
/// Model of the oracle: with the first camera `C0` of the batch as submap frame, a submap scale `s`
/// and a distortion `H` in SL(4):
/// - `depth[i]` = `s * d_true (1 + depth_noise z)`, z-depth in submap units;
/// - `submap_from_camera[i]` = `drift_i * (R_i, s t_i)` with `(R_i, t_i) = C0_from_Ci` (true) and
///   `drift_i` a random walk starting at the identity;
/// - the GFM's point map: `X = dehom(H [submap_from_camera_i * K^-1 (u, v, 1) depth; 1])`
///   ([`GfmSubmap::point`]);
/// - ground truth: `world_from_submap` = `normalize(T_world_C0 diag(1/s, 1/s, 1/s, 1) H^-1)` maps a
///   point map entry back to the world (exactly so without noise and drift).
#[derive(Clone, Debug)]
pub struct GfmSubmap {
    /// Intrinsics of the frames.
    pub intrinsics: Intrinsics,
    /// Per frame z-depth in submap units, row-major.
    pub depth: Vec<Vec<f32>>,
    /// Per frame confidence in [0, 1], low at depth edges, 0 where nothing was hit.
    pub confidence: Vec<Vec<f32>>,
    /// Per frame camera pose in the submap frame (scaled by `scale`, with drift).
    pub submap_from_camera: Vec<Isometry3<f64>>,
    /// The distortion `H` (det 1).
    pub distortion: Matrix4<f64>,
    /// The submap scale `s`.
    pub scale: f64,
    /// Ground truth pose of the first camera.
    pub world_from_first_camera: Isometry3<f64>,
    /// Ground truth `world_from_submap` (det 1, see the type docs).
    pub world_from_submap: Matrix4<f64>,
}

impl GfmSubmap {
    /// The GFM's (distorted) point of pixel `(u, v)` of frame `i` in the submap frame.
    pub fn point(&self, i: usize, u: u32, v: u32) -> Option<Point3<f64>> {
        let k = &self.intrinsics;
        if u >= k.width || v >= k.height {
            return None;
        }
        let d = *self.depth.get(i)?.get((v * k.width + u) as usize)? as f64;
        let pc = k.backproject(u as f64, v as f64, d);
        let ps = self.submap_from_camera.get(i)? * pc;
        let h = self.distortion * Vector4::new(ps.x, ps.y, ps.z, 1.0);
        (h.w.abs() > 1e-12).then(|| Point3::new(h.x / h.w, h.y / h.w, h.z / h.w))
    }
}

/// Stand-in for a geometric foundation model (not a model); see [`GfmSubmap`] for what it returns.
pub struct GfmOracle {
    params: GfmParams,
}

/// Scales a 4x4 matrix by `|det|^(-1/4)` so its determinant becomes +-1.
pub fn normalize_det(m: &Matrix4<f64>) -> Matrix4<f64> {
    let d = m.determinant();
    if d.abs() < 1e-300 {
        return *m;
    }
    m / d.abs().powf(0.25)
}

impl GfmOracle {
    /// New oracle (checks the parameters).
    pub fn new(params: GfmParams) -> Result<Self, SimError> {
        params.validate()?;
        Ok(GfmOracle { params })
    }

    /// A random SL(4) element near the identity: `expm(A)` with `A` traceless (so `det = 1`),
    /// affine entries `~ N(0, distortion_affine)`, bottom-row entries `~ N(0, distortion_projective)`,
    /// renormalized by `det^(1/4)` against rounding.
    pub fn random_distortion(&self, rng: &mut ChaCha8Rng) -> Matrix4<f64> {
        let mut a = Matrix4::zeros();
        for i in 0..4 {
            for j in 0..4 {
                let s = if i == 3 && j < 3 {
                    self.params.distortion_projective
                } else {
                    self.params.distortion_affine
                };
                let z: f64 = rng.sample(StandardNormal);
                a[(i, j)] = s * z;
            }
        }
        let tr = a.trace() / 4.0;
        for i in 0..4 {
            a[(i, i)] -= tr;
        }
        normalize_det(&a.exp())
    }

    /// Runs the oracle on one submap: `frames[i]` rendered from `world_from_camera[i]` with
    /// `intrinsics`; `submap_index` seeds the randomness.
    pub fn submap(
        &self,
        frames: &[Frame],
        world_from_camera: &[Isometry3<f64>],
        intrinsics: &Intrinsics,
        submap_index: u64,
    ) -> Result<GfmSubmap, SimError> {
        if frames.is_empty() || frames.len() != world_from_camera.len() {
            return Err(SimError::SizeMismatch(format!(
                "{} frames and {} poses (need the same non-zero number)",
                frames.len(),
                world_from_camera.len()
            )));
        }
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        if let Some(f) = frames
            .iter()
            .find(|f| f.width as usize != w || f.height as usize != h)
        {
            return Err(SimError::SizeMismatch(format!(
                "frame {}x{} vs intrinsics {w}x{h}",
                f.width, f.height
            )));
        }
        let p = &self.params;
        let mut rng = ChaCha8Rng::seed_from_u64(frame_seed(p.seed, submap_index));
        let scale = if p.scale_range.1 > p.scale_range.0 {
            rng.random_range(p.scale_range.0..p.scale_range.1)
        } else {
            p.scale_range.0
        };
        let hmat = self.random_distortion(&mut rng);
        let w0 = world_from_camera[0];
        let mut drift = Isometry3::identity();
        let mut depth = Vec::with_capacity(frames.len());
        let mut confidence = Vec::with_capacity(frames.len());
        let mut poses = Vec::with_capacity(frames.len());
        for (i, (f, wc)) in frames.iter().zip(world_from_camera).enumerate() {
            if i > 0 {
                let mut g = || -> f64 { rng.sample(StandardNormal) };
                let dt = Vector3::new(g(), g(), g()) * p.drift_translation * scale;
                let dr = Vector3::new(g(), g(), g()) * p.drift_rotation;
                drift = Isometry3::from_parts(
                    Translation3::from(dt),
                    UnitQuaternion::from_scaled_axis(dr),
                ) * drift;
            }
            let rel = w0.inverse() * wc;
            let scaled = Isometry3::from_parts(
                Translation3::from(rel.translation.vector * scale),
                rel.rotation,
            );
            poses.push(drift * scaled);
            let (dep, conf) = noisy_depth_and_confidence(f, scale, p, &mut rng);
            depth.push(dep);
            confidence.push(conf);
        }
        let s_inv =
            Matrix4::from_diagonal(&Vector4::new(1.0 / scale, 1.0 / scale, 1.0 / scale, 1.0));
        let h_inv = hmat.try_inverse().ok_or_else(|| {
            SimError::SizeMismatch(
                "distortion not invertible (distortion parameters too large)".into(),
            )
        })?;
        let world_from_submap = normalize_det(&(w0.to_homogeneous() * s_inv * h_inv));
        Ok(GfmSubmap {
            intrinsics: *intrinsics,
            depth,
            confidence,
            submap_from_camera: poses,
            distortion: hmat,
            scale,
            world_from_first_camera: w0,
            world_from_submap,
        })
    }
}

/// The GFM oracle's per-frame depth and confidence (what [`GfmOracle::submap`] returns for each
/// frame): `depth = scale d (1 + depth_noise z)`, `z ~ N(0, 1)` drawn from `rng` pixel by pixel in
/// row-major order over the finite pixels, and confidence `exp(-(jump / edge_jump)^2) / (1 + d / 10)`
/// with `jump` the largest relative depth step to a 4-neighbour (an infinite neighbour is a full
/// step); pixels without a hit get depth `GFM_FAR_DEPTH * scale` and confidence 0.
pub fn noisy_depth_and_confidence<R: rand::Rng + ?Sized>(
    f: &Frame,
    scale: f64,
    p: &GfmParams,
    rng: &mut R,
) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (f.width as usize, f.height as usize);
    let mut dep = vec![0f32; w * h];
    let mut conf = vec![0f32; w * h];
    for v in 0..h {
        for u in 0..w {
            let k = v * w + u;
            let d = f.depth[k] as f64;
            if !d.is_finite() {
                dep[k] = (GFM_FAR_DEPTH * scale) as f32;
                conf[k] = 0.0;
                continue;
            }
            let z: f64 = rng.sample(StandardNormal);
            dep[k] = (scale * d * (1.0 + p.depth_noise * z)) as f32;
            // Largest relative jump to a 4-neighbour (infinite neighbour = full jump).
            let mut jump = 0f64;
            let nb = [
                (u > 0).then(|| k - 1),
                (u + 1 < w).then(|| k + 1),
                (v > 0).then(|| k - w),
                (v + 1 < h).then(|| k + w),
            ];
            for n in nb.into_iter().flatten() {
                let dn = f.depth[n] as f64;
                let j = if dn.is_finite() {
                    (dn - d).abs() / d.max(1e-6)
                } else {
                    1.0
                };
                jump = jump.max(j);
            }
            let base = 1.0 / (1.0 + d / 10.0);
            conf[k] = (base * (-(jump / p.edge_jump).powi(2)).exp()) as f32;
        }
    }
    (dep, conf)
}
