//! One configuration for the whole pipeline, in TOML, with every parameter and its documented default.
//! `foundit config --print-default` prints it; a map folder keeps the configuration it was built with.

use serde::{Deserialize, Serialize};

/// Keyframe selection (DESIGN.md "Geometric mapping"; VGGT-SLAM `solver.py` defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyframeConfig {
    /// A frame becomes a keyframe when the mean tracked displacement from the last keyframe exceeds
    /// this many pixels (VGGT-SLAM: 50 px at 518 px width); 0 (or less) = every processed frame,
    /// and the tracker is not run (see [`Config::demo`]).
    pub min_disparity_px: f64,
    /// Corners tracked (Shi-Tomasi, VGGT-SLAM: 1000).
    pub max_corners: usize,
    /// Re-seed corners when fewer than this many survive tracking (VGGT-SLAM: 10).
    pub min_tracks: usize,
    /// Process every n-th input frame only (1 = all). The simulator renders 30 frames/s; 2 halves the
    /// rendering cost with no effect on keyframes at walking speed.
    pub frame_stride: usize,
}

impl KeyframeConfig {
    /// The keyframe selector's parameters (`gfm::keyframe`): these values, the tracker's
    /// defaults for the rest.
    pub fn selector_params(&self) -> gfm::keyframe::KeyframeParams {
        let defaults = gfm::keyframe::KeyframeParams::default();
        gfm::keyframe::KeyframeParams {
            min_disparity: self.min_disparity_px as f32,
            min_tracks: self.min_tracks,
            corners: gfm::keyframe::CornerParams {
                max_corners: self.max_corners,
                ..defaults.corners
            },
            ..defaults
        }
    }
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self {
            min_disparity_px: 50.0,
            max_corners: 1000,
            min_tracks: 10,
            frame_stride: 2,
        }
    }
}

/// Submaps and the geometric foundation model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SubmapConfig {
    /// New keyframes per submap (paper: 16).
    pub keyframes: usize,
    /// Confidence percentile below which points are dropped (VGGT-SLAM: 25).
    pub confidence_percentile: f64,
    /// Confidence percentile for back-projecting object masks (per submap). Lower than the map's
    /// [`SubmapConfig::confidence_percentile`]: a GFM's confidence falls with distance, so the map's
    /// 25th percentile removes whole far objects, while the memory's own outlier filters (mask
    /// erosion, statistical and small-cluster removal) clean what a low threshold lets through.
    pub object_confidence_percentile: f64,
    /// Pixel stride when turning depth into points for places and alignment (1 = every pixel).
    /// 4 keeps ~9,500 points per 518x294 frame, far more than tiles of 0.5 m need.
    pub point_stride: usize,
}

impl Default for SubmapConfig {
    fn default() -> Self {
        Self {
            keyframes: 16,
            confidence_percentile: 25.0,
            object_confidence_percentile: 5.0,
            point_stride: 4,
        }
    }
}

