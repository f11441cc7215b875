//! The crate's single error type.

use std::path::PathBuf;

/// Everything that can go wrong in `sim`: bad parameters, unreachable targets, I/O and parse failures.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A world needs at least one room.
    #[error("room count must be at least 1 (got 0)")]
    ZeroRooms,
    /// More rooms than the generator has layouts for.
    #[error("room count {got} exceeds the maximum of {max}")]
    TooManyRooms {
        /// Requested count.
        got: usize,
        /// Largest supported count.
        max: usize,
    },
    /// A size or other parameter is negative, zero where it must be positive, or not finite.
    #[error("parameter `{name}` = {value} is invalid: {reason}")]
    BadParameter {
        /// Parameter name.
        name: &'static str,
        /// Offending value.
        value: f64,
        /// What is required.
        reason: &'static str,
    },
    /// The horizontal field of view is outside the supported range.
    #[error("horizontal field of view {hfov_deg} deg is outside [{min_deg}, {max_deg}] deg")]
    FovOutOfRange {
        /// Requested field of view (degrees).
        hfov_deg: f64,
        /// Smallest allowed (degrees).
        min_deg: f64,
        /// Largest allowed (degrees).
        max_deg: f64,
    },
    /// Image sizes of inputs disagree or are zero.
    #[error("size mismatch: {0}")]
    SizeMismatch(String),
    /// The trajectory planner found no collision-free path between two targets.
    #[error("no collision-free path from {from} to {to}")]
    Unreachable {
        /// Where the path starts (description).
        from: String,
        /// Where it should end (description).
        to: String,
    },
    /// Reading or writing a file failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// File involved.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// YAML (de)serialization failed.
    #[error("YAML error: {0}")]
    Yaml(#[from] serde_norway::Error),
    /// JSON (de)serialization failed.
    #[error("JSON error: {0}")]
    Json(#[from] serde_json::Error),
    /// PNG encoding failed.
    #[error("PNG error: {0}")]
    Png(#[from] png::EncodingError),
    /// A file parsed but its content is invalid.
    #[error("invalid content in {path}: {reason}")]
    Parse {
        /// File involved.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
}

impl SimError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        SimError::Io {
            path: path.into(),
            source,
        }
    }
}
