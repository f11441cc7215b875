//! Factors: priors, betweens (chart or log residual) and user residuals differentiated with dual
//! numbers.

use crate::error::{Error, Result};
use crate::lie::{LieGroup, SE3, SL4, Variable, log_with_jacobian};
use crate::linalg::Real;
use crate::noise::NoiseModel;
use crate::values::{Key, Values};
use nalgebra::{DMatrix, DVector};
use num_dual::Dual64;
use std::any::Any;

/// A residual `r(X_1..X_n)` with noise. Jacobians are w.r.t. right perturbations of each key
/// (see [`crate::lie`]).
pub trait Factor: Send + Sync {
    /// The variables this factor touches.
    fn keys(&self) -> &[u64];
    /// Residual dimension.
    fn dim(&self) -> usize;
    /// The noise model.
    fn noise(&self) -> &NoiseModel;
    /// Unwhitened residual and one Jacobian (`dim × key dim`) per key.
    ///
    /// # Errors
    /// Missing or mistyped values.
    fn linearize(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>)>;
    /// Unwhitened residual (default: from [`Factor::linearize`]).
    ///
    /// # Errors
    /// Missing or mistyped values.
    fn residual(&self, values: &Values) -> Result<DVector<f64>> {
        Ok(self.linearize(values)?.0)
    }
    /// gtsam-convention error `½‖R r‖²` (or the robust loss).
    ///
    /// # Errors
    /// Missing or mistyped values.
    fn error(&self, values: &Values) -> Result<f64> {
        Ok(self.noise().error(&self.residual(values)?))
    }
    /// For downcasting (e.g. to write a graph back to a file).
    fn as_any(&self) -> &dyn Any;
}

/// Which residual a prior or between factor uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ResidualKind {
    /// The group's gtsam chart ([`Variable::local`]): `log` for SE(3)/Sim(3),
    /// `vee(A⁻¹B − I)` for SL(4) (what `BetweenFactorSL4` whitens).
    #[default]
    Chart,
    /// The exact logarithm `log(A⁻¹B)` for every group.
    Log,
}

fn check_dim(what: &'static str, noise: &NoiseModel, dim: usize) -> Result<()> {
    if noise.gaussian.dim() != dim {
        return Err(Error::Dimension {
            what,
            expected: dim,
            got: noise.gaussian.dim(),
        });
    }
    Ok(())
}

/// `r = local(prior, X)`.
#[derive(Clone, Debug)]
pub struct PriorFactor<G: Variable> {
    keys: [u64; 1],
    /// The prior value.
    pub prior: G,
    /// Residual kind.
    pub kind: ResidualKind,
    noise: NoiseModel,
}

impl<G: Variable> PriorFactor<G> {
    /// A prior with the chart residual.
    ///
    /// # Errors
    /// [`Error::Dimension`] if the noise does not have `G::DIM` rows.
    pub fn new(key: Key<G>, prior: G, noise: impl Into<NoiseModel>) -> Result<Self> {
        Self::with_kind(key, prior, noise, ResidualKind::Chart)
    }
    /// A prior with a chosen residual.
    ///
    /// # Errors
    /// [`Error::Dimension`] if the noise does not have `G::DIM` rows.
    pub fn with_kind(
        key: Key<G>,
        prior: G,
        noise: impl Into<NoiseModel>,
        kind: ResidualKind,
    ) -> Result<Self> {
        let noise = noise.into();
        check_dim("prior noise", &noise, G::DIM)?;
        Ok(Self {
            keys: [key.id],
            prior,
            kind,
            noise,
        })
    }
}

