//! The crate's one error type.

/// Everything that can go wrong in this crate; every variant names what was wrong with the input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegionsError {
    /// An input that must hold at least one value was empty.
    #[error("{what} is empty")]
    Empty {
        /// Which input.
        what: &'static str,
    },
    /// A value that must be finite was NaN or infinite.
    #[error("{what}[{index}] is not finite ({value})")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Position of the bad value.
        index: usize,
        /// The value itself.
        value: f64,
    },
    /// A value that must be non-negative was negative.
    #[error("{what}[{index}] is negative ({value})")]
    Negative {
        /// Which input.
        what: &'static str,
        /// Position of the bad value.
        index: usize,
        /// The value itself.
        value: f64,
    },
    /// Two inputs that must agree in length do not.
    #[error("{what}: expected length {expected}, got {got}")]
    LengthMismatch {
        /// Which input.
        what: &'static str,
        /// Length required (e.g. the graph's node bound).
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// The query embedding has zero norm, so it has no direction.
    #[error("query embedding has zero (or non-finite) norm")]
    ZeroQuery,
    /// A parameter is outside its documented range.
    #[error("parameter {name} = {value} is invalid: {why}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// Its value.
        value: f64,
        /// The documented constraint.
        why: &'static str,
    },
    /// Fitting a place's vMF failed.
    #[error("place vMF: {0}")]
    Vmf(#[from] vmf::VmfError),
    /// A graph has no edge weight in total, so modularity is undefined (0/0).
    #[error("graph has zero total edge weight; modularity is undefined")]
    NoEdgeWeight,
}

/// `Ok` when `value` is finite and `>= 0`, else [`RegionsError::InvalidParameter`] naming it.
pub(crate) fn check_non_negative(name: &'static str, value: f64) -> Result<(), RegionsError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(RegionsError::InvalidParameter {
            name,
            value,
            why: "must be finite and >= 0",
        })
    }
}

/// `Ok` when `value` is finite and `> 0`, else [`RegionsError::InvalidParameter`] naming it.
pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<(), RegionsError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(RegionsError::InvalidParameter {
            name,
            value,
            why: "must be finite and > 0",
        })
    }
}

/// Check that every value of `values` is finite.
pub(crate) fn check_finite(what: &'static str, values: &[f64]) -> Result<(), RegionsError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(RegionsError::NonFinite {
            what,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}