/// The SL(4) pose graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// Sigma of every coordinate of a between factor (VGGT-SLAM: 0.05), or of its 7 similarity
    /// coordinates when [`Self::between_shape_sigma`] is set.
    pub between_sigma: f64,
    /// Sigma of the 8 shape coordinates (stretch, shear, projective) of the between factors,
    /// consecutive and loop closures (`sl4_graph::between_noise`); 0 = `between_sigma` on all 15.
    ///
    /// A chained submap's shape relative to its predecessor is exact (each submap's projective
    /// camera of the shared frame carries that submap's distortion); its pose carries the
    /// model's drift. With the isotropic 0.05 each submap's shape prior
    /// ([`Self::shape_sigma_affine`]) bent it towards a similarity against the chain: on `foundit
    /// demo` the local shape of the map at the keyframes (stretch and shear of the estimated
    /// `world_from_camera` times the true `camera_from_world`, at the camera) varied by 17e-3 to
    /// 19e-3 rms over the keyframes of seeds 0 / 1 / 2, and by 1.8e-3 to 2.2e-3 with 0.002; what
    /// is left is the world's common shape, the mean of the submaps' distortions (3e-3 to 8e-3).
    /// The lateral error of small objects' surface points seen from within 3.5 m went 1.96 /
    /// 2.36 / 1.39 cm rms -> 1.71 / 1.11 / 1.27; object IoU 0.255 / 0.281 / 0.281 -> 0.273 /
    /// 0.305 / 0.303, strict recall of the objects other than the washers 0.864 / 0.889 / 0.871
    /// -> 0.877 / 0.917 / 0.914 (the 45 washers, 1 cm strict tolerance, moved with the world's
    /// common shape: 0.444 / 0.111 / 0.667 -> 0.711 / 0.378 / 0.089); ATE 1.96 / 1.58 / 1.63 ->
    /// 1.83 / 1.32 / 1.20 cm; rooms and paths held. All 15 at 0.002 (`between_sigma`, measured
    /// before `sl4_graph::ShapeResidual` took the shape at the frame origin) also stiffens the
    /// poses against loop closures: seed 2's lateral error went 1.28 -> 1.56 cm rms. Our choice:
    /// 0.002 (VGGT-SLAM has no such split).
    pub between_shape_sigma: f64,
    /// Sigma of the prior on the first submap (VGGT-SLAM: 1e-6).
    pub prior_sigma: f64,
    /// Huber threshold (whitened units) on loop-closure factors.
    pub loop_huber: f64,
    /// Levenberg-Marquardt iterations per optimization.
    pub max_iterations: usize,
    /// Loop candidates need an image-embedding cosine at least this high.
    pub loop_min_similarity: f32,
    /// ... and a camera-centre distance (in the current estimate) below this, in metres: retrieval
    /// by descriptor, then geometric verification by the alignment's inlier ratio.
    pub loop_max_distance_m: f64,
    /// Minimum inlier ratio of the 3D-3D alignment for a loop to be accepted.
    pub loop_min_inlier_ratio: f64,
    /// Most loop closures added per submap.
    pub loops_per_submap: usize,
    /// How consecutive submaps are aligned on their shared overlap frame.
    pub alignment: AlignmentMethod,
    /// Refine the geometry model's relative pose of a loop pair on the two depth maps (the ICP of
    /// [`MappingConfig::refine_keyframes`], same parameters) before the pair is verified. Off by
    /// default: on the demo (seed 0) it left the trajectory error unchanged (0.0651 m) for
    /// ~10 ms per submap.
    pub loop_refine_pair: bool,
    /// Shape prior of projective submaps (`sl4_graph::rigidity`): every submap gets a weak factor
    /// "this frame is metric up to a similarity" (`sl4_graph::ShapeResidual`, sigma
    /// `shape_sigma_affine` on its 6 stretch/shear entries and `shape_sigma_projective`, 1/m, on
    /// its 3 projective ones), and the first submap's anchor prior holds only its similarity part
    /// (`sl4_graph::SimilarityPriorResidual`, `prior_sigma`), so the world's shape is set by all
    /// submaps together instead of being the first submap's. 0 (either) = off: the anchor prior
    /// fixes all 15 degrees of freedom of the first submap (VGGT-SLAM).
    ///
    /// Defaults 0.05 and 0.007 (about 3x the simulator GFM's distortion: affine entries 1 %,
    /// projective 0.002). Measured on `foundit demo` seeds 0 / 1 / 2 (keyframe refinement then
    /// off), off -> on: ATE 0.080 -> 0.030, 0.045 -> 0.020, 0.072 -> 0.023 m; object strict
    /// recall 0.476 -> 0.587, 0.479 -> 0.504, 0.417 -> 0.565, IoU 0.202 -> 0.256, 0.222 -> 0.247,
    /// 0.182 -> 0.260; rooms and paths still >= 0.85 and 6/6. Seed 0 with 0.015 / 0.002: ATE
    /// 0.032, strict 0.579, paths 4/6; with 0.15 / 0.02: ATE 0.029, strict 0.556.
    pub shape_sigma_affine: f64,
    /// See [`GraphConfig::shape_sigma_affine`].
    pub shape_sigma_projective: f64,
}

/// Between-submap alignment on the shared overlap frame (VGGT-SLAM).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AlignmentMethod {
    /// VGGT-SLAM 2.0: each submap's projective camera map of the overlap frame is known; only the
    /// depth scale between the two GFM runs is estimated (median ratio over pixels confident in
    /// both, with fall-backs): `H = P_prev diag(s, s, s, 1) P_curr^-1`.
    ScaleOnly,
    /// VGGT-SLAM 1.0: a full 15-DoF homography from the overlap frame's 3D-3D matches (5-point
    /// DLT, RANSAC and a refit). Its projective row is weakly observed from one frustum, so it
    /// drifts faster; kept for comparison.
    Homography,
}

impl GraphConfig {
    /// [`Self::between_shape_sigma`] as the between factors take it (`None` when 0; a negative or
    /// non-finite value reaches `sl4_graph::between_noise`, which rejects it).
    pub fn shape_sigma(&self) -> Option<f64> {
        (self.between_shape_sigma != 0.0).then_some(self.between_shape_sigma)
    }
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            between_sigma: 0.05,
            between_shape_sigma: 0.002,
            prior_sigma: 1e-6,
            loop_huber: 1.345,
            max_iterations: 30,
            loop_min_similarity: 0.9,
            loop_max_distance_m: 2.0,
            loop_min_inlier_ratio: 0.5,
            loops_per_submap: 2,
            alignment: AlignmentMethod::ScaleOnly,
            loop_refine_pair: false,
            shape_sigma_affine: 0.05,
            shape_sigma_projective: 0.007,
        }
    }
}

