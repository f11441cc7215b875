//! The crate's error type.

/// Everything that can go wrong in `sl4_graph`.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A 4x4 matrix offered as an SL(4) element has a non-positive (or non-finite) determinant.
    #[error("matrix determinant {det} is not positive: cannot normalize to SL(4)")]
    NonPositiveDeterminant {
        /// The offending determinant.
        det: f64,
    },
    /// A value was asked for under a key that is not in [`crate::Values`].
    #[error("key {0} is not in the values")]
    MissingKey(u64),
    /// A key holds a value of another type than the one asked for.
    #[error("key {0} holds a value of a different type")]
    WrongType(u64),
    /// A vector or matrix had the wrong size.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    Dimension {
        /// What was being built.
        what: &'static str,
        /// Expected size.
        expected: usize,
        /// Size given.
        got: usize,
    },
    /// A noise model was not valid (non-positive sigma, non-positive-definite information).
    #[error("invalid noise model: {0}")]
    Noise(String),
    /// A graph file line could not be parsed.
    #[error("line {line}: {message}")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// What was wrong.
        message: String,
    },
    /// The file holds nothing this crate can read.
    #[error("unknown or empty graph file format")]
    UnknownFormat,
    /// An I/O error while reading or writing a graph file.
    #[error("i/o error: {0}")]
    Io(#[from] std::io::Error),
    /// The sparse linear solver failed (structure or numeric).
    #[error("linear solver failed: {0}")]
    Solver(String),
    /// An estimator had too little data.
    #[error("not enough data: {0}")]
    NotEnoughData(String),
    /// The graph is not connected from the root (initialization cannot reach every node).
    #[error("node {0} is not reachable from the root through the given edges")]
    Unreachable(u64),
}

/// Shorthand result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
