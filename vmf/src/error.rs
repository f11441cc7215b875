//! The crate's one error type.

use thiserror::Error;

/// Everything that can go wrong in this crate. Input that fails is rejected before anything
/// stored is touched: a failed `push`/`remove`/`merge` leaves the statistics unchanged.
#[derive(Debug, Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum VmfError {
    /// The dimension must be at least 2 (the sphere `S^{d-1}` with `d >= 2`).
    #[error("dimension {0} is too small: a vMF needs d >= 2")]
    InvalidDimension(usize),
    /// A vector (or another statistic) has the wrong length.
    #[error("dimension mismatch: expected {expected}, got {got}")]
    DimensionMismatch {
        /// The dimension of the statistics or distribution.
        expected: usize,
        /// The length that was passed.
        got: usize,
    },
    /// A row-major sample buffer whose length is not a multiple of the dimension.
    #[error("sample buffer of length {len} is not a multiple of the dimension {dim}")]
    RaggedSamples {
        /// Length of the buffer.
        len: usize,
        /// The dimension.
        dim: usize,
    },
    /// A vector component is NaN or infinite.
    #[error("component {index} is not finite ({value})")]
    NonFinite {
        /// Index of the first non-finite component.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// An all-zero vector has no direction.
    #[error("zero vector: a direction needs a non-zero norm")]
    ZeroVector,
    /// A weight must be finite and strictly positive.
    #[error("invalid weight {0}: weights must be finite and > 0")]
    InvalidWeight(f64),
    /// Removing more weight (or more views) than the statistics hold.
    #[error("cannot remove weight {requested}: only {available} is stored ({count} views)")]
    RemoveTooMuch {
        /// Weight asked to be removed.
        requested: f64,
        /// Weight stored.
        available: f64,
        /// Views stored.
        count: u64,
    },
    /// No views: there is nothing to fit.
    #[error("no views: cannot fit a vMF to empty statistics")]
    Empty,
    /// The resultant vector is zero (e.g. two antipodal views): the mean direction is undefined.
    #[error("zero resultant: the mean direction is undefined")]
    ZeroResultant,
    /// The maximum-likelihood kappa is infinite: the mean resultant length is 1 to within
    /// rounding (one view, or views that all agree). Use [`crate::VmfStats::fit_regularized`].
    #[error(
        "the kappa MLE does not exist: mean resultant length {r_bar} from {count} view(s) is 1 \
         to within rounding (use fit_regularized)"
    )]
    NoMle {
        /// The mean resultant length `R_bar = |sum w_i x_i| / sum w_i`.
        r_bar: f64,
        /// Number of views.
        count: u64,
    },
    /// A mean resultant length outside `[0, 1)` was passed to the kappa solver.
    #[error("mean resultant length {0} is outside [0, 1)")]
    InvalidResultantLength(f64),
    /// Kappa must be finite and `>= 0`.
    #[error("invalid kappa {0}: must be finite and >= 0")]
    InvalidKappa(f64),
    /// A prior with invalid constants.
    #[error("invalid prior: {0}")]
    InvalidPrior(&'static str),
    /// The kappa solver did not reach its tolerance; `kappa` is its best value.
    #[error("kappa solver did not converge for R_bar = {r_bar}: best kappa {kappa}")]
    NotConverged {
        /// Best value reached.
        kappa: f64,
        /// The mean resultant length being solved for.
        r_bar: f64,
    },
}