/// Mapping settings that are not the graph's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MappingConfig {
    /// Camera height above the ground (m): fixes the metric scale and the gravity direction of the
    /// first submap from its ground-plane fit (the simulator's robot: 0.9 m).
    pub camera_height_m: f64,
    /// Refine the GFM's keyframe poses inside each submap by aligning every keyframe's depth to
    /// its predecessor's, and to keyframes farther along ([`MappingConfig::refine_skips`])
    /// (point-to-plane ICP on block points, `sl4_graph::icp`), the submap's first frame held
    /// fixed ([`crate::pipeline::refine_keyframe_poses`]). Projective maps only; a submap whose
    /// relative keyframe poses are not rigid is left as the GFM gave it.
    ///
    /// On by default. Measured on `foundit demo` seeds 0 / 1 / 2 with the shape prior (off ->
    /// on, consecutive pairs only): ATE 0.030 -> 0.019, 0.020 -> 0.016, 0.023 -> 0.016 m;
    /// within-submap keyframe error (RMS, seed 0) 13 -> 6 mm and 4.4 -> 3.4 mrad; object strict
    /// recall 0.587 -> 0.825, 0.504 -> 0.513, 0.565 -> 0.730 (the heart's 5 cm washers, a third
    /// of the objects, need about 1 cm: Clio's containment test ignores the box rotation); about
    /// 5.5 ms per submap. Before the shape prior the first submap's distortion dominated and it
    /// did not pay (ATE 0.078 -> 0.065 m, strict recall 0.381 -> 0.333 on seed 0).
    pub refine_keyframes: bool,
    /// Block size (pixels) of the points the refinement aligns (each the mean of the block's
    /// pixels, sampled every [`MappingConfig::refine_pixel_step`]).
    pub refine_block: usize,
    /// Pixel step inside a block (1 = every pixel).
    pub refine_pixel_step: usize,
    /// Every n-th block of the moving frame takes part in its alignment (in both directions).
    pub refine_source_step: usize,
    /// Gauss-Newton iterations of one consecutive keyframe pair's alignment at most. Default 3:
    /// with the skip edges' pose graph on depth alone, 4 gave the same relative-pose error on the refinement
    /// test (5.05 mm, 2.37 mrad against 5.08 mm, 2.36 mrad with 3) for about 0.5 ms more per
    /// submap.
    pub refine_iterations: usize,
    /// Sigma of a block point along its normal, relative to its depth. Larger than the depth
    /// noise of a block mean: neighbouring residuals are correlated (shared normals, blocks that
    /// straddle small parts), so the data's information is discounted.
    pub refine_point_sigma: f64,
    /// Sigma (rad) of the GFM's relative rotation between consecutive keyframes: the prior the
    /// alignment starts from and falls back to where the depth leaves a direction unobserved
    /// (set near the simulator's GFM-oracle drift, 1 mrad per frame; a calibration of the GFM).
    pub refine_prior_rotation: f64,
    /// Sigma of the GFM's relative translation between consecutive keyframes, relative to the
    /// median depth of the pair (the submap's unit is arbitrary).
    pub refine_prior_translation: f64,
    /// Skip edges of the refinement: keyframe `j` is also aligned to keyframe `j + k` for each
    /// `k` listed (values below 2 are ignored) and each `j` that is a multiple of `k`, and the
    /// submap's relative poses are solved as a pose graph over all alignments
    /// ([`crate::pipeline::refine_keyframe_poses`]); empty: the consecutive alignments are
    /// chained. Default `[2, 4, 8, 16]`: 15 more alignments on a submap of 17 keyframes, every
    /// keyframe at most 4 alignments from the first instead of up to 16.
    ///
    /// Measured on depth alone (before [`MappingConfig::refine_photometric_weight`]) on the
    /// refinement test (3 submaps of the sim apartment, seed 0,
    /// `tests/integration/refine.rs`), chained -> default: RMS error of the relative keyframe
    /// poses 5.66 -> 5.08 mm, 3.79 -> 2.36 mrad (`[2, 4, 8]` 2.40, `[4, 8, 16]` 2.54, denser sets
    /// down to 2.32 mrad). On `foundit demo` seeds 0 / 1 / 2: ATE 1.83 -> 1.54, 1.32 -> 1.11,
    /// 1.20 -> 1.03 cm; IoU 0.335 -> 0.353, 0.416 -> 0.437, 0.372 -> 0.386; weak recall 0.929 ->
    /// 0.937, 0.949 -> 0.957, 0.878 -> 0.896; strict recall 0.889 -> 0.929, 0.786 -> 0.838,
    /// 0.600 -> 0.574 (the heart's washers, whose strict match needs their in-plane position to
    /// 1 cm); rooms and paths still met. Cost (criterion, `benches/refine.rs`): 5.3 -> 8.0 ms per
    /// submap.
    pub refine_skips: Vec<usize>,
    /// Gauss-Newton iterations of one skip pair's alignment at most. It starts from the chained
    /// consecutive alignments, already within a few mrad. Default 2: on the refinement test
    /// (depth alone) 1 gave 2.54 mrad for 6.4 ms per submap, 2 gives 2.36 mrad for 8.0 ms; on
    /// `foundit demo` 1 gave ATE 1.59, 1.12, 1.05 cm and IoU 0.348, 0.434, 0.383 (seeds 0 / 1 /
    /// 2), 2 is better on each.
    pub refine_skip_iterations: usize,
    /// Weight of the photometric term in the refinement's alignments (`sl4_graph::icp`, module
    /// doc): each keyframe's image (luma, halved and smoothed) joins its depth, and the residual
    /// `I_t(π(T q)) - I_s` of textured pixels fixes what the depth leaves weakly observed (a wall
    /// slides along itself; a small rotation trades for a sideways move). 0 = depth only, as
    /// before (loop pairs, `GraphConfig::loop_refine_pair`, always use depth only).
    ///
    /// Default 0.25 (the term's information discounted for the samples' shared smoothing). On
    /// the refinement test (`tests/integration/refine.rs`) depth only -> 0.25: RMS error of the
    /// relative keyframe poses 5.08 -> 1.69 mm, 2.36 -> 0.73 mrad. On `foundit demo` seeds
    /// 0 / 1 / 2 / 3 / 4 / 5: ATE 1.54 / 1.11 / 1.03 / 1.59 / 1.16 / 1.44 -> 1.36 / 0.80 /
    /// 0.68 / 1.05 / 0.75 / 0.84 cm (mean 1.31 -> 0.91); strict recall 0.929 / 0.846 / 0.574 /
    /// 0.720 / 0.937 / 0.621 -> 0.913 / 0.821 / 0.913 / 0.784 / 0.952 / 0.931; IoU 0.353 /
    /// 0.438 / 0.386 / 0.357 / 0.436 / 0.370 -> 0.393 / 0.446 / 0.433 / 0.364 / 0.447 / 0.426;
    /// rooms' recall up to 0.031 lower (seed 0: 0.900 -> 0.869), paths unchanged. Weight 1.0 (seeds 0 / 1 / 2, before the
    /// image was halved) gave ATE 1.28 / 0.88 / 0.78 cm, a little worse than 0.25 then (1.27 /
    /// 0.88 / 0.69). Cost (criterion, `benches/refine.rs`, three submaps): 9.6 -> 16.9 ms per
    /// submap (the image's halving and smoothing about half of it, the residuals the rest).
    pub refine_photometric_weight: f64,
    /// Smallest smoothed intensity gradient (per pixel, intensity in `[0, 1]`) of a photometric
    /// sample (`sl4_graph::icp::IcpParams::photo_min_gradient`).
    pub refine_photometric_min_gradient: f64,
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            camera_height_m: 0.9,
            refine_keyframes: true,
            refine_block: 8,
            refine_pixel_step: 2,
            refine_source_step: 1,
            refine_iterations: 3,
            refine_point_sigma: 0.005,
            refine_prior_rotation: 0.001,
            refine_prior_translation: 0.001,
            refine_skips: vec![2, 4, 8, 16],
            refine_skip_iterations: 2,
            refine_photometric_weight: 0.25,
            refine_photometric_min_gradient: 0.003,
        }
    }
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Keyframe selection.
    pub keyframes: KeyframeConfig,
    /// Submaps and GFM output filtering.
    pub submap: SubmapConfig,
    /// Mapping anchor.
    pub mapping: MappingConfig,
    /// The SL(4) pose graph.
    pub graph: GraphConfig,
    /// Places layer (crate `places`, its documented defaults).
    pub places: places::Params,
    /// Region queries (crate `regions`).
    pub regions: regions::Params,
    /// Object queries (crate `memory`).
    pub memory: memory::QueryConfig,
}

