//! The conjugate prior behind the regularized (MAP) estimator.

use crate::error::VmfError;
use crate::stats::inverse_norm;

/// Default pseudo-count `c` of [`VmfPrior::default`]: one pseudo-view of zero resultant.
///
/// Why 1: it is the smallest integer that makes every one-view place finite, it weighs like one
/// real view (so two agreeing views already outweigh it), and its effect on kappa fades as
/// `c / n`. With it one view gives `R_bar = 1/2`, i.e. `kappa = A_d^{-1}(1/2)` (about `4/3 (d/2 - 1)`
/// for large `d`), and `n` identical views give `R_bar = n/(n+1)`, `kappa ~ (d - 1)(n + 1)/2`.
pub const DEFAULT_PSEUDO_COUNT: f64 = 1.0;

/// Conjugate prior of the vMF (Guttorp and Lockhart 1988; Nunez-Antonio and Gutierrez-Pena
/// 2005): `p(mu, kappa) ~ C_d(kappa)^c exp(kappa r0 mu0^T mu)`.
///
/// It acts as `c` pseudo-views whose resultant is `r0 mu0`; the posterior mode is
/// `mu = (S + r0 mu0) / |S + r0 mu0|` and `A_d(kappa) = |S + r0 mu0| / (W + c)` for the resultant
/// `S` and the total weight `W` of the data. Requiring `0 <= r0 < c` keeps that ratio below 1, so
/// the estimate is finite for any data.
///
/// - [`VmfPrior::uniform`]`(c)` (`r0 = 0`): shrinks kappa toward 0 (the uniform distribution)
///   without moving the mean direction. This is [`VmfPrior::default`] with
///   [`DEFAULT_PSEUDO_COUNT`], and what the regions layer uses.
/// - [`VmfPrior::toward`]`(mu0, r0, c)`: also pulls the mean toward a background direction
///   `mu0` (e.g. the mean embedding of the whole map).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct VmfPrior {
    pseudo_count: f64,
    direction: Option<Vec<f64>>,
    direction_weight: f64,
}

impl Default for VmfPrior {
    /// [`VmfPrior::uniform`]`(`[`DEFAULT_PSEUDO_COUNT`]`)`.
    fn default() -> Self {
        Self {
            pseudo_count: DEFAULT_PSEUDO_COUNT,
            direction: None,
            direction_weight: 0.0,
        }
    }
}

impl VmfPrior {
    /// `c` pseudo-views of zero resultant (`c` finite and `> 0`).
    pub fn uniform(pseudo_count: f64) -> Result<Self, VmfError> {
        if !(pseudo_count.is_finite() && pseudo_count > 0.0) {
            return Err(VmfError::InvalidPrior(
                "pseudo_count must be finite and > 0",
            ));
        }
        Ok(Self {
            pseudo_count,
            direction: None,
            direction_weight: 0.0,
        })
    }

    /// `c` pseudo-views with resultant `r0 mu0` (`mu0` is normalized here; need
    /// `0 <= r0 < c`, both finite).
    pub fn toward(
        direction: &[f32],
        direction_weight: f64,
        pseudo_count: f64,
    ) -> Result<Self, VmfError> {
        let mut prior = Self::uniform(pseudo_count)?;
        if !(direction_weight.is_finite()
            && direction_weight >= 0.0
            && direction_weight < pseudo_count)
        {
            return Err(VmfError::InvalidPrior(
                "direction_weight must be finite with 0 <= direction_weight < pseudo_count",
            ));
        }
        if direction.len() < 2 {
            return Err(VmfError::InvalidDimension(direction.len()));
        }
        let inv = inverse_norm(direction, direction.len())?;
        prior.direction = Some(direction.iter().map(|&v| f64::from(v) * inv).collect());
        prior.direction_weight = direction_weight;
        Ok(prior)
    }

    /// Re-checks the constants (a deserialized prior bypasses the constructors).
    pub(crate) fn check(&self) -> Result<(), VmfError> {
        let c = self.pseudo_count;
        let r0 = self.direction_weight;
        if !(c.is_finite() && c > 0.0) {
            return Err(VmfError::InvalidPrior(
                "pseudo_count must be finite and > 0",
            ));
        }
        if !(r0.is_finite() && r0 >= 0.0 && r0 < c) {
            return Err(VmfError::InvalidPrior(
                "direction_weight must be finite with 0 <= direction_weight < pseudo_count",
            ));
        }
        Ok(())
    }

    /// The pseudo-count `c`.
    pub fn pseudo_count(&self) -> f64 {
        self.pseudo_count
    }

    /// The unit prior direction `mu0`, if any.
    pub fn direction(&self) -> Option<&[f64]> {
        self.direction.as_deref()
    }

    /// The prior resultant length `r0` (0 without a direction).
    pub fn direction_weight(&self) -> f64 {
        self.direction_weight
    }
}
