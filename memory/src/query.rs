//! Object queries over the visual memory, and the cached memory (paper Sec. III-B).

use std::collections::HashMap;
use std::sync::Arc;

use nalgebra::{Matrix3, Matrix4, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::cloud::{CloudParams, backproject_mask, transform_point};
use crate::error::{MemoryError, Result};
use crate::image::FloatImage;
use crate::models::{ImageEncoder, Segmenter, TextEncoder};
use crate::obb::{BoxFit, OrientedBox};
use crate::store::{KeyframeId, KeyframeStore, NewKeyframe, NodeId, normalize_embedding};
use crate::text::normalize_query;

/// Parameters of the query loop. Defaults and where they come from are on each field.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct QueryConfig {
    /// Masks scoring below this are dropped (SAM3's 0.5 threshold, DESIGN.md "Objects layer").
    pub mask_score_threshold: f32,
    /// Candidates are walked while `score >= best - (1 - ratio) |best|` (our choice: 0.9, the same
    /// fraction Clio uses for precision; the paper states no value).
    pub min_score_ratio: f32,
    /// Once the walk has found the query, it goes on down to `s - (1 - ratio) |s|` of `s`, the
    /// similarity of the first view with a detection, where that lies below the
    /// [`Self::min_score_ratio`] cutoff of the best keyframe; 0 = off (the best keyframe's cutoff
    /// alone, the default). With a whole-image encoder the best-ranked keyframes need not show
    /// the object at all: on `foundit demo` (seed 0) the best views for "monitor" (0.578) show
    /// none, the walk found two monitors at 0.483 and stopped at 0.405, just above the second
    /// desk's two (0.404).
    /// An absent concept finds nothing, so this never extends its walk.
    pub found_score_ratio: f32,
    /// Patience of the walk: stop after this many consecutive segmenter calls without a usable
    /// mask. Views that are near-duplicates of an empty one are skipped without a call (see
    /// [`Self::empty_view_radius_m`]), so these are spatially distinct views. The paper stops
    /// when the segmenter finds nothing; with a whole-image encoder, the best-ranked keyframes
    /// of a small object often do not show it (they show what co-occurs with it: on the sim's
    /// apartment the first keyframe showing a washer of the heart ranks 78th, a monitor 69th,
    /// a kettle 25th), so one or two empty calls are no evidence of absence. Measured there: 10
    /// reaches the lamps, the kettle and two monitors but not the washers (37 calls with 20);
    /// our choice: 20 (an absent concept costs 20 calls, about 1 s of SAM3 on a desktop GPU).
    pub max_consecutive_empty: usize,
    /// Hard cap on segmenter calls per query (our choice: 64; on the sim's apartment only the
    /// five keyboards, spread over three rooms, needed more than 40).
    pub max_segmenter_calls: usize,
    /// Back-projection and outlier parameters.
    pub cloud: CloudParams,
    /// Box fitting method.
    pub box_fit: BoxFit,
    /// Every box extent is at least this (metres). Points sample the surfaces a camera saw: a
    /// flat part seen from the front (a washer, a mirror, a picture) gives a box of zero depth,
    /// which contains neither the object's centre (behind the surface) nor any volume, so its
    /// strict match and IoU are 0 however well it was segmented. A thin extent grows away from
    /// the cameras (the seen surface is the object's front; see `fit_box`). Our choice: 0.01, the
    /// thinnest parts of the sim (the heart's washers, the stove's top); with ground-truth depth
    /// on the sim's apartment 0.02 about the centre gave the washers IoU 0.32, 0.01 behind the
    /// surface 0.59.
    pub min_extent_m: f64,
    /// Relative standard deviation `sigma` of the depth, independent from pixel to pixel (the
    /// sim's GFM oracle: `depth = d (1 + sigma z)`, `z ~ N(0, 1)`, `sigma` = 0.01). Such noise
    /// moves a point along its camera ray by `sigma |p - c|` (`c` the camera centre), so it
    /// spreads the points of a surface seen from the front over `+- 3 sigma |p - c|` along the
    /// view: the sim's 1 cm washers got boxes 11 to 14 cm deep. With `sigma > 0` each box
    /// interval is shrunk by the share of its variance that the noise explains: along box axis
    /// `a` with the points' projections `l_i = a . p_i` (mean `m`, variance `V`) and the noise
    /// variance `N = sigma^2 mean_i (a . (p_i - c_i))^2`, the interval `[lo, hi]` becomes
    /// `[m + r (lo - m), m + r (hi - m)]`, `r = sqrt(max(0, 1 - N / V))` (an axis much longer than
    /// the noise keeps `r ~ 1`); [`Self::min_extent_m`] applies after. Depth whose error is
    /// smooth across the image (a learned model's usual error) does not spread a surface: leave
    /// it 0 there (0 disables the correction).
    ///
    /// Default 0. Measured on the sim's apartment with 0.01 (the GFM oracle's noise): with
    /// ground-truth poses (example `gt_world --noisy`, seed 0) IoU 0.308 -> 0.375, strict recall
    /// 0.881 -> 0.865, the washers' IoU 0.08 -> 0.29; in `foundit demo`, seeds 0 / 1 / 2, IoU
    /// 0.261 -> 0.313, 0.252 -> 0.255, 0.276 -> 0.295 and strict recall 0.825 -> 0.802, 0.513 ->
    /// 0.504, 0.730 -> 0.696. The thin parts gain (washers' IoU 0.05 -> 0.21 on seed 0, towel,
    /// mirror, heart); small objects seen from one side lose (the kettle, a monitor, mugs, a
    /// bottle): the noise had grown their one-sided boxes towards their hidden depth, and the
    /// shrunk ones no longer contain the centre.
    pub depth_noise: f64,
    /// World up (z-up, DESIGN.md "Conventions"), a candidate vertical for [`BoxFit::MinVolume`].
    pub up: Vector3<f64>,
    /// Without mask evidence (see [`Self::fuse_min_votes`]), a detection and an instance are the
    /// same object when `|A n B| / min(|A|, |B|)` of their boxes is at least this (our choice:
    /// 0.25).
    pub fuse_overlap: f64,
    /// Mask evidence for fusion: the instance's points are projected into the new detection's
    /// keyframe; a point landing in the detection's mask at or behind the observed depth votes
    /// "same object", one landing outside the mask where the observed surface is not in front of
    /// it votes "another object". With at least this many votes the votes decide (our choice: 8;
    /// box overlap alone merges neighbouring small parts, e.g. the 5 cm washers of the sim's heart
    /// 5.3 cm apart, and keeps the faces of a wardrobe seen from two sides apart).
    pub fuse_min_votes: usize,
    /// Fraction of "same object" votes needed to fuse (our choice: 0.5).
    pub fuse_mask_agreement: f64,
    /// Frustum check: a box sample at camera depth `z` counts as seen when the keyframe's depth at
    /// its pixel is at least `z - margin`, `margin = half the largest extent + this` (metres).
    pub occlusion_tolerance: f64,
    /// Fused instances keep at most this many points (regular subsampling).
    pub max_instance_points: usize,
    /// A candidate whose camera centre lies within this distance (metres) of one where the
    /// segmenter found nothing, looking within [`Self::empty_view_angle_deg`] of its direction,
    /// is skipped as a near-duplicate view: consecutive keyframes rank alike, and without this
    /// the walk spends its segmenter calls on one viewpoint. Our choice: 1.0 m (with 30 degrees);
    /// on the sim's apartment with ground-truth poses and depth (example `gt_world`, seed 0),
    /// 0.5 m / 20 degrees gave strict recall 0.762 in 724 calls, 1.0 m / 30 degrees 0.778 in 663
    /// (the mugs and the second desk found), 1.5 m / 45 degrees 0.770 in 555; 0 disables.
    pub empty_view_radius_m: f64,
    /// See [`Self::empty_view_radius_m`] (our choice: 30 degrees).
    pub empty_view_angle_deg: f64,
    /// A candidate whose frustum sees a mapped instance is skipped (the paper's rule) only when
    /// it looks at the instance within this angle of a direction the instance was already seen
    /// from (camera centre to box centre); from a new side it goes to the segmenter, and its mask
    /// fuses with the instance. One view shows one side: on the sim's apartment, boxes of
    /// fridges, stoves and wardrobes seen once were a few centimetres deep instead of 0.6 to 1 m,
    /// and their strict recall failed on that. 180 restores the paper's rule. Our choice: 40;
    /// with ground-truth poses and depth (example `gt_world`) 60 gave IoU 0.589 / 0.378 on seeds
    /// 0 / 1 in 685 / 600 calls, 40 gave 0.602 / 0.389 in 696 / 608.
    ///
    /// With several instances in view, one seen from a new side (or shown whole,
    /// [`Self::truncated_margin`]) is enough: the others seen before do not hide it. Seed 1 of
    /// `foundit demo`: the view that found 36 of the heart's 45 washers cut the others off, and
    /// the view that held all 45 was skipped for showing the 36. On the demo's seeds 0 / 1 / 2
    /// (same maps) weak recall went 0.913 / 0.855 / 0.930 -> 0.921 / 0.966 / 0.939 and strict
    /// recall 0.889 / 0.607 / 0.591 -> 0.817 / 0.709 / 0.591 (the washers fused over two
    /// submaps moved across their 1 cm strict tolerance), for 2 % more segmenter calls.
    pub revisit_angle_deg: f64,
    /// A candidate that sees a mapped instance from a side it was seen from is still segmented
    /// when every mask of the instance touched the image border (the views cut it off) and all
    /// eight corners of its box project into this candidate's image at least this fraction of
    /// the image size inside the border: it shows the instance whole, or more of it. The sim's
    /// camera is 0.9 m high: close views cut off wardrobes and bookshelves at the top and their
    /// boxes came out 0.63 of their height (our choice: 0.05; 0 disables).
    pub truncated_margin: f64,
    /// A candidate that would be skipped because it sees a mapped instance from a side it was
    /// seen from is still segmented when at least this fraction of the surface it shows was in
    /// no view segmented so far in this query (its depth samples are checked against every such
    /// view's frustum and depth, with [`Self::occlusion_tolerance`]): the paper's rule assumes a
    /// view that sees a mapped object adds nothing, but the instances of one query lie side by
    /// side, and the part of the scene beyond the first view's border holds the ones it cut off.
    /// On the sim's apartment with ground-truth poses and depth (example `gt_world`, seed 0), 12
    /// of the heart's 45 washers lay outside the one view that found the other 33, and every view
    /// that showed them also showed found ones. Our choice: 0.3; above 1 disables.
    pub novel_surface_fraction: f64,
    /// [`Self::novel_surface_fraction`] counts only the surface within this distance (metres) of
    /// the box of a mapped instance in the candidate's frustum (beyond half its diagonal from its
    /// centre; 0: the whole image), where the instances that the earlier views cut off lie. With
    /// ground-truth poses and depth (example `gt_world`), strict recall / IoU / segmenter calls
    /// on seed 0 were 0.794 / 0.628 / 696 without the novelty rule, 0.897 / 0.765 / 890 with the
    /// whole image, 0.897 / 0.735 / 773 with 0.5 m; on seed 1 0.504 / 0.408 / 608, 0.521 / 0.426
    /// / 774 and 0.521 / 0.429 / 683 (its 45 washers rank beyond the walk's patience); on seed 2
    /// 0.678 / 0.570 / 569 without and 0.878 / 0.738 / 620 with 0.5 m (washers 20 -> 44 of 45); with
    /// noisy depth on seed 0 0.770 / 0.306 / 665, 0.865 / 0.305 / 858 and 0.881 / 0.308 / 750.
    /// Our choice: 0.5 (the recall of the whole image for an eighth more calls instead of a
    /// quarter).
    pub novel_surface_radius_m: f64,
}