impl Default for Config {
    fn default() -> Self {
        Self {
            keyframes: KeyframeConfig::default(),
            submap: SubmapConfig::default(),
            mapping: MappingConfig::default(),
            graph: GraphConfig::default(),
            places: places::Params::default(),
            regions: regions::Params::default(),
            // The memory's own defaults (64 calls at most) with a deeper walk: keyframes are taken
            // every ~50 px of flow, so a small object is often far down the candidates (which see
            // it too small or too far to segment at the top). The similarity cutoff is 0.7 of the
            // best (the memory's: 0.9) and the walk stops after 64 empty calls (the memory's: 20).
            // On `foundit demo` seeds 0 / 1 / 2, 0.8 and 20 ->
            // 0.7 and 40: strict recall 0.825 -> 0.865, 0.513 -> 0.564, 0.730 -> 0.765; weak
            // recall 0.873 -> 0.913, 0.530 -> 0.829, 0.896 -> 0.922 (seed 1's washers of the heart
            // first show at candidate 239, beyond the old cutoff); segmenter calls over the
            // demo's queries 689 -> 1370, 607 -> 1216, 540 -> 1137 (an absent concept costs 40).
            // The empty-run stop is now the call cap itself (64 empty calls; the walk ends at 64
            // calls either way): on seed 3 the heart's views rank below 40 empty ones and no
            // washer was found; 40 -> 64 there: strict recall 0.504 -> 0.720, weak 0.536 ->
            // 0.888, IoU 0.311 -> 0.357. Seeds 0 and 2 are unchanged, seed 1 strict 0.838 ->
            // 0.846, weak 0.957 -> 0.966, IoU 0.437 -> 0.438; segmenter calls 1585 -> 1735,
            // 1394 -> 1572, 1332 -> 1489 (an absent concept costs 64).
            // Once a query is found, the walk goes on to 0.7 of the first detection's similarity
            // (`found_score_ratio`; the memory's: off): the best views for a small object often
            // show what stands around it. Seeds 0 / 1 / 2, off -> 0.7: strict recall 0.873 ->
            // 0.889, 0.786 -> 0.786, 0.600 -> 0.600; weak recall 0.913 -> 0.929, 0.949, 0.878
            // unchanged; IoU 0.329 -> 0.335, 0.416, 0.372 unchanged (seed 0's second desk: its two
            // monitors rank at 0.404, just below 0.7 of the best view, 0.578, which shows none);
            // segmenter calls 1541 -> 1601, 1387 -> 1393, 1331 -> 1331.
            //
            // Depth: the GFM's depth is noisy from pixel to pixel (the sim's oracle: 1 % of the
            // depth, 2 cm at 2 m), so each sampled pixel takes the depth of a plane fitted to its
            // 9 x 9 window (`cloud.plane_depth`, `cloud.depth_edge_window` 4; the memory's: off,
            // 5 x 5), and a box is at least 3 cm along every axis (`min_extent_m`; the memory's:
            // 1 cm, the sim's thinnest part): a part seen from one side gets a box 3 cm deep behind
            // its seen surface, about twice the map's own error (ATE 1.2 to 1.8 cm), where a 1 cm
            // box sits wholly in front of or behind the part it was cut from. On `foundit demo`
            // seeds 0 / 1 / 2 (the same maps, queries only), off and 1 cm -> on and 3 cm: IoU
            // 0.273 -> 0.324, 0.305 -> 0.416, 0.303 -> 0.372; strict recall 0.817 -> 0.873, 0.709
            // -> 0.786, 0.591 -> 0.600; weak recall 0.921 -> 0.913, 0.966 -> 0.949, 0.939 ->
            // 0.878. Without the heart's 45 washers (their 1 cm thickness against the map's 1 to
            // 2 cm error), IoU 0.396 -> 0.462, 0.460 -> 0.544, 0.465 -> 0.575 and strict recall
            // 0.877 -> 0.914, 0.917 -> 0.917, 0.914 -> 0.901. The plane depth with a 1 cm floor
            // gave IoU 0.314, 0.416, 0.375, strict recall 0.833, 0.778, 0.557 and weak recall
            // 0.873, 0.940, 0.765 (thin boxes offset along a washer's normal by more than their
            // thickness do not overlap it at all); 2 cm lay between; a 7 x 7 window gave IoU
            // 0.325, 0.407, 0.379 and strict recall 0.857, 0.752, 0.557.
            memory: memory::QueryConfig {
                min_score_ratio: 0.7,
                found_score_ratio: 0.7,
                max_consecutive_empty: 64,
                min_extent_m: 0.03,
                cloud: memory::cloud::CloudParams {
                    plane_depth: true,
                    depth_edge_window: 4,
                    ..memory::cloud::CloudParams::default()
                },
                ..memory::QueryConfig::default()
            },
        }
    }
}

