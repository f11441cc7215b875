//! The crate's single error type.

use crate::SubmapId;

/// Everything that can go wrong in the places layer.
///
/// Every fallible operation leaves the [`crate::PlacesLayer`] unchanged when it returns an error.
#[derive(Debug, thiserror::Error)]
pub enum PlacesError {
    /// Fewer points than the plane fit needs.
    #[error("plane fit needs at least {needed} ground points, got {got}")]
    TooFewPoints {
        /// Points given (after dropping non-finite ones).
        got: usize,
        /// Minimum required ([`crate::PlaneFitParams::min_points`]).
        needed: usize,
    },
    /// No plane hypothesis gathered enough inliers.
    #[error(
        "no plane consensus: best hypothesis has {best_inliers} of {sampled} sampled points within the threshold, need {needed}"
    )]
    NoConsensus {
        /// Inliers of the best hypothesis (in the RANSAC sample).
        best_inliers: usize,
        /// Size of the RANSAC sample.
        sampled: usize,
        /// Inliers required.
        needed: usize,
    },
    /// The points (or the consensus set) lie on a line or at one point: no unique plane.
    #[error("ground points are collinear (eigenvalue ratio {ratio:.3e}): no unique plane")]
    Collinear {
        /// Ratio of the second-largest to the largest eigenvalue of the scatter matrix.
        ratio: f64,
    },
    /// A point coordinate was NaN or infinite.
    #[error("{what}: point {index} is not finite")]
    NonFinitePoint {
        /// Which input held the point.
        what: &'static str,
        /// Index of the offending point.
        index: usize,
    },
    /// A `world_from_submap` matrix that cannot be applied projectively.
    #[error("invalid world_from_submap for submap {submap:?}: {reason}")]
    InvalidTransform {
        /// The submap concerned.
        submap: SubmapId,
        /// What is wrong with it.
        reason: String,
    },
    /// A submap id that is already in the layer.
    #[error("submap {0:?} is already integrated")]
    DuplicateSubmap(SubmapId),
    /// A submap id that is not in the layer.
    #[error("submap {0:?} is not in the layer")]
    UnknownSubmap(SubmapId),
    /// A parameter outside its valid range.
    #[error("invalid parameter {name}: {reason}")]
    InvalidParams {
        /// Parameter name.
        name: &'static str,
        /// Why it is invalid.
        reason: String,
    },
    /// A place id that is not (or no longer) in the graph.
    #[error("place {0:?} is not in the graph")]
    UnknownPlace(crate::PlaceId),
    /// Reading or writing a saved layer failed.
    #[error("i/o error on {path}: {source}")]
    Io {
        /// The file concerned.
        path: std::path::PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A saved layer could not be (de)serialized.
    #[error("serialization: {0}")]
    Serde(#[from] serde_json::Error),
    /// A loaded file is internally inconsistent.
    #[error("corrupt saved layer: {0}")]
    Corrupt(String),
}