impl Default for QueryConfig {
    fn default() -> Self {
        Self {
            mask_score_threshold: 0.5,
            min_score_ratio: 0.9,
            found_score_ratio: 0.0,
            max_consecutive_empty: 20,
            max_segmenter_calls: 64,
            cloud: CloudParams::default(),
            box_fit: BoxFit::MinVolume,
            min_extent_m: 0.01,
            depth_noise: 0.0,
            up: Vector3::z(),
            fuse_overlap: 0.25,
            fuse_min_votes: 8,
            fuse_mask_agreement: 0.5,
            occlusion_tolerance: 0.05,
            max_instance_points: 20_000,
            empty_view_radius_m: 1.0,
            empty_view_angle_deg: 30.0,
            revisit_angle_deg: 40.0,
            truncated_margin: 0.05,
            novel_surface_fraction: 0.3,
            novel_surface_radius_m: 0.5,
        }
    }
}

impl QueryConfig {
    /// Checks every setting against its documented range: the walk's two score ratios finite
    /// and `<= 1` (a ratio above 1 puts the cutoff above the best score), overlap and agreement
    /// in `[0, 1]`, angles in `[0, 180]` degrees, distances, tolerances, the box floor and the depth
    /// noise finite and `>= 0`, the border margin in `[0, 0.5)`, the up vector finite and
    /// non-zero, and the point cloud's filters ([`CloudParams::validate`]). [`ObjectMemory::query`]
    /// and [`ObjectMemory::resolve`] check it before they walk.
    ///
    /// # Errors
    /// [`MemoryError::Invalid`] naming the first setting out of range.
    pub fn validate(&self) -> Result<()> {
        use crate::error::{ANGLE, FINITE, MARGIN, NON_NEGATIVE, POSITIVE, RATIO, UNIT};
        #[rustfmt::skip]
        let checks = [
            ("mask_score_threshold", f64::from(self.mask_score_threshold), FINITE),
            ("min_score_ratio", f64::from(self.min_score_ratio), RATIO),
            ("found_score_ratio", f64::from(self.found_score_ratio), RATIO),
            ("min_extent_m", self.min_extent_m, NON_NEGATIVE),
            ("depth_noise", self.depth_noise, NON_NEGATIVE),
            ("fuse_overlap", self.fuse_overlap, UNIT),
            ("fuse_mask_agreement", self.fuse_mask_agreement, UNIT),
            ("occlusion_tolerance", self.occlusion_tolerance, NON_NEGATIVE),
            ("empty_view_radius_m", self.empty_view_radius_m, NON_NEGATIVE),
            ("empty_view_angle_deg", self.empty_view_angle_deg, ANGLE),
            ("revisit_angle_deg", self.revisit_angle_deg, ANGLE),
            ("truncated_margin", self.truncated_margin, MARGIN),
            ("novel_surface_fraction", self.novel_surface_fraction, NON_NEGATIVE),
            ("novel_surface_radius_m", self.novel_surface_radius_m, NON_NEGATIVE),
            // a non-finite component makes the norm non-finite
            ("up (norm)", self.up.norm(), POSITIVE),
        ];
        crate::error::check_ranges("query config", &checks)?;
        self.cloud.validate()
    }
}

/// Points of one instance seen in one keyframe, kept in the camera frame so the instance can be
/// re-transformed when the keyframe's node moves.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Source keyframe.
    pub keyframe: KeyframeId,
    /// Its node.
    pub node: NodeId,
    /// Segmenter score of the mask.
    pub mask_score: f32,
    /// Text-image cosine of the keyframe.
    pub similarity: f32,
    /// Filtered points in the keyframe's camera frame.
    pub camera_points: Vec<Point3<f64>>,
    /// The mask touches the image border: the view cut the object off (older cache files
    /// without it read as false).
    #[serde(default)]
    pub truncated: bool,
}

/// One object instance: dense points, oriented box and where it was seen.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectInstance {
    /// Oriented box of `points`.
    pub bbox: OrientedBox,
    /// World points (fused over observations, subsampled to `max_instance_points`).
    pub points: Vec<Point3<f64>>,
    /// Best text-image similarity over its source keyframes (ranks instances, e.g. for Clio; ties
    /// are broken by the number of observations, then of points).
    pub score: f32,
    /// The keyframe observations fused into it.
    pub observations: Vec<Observation>,
}