/// Errors reading a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The TOML is malformed or names an unknown key.
    #[error("{path}: {source}")]
    Toml {
        /// File.
        path: String,
        /// Cause.
        #[source]
        source: toml::de::Error,
    },
    /// A setting is outside its valid range ([`Config::validate`]).
    #[error("{path}: {key} = {value} is invalid: {why}")]
    Invalid {
        /// File (`"configuration"` for one built in code).
        path: String,
        /// The setting, `table.key`.
        key: String,
        /// Its value.
        value: String,
        /// The valid range, or the crate's reason.
        why: String,
    },
}

impl Config {
    /// The default configuration as TOML (what `foundit config --print-default` prints).
    pub fn default_toml() -> String {
        toml::to_string_pretty(&Config::default()).unwrap_or_default()
    }

    /// The configuration of `foundit demo`: the defaults, with every processed frame of the
    /// simulator's trajectory a keyframe (`keyframes.min_disparity_px = 0`, with the default
    /// `frame_stride` 2: every second frame).
    ///
    /// The simulated robot moves about 45 px per processed frame, so VGGT-SLAM's 50 px takes
    /// about every 1.7th one. Measured on `foundit demo` seeds 0 / 1 / 2, 50 px -> 0: keyframes
    /// 906 / 799 / 812 -> 1,566 / 1,442 / 1,490 (submaps 57 / 50 / 51 -> 98 / 91 / 94), paths
    /// 4/6, 4/6, 6/6 -> 6/6 on all three (with fewer views, tiles reached under table edges: on
    /// seed 0 the places nearest the kitchen's centre), object strict recall 0.627 / 0.863 /
    /// 0.861 -> 0.889 / 0.786 / 0.600 and IoU 0.339 / 0.393 / 0.382 -> 0.335 / 0.416 / 0.372
    /// (the heart's washers, a third of the objects, decide strict recall by a few millimetres
    /// either way), rooms >= 0.85 both ways. Until the tracker's input scale was fixed
    /// (`crate::source::gray`) every processed frame lost its tracks and became a keyframe, so 0
    /// keeps the keyframes every earlier demo figure was measured on. With 0 the tracker is not
    /// run: the demo (seed 0, alone on the 2-core machine) took 101.6 s with it, 91.7 s without.
    pub fn demo() -> Self {
        let mut c = Self::default();
        c.keyframes.min_disparity_px = 0.0;
        c
    }

