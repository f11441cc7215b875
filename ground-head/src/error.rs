//! The crate's error type.

/// Everything that can go wrong in `ground_head`.
#[derive(Debug, thiserror::Error)]
pub enum GroundHeadError {
    /// A [`crate::HeadConfig`] that cannot describe a head (zero sizes, image not divisible by the patch).
    #[error("invalid head config: {0}")]
    Config(String),
    /// Tokens whose shape does not match the head's config.
    #[error("token shape mismatch: expected {expected}, got {got}")]
    TokenShape {
        /// What the config expects, e.g. `[B, 777, 2048]`.
        expected: String,
        /// What was passed.
        got: String,
    },
    /// A mask whose size does not match the head's image size.
    #[error(
        "mask shape mismatch: expected {expected_h}x{expected_w}, got {got_h}x{got_w} ({len} values)"
    )]
    MaskShape {
        /// Expected height.
        expected_h: usize,
        /// Expected width.
        expected_w: usize,
        /// Height given.
        got_h: usize,
        /// Width given.
        got_w: usize,
        /// Number of values given.
        len: usize,
    },
    /// A training call without training samples.
    #[error("empty dataset: {0}")]
    EmptyDataset(String),
    /// A weights file without the embedded config, or with a config that does not parse.
    #[error("weights file has no valid embedded config: {0}")]
    Metadata(String),
    /// A weights file that lacks a tensor the config requires.
    #[error("weights file lacks tensor `{0}`")]
    MissingTensor(String),
    /// A tensor in a weights file with the wrong dtype or shape.
    #[error("tensor `{name}` in weights file: expected f32 {expected:?}, got {got}")]
    TensorMismatch {
        /// Tensor name.
        name: String,
        /// Expected shape.
        expected: Vec<usize>,
        /// Dtype and shape found.
        got: String,
    },
    /// Error from candle.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// Error from the safetensors parser / writer.
    #[error("safetensors: {0}")]
    SafeTensors(#[from] safetensors::SafeTensorError),
    /// I/O error (reading or writing weights).
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
    /// JSON error (config metadata).
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, GroundHeadError>;