impl ObjectInstance {
    /// Source keyframes.
    pub fn keyframes(&self) -> impl Iterator<Item = KeyframeId> + '_ {
        self.observations.iter().map(|o| o.keyframe)
    }

    /// Whether every view of it cut it off at the image border (so its box may be short).
    pub fn truncated(&self) -> bool {
        !self.observations.is_empty() && self.observations.iter().all(|o| o.truncated)
    }
}

/// Whether `mask` has a set pixel on the image border.
fn touches_border(mask: &crate::image::Mask) -> bool {
    let (w, h) = (mask.width as usize, mask.height as usize);
    if w == 0 || h == 0 {
        return false;
    }
    let d = &mask.data;
    d[..w].iter().any(|&x| x)
        || d[(h - 1) * w..].iter().any(|&x| x)
        || (0..h).any(|v| d[v * w] || d[v * w + w - 1])
}

/// Whether all eight corners of `bbox` project in front of the camera and inside the image
/// shrunk by `margin` (a fraction of its size on every side).
fn box_inside_view(
    bbox: &OrientedBox,
    camera_from_world: &Matrix4<f64>,
    intrinsics: &crate::image::Intrinsics,
    margin: f64,
) -> bool {
    let (w, h) = (f64::from(intrinsics.width), f64::from(intrinsics.height));
    bbox.corners().iter().all(|k| {
        let Some(p) = transform_point(camera_from_world, k) else {
            return false;
        };
        if !(p.z > 1e-6) {
            return false;
        }
        let u = intrinsics.fx * p.x / p.z + intrinsics.cx;
        let v = intrinsics.fy * p.y / p.z + intrinsics.cy;
        u >= margin * w && u <= (1.0 - margin) * w && v >= margin * h && v <= (1.0 - margin) * h
    })
}

/// The answer to an object query.
#[derive(Debug, Clone, PartialEq)]
pub enum QueryResult {
    /// One or more instances, best-scoring keyframe first.
    Found(Arc<[ObjectInstance]>),
    /// No candidate keyframe yielded a mask: the concept is not in the scene.
    NotPresent,
}

impl QueryResult {
    /// Instances (empty for [`QueryResult::NotPresent`]).
    pub fn instances(&self) -> &[ObjectInstance] {
        match self {
            QueryResult::Found(v) => v,
            QueryResult::NotPresent => &[],
        }
    }
}

/// Counters of one query.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct QueryStats {
    /// Candidates above the similarity cutoff.
    pub candidates: usize,
    /// Candidates walked below that cutoff because the query was found higher up (see
    /// [`QueryConfig::found_score_ratio`]).
    pub beyond_cutoff: usize,
    /// Candidates skipped because they already see an object of this query (from a side it was
    /// already seen from, see [`QueryConfig::revisit_angle_deg`]).
    pub skipped_seen: usize,
    /// Candidates segmented although they see a mapped instance, because they see it from a new
    /// side.
    pub revisits: usize,
    /// Candidates segmented although they see a mapped instance from a known side, because most
    /// of what they show was in no segmented view (see [`QueryConfig::novel_surface_fraction`]).
    pub novel_views: usize,
    /// Candidates skipped because their node has no transform yet.
    pub skipped_unposed: usize,
    /// Candidates skipped as near-duplicates of a view where the segmenter found nothing.
    pub skipped_similar_empty: usize,
    /// Segmenter calls.
    pub segmenter_calls: usize,
    /// Masks above the score threshold that gave points.
    pub detections: usize,
}

/// A query's outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryOutcome {
    /// The normalized query (the cache key and the segmenter prompt).
    pub query: String,
    /// Found instances or "not present".
    pub result: QueryResult,
    /// Whether it came from the cache.
    pub from_cache: bool,
    /// Counters (zero on a cache hit).
    pub stats: QueryStats,
}

#[derive(Debug, Clone)]
struct CacheEntry {
    result: QueryResult,
    /// keyframe count when resolved ("not present" is re-asked once new keyframes arrive)
    keyframes_seen: usize,
}

const CACHE_FORMAT: &str = "foundit-object-cache";
/// Version of the file written by [`ObjectMemory::save_cache`].
pub const CACHE_VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct CacheFile {
    format: String,
    version: u32,
    entries: Vec<CachedEntry>,
}

#[derive(Serialize, Deserialize)]
struct CachedEntry {
    query: String,
    keyframes_seen: usize,
    /// `None`: not present; else the observations of each instance.
    instances: Option<Vec<Vec<Observation>>>,
}

/// Keyframe visual memory + cached memory.
#[derive(Debug)]
pub struct ObjectMemory {
    store: KeyframeStore,
    config: QueryConfig,
    cache: HashMap<String, CacheEntry>,
}

/// Candidates best first from a full score vector: `(id, score)` with `score >= best - (1 -
/// ratio) |best|`, sorted by score descending (ties by id), and the best score.
pub fn rank_candidates(scores: &[f32], min_score_ratio: f32) -> (Vec<(KeyframeId, f32)>, f32) {
    let best = scores
        .iter()
        .copied()
        .filter(|s| s.is_finite())
        .fold(f32::NEG_INFINITY, f32::max);
    if !best.is_finite() {
        return (Vec::new(), best);
    }
    let cutoff = crate::score::score_cutoff(best, min_score_ratio);
    let mut c: Vec<(KeyframeId, f32)> = (0..scores.len() as u32)
        .map(|i| (i, scores[i as usize]))
        .filter(|&(_, s)| s >= cutoff)
        .collect();
    c.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    (c, best)
}

/// Whether the keyframe with `camera_from_world`, intrinsics and depth already sees `bbox`: its
/// centre or one of its corners pulled halfway to the centre projects into the image, in front
/// of the camera, and is not hidden behind nearer observed depth (`depth >= z - margin`; unknown
/// depth does not hide).
pub fn frustum_sees(
    bbox: &OrientedBox,
    camera_from_world: &Matrix4<f64>,
    intrinsics: &crate::image::Intrinsics,
    depth: Option<&FloatImage>,
    occlusion_tolerance: f64,
) -> bool {
    let margin = 0.5 * bbox.extents.amax() + occlusion_tolerance;
    let c = bbox.center;
    let samples = std::iter::once(c).chain(bbox.corners().into_iter().map(|k| c + (k - c) * 0.5));
    for s in samples {
        let Some(p) = transform_point(camera_from_world, &s) else {
            continue;
        };
        let Some((u, v)) = intrinsics.project_to_pixel(&p.coords) else {
            continue;
        };
        match depth {
            None => return true,
            Some(d) => {
                let obs = f64::from(d.at(u, v));
                if !obs.is_finite() || obs >= p.z - margin {
                    return true;
                }
            }
        }
    }
    false
}

/// Pixel step of the depth grids that [`shows_novel_surface`] samples and keeps.
const NOVELTY_STEP: u32 = 8;

/// A segmented view for [`shows_novel_surface`]: its pose, camera centre, intrinsics and depth
/// sampled every [`NOVELTY_STEP`] pixels (about 2.5 k values at 518 x 294).
struct CoarseView {
    camera_from_world: Matrix4<f64>,
    centre: Option<Point3<f64>>,
    intrinsics: crate::image::Intrinsics,
    cols: u32,
    rows: u32,
    depth: Vec<f32>,
}

impl CoarseView {
    fn new(
        depth: &FloatImage,
        intrinsics: &crate::image::Intrinsics,
        camera_from_world: Matrix4<f64>,
        centre: Option<Point3<f64>>,
    ) -> Self {
        let (cols, rows) = (
            depth.width.div_ceil(NOVELTY_STEP),
            depth.height.div_ceil(NOVELTY_STEP),
        );
        let mut d = Vec::with_capacity(cols as usize * rows as usize);
        for j in 0..rows {
            for i in 0..cols {
                d.push(depth.at(i * NOVELTY_STEP, j * NOVELTY_STEP));
            }
        }
        Self {
            camera_from_world,
            centre,
            intrinsics: *intrinsics,
            cols,
            rows,
            depth: d,
        }
    }