    /// Parses TOML; keys not given keep their defaults, unknown keys and values out of range
    /// ([`Self::validate`]) are an error. The file is
    /// merged table by table onto [`Config::default`], so a partial table (`[memory]` with one
    /// key) keeps this configuration's defaults for the rest, not the crate's.
    pub fn from_toml(text: &str, path: &str) -> Result<Self, ConfigError> {
        Self::from_toml_over(text, path, &Config::default())
    }

    /// [`Self::from_toml`] merged onto `base` instead of the defaults (`foundit demo --config`
    /// overlays [`Config::demo`]).
    pub fn from_toml_over(text: &str, path: &str, base: &Config) -> Result<Self, ConfigError> {
        let err = |source| ConfigError::Toml {
            path: path.to_string(),
            source,
        };
        let user: toml::Table = toml::from_str(text).map_err(err)?;
        let config: Self = match toml::Value::try_from(base.clone()) {
            Ok(toml::Value::Table(mut t)) => {
                merge(&mut t, user);
                toml::Value::Table(t).try_into().map_err(err)?
            }
            _ => toml::from_str(text).map_err(err)?,
        };
        config.validate().map_err(|e| match e {
            ConfigError::Invalid {
                key, value, why, ..
            } => ConfigError::Invalid {
                path: path.to_string(),
                key,
                value,
                why,
            },
            other => other,
        })?;
        Ok(config)
    }

