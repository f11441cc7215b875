//! The crate's one error type.

use std::path::PathBuf;

/// Boxed error returned by a model behind one of the crate's traits
/// ([`crate::ImageEncoder`], [`crate::TextEncoder`], [`crate::Segmenter`]).
pub type ModelError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Everything that can go wrong in this crate. Bad input never corrupts what is already stored.
#[derive(Debug, thiserror::Error)]
pub enum MemoryError {
    /// An operating-system I/O error on `path`.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file or folder involved.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON document could not be read or written.
    #[error("JSON error in {what}: {source}")]
    Json {
        /// What was being (de)serialized.
        what: String,
        /// The underlying error.
        #[source]
        source: serde_json::Error,
    },
    /// A YAML document (Clio tasks / predictions) could not be parsed.
    #[error("YAML error in {what}: {source}")]
    Yaml {
        /// What was being parsed.
        what: String,
        /// The underlying error.
        #[source]
        source: serde_norway::Error,
    },
    /// A PNG could not be encoded or decoded.
    #[error("PNG error in {path}: {message}")]
    Png {
        /// The file involved.
        path: PathBuf,
        /// The encoder's / decoder's message.
        message: String,
    },
    /// Two sizes that must agree do not.
    #[error("size mismatch in {what}: expected {expected}, got {actual}")]
    SizeMismatch {
        /// What was being checked.
        what: &'static str,
        /// The size required.
        expected: usize,
        /// The size given.
        actual: usize,
    },
    /// A value that must be finite is NaN or infinite (or an embedding has zero norm).
    #[error("non-finite or degenerate value in {what}")]
    NonFinite {
        /// What was being checked.
        what: &'static str,
    },
    /// A parameter is outside its valid range.
    #[error("invalid {what}: {message}")]
    Invalid {
        /// What was being checked.
        what: &'static str,
        /// Why it is invalid.
        message: String,
    },
    /// A file ended before its declared content.
    #[error("truncated file {path}: {message}")]
    Truncated {
        /// The file involved.
        path: PathBuf,
        /// What was missing.
        message: String,
    },
    /// A file is not in the expected format or version.
    #[error("bad format in {path}: {message}")]
    Format {
        /// The file involved.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// A map folder already exists where a new one was to be created.
    #[error("map folder {0} already holds a memory")]
    AlreadyExists(PathBuf),
    /// A write to a store opened read-only ([`crate::KeyframeStore::open_read_only`]).
    #[error("the keyframe store at {0} is open read-only")]
    ReadOnly(PathBuf),
    /// A keyframe id that the store does not hold.
    #[error("unknown keyframe {0}")]
    UnknownKeyframe(u32),
    /// A node id without a `world_from_node` transform.
    #[error("unknown node {0}: no world_from_node transform set")]
    UnknownNode(u64),
    /// A model behind one of the traits failed.
    #[error("model {model} failed: {source}")]
    Model {
        /// Which model (`"image encoder"`, `"text encoder"`, `"segmenter"`).
        model: &'static str,
        /// Its error.
        #[source]
        source: ModelError,
    },
    /// The metric has no ground truth to divide by.
    #[error("ground truth holds no boxes")]
    EmptyGroundTruth,
    /// A query text without a single word (letters or digits), e.g. `""` or `"?!"`.
    #[error("the query {text:?} names nothing: it holds no letters or digits")]
    EmptyQuery {
        /// The text as given.
        text: String,
    },
}

/// Shorthand for results of this crate.
pub type Result<T, E = MemoryError> = std::result::Result<T, E>;

pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> MemoryError {
    let path = path.into();
    move |source| MemoryError::Io { path, source }
}

/// A setting's valid range: its test, and the range in words.
#[derive(Clone, Copy)]
pub(crate) struct Range(fn(f64) -> bool, &'static str);

/// In `[0, 1]`.
pub(crate) const UNIT: Range = Range(|v| (0.0..=1.0).contains(&v), "in [0, 1]");
/// Finite and `> 0`.
pub(crate) const POSITIVE: Range = Range(|v| v.is_finite() && v > 0.0, "finite and > 0");
/// Finite and `>= 0`.
pub(crate) const NON_NEGATIVE: Range = Range(|v| v.is_finite() && v >= 0.0, "finite and >= 0");
/// Finite.
pub(crate) const FINITE: Range = Range(f64::is_finite, "finite");
/// Finite and `<= 1` (a score ratio).
pub(crate) const RATIO: Range = Range(|v| v.is_finite() && v <= 1.0, "finite and <= 1");
/// An angle in degrees, in `[0, 180]`.
pub(crate) const ANGLE: Range = Range(|v| (0.0..=180.0).contains(&v), "in [0, 180]");
/// In `[0, 0.5)` (a border margin, as a fraction of the image).
pub(crate) const MARGIN: Range = Range(|v| (0.0..0.5).contains(&v), "in [0, 0.5)");

/// The first of `checks` (`(name, value, range)`) whose value is out of its range, as
/// [`MemoryError::Invalid`] of `what`.
pub(crate) fn check_ranges(what: &'static str, checks: &[(&str, f64, Range)]) -> Result<()> {
    match checks.iter().find(|(_, v, range)| !(range.0)(*v)) {
        Some((name, value, range)) => Err(MemoryError::Invalid {
            what,
            message: format!("{name} must be {}, got {value}", range.1),
        }),
        None => Ok(()),
    }
}