    /// Whether world point `x` lies in this view's image, in front of the camera and not behind
    /// its observed surface (`depth >= z - tolerance` at the nearest kept sample; unknown depth
    /// does not hide).
    fn sees(&self, x: &Point3<f64>, tolerance: f64) -> bool {
        let Some(p) = transform_point(&self.camera_from_world, x) else {
            return false;
        };
        let Some((u, v)) = self.intrinsics.project_to_pixel(&p.coords) else {
            return false;
        };
        let (i, j) = (
            ((u + NOVELTY_STEP / 2) / NOVELTY_STEP).min(self.cols - 1),
            ((v + NOVELTY_STEP / 2) / NOVELTY_STEP).min(self.rows - 1),
        );
        let obs = f64::from(self.depth[(j * self.cols + i) as usize]);
        !obs.is_finite() || obs <= 0.0 || obs >= p.z - tolerance
    }
}

/// Whether at least `fraction` of the surface a keyframe shows was seen by none of `views`: its
/// valid depth sampled every [`NOVELTY_STEP`] pixels, back-projected to world points `x` (only
/// those within one of the balls `near`, given as centre and squared radius, unless `near` is
/// empty), and `x` counts as seen when some view [`CoarseView::sees`] it. False without such
/// points. Views are tried nearest camera first, and counting stops once the answer is known.
fn shows_novel_surface(
    depth: &FloatImage,
    intrinsics: &crate::image::Intrinsics,
    world_from_camera: &Matrix4<f64>,
    views: &[CoarseView],
    near: &[(Point3<f64>, f64)],
    tolerance: f64,
    fraction: f64,
) -> bool {
    let mut points = Vec::new();
    for v in (NOVELTY_STEP / 2..depth.height).step_by(NOVELTY_STEP as usize) {
        for u in (NOVELTY_STEP / 2..depth.width).step_by(NOVELTY_STEP as usize) {
            let d = f64::from(depth.at(u, v));
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let Some(x) = transform_point(world_from_camera, &intrinsics.backproject(u, v, d))
            else {
                continue;
            };
            if near.is_empty() || near.iter().any(|(c, r2)| (x - c).norm_squared() <= *r2) {
                points.push(x);
            }
        }
    }
    if points.is_empty() {
        return false;
    }
    let centre = transform_point(world_from_camera, &Point3::origin());
    let mut order: Vec<(f64, &CoarseView)> = views
        .iter()
        .map(|w| {
            let d = match (centre, w.centre) {
                (Some(a), Some(b)) => (a - b).norm_squared(),
                _ => f64::INFINITY,
            };
            (d, w)
        })
        .collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    let n = points.len();
    let need = ((fraction.max(0.0) * n as f64).ceil() as usize).max(1);
    let (mut novel, mut seen) = (0usize, 0usize);
    for x in &points {
        if order.iter().any(|(_, w)| w.sees(x, tolerance)) {
            seen += 1;
            if seen > n - need.min(n) {
                return false;
            }
        } else {
            novel += 1;
            if novel >= need {
                return true;
            }
        }
    }
    false
}

fn subsample<T: Clone>(v: Vec<T>, max: usize) -> Vec<T> {
    if v.len() <= max || max == 0 {
        return v;
    }
    let step = v.len().div_ceil(max);
    v.into_iter().step_by(step).collect()
}

impl ObjectMemory {
    /// Wraps a store.
    pub fn new(store: KeyframeStore, config: QueryConfig) -> Self {
        Self {
            store,
            config,
            cache: HashMap::new(),
        }
    }

    /// The store.
    pub fn store(&self) -> &KeyframeStore {
        &self.store
    }

    /// Mutable store access for inserts. Move nodes with [`Self::set_world_from_nodes`] instead,
    /// so cached objects follow.
    pub fn store_mut(&mut self) -> &mut KeyframeStore {
        &mut self.store
    }

    /// Gives the store back.
    pub fn into_store(self) -> KeyframeStore {
        self.store
    }

    /// The configuration.
    pub fn config(&self) -> &QueryConfig {
        &self.config
    }

    /// Replaces the configuration and drops every cached query (a cached answer was found with
    /// the old one).
    pub fn set_config(&mut self, config: QueryConfig) {
        self.config = config;
        self.cache.clear();
    }

    /// Embeds `kf.image` with `encoder` (overwriting `kf.embedding`) and inserts it.
    pub fn insert_keyframe(
        &mut self,
        mut kf: NewKeyframe,
        encoder: &impl ImageEncoder,
    ) -> Result<KeyframeId> {
        kf.embedding = encoder
            .encode_image(&kf.image)
            .map_err(|source| MemoryError::Model {
                model: "image encoder",
                source,
            })?;
        self.store.insert(kf)
    }

    /// Cached result of a query (normalized first), if any and still valid.
    pub fn cached(&self, text: &str) -> Option<QueryOutcome> {
        let q = normalize_query(text);
        let e = self.cache.get(&q)?;
        if matches!(e.result, QueryResult::NotPresent) && e.keyframes_seen != self.store.len() {
            return None;
        }
        Some(QueryOutcome {
            query: q,
            result: e.result.clone(),
            from_cache: true,
            stats: QueryStats::default(),
        })
    }

    /// Normalized queries in the cache.
    pub fn cached_queries(&self) -> impl Iterator<Item = &str> {
        self.cache.keys().map(String::as_str)
    }

    /// Drops one cached query (normalized first); returns whether it was cached.
    pub fn invalidate(&mut self, text: &str) -> bool {
        self.cache.remove(&normalize_query(text)).is_some()
    }

    /// Writes the cached memory to `path` atomically (JSON: per normalized query either "not
    /// present" or, per instance, its observations with camera-frame points). Boxes and world
    /// points are not stored: [`Self::load_cache`] rebuilds them with the nodes' current transforms.
    pub fn save_cache(&self, path: &std::path::Path) -> Result<()> {
        let mut entries: Vec<CachedEntry> = self
            .cache
            .iter()
            .map(|(q, e)| CachedEntry {
                query: q.clone(),
                keyframes_seen: e.keyframes_seen,
                instances: match &e.result {
                    QueryResult::NotPresent => None,
                    QueryResult::Found(v) => {
                        Some(v.iter().map(|i| i.observations.clone()).collect())
                    }
                },
            })
            .collect();
        entries.sort_by(|a, b| a.query.cmp(&b.query));
        let file = CacheFile {
            format: CACHE_FORMAT.into(),
            version: CACHE_VERSION,
            entries,
        };
        let json = serde_json::to_vec(&file).map_err(|source| MemoryError::Json {
            what: path.display().to_string(),
            source,
        })?;
        crate::io::write_atomic(path, &json, self.store.durable())
    }

    /// Replaces the cached memory with the one saved at `path` (see [`Self::save_cache`]); returns
    /// how many queries were restored. An entry that names a keyframe this store does not hold
    /// (a cache from another map, or from keyframes rolled back after a crash) is dropped rather
    /// than trusted.
    pub fn load_cache(&mut self, path: &std::path::Path) -> Result<usize> {
        let bytes = crate::io::read_all(path)?;
        let file: CacheFile =
            serde_json::from_slice(&bytes).map_err(|source| MemoryError::Json {
                what: path.display().to_string(),
                source,
            })?;
        if file.format != CACHE_FORMAT || file.version != CACHE_VERSION {
            return Err(MemoryError::Format {
                path: path.into(),
                message: format!(
                    "format {} version {}, expected {CACHE_FORMAT} {CACHE_VERSION}",
                    file.format, file.version
                ),
            });
        }
        let mut cache = HashMap::new();
        for e in file.entries {
            let result = match e.instances {
                None => QueryResult::NotPresent,
                Some(list) => {
                    let known = list.iter().flatten().all(|o| {
                        (o.keyframe as usize) < self.store.len()
                            && self.store.world_from_camera(o.keyframe).is_ok()
                    });
                    if !known || list.is_empty() {
                        continue;
                    }
                    let mut v = Vec::with_capacity(list.len());
                    for obs in list {
                        v.push(build_instance(&self.store, obs, &self.config)?);
                    }
                    QueryResult::Found(v.into())
                }
            };
            cache.insert(
                e.query,
                CacheEntry {
                    result,
                    keyframes_seen: e.keyframes_seen,
                },
            );
        }
        let n = cache.len();
        self.cache = cache;
        Ok(n)
    }