    /// Checks every setting against its valid range, so that a typo'd value is refused when the
    /// configuration is read rather than silently changing a map (a NaN sigma, a percentile of
    /// 150, a camera below the floor). Counts and strides are at least 1; sigmas, the Huber
    /// threshold and the camera height finite and `> 0`; weights, gradients and the shape
    /// sigmas (0 = off) finite and `>= 0`; percentiles in `[0, 100]`; the loop gates in their
    /// ranges (the distance may be infinite). The `[places]`, `[regions]` and `[memory]` tables
    /// are checked by their crates' `validate`.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the first setting out of range (`path` "configuration").
    pub fn validate(&self) -> Result<(), ConfigError> {
        use Range::*;
        let (k, s, m, g) = (&self.keyframes, &self.submap, &self.mapping, &self.graph);
        #[rustfmt::skip]
        let reals: [(&str, f64, Range); 18] = [
            ("keyframes.min_disparity_px", k.min_disparity_px, Finite),
            ("submap.confidence_percentile", s.confidence_percentile, Percent),
            ("submap.object_confidence_percentile", s.object_confidence_percentile, Percent),
            ("mapping.camera_height_m", m.camera_height_m, Positive),
            ("mapping.refine_point_sigma", m.refine_point_sigma, Positive),
            ("mapping.refine_prior_rotation", m.refine_prior_rotation, Positive),
            ("mapping.refine_prior_translation", m.refine_prior_translation, Positive),
            ("mapping.refine_photometric_weight", m.refine_photometric_weight, NonNegative),
            ("mapping.refine_photometric_min_gradient", m.refine_photometric_min_gradient, NonNegative),
            ("graph.between_sigma", g.between_sigma, Positive),
            ("graph.between_shape_sigma", g.between_shape_sigma, NonNegative),
            ("graph.prior_sigma", g.prior_sigma, Positive),
            ("graph.loop_huber", g.loop_huber, Positive),
            ("graph.loop_min_similarity", f64::from(g.loop_min_similarity), Cosine),
            ("graph.loop_max_distance_m", g.loop_max_distance_m, Distance),
            ("graph.loop_min_inlier_ratio", g.loop_min_inlier_ratio, Unit),
            ("graph.shape_sigma_affine", g.shape_sigma_affine, NonNegative),
            ("graph.shape_sigma_projective", g.shape_sigma_projective, NonNegative),
        ];
        let counts: [(&str, usize); 10] = [
            ("keyframes.max_corners", k.max_corners),
            ("keyframes.frame_stride", k.frame_stride),
            ("submap.keyframes", s.keyframes),
            ("submap.point_stride", s.point_stride),
            ("mapping.refine_block", m.refine_block),
            ("mapping.refine_pixel_step", m.refine_pixel_step),
            ("mapping.refine_source_step", m.refine_source_step),
            ("mapping.refine_iterations", m.refine_iterations),
            ("mapping.refine_skip_iterations", m.refine_skip_iterations),
            ("graph.max_iterations", g.max_iterations),
        ];
        let invalid = |key: &str, value: String, why: String| ConfigError::Invalid {
            path: "configuration".into(),
            key: key.into(),
            value,
            why,
        };
        if let Some((key, v, range)) = reals.iter().find(|(_, v, r)| !r.holds(*v)) {
            return Err(invalid(key, v.to_string(), range.why().into()));
        }
        if let Some((key, v)) = counts.iter().find(|c| c.1 == 0) {
            return Err(invalid(key, v.to_string(), "must be at least 1".into()));
        }
        let table =
            |key: &str, e: &dyn std::fmt::Display| invalid(key, "(table)".into(), e.to_string());
        self.places.validate().map_err(|e| table("places", &e))?;
        self.regions.validate().map_err(|e| table("regions", &e))?;
        self.memory.validate().map_err(|e| table("memory", &e))?;
        Ok(())
    }

    /// Reads a TOML file.
    pub fn load(path: &std::path::Path) -> Result<Self, ConfigError> {
        Self::load_over(path, &Config::default())
    }

    /// Reads a TOML file merged onto `base` ([`Self::from_toml_over`]).
    pub fn load_over(path: &std::path::Path, base: &Config) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_over(&text, &path.display().to_string(), base)
    }
}

/// The valid range of a real setting ([`Config::validate`]).
#[derive(Debug, Clone, Copy)]
enum Range {
    /// Any finite value.
    Finite,
    /// Finite and `> 0` (sigmas, thresholds, heights).
    Positive,
    /// Finite and `>= 0` (weights; 0 = off).
    NonNegative,
    /// In `[0, 100]`.
    Percent,
    /// In `[0, 1]`.
    Unit,
    /// In `[-1, 1]`.
    Cosine,
    /// `>= 0`, infinity included (no gate).
    Distance,
}

impl Range {
    fn holds(self, v: f64) -> bool {
        match self {
            Range::Finite => v.is_finite(),
            Range::Positive => v.is_finite() && v > 0.0,
            Range::NonNegative => v.is_finite() && v >= 0.0,
            Range::Percent => (0.0..=100.0).contains(&v),
            Range::Unit => (0.0..=1.0).contains(&v),
            Range::Cosine => (-1.0..=1.0).contains(&v),
            Range::Distance => v >= 0.0,
        }
    }

    fn why(self) -> &'static str {
        match self {
            Range::Finite => "must be finite",
            Range::Positive => "must be finite and > 0",
            Range::NonNegative => "must be finite and >= 0",
            Range::Percent => "must be in [0, 100]",
            Range::Unit => "must be in [0, 1]",
            Range::Cosine => "must be in [-1, 1]",
            Range::Distance => "must be >= 0 (inf: no gate)",
        }
    }
}