impl<G: Variable> Factor for PriorFactor<G> {
    fn keys(&self) -> &[u64] {
        &self.keys
    }
    fn dim(&self) -> usize {
        G::DIM
    }
    fn noise(&self) -> &NoiseModel {
        &self.noise
    }
    fn linearize(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let x = values.get_id::<G>(self.keys[0])?;
        let (r, j) = match self.kind {
            ResidualKind::Chart => self.prior.local_with_jacobian(x),
            ResidualKind::Log => log_with_jacobian(&self.prior, x),
        };
        Ok((r, vec![j]))
    }
    fn residual(&self, values: &Values) -> Result<DVector<f64>> {
        let x = values.get_id::<G>(self.keys[0])?;
        Ok(match self.kind {
            ResidualKind::Chart => self.prior.local(x),
            ResidualKind::Log => x.ominus(&self.prior),
        })
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// `r = local(Z, Xi⁻¹ Xj)` (gtsam's `BetweenFactor`), or `log(Z⁻¹ Xi⁻¹ Xj)`.
///
/// With `E = Xi⁻¹Xj` and `∂r/∂E` from [`Variable::local_with_jacobian`]:
/// `∂r/∂xj = ∂r/∂E`, `∂r/∂xi = −∂r/∂E · Ad(E⁻¹)`.
#[derive(Clone, Debug)]
pub struct BetweenFactor<G: Variable> {
    keys: [u64; 2],
    /// The measurement `Z ≈ Xi⁻¹ Xj`.
    pub measured: G,
    /// Residual kind.
    pub kind: ResidualKind,
    noise: NoiseModel,
}

impl<G: Variable> BetweenFactor<G> {
    /// A between factor with the chart residual.
    ///
    /// # Errors
    /// [`Error::Dimension`] if the noise does not have `G::DIM` rows.
    pub fn new(i: Key<G>, j: Key<G>, measured: G, noise: impl Into<NoiseModel>) -> Result<Self> {
        Self::with_kind(i, j, measured, noise, ResidualKind::Chart)
    }
    /// A between factor with a chosen residual.
    ///
    /// # Errors
    /// [`Error::Dimension`] if the noise does not have `G::DIM` rows.
    pub fn with_kind(
        i: Key<G>,
        j: Key<G>,
        measured: G,
        noise: impl Into<NoiseModel>,
        kind: ResidualKind,
    ) -> Result<Self> {
        let noise = noise.into();
        check_dim("between noise", &noise, G::DIM)?;
        Ok(Self {
            keys: [i.id, j.id],
            measured,
            kind,
            noise,
        })
    }
    /// The two keys `(i, j)`.
    pub fn pair(&self) -> (u64, u64) {
        (self.keys[0], self.keys[1])
    }
}

impl<G: Variable> Factor for BetweenFactor<G> {
    fn keys(&self) -> &[u64] {
        &self.keys
    }
    fn dim(&self) -> usize {
        G::DIM
    }
    fn noise(&self) -> &NoiseModel {
        &self.noise
    }
    fn linearize(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let xi = values.get_id::<G>(self.keys[0])?;
        let xj = values.get_id::<G>(self.keys[1])?;
        if self.kind == ResidualKind::Chart {
            // hot path for SL(4): closed-form chart Jacobians
            if let (Some(z), Some(a), Some(b)) = (
                (&self.measured as &dyn Any).downcast_ref::<SL4>(),
                (xi as &dyn Any).downcast_ref::<SL4>(),
                (xj as &dyn Any).downcast_ref::<SL4>(),
            ) {
                let (r, ji, jj) = SL4::chart_between_residual(z, a, b);
                return Ok((
                    DVector::from_column_slice(r.as_slice()),
                    vec![
                        DMatrix::from_column_slice(15, 15, ji.as_slice()),
                        DMatrix::from_column_slice(15, 15, jj.as_slice()),
                    ],
                ));
            }
        }
        if let (Some(z), Some(a), Some(b)) = (
            (&self.measured as &dyn Any).downcast_ref::<SE3>(),
            (xi as &dyn Any).downcast_ref::<SE3>(),
            (xj as &dyn Any).downcast_ref::<SE3>(),
        ) {
            // SE(3): chart and log coincide
            let (r, ji, jj) = SE3::between_residual(z, a, b);
            return Ok((
                DVector::from_column_slice(r.as_slice()),
                vec![
                    DMatrix::from_column_slice(6, 6, ji.as_slice()),
                    DMatrix::from_column_slice(6, 6, jj.as_slice()),
                ],
            ));
        }
        let e = xi.between(xj);
        let (r, de) = match self.kind {
            ResidualKind::Chart => self.measured.local_with_jacobian(&e),
            ResidualKind::Log => log_with_jacobian(&self.measured, &e),
        };
        let ji = -(&de * e.inverse().adjoint());
        Ok((r, vec![ji, de]))
    }
    fn residual(&self, values: &Values) -> Result<DVector<f64>> {
        let xi = values.get_id::<G>(self.keys[0])?;
        let xj = values.get_id::<G>(self.keys[1])?;
        let e = xi.between(xj);
        Ok(match self.kind {
            ResidualKind::Chart => self.measured.local(&e),
            ResidualKind::Log => e.ominus(&self.measured),
        })
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// A residual written once, generic over the scalar: the optimizer gets its Jacobians from
/// forward-mode dual numbers (one pass per tangent direction). All variables have type `G`.
///
/// ```
/// use nalgebra::{DVector, Vector3};
/// use sl4_graph::{SE3, LieGroup, Variable, linalg::{Real, c}, factor::Residual};
/// /// Pulls the translation of a pose towards a measured point.
/// struct PositionResidual(Vector3<f64>);
/// impl Residual<SE3> for PositionResidual {
///     fn dim(&self) -> usize { 3 }
///     fn residual<T: Real>(&self, x: &[SE3<T>]) -> DVector<T> {
///         let m = self.0.map(c::<T>);
///         DVector::from_column_slice((x[0].translation - m).as_slice())
///     }
/// }
/// ```
pub trait Residual<G: Variable>: Send + Sync + 'static {
    /// Residual dimension.
    fn dim(&self) -> usize;
    /// The residual at `x` (one entry per key, in key order).
    fn residual<T: Real>(&self, x: &[G::Alias<T>]) -> DVector<T>;
}

/// Wraps a [`Residual`] into a [`Factor`].
pub struct AutoFactor<G: Variable, R: Residual<G>> {
    keys: Vec<u64>,
    residual: R,
    noise: NoiseModel,
    _g: std::marker::PhantomData<fn() -> G>,
}

impl<G: Variable, R: Residual<G>> AutoFactor<G, R> {
    /// New factor on `keys`.
    ///
    /// # Errors
    /// [`Error::Dimension`] if the noise does not match the residual dimension.
    pub fn new(keys: &[Key<G>], residual: R, noise: impl Into<NoiseModel>) -> Result<Self> {
        let noise = noise.into();
        check_dim("auto factor noise", &noise, residual.dim())?;
        Ok(Self {
            keys: keys.iter().map(|k| k.id).collect(),
            residual,
            noise,
            _g: std::marker::PhantomData,
        })
    }
    /// The wrapped residual.
    pub fn inner(&self) -> &R {
        &self.residual
    }
}

impl<G: Variable, R: Residual<G>> Factor for AutoFactor<G, R> {
    fn keys(&self) -> &[u64] {
        &self.keys
    }
    fn dim(&self) -> usize {
        self.residual.dim()
    }
    fn noise(&self) -> &NoiseModel {
        &self.noise
    }
    fn residual(&self, values: &Values) -> Result<DVector<f64>> {
        let xs: Vec<G::Alias<f64>> = self
            .keys
            .iter()
            .map(|&k| values.get_id::<G>(k).map(|g| g.cast::<f64>()))
            .collect::<Result<_>>()?;
        Ok(self.residual.residual(&xs))
    }
    fn linearize(&self, values: &Values) -> Result<(DVector<f64>, Vec<DMatrix<f64>>)> {
        let base: Vec<G::Alias<Dual64>> = self
            .keys
            .iter()
            .map(|&k| values.get_id::<G>(k).map(|g| g.cast::<Dual64>()))
            .collect::<Result<_>>()?;
        let m = self.residual.dim();
        let mut jacs = Vec::with_capacity(self.keys.len());
        let mut r0 = None;
        for a in 0..self.keys.len() {
            let mut j = DMatrix::zeros(m, G::DIM);
            for k in 0..G::DIM {
                let delta = DVector::from_fn(G::DIM, |i, _| {
                    Dual64::new(0.0, if i == k { 1.0 } else { 0.0 })
                });
                let mut xs = base.clone();
                xs[a] = base[a].oplus(&delta);
                let r = self.residual.residual(&xs);
                if r0.is_none() {
                    r0 = Some(r.map(|d| d.re));
                }
                for i in 0..m {
                    j[(i, k)] = r[i].eps;
                }
            }
            jacs.push(j);
        }
        let r = match r0 {
            Some(r) => r,
            None => self.residual(values)?,
        };
        Ok((r, jacs))
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
}

/// A set of factors and the ids held constant.
#[derive(Default)]
pub struct FactorGraph {
    factors: Vec<Box<dyn Factor>>,
    fixed: std::collections::BTreeSet<u64>,
}

impl FactorGraph {
    /// Empty graph.
    pub fn new() -> Self {
        Self::default()
    }
    /// Adds a factor.
    pub fn add(&mut self, f: impl Factor + 'static) {
        self.factors.push(Box::new(f));
    }
    /// Adds a boxed factor.
    pub fn add_boxed(&mut self, f: Box<dyn Factor>) {
        self.factors.push(f);
    }
    /// Holds variable `id` constant during optimization (g2o's `FIX`).
    pub fn fix(&mut self, id: u64) {
        self.fixed.insert(id);
    }
    /// Releases a fixed variable.
    pub fn unfix(&mut self, id: u64) {
        self.fixed.remove(&id);
    }
    /// The fixed ids.
    pub fn fixed(&self) -> &std::collections::BTreeSet<u64> {
        &self.fixed
    }
    /// The factors.
    pub fn factors(&self) -> &[Box<dyn Factor>] {
        &self.factors
    }
    /// Number of factors.
    pub fn len(&self) -> usize {
        self.factors.len()
    }
    /// Whether there are no factors.
    pub fn is_empty(&self) -> bool {
        self.factors.is_empty()
    }
    /// Total error `Σ ½‖R r‖²` (robust losses where set): gtsam's `graph.error(values)`.
    ///
    /// # Errors
    /// Missing or mistyped values.
    pub fn error(&self, values: &Values) -> Result<f64> {
        let mut e = 0.0;
        for f in &self.factors {
            e += f.error(values)?;
        }
        Ok(e)
    }
}