    /// Moves nodes (e.g. after a loop closure) and re-transforms every cached object seen from a
    /// moved node: its points are recomputed from the stored camera-frame points with the new
    /// `world_from_node`, and its box refit.
    pub fn set_world_from_nodes(&mut self, updates: &[(NodeId, Matrix4<f64>)]) -> Result<()> {
        self.store.set_world_from_nodes(updates)?;
        let moved: Vec<NodeId> = updates.iter().map(|(n, _)| *n).collect();
        let cfg = self.config;
        for entry in self.cache.values_mut() {
            let QueryResult::Found(instances) = &entry.result else {
                continue;
            };
            if !instances
                .iter()
                .any(|i| i.observations.iter().any(|o| moved.contains(&o.node)))
            {
                continue;
            }
            let mut updated = Vec::with_capacity(instances.len());
            for inst in instances.iter() {
                if inst.observations.iter().any(|o| moved.contains(&o.node)) {
                    updated.push(build_instance(
                        &self.store,
                        inst.observations.clone(),
                        &cfg,
                    )?);
                } else {
                    updated.push(inst.clone());
                }
            }
            entry.result = QueryResult::Found(updated.into());
        }
        Ok(())
    }

    /// Answers an object query: cache first, else the visual memory and the segmenter.
    ///
    /// Keyframes are ranked by cosine `<e_i, t>` with the text embedding `t`; candidates above
    /// `best - (1 - ratio)|best|` are walked best first. A candidate whose frustum already sees an
    /// instance of this query is skipped; otherwise the segmenter is called with the normalized
    /// query; masks above the score threshold are back-projected, filtered and boxed, and fused
    /// with an existing instance when their boxes overlap. The walk stops after
    /// `max_consecutive_empty` segmented candidates without a detection or at the call cap. No
    /// detection at all is [`QueryResult::NotPresent`]. A text that names nothing (no letters or
    /// digits) is [`MemoryError::EmptyQuery`] (see [`crate::query_text`]), and is not cached.
    pub fn query(
        &mut self,
        text: &str,
        encoder: &impl TextEncoder,
        segmenter: &impl Segmenter,
    ) -> Result<QueryOutcome> {
        let q = crate::text::query_text(text)?;
        self.config.validate()?;
        if let Some(hit) = self.cached(text) {
            return Ok(hit);
        }
        let mut t = encoder
            .encode_text(&q)
            .map_err(|source| MemoryError::Model {
                model: "text encoder",
                source,
            })?;
        if t.len() != self.store.dim() {
            return Err(MemoryError::SizeMismatch {
                what: "text embedding",
                expected: self.store.dim(),
                actual: t.len(),
            });
        }
        normalize_embedding(&mut t, "text embedding")?;
        let (ratio, found) = (self.config.min_score_ratio, self.config.found_score_ratio);
        let (cands, best) = self.store.candidates(&t, walk_reach(ratio, found))?;
        let cutoff = crate::score::score_cutoff(best, ratio);
        let (result, stats) = self.walk(&q, &cands, cutoff, segmenter)?;
        self.cache.insert(
            q.clone(),
            CacheEntry {
                result: result.clone(),
                keyframes_seen: self.store.len(),
            },
        );
        Ok(QueryOutcome {
            query: q,
            result,
            from_cache: false,
            stats,
        })
    }

    /// The candidate walk over `(keyframe, similarity)` candidates, best first (see
    /// [`KeyframeStore::candidates`] and [`rank_candidates`]); no cache. Every candidate is
    /// within reach (see [`Self::resolve_beyond`]).
    pub fn resolve(
        &self,
        prompt: &str,
        cands: &[(KeyframeId, f32)],
        segmenter: &impl Segmenter,
    ) -> Result<(QueryResult, QueryStats)> {
        self.resolve_beyond(prompt, cands, f32::NEG_INFINITY, segmenter)
    }

    /// [`Self::resolve`] where the candidates below similarity `cutoff` are walked only after a
    /// detection at similarity `s`, and only down to `s - (1 - r) |s|`, `r` =
    /// [`QueryConfig::found_score_ratio`] (none when `r` is 0).
    pub fn resolve_beyond(
        &self,
        prompt: &str,
        cands: &[(KeyframeId, f32)],
        cutoff: f32,
        segmenter: &impl Segmenter,
    ) -> Result<(QueryResult, QueryStats)> {
        self.config.validate()?;
        self.walk(prompt, cands, cutoff, segmenter)
    }