/// Overlays `top` onto `base`, recursing into tables present in both.
fn merge(base: &mut toml::Table, top: toml::Table) {
    for (k, v) in top {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(t)) => merge(b, t),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_round_trips_through_toml() {
        let text = Config::default_toml();
        assert!(text.contains("min_disparity_px"));
        let back = Config::from_toml(&text, "default").expect("parse");
        assert_eq!(back, Config::default());
    }

    #[test]
    fn the_selector_gets_the_keyframe_settings() {
        let k = KeyframeConfig {
            min_disparity_px: 30.0,
            max_corners: 250,
            min_tracks: 7,
            frame_stride: 3,
        };
        let p = k.selector_params();
        assert_eq!(p.min_disparity, 30.0);
        assert_eq!(p.corners.max_corners, 250);
        assert_eq!(p.min_tracks, 7);
        let d = gfm::keyframe::KeyframeParams::default();
        assert_eq!(
            (p.lk, p.corners.min_distance),
            (d.lk, d.corners.min_distance)
        );
    }

    #[test]
    fn a_file_overlays_the_demo_configuration() {
        let demo = Config::demo();
        assert_eq!(demo.keyframes.min_disparity_px, 0.0);
        // a file without [keyframes] keeps the demo's keyframes, and its own keys win
        let c = Config::from_toml_over("[submap]\nkeyframes = 8\n", "t", &demo).expect("parse");
        assert_eq!(c.keyframes, demo.keyframes);
        assert_eq!(c.submap.keyframes, 8);
        let c = Config::from_toml_over("[keyframes]\nmin_disparity_px = 50.0\n", "t", &demo)
            .expect("parse");
        assert_eq!(c, Config::default());
        // the plain parse overlays the defaults
        let c = Config::from_toml("[submap]\nkeyframes = 8\n", "t").expect("parse");
        assert_eq!(c.keyframes, KeyframeConfig::default());
    }

    #[test]
    fn values_out_of_range_are_refused_with_their_key() {
        Config::default()
            .validate()
            .expect("the defaults are valid");
        Config::demo()
            .validate()
            .expect("the demo's configuration is valid");
        for (toml, key) in [
            ("[submap]\nkeyframes = 0\n", "submap.keyframes"),
            ("[submap]\npoint_stride = 0\n", "submap.point_stride"),
            (
                "[submap]\nconfidence_percentile = 150.0\n",
                "submap.confidence_percentile",
            ),
            ("[keyframes]\nframe_stride = 0\n", "keyframes.frame_stride"),
            (
                "[mapping]\ncamera_height_m = -0.9\n",
                "mapping.camera_height_m",
            ),
            (
                "[mapping]\nrefine_point_sigma = nan\n",
                "mapping.refine_point_sigma",
            ),
            ("[mapping]\nrefine_block = 0\n", "mapping.refine_block"),
            ("[graph]\nbetween_sigma = 0.0\n", "graph.between_sigma"),
            (
                "[graph]\nloop_max_distance_m = nan\n",
                "graph.loop_max_distance_m",
            ),
            (
                "[graph]\nloop_min_similarity = 1.5\n",
                "graph.loop_min_similarity",
            ),
            ("[places]\ntile_size = -0.5\n", "places"),
            ("[regions]\nmax_region_fraction = 0.0\n", "regions"),
            ("[regions.propagation]\ntol = nan\n", "regions"),
            ("[memory]\nmin_extent_m = nan\n", "memory"),
            ("[memory.cloud]\nmin_cluster_fraction = 2.0\n", "memory"),
        ] {
            match Config::from_toml(toml, "bad.toml") {
                Err(ConfigError::Invalid { path, key: k, .. }) => {
                    assert_eq!((path.as_str(), k.as_str()), ("bad.toml", key), "{toml}");
                }
                other => panic!("{toml}: expected Invalid, got {other:?}"),
            }
        }
        // the edges of the ranges are valid: no loop gate, weights and shape priors off
        let c = Config::from_toml(
            "[graph]\nloop_max_distance_m = inf\nbetween_shape_sigma = 0.0\n\
             [mapping]\nrefine_photometric_weight = 0.0\n[submap]\nconfidence_percentile = 0.0\n",
            "edges.toml",
        )
        .expect("edges of the ranges");
        assert!(c.graph.loop_max_distance_m.is_infinite());
        // a configuration built in code is checked too
        let mut c = Config::default();
        c.submap.keyframes = 0;
        let e = c.validate().expect_err("no keyframes per submap");
        assert!(e.to_string().contains("submap.keyframes"), "{e}");
    }

    #[test]
    fn partial_and_unknown_keys() {
        let c = Config::from_toml("[submap]\nkeyframes = 8\n", "t").expect("parse");
        assert_eq!(c.submap.keyframes, 8);
        assert_eq!(c.graph, GraphConfig::default());
        // every nested table may be partial, down to the crates' own parameter structs
        let c = Config::from_toml(
            "[memory]\nmax_consecutive_empty = 9\n[memory.cloud]\nerode_radius = 3\n\
             [regions]\nmin_size = 7\n[regions.gmm]\nmax_iter = 11\n\
             [places]\ntile_size = 0.4\n",
            "t",
        )
        .expect("partial nested tables");
        assert_eq!(c.memory.max_consecutive_empty, 9);
        assert_eq!(c.memory.cloud.erode_radius, 3);
        assert_eq!(
            c.memory.min_score_ratio,
            Config::default().memory.min_score_ratio
        );
        assert_eq!(c.regions.min_size, 7);
        assert_eq!(c.regions.gmm.max_iter, 11);
        assert_eq!(c.places.tile_size, 0.4);
        let err =
            Config::from_toml("[submap]\nkeyframez = 8\n", "t.toml").expect_err("unknown key");
        assert!(err.to_string().contains("t.toml"));
    }
}
