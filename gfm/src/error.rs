//! The crate's single error type.

use std::path::PathBuf;

/// Everything that can go wrong in `gfm`.
#[derive(Debug, thiserror::Error)]
pub enum GfmError {
    /// No ONNX Runtime library path was configured and `ORT_DYLIB_PATH` is unset.
    #[error(
        "no ONNX Runtime library configured: set RuntimeConfig::library_path or ORT_DYLIB_PATH (run ./setup.sh to get one)"
    )]
    NoLibrary,
    /// The configured ONNX Runtime library file does not exist.
    #[error("ONNX Runtime library not found at {path} (run ./setup.sh)")]
    LibraryNotFound {
        /// The path that was tried.
        path: PathBuf,
    },
    /// The library exists but could not be loaded as ONNX Runtime (wrong file, wrong version).
    #[error("cannot load ONNX Runtime from {path}: {message}")]
    LibraryLoad {
        /// The path that was tried.
        path: PathBuf,
        /// The loader's message.
        message: String,
    },
    /// An execution provider was requested that this build does not include.
    #[error(
        "execution provider {0} is not compiled in (enable the cargo feature of the same name)"
    )]
    ProviderUnavailable(&'static str),
    /// An execution provider that is compiled in but that the loaded ONNX Runtime library does not
    /// offer (a CPU-only build, missing CUDA/TensorRT libraries, no device), with
    /// [`crate::runtime::ProviderFallback::Error`].
    #[error("execution provider {provider} is not available: {reason}")]
    ProviderNotAvailable {
        /// `cuda` or `tensorrt`.
        provider: &'static str,
        /// What ONNX Runtime reported.
        reason: String,
    },
    /// An error reported by ONNX Runtime.
    #[error("ONNX Runtime: {0}")]
    Ort(String),
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A model manifest could not be parsed.
    #[error("manifest {path}: {message}")]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// The manifest promises an input the model does not have.
    #[error(
        "model {model} has no input `{name}` promised by its manifest (model inputs: {available:?})"
    )]
    MissingInput {
        /// Model file.
        model: String,
        /// The missing input.
        name: String,
        /// What the model actually has.
        available: Vec<String>,
    },
    /// The manifest promises an output the model does not have.
    #[error(
        "model {model} has no output `{name}` promised by its manifest (model outputs: {available:?})"
    )]
    MissingOutput {
        /// Model file.
        model: String,
        /// The missing output.
        name: String,
        /// What the model actually has.
        available: Vec<String>,
    },
    /// A promised input/output exists but with an incompatible shape or type.
    #[error("model {model}: `{name}` has shape {actual:?} but the manifest promises {promised}")]
    ShapeMismatch {
        /// Model file.
        model: String,
        /// Input or output name.
        name: String,
        /// Shape reported by the session (-1 = dynamic).
        actual: Vec<i64>,
        /// Shape promised by the manifest.
        promised: String,
    },
    /// A tensor fed to or returned by a model has an unexpected shape.
    #[error("tensor `{name}`: {message}")]
    BadTensor {
        /// Tensor name.
        name: String,
        /// What is wrong.
        message: String,
    },
    /// Bad user input (empty batch, image of the wrong size, unknown layer ...).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// A tokenizer or vocabulary problem.
    #[error("tokenizer: {0}")]
    Tokenizer(String),
    /// An error from candle (MiniLM).
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

impl<R> From<ort::Error<R>> for GfmError {
    fn from(e: ort::Error<R>) -> Self {
        GfmError::Ort(e.to_string())
    }
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, GfmError>;