    /// [`Self::resolve_beyond`] with the settings already checked ([`Self::query`] checks them
    /// before it ranks the candidates).
    fn walk(
        &self,
        prompt: &str,
        cands: &[(KeyframeId, f32)],
        cutoff: f32,
        segmenter: &impl Segmenter,
    ) -> Result<(QueryResult, QueryStats)> {
        let cfg = &self.config;
        let mut stats = QueryStats {
            candidates: cands.iter().filter(|c| c.1 >= cutoff).count(),
            ..QueryStats::default()
        };
        // the walk's floor: the cutoff, lowered once by the first detection
        let mut floor = cutoff;
        let mut first_found = false;
        // indices of the instances inside a candidate's frustum (one buffer for the walk)
        let mut in_frustum: Vec<usize> = Vec::new();
        let mut instances: Vec<ObjectInstance> = Vec::new();
        let mut empty_run = 0usize;
        // camera centre and optical axis of every view that gave no mask
        let mut empty_views: Vec<(Point3<f64>, Vector3<f64>)> = Vec::new();
        // what every segmented view saw (for `novel_surface_fraction`)
        let mut segmented: Vec<CoarseView> = Vec::new();
        let track = cfg.novel_surface_fraction <= 1.0;
        let cos_max = cfg.empty_view_angle_deg.to_radians().cos();
        let view = |m: &Matrix4<f64>| -> Option<(Point3<f64>, Vector3<f64>)> {
            let c = transform_point(m, &Point3::origin())?;
            let f = transform_point(m, &Point3::new(0.0, 0.0, 1.0))?;
            let d = (f - c).try_normalize(1e-12)?;
            Some((c, d))
        };
        for &(c, similarity) in cands {
            if stats.segmenter_calls >= cfg.max_segmenter_calls
                || empty_run >= cfg.max_consecutive_empty
                || similarity < floor
            {
                break;
            }
            stats.beyond_cutoff += usize::from(similarity < cutoff);
            let meta = self.store.keyframe(c)?;
            let world_from_camera = match self.store.world_from_camera(c) {
                Ok(m) => m,
                Err(MemoryError::UnknownNode(_)) => {
                    stats.skipped_unposed += 1;
                    continue;
                }
                Err(e) => return Err(e),
            };
            let Some(camera_from_world) = world_from_camera.try_inverse() else {
                stats.skipped_unposed += 1;
                continue;
            };
            let this_view = view(&world_from_camera);
            if cfg.empty_view_radius_m > 0.0
                && let Some((pc, dc)) = this_view
                && empty_views.iter().any(|(p, d)| {
                    (p - pc).norm() <= cfg.empty_view_radius_m && d.dot(&dc) >= cos_max
                })
            {
                stats.skipped_similar_empty += 1;
                continue;
            }
            // depth is read only when some mapped instance falls in this frustum
            let mut depth: Option<FloatImage> = None;
            let mut seen = false;
            let mut revisit = false;
            // the instances inside this frustum (occluded or not); complete unless `revisit`
            in_frustum.clear();
            for (k, i) in instances.iter().enumerate() {
                let tol = cfg.occlusion_tolerance;
                if !frustum_sees(&i.bbox, &camera_from_world, &meta.intrinsics, None, tol) {
                    continue;
                }
                in_frustum.push(k);
                if depth.is_none() {
                    depth = Some(self.store.load_depth(c)?);
                }
                if frustum_sees(
                    &i.bbox,
                    &camera_from_world,
                    &meta.intrinsics,
                    depth.as_ref(),
                    tol,
                ) {
                    // an instance cut off by the image border in every view is not seen whole:
                    // a view that holds its whole box with a margin shows what lies beyond it
                    let cut_off = cfg.truncated_margin > 0.0
                        && i.truncated()
                        && box_inside_view(
                            &i.bbox,
                            &camera_from_world,
                            &meta.intrinsics,
                            cfg.truncated_margin,
                        );
                    if !cut_off && self.seen_from_this_side(i, this_view.map(|v| v.0))? {
                        seen = true;
                    } else {
                        // one instance this view shows from a new side, or whole where every
                        // view so far cut it off, is reason enough to segment it
                        revisit = true;
                        break;
                    }
                }
            }
            if seen && !revisit {
                let near: Vec<(Point3<f64>, f64)> = if cfg.novel_surface_radius_m > 0.0 {
                    in_frustum
                        .iter()
                        .map(|&k| {
                            let i = &instances[k];
                            let r = 0.5 * i.bbox.extents.norm() + cfg.novel_surface_radius_m;
                            (i.bbox.center, r * r)
                        })
                        .collect()
                } else {
                    Vec::new()
                };
                let novel = track
                    && depth.as_ref().is_some_and(|d| {
                        shows_novel_surface(
                            d,
                            &meta.intrinsics,
                            &world_from_camera,
                            &segmented,
                            &near,
                            cfg.occlusion_tolerance,
                            cfg.novel_surface_fraction,
                        )
                    });
                if !novel {
                    stats.skipped_seen += 1;
                    continue;
                }
                stats.novel_views += 1;
            }
            stats.revisits += usize::from(revisit);
            let image = self.store.load_image(c)?;
            let masks = segmenter
                .segment(prompt, &image)
                .map_err(|source| MemoryError::Model {
                    model: "segmenter",
                    source,
                })?;
            stats.segmenter_calls += 1;
            let kept: Vec<&crate::image::ScoredMask> = masks
                .iter()
                .filter(|m| m.score >= cfg.mask_score_threshold)
                .collect();
            // depth is needed for the masks, and by the novelty rule for every segmented view
            let depth = match depth {
                Some(d) => Some(d),
                None if track || !kept.is_empty() => Some(self.store.load_depth(c)?),
                None => None,
            };
            if track && let Some(d) = &depth {
                let centre = this_view.map(|v| v.0);
                segmented.push(CoarseView::new(
                    d,
                    &meta.intrinsics,
                    camera_from_world,
                    centre,
                ));
            }
            // no usable mask (with masks the depth was loaded above)
            let (false, Some(depth)) = (kept.is_empty(), depth) else {
                empty_run += 1;
                empty_views.extend(this_view);
                continue;
            };
            let confidence = self.store.load_confidence(c)?;
            let mut found = 0usize;
            for m in kept {
                let cloud = backproject_mask(
                    &m.mask,
                    &depth,
                    confidence.as_ref(),
                    meta.confidence_threshold,
                    &meta.intrinsics,
                    &world_from_camera,
                    &cfg.cloud,
                )?;
                if cloud.world.is_empty() {
                    continue;
                }
                found += 1;
                let obs = Observation {
                    keyframe: c,
                    node: meta.node,
                    mask_score: m.score,
                    similarity,
                    camera_points: cloud.camera,
                    truncated: touches_border(&m.mask),
                };
                let camera_centre = this_view.map(|v| v.0);
                // the rays' moment only where the depth-noise correction uses it
                let rays = camera_centre.filter(|_| cfg.depth_noise > 0.0).map(|c| {
                    let mut r = RayMoment::new();
                    r.add(&cloud.world, &c);
                    r
                });
                let Some(bbox) =
                    fit_box(&cloud.world, cfg, camera_centre.as_slice(), rays.as_ref())
                else {
                    continue;
                };
                let det = ObjectInstance {
                    bbox,
                    points: cloud.world,
                    score: obs.similarity,
                    observations: vec![obs],
                };
                let evidence = MaskEvidence {
                    mask: &m.mask,
                    depth: &depth,
                    camera_from_world: &camera_from_world,
                    intrinsics: &meta.intrinsics,
                };
                self.fuse(&mut instances, det, Some(&evidence))?;
            }
            stats.detections += found;
            if found == 0 {
                empty_run += 1
            } else {
                empty_run = 0;
                if !first_found && cfg.found_score_ratio > 0.0 {
                    let r = cfg.found_score_ratio;
                    floor = floor.min(crate::score::score_cutoff(similarity, r));
                }
                first_found = true;
            }
        }
        if instances.is_empty() {
            return Ok((QueryResult::NotPresent, stats));
        }
        instances.sort_by(rank_order);
        Ok((QueryResult::Found(instances.into()), stats))
    }

    /// Whether `inst` was already observed from within [`QueryConfig::revisit_angle_deg`] of the
    /// direction from camera centre `centre` to its box centre (always true from 180 degrees up,
    /// or when a direction is undefined).
    fn seen_from_this_side(
        &self,
        inst: &ObjectInstance,
        centre: Option<Point3<f64>>,
    ) -> Result<bool> {
        let cfg = &self.config;
        let Some(c) = centre else { return Ok(true) };
        if cfg.revisit_angle_deg >= 180.0 {
            return Ok(true);
        }
        let Some(dir) = (inst.bbox.center - c).try_normalize(1e-9) else {
            return Ok(true);
        };
        let cos_max = cfg.revisit_angle_deg.to_radians().cos();
        for o in &inst.observations {
            let m = self.store.world_from_camera(o.keyframe)?;
            let Some(co) = transform_point(&m, &Point3::origin()) else {
                continue;
            };
            match (inst.bbox.center - co).try_normalize(1e-9) {
                Some(d) if d.dot(&dir) < cos_max => {}
                _ => return Ok(true),
            }
        }
        Ok(false)
    }

    /// Fuses `det` (the observations of one keyframe's mask) with the instances that are the same
    /// object, or adds it as a new instance.
    ///
    /// An instance that already holds an observation from one of `det`'s keyframes is never a
    /// match: the segmenter cut them apart in that image (instance separation is the segmenter's,
    /// so 45 touching washers stay 45 instances). For the others the mask evidence of `evidence`
    /// decides when it has at least `fuse_min_votes` votes (see [`QueryConfig::fuse_min_votes`]),
    /// else box overlap `|A n B| / min(|A|, |B|) >= fuse_overlap` ([`match_strength`]). The
    /// hidden side that a vote allows behind the mask's surface is the diameter of `det`'s box
    /// footprint on the floor (an object is taken to be no deeper than it is wide; its largest
    /// box extent, used before, let a chair's 0.9 m height reach the chair 0.6 m behind it). On
    /// `foundit demo` seed 0 this and the ranking of [`match_strength`] took the chairs' IoU 0.542
    /// -> 0.619 (four chairs around a table had been fused across it in pairs) and the objects'
    /// 0.324 -> 0.329, strict and weak recall unchanged; seeds 1 and 2 unchanged. `det` is
    /// merged with every match, strongest first, skipping a match that shares a keyframe with one
    /// already taken ([`select_matches`]).
    fn fuse(
        &self,
        instances: &mut Vec<ObjectInstance>,
        det: ObjectInstance,
        evidence: Option<&MaskEvidence<'_>>,
    ) -> Result<()> {
        let cfg = &self.config;
        let det_kfs: Vec<KeyframeId> = det.keyframes().collect();
        let hidden_depth = horizontal_diameter(&det.bbox, &cfg.up);
        let mut matches: Vec<(usize, f64)> = Vec::new();
        for (i, inst) in instances.iter().enumerate() {
            if inst.keyframes().any(|k| det_kfs.contains(&k)) {
                continue;
            }
            let votes = evidence.and_then(|e| e.votes(inst, hidden_depth, cfg));
            let overlap = || {
                let inter = inst.bbox.intersection_volume(&det.bbox);
                let denom = inst.bbox.volume().min(det.bbox.volume());
                if denom > 0.0 { inter / denom } else { 0.0 }
            };
            if let Some(strength) = match_strength(votes, overlap, cfg) {
                matches.push((i, strength));
            }
        }
        if matches.is_empty() {
            instances.push(det);
            return Ok(());
        }
        let mut taken = select_matches(instances, matches);
        taken.sort_unstable_by(|a, b| b.cmp(a));
        let mut obs = Vec::new();
        for i in taken {
            obs.extend(instances.swap_remove(i).observations);
        }
        obs.extend(det.observations);
        instances.push(build_instance(&self.store, obs, cfg)?);
        Ok(())
    }
}

/// The ratio whose cutoff below the best score `b` ([`crate::score::score_cutoff`]) bounds every
/// floor the walk can reach: a first detection lies at some `s` between the best keyframe's
/// cutoff `c(b, ratio)` and `b`, and lowers the floor to `c(s, found)`, lowest at `s = c(b,
/// ratio)`. With `c(s, r) = s - (1 - r)|s|` that is `ratio found b` for `b > 0` and `(2 - ratio)
/// (2 - found) b` for `b < 0`; the smaller of the two ratios covers both signs. `ratio` itself
/// when `found` is 0 (off).
fn walk_reach(ratio: f32, found: f32) -> f32 {
    if found > 0.0 {
        let f = found.min(1.0);
        (ratio * f).min(2.0 - (2.0 - ratio) * (2.0 - f))
    } else {
        ratio
    }
}

/// How strongly an instance matches a detection (`None`: not at all). With at least
/// [`QueryConfig::fuse_min_votes`] mask votes `(same, other)` the votes decide: a match when
/// `same / (same + other) >= fuse_mask_agreement`, of strength `1 + same`; else the box overlap
/// `|A n B| / min(|A|, |B|)` (computed only then) when it is at least `fuse_overlap`, of strength
/// the overlap (at most 1, so mask decisions rank above box overlaps).
///
/// Among mask matches the instance more of whose points the mask confirms ranks first, not the
/// one with the higher agreement: a fragment of another object hidden behind the detection's
/// surface has its few points in the mask and none outside it (agreement 1), while the object
/// itself, mapped from other views, loses some points to the mask's edge and the map's error.
/// When the segmenter cut the two apart in an earlier view (they share a keyframe) only the first
/// is taken ([`select_matches`]). On `foundit demo` (seed 0) a chair's 5 cm sliver of legs seen
/// under a table took the detection of the chair in front of it (34 of 34 votes, against 74 of
/// 114 for that chair's own instance) and grew a box 1.4 m long across both.
fn match_strength(
    votes: Option<(usize, usize)>,
    overlap: impl FnOnce() -> f64,
    cfg: &QueryConfig,
) -> Option<f64> {
    if let Some((same, other)) = votes
        && same + other >= cfg.fuse_min_votes.max(1)
    {
        let agreement = same as f64 / (same + other) as f64;
        return (agreement >= cfg.fuse_mask_agreement).then_some(1.0 + same as f64);
    }
    let ov = overlap();
    (ov >= cfg.fuse_overlap).then_some(ov)
}

/// The matches `(instance index, strength)` a detection merges with: strongest first (ties: lower
/// index), skipping an instance that shares a keyframe with one already taken (the segmenter cut
/// them apart there). Returns the indices taken.
fn select_matches(instances: &[ObjectInstance], mut matches: Vec<(usize, f64)>) -> Vec<usize> {
    matches.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut taken: Vec<usize> = Vec::new();
    let mut taken_kfs: Vec<KeyframeId> = Vec::new();
    for (i, _) in matches {
        if instances[i].keyframes().any(|k| taken_kfs.contains(&k)) {
            continue;
        }
        taken_kfs.extend(instances[i].keyframes());
        taken.push(i);
    }
    taken
}

/// Diameter of a box's footprint on the plane normal to `up` (unit): the largest horizontal
/// distance between two of its corners.
fn horizontal_diameter(b: &OrientedBox, up: &Vector3<f64>) -> f64 {
    let flat = b.corners().map(|c| c.coords - up * c.coords.dot(up));
    let mut d2 = 0.0f64;
    for (i, a) in flat.iter().enumerate() {
        for c in &flat[i + 1..] {
            d2 = d2.max((a - c).norm_squared());
        }
    }
    d2.sqrt()
}

/// The order of a query's instances: best score first; among equal scores (the masks of one
/// keyframe share its similarity) the instance with more observations, then with more
/// back-projected points, first: a fragment that one view cut off ranks below the instance that
/// several views agree on. Equal in all three: the order of discovery (the sort is stable).
fn rank_order(a: &ObjectInstance, b: &ObjectInstance) -> std::cmp::Ordering {
    let support = |i: &ObjectInstance| -> usize {
        i.observations.iter().map(|o| o.camera_points.len()).sum()
    };
    b.score
        .total_cmp(&a.score)
        .then(b.observations.len().cmp(&a.observations.len()))
        .then_with(|| support(b).cmp(&support(a)))
}

/// A detection's mask with its keyframe's depth and camera, for the fusion votes.
struct MaskEvidence<'a> {
    mask: &'a crate::image::Mask,
    depth: &'a FloatImage,
    camera_from_world: &'a Matrix4<f64>,
    intrinsics: &'a crate::image::Intrinsics,
}

/// Points of an instance projected per fusion test (regular subsample).
const VOTE_POINTS: usize = 128;

impl MaskEvidence<'_> {
    /// `(same, other)` votes of `inst`'s points (subsampled to [`VOTE_POINTS`]): a point that
    /// projects into the mask at depth `d - tol <= z <= d + size + tol` (the observed surface or
    /// the object's hidden side, `size` its largest depth behind that surface) votes same; one
    /// outside the mask where `d >= z - tol` (it would be visible and is not in the mask) votes
    /// other; points in front of the mask's surface, far behind it or hidden behind other
    /// surfaces do not vote. `tol = occlusion_tolerance + 3 % of z` (depth noise and pose drift).
    /// `None` when no point lands in the image.
    fn votes(&self, inst: &ObjectInstance, size: f64, cfg: &QueryConfig) -> Option<(usize, usize)> {
        let w = self.intrinsics.width as usize;
        let step = inst.points.len().div_ceil(VOTE_POINTS).max(1);
        let (mut same, mut other, mut inside) = (0usize, 0usize, 0usize);
        for p in inst.points.iter().step_by(step) {
            let Some(pc) = transform_point(self.camera_from_world, p) else {
                continue;
            };
            let Some((u, v)) = self.intrinsics.project_to_pixel(&pc.coords) else {
                continue;
            };
            inside += 1;
            let k = v as usize * w + u as usize;
            let d = f64::from(self.depth.data[k]);
            let tol = cfg.occlusion_tolerance + 0.03 * pc.z;
            let known = d.is_finite() && d > 0.0;
            if self.mask.data[k] {
                if !known || (pc.z >= d - tol && pc.z <= d + size + tol) {
                    same += 1;
                }
            } else if !known || d >= pc.z - tol {
                other += 1;
            }
        }
        (inside > 0).then_some((same, other))
    }
}

/// Second moment `sum_i (p_i - c_i)(p_i - c_i)^T` of the points' offsets from the camera centres
/// that saw them, and their count: `sigma^2` times its mean is the covariance that relative depth
/// noise `sigma` gives the points ([`QueryConfig::depth_noise`]).
#[derive(Debug, Clone, Copy)]
struct RayMoment {
    sum: Matrix3<f64>,
    count: usize,
}

impl RayMoment {
    fn new() -> Self {
        Self {
            sum: Matrix3::zeros(),
            count: 0,
        }
    }

    fn add(&mut self, points: &[Point3<f64>], centre: &Point3<f64>) {
        for p in points {
            let d = p - centre;
            self.sum += d * d.transpose();
        }
        self.count += points.len();
    }

    fn mean(&self) -> Option<Matrix3<f64>> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
}

/// [`OrientedBox::fit`] by `cfg.box_fit`, shrunk by the depth noise when
/// [`QueryConfig::depth_noise`] is set ([`OrientedBox::shrink_by_noise`] with the noise covariance
/// `sigma^2` times the mean of `rays`), each extent then raised to at least
/// [`QueryConfig::min_extent_m`]. The points sample surfaces the cameras saw, so an extent that
/// is too thin grows away from the cameras: along box axis `a` with the mean unit direction `v`
/// from the camera centres to the box centre, the face nearest the cameras stays and the far one
/// moves, `c <- c + sign(a . v) (m - e) / 2 a`, when `|a . v| >= 0.3` (about the centre
/// otherwise, or without cameras).
fn fit_box(
    points: &[Point3<f64>],
    cfg: &QueryConfig,
    cameras: &[Point3<f64>],
    rays: Option<&RayMoment>,
) -> Option<OrientedBox> {
    let mut b = OrientedBox::fit(points, cfg.box_fit, &cfg.up)?;
    if cfg.depth_noise > 0.0
        && let Some(m) = rays.and_then(RayMoment::mean)
    {
        b = b.shrink_by_noise(points, &(m * cfg.depth_noise.powi(2)));
    }
    let m = cfg.min_extent_m.max(0.0);
    let view = cameras
        .iter()
        .filter_map(|c| (b.center - c).try_normalize(1e-9))
        .fold(Vector3::zeros(), |a, d| a + d)
        .try_normalize(1e-9);
    for k in 0..3 {
        let e = b.extents[k];
        if !(e < m) {
            continue;
        }
        let axis = b.rotation.column(k).into_owned();
        if let Some(v) = view {
            let dot = axis.dot(&v);
            if dot.abs() >= 0.3 {
                b.center += axis * (dot.signum() * 0.5 * (m - e));
            }
        }
        b.extents[k] = m;
    }
    Some(b)
}

/// Rebuilds an instance (world points and box) from its observations and the current node
/// transforms.
fn build_instance(
    store: &KeyframeStore,
    observations: Vec<Observation>,
    cfg: &QueryConfig,
) -> Result<ObjectInstance> {
    let mut points = Vec::new();
    let mut cameras = Vec::with_capacity(observations.len());
    let mut rays = RayMoment::new();
    for o in &observations {
        let m = store.world_from_camera(o.keyframe)?;
        let start = points.len();
        points.extend(
            o.camera_points
                .iter()
                .filter_map(|p| transform_point(&m, p)),
        );
        if let Some(c) = transform_point(&m, &Point3::origin()) {
            if cfg.depth_noise > 0.0 {
                rays.add(&points[start..], &c);
            }
            cameras.push(c);
        }
    }
    let points = subsample(points, cfg.max_instance_points);
    let bbox = fit_box(&points, cfg, &cameras, Some(&rays)).ok_or(MemoryError::Invalid {
        what: "object instance",
        message: "no finite points after re-transform".into(),
    })?;
    let score = observations
        .iter()
        .map(|o| o.similarity)
        .fold(f32::NEG_INFINITY, f32::max);
    Ok(ObjectInstance {
        bbox,
        points,
        score,
        observations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn instance(score: f32, views: &[(KeyframeId, usize)]) -> ObjectInstance {
        let observations = views
            .iter()
            .map(|&(keyframe, n)| Observation {
                keyframe,
                node: 0,
                mask_score: 0.9,
                similarity: score,
                camera_points: vec![Point3::new(0.0, 0.0, 1.0); n],
                truncated: false,
            })
            .collect();
        ObjectInstance {
            bbox: OrientedBox::axis_aligned(Point3::origin(), Vector3::repeat(0.1)),
            points: vec![Point3::origin()],
            score,
            observations,
        }
    }

    /// A detection that the object's own instance and a fragment of another object both
    /// confirm, the two cut apart in one earlier view (keyframe 1): it joins the instance whose
    /// points the mask confirms more (74 of 114 against 34 of 34), not the fragment, and also a
    /// box-overlap match from other keyframes; too few votes leave the decision to the overlap.
    #[test]
    fn a_detection_joins_the_instance_its_mask_confirms_most_not_a_hidden_fragment() {
        let cfg = QueryConfig::default();
        let instances = [
            instance(0.8, &[(1, 300), (2, 300)]), // the object, seen from two views
            instance(0.8, &[(1, 40)]),            // a neighbour's fragment, cut apart in view 1
            instance(0.5, &[(5, 100)]),           // overlaps the detection's box, no votes
        ];
        let none = || 0.0;
        let object = match_strength(Some((74, 40)), none, &cfg).unwrap();
        let fragment = match_strength(Some((34, 0)), none, &cfg).unwrap();
        let boxed = match_strength(None, || 0.6, &cfg).unwrap();
        assert!(
            object > fragment && fragment > boxed,
            "{object} {fragment} {boxed}"
        );
        let taken = select_matches(&instances, vec![(1, fragment), (0, object), (2, boxed)]);
        assert_eq!(taken, vec![0, 2]);
        // votes against: no match whatever the boxes; fewer than fuse_min_votes: the overlap
        assert_eq!(match_strength(Some((40, 74)), || 1.0, &cfg), None);
        assert_eq!(match_strength(Some((3, 0)), || 0.3, &cfg), Some(0.3));
        assert_eq!(match_strength(Some((3, 0)), || 0.2, &cfg), None);
    }

    /// The candidates cover every floor the walk can lower to, for positive and negative best
    /// scores, and no more than the lower of the two sign cases needs.
    #[test]
    fn walk_reach_covers_every_floor() {
        use crate::score::score_cutoff;
        for (ratio, found) in [(0.7f32, 0.7f32), (0.9, 0.5), (0.5, 1.0), (0.9, 2.0)] {
            let reach = walk_reach(ratio, found);
            for best in [0.6f32, 0.05, -0.1, -0.9] {
                let cutoff = score_cutoff(best, ratio);
                for k in 0..=20 {
                    let s = cutoff + (best - cutoff) * k as f32 / 20.0;
                    let floor = score_cutoff(s, found.min(1.0));
                    assert!(
                        score_cutoff(best, reach) <= floor + 1e-6,
                        "ratio {ratio} found {found} best {best} s {s}"
                    );
                }
            }
            let f = found.min(1.0);
            let tight = [ratio * f, 2.0 - (2.0 - ratio) * (2.0 - f)];
            assert!(tight.iter().any(|t| (reach - t).abs() < 1e-6));
        }
        assert_eq!(walk_reach(0.9, 0.0), 0.9);
    }

    /// The footprint diameter of an upright box is the diagonal of its two horizontal extents,
    /// whatever its heading; a box lying on its side puts its long extent on the floor.
    #[test]
    fn horizontal_diameter_is_the_footprint_diagonal() {
        let up = Vector3::z();
        let chair =
            OrientedBox::axis_aligned(Point3::new(1.0, 2.0, 0.45), Vector3::new(0.44, 0.43, 0.9));
        let want = 0.44f64.hypot(0.43);
        assert!((horizontal_diameter(&chair, &up) - want).abs() < 1e-12);
        let turned = OrientedBox {
            rotation: *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 0.7).matrix(),
            ..chair
        };
        assert!((horizontal_diameter(&turned, &up) - want).abs() < 1e-12);
        let lying = OrientedBox {
            rotation: *nalgebra::Rotation3::from_axis_angle(
                &Vector3::x_axis(),
                0.5 * std::f64::consts::PI,
            )
            .matrix(),
            ..chair
        };
        assert!((horizontal_diameter(&lying, &up) - 0.44f64.hypot(0.9)).abs() < 1e-12);
    }

    /// Score first; among equal scores more views, then more points; then discovery order.
    #[test]
    fn ties_rank_the_better_supported_instance_first() {
        let mut v = [
            instance(0.5, &[(1, 40)]),          // a fragment of keyframe 1
            instance(0.5, &[(1, 300), (2, 5)]), // the object, seen twice
            instance(0.4, &[(3, 900), (4, 900), (5, 900)]),
            instance(0.5, &[(1, 41)]),
            instance(0.6, &[(6, 1)]),
            instance(0.5, &[(7, 40)]), // same support as the first: stays after it
        ];
        v.sort_by(rank_order);
        let order: Vec<(f32, KeyframeId, usize)> = v
            .iter()
            .map(|i| {
                let n = i.observations.iter().map(|o| o.camera_points.len()).sum();
                (i.score, i.observations[0].keyframe, n)
            })
            .collect();
        assert_eq!(
            order,
            vec![
                (0.6, 6, 1),
                (0.5, 1, 305),
                (0.5, 1, 41),
                (0.5, 1, 40),
                (0.5, 7, 40),
                (0.4, 3, 2700),
            ]
        );
    }
}
