//! # vmf: von Mises-Fisher statistics for high-dimensional embeddings
//!
//! Every place of a FOUND-IT map summarizes the image embeddings of the keyframes that observed
//! it as a von Mises-Fisher (vMF) distribution: a mean direction `mu` and a concentration
//! `kappa` (paper Sec. III-D; Banerjee et al. 2005). This crate keeps streaming sufficient
//! statistics per place ([`VmfStats`]), fits them exactly or with a documented regularization,
//! and evaluates, samples and batch-fits vMFs in any dimension (tested up to `d = 4096`).
//!
//! ## The distribution
//!
//! On the unit sphere `S^{d-1} ⊂ R^d`,
//!
//! ```text
//! f(x; mu, kappa) = C_d(kappa) exp(kappa mu^T x),     |mu| = |x| = 1, kappa >= 0,
//! C_d(kappa) = kappa^{d/2-1} / ((2 pi)^{d/2} I_{d/2-1}(kappa)),
//! ln C_d(kappa) = (d/2 - 1) ln kappa - (d/2) ln(2 pi) - ln I_{d/2-1}(kappa),
//! ```
//!
//! with `I_nu` the modified Bessel function of the first kind and `ln C_d(0) = -ln |S^{d-1}|
//! = ln Gamma(d/2) - ln 2 - (d/2) ln pi`. The mean resultant length (expected cosine) is
//!
//! ```text
//! A_d(kappa) = E[mu^T x] = I_{d/2}(kappa) / I_{d/2-1}(kappa),
//! A_d'(kappa) = 1 - A_d^2 - (d-1)/kappa A_d.
//! ```
//!
//! ## Sufficient statistics and the maximum-likelihood fit
//!
//! For (weighted) unit views `x_i` with weights `w_i`, the statistics are the resultant
//! `S = sum_i w_i x_i` and the weight `W = sum_i w_i`, accumulated in `f64` ([`VmfStats::push`],
//! [`VmfStats::push_weighted`], [`VmfStats::remove`], [`VmfStats::merge`]). Inputs are `f32`
//! and are L2-normalized on entry. The log-likelihood `W ln C_d(kappa) + kappa mu^T S` is
//! maximized by
//!
//! ```text
//! mu = S / |S|,        A_d(kappa) = R_bar := |S| / W.
//! ```
//!
//! [`solve_kappa`] solves the second equation to better than 1e-10 relative accuracy: it starts
//! from Banerjee et al.'s (2005) approximation `kappa0 = R_bar (d - R_bar^2) / (1 - R_bar^2)`
//! and takes Halley steps (Newton steps as a fallback, inside a maintained bracket), as Sra
//! (2012) recommends Newton refinement of that start. Typically 2-4 steps.
//! For `R_bar > 1/2` the residual is formed as `(1 - R_bar) - (1 - A_d(kappa))`, with the
//! complement evaluated directly, so `kappa` keeps its relative accuracy as `R_bar -> 1`.
//!
//! ## Bessel functions without overflow
//!
//! [`special`] evaluates `I_{nu+1}/I_nu`, its complement and `ln I_nu` without ever forming
//! `I_nu` (which overflows beyond `x ~ 700` and underflows for large orders): a Gauss continued
//! fraction where `x <= nu` or `x` is moderate, the Debye uniform asymptotic expansion
//! (DLMF 10.41) for orders `nu >= 20`, the Hankel expansion (DLMF 10.40) for large arguments at
//! small order, and the power series for small arguments at small order. Checked against
//! `mpmath` at 50 digits on a grid of `d` from 2 to 4096 and `kappa` from 1e-8 to 1e8: the
//! ratio, its complement and `ln C_d(kappa)` agree to 1e-9 relative (in practice ~1e-14).
//!
//! ## Small samples: exact MLE versus the regularized estimator
//!
//! One view gives `R_bar = 1` and an infinite MLE; so do any number of identical views.
//! [`VmfStats::fit`] is the exact MLE and returns [`VmfError::NoMle`] when
//! `1 - R_bar <= R_BAR_ONE_TOL` (1e-12), [`VmfError::ZeroResultant`] when `S = 0` and
//! [`VmfError::Empty`] without views.
//!
//! [`VmfStats::fit_regularized`] is the maximum a posteriori estimate under the vMF conjugate
//! prior `p(mu, kappa) ~ C_d(kappa)^c exp(kappa r0 mu0^T mu)` ([`VmfPrior`]), i.e. `c`
//! pseudo-views with resultant `r0 mu0`:
//!
//! ```text
//! mu = (S + r0 mu0) / |S + r0 mu0|,      A_d(kappa) = |S + r0 mu0| / (W + c),   0 <= r0 < c.
//! ```
//!
//! **The regions layer uses `VmfPrior::default()`**: `c = 1` ([`DEFAULT_PSEUDO_COUNT`]), `r0 = 0`
//! (one pseudo-view toward the uniform distribution). Why:
//! - it is finite for every place with at least one view (`R_bar <= W / (W + 1) < 1`);
//! - kappa then grows with the number of *agreeing* views, which is what the paper's score
//!   `s_i = kappa_i <mu_i, q>` and the propagation weight `alpha_i = kappa_i / (kappa_i + lambda deg i)`
//!   mean by "observation confidence": `n` identical views give `R_bar = n/(n+1)` and
//!   `kappa ~ (d-1)(n+1)/2`, while the MLE would be infinite for every `n`; two disagreeing
//!   views give less than one view;
//! - `r0 = 0` leaves the mean direction exactly the data's; no background direction has to be
//!   known; and the bias fades as `1/W`, so well-observed places get (nearly) their MLE.
//!
//! A cap on kappa would instead make all single-view and all multi-identical-view places tie at
//! the cap, losing the view count. [`VmfPrior::toward`] is there for users who do want shrinkage
//! toward a background direction.
//!
//! Note for high dimensions: with `n` views the plug-in `R_bar` is biased upward by about
//! `(1 - A^2)/(2 n A)` (its square by `(1 - A^2)/n`), so for `d` in the hundreds and few views
//! kappa reflects the view count as much as the agreement. Both estimators share this; it is
//! the MLE's, not this implementation's.
//!
//! ## Peers
//!
//! `scipy.stats.vonmises_fisher` (scipy 1.17) agrees with this crate's fit and log-density for
//! `d <= 64` (tests in `tests/peers.rs`: kappa to 1e-8 relative, observed ~1e-13; log-density
//! to 1e-9, observed ~6e-14). Its `fit` is **unreliable for `d >= 70`**: there (checked with
//! scipy 1.17.1, e.g. `d = 70, 128, 512` at `kappa = 200`) it returns `kappa = 1e-8`, the lower
//! end of its root bracket, i.e. effectively 0, with only a `RuntimeWarning` (its ratio of
//! exponentially scaled Bessel functions `ive` becomes 0/0). So it is not compared there;
//! `mpmath` is the reference for large `d` instead.
//!
//! ## Sampling
//!
//! [`Vmf::sample`] implements Wood's (1994) rejection sampler for the component along `mu`
//! (with the `1 - W^2` and acceptance terms rewritten without cancellation) and a projected
//! Gaussian for the orthogonal direction. It is generic over `R: Rng + ?Sized`.
//!
//! ## Batch
//!
//! [`fit_batch`] and [`fit_batch_regularized`] fit many places at once on all cores (feature
//! `rayon`, on by default). A 1024-d fit is bound by memory traffic (it reads 8 KiB of `f64`
//! resultant and writes 4 KiB of `f32` mean; the kappa solve is ~0.3 us), so
//! [`fit_batch_into`] / [`fit_batch_regularized_into`], which refit into the mean buffers of a
//! previous result (no allocation, no page faults), are the fast path for refitting a map. Feature `serde` derives `Serialize`/`Deserialize` for [`VmfStats`],
//! [`Vmf`] and [`VmfPrior`].
//!
//! ## Example
//!
//! ```
//! use rand::SeedableRng;
//! use vmf::{Vmf, VmfPrior, VmfStats, VmfError};
//!
//! # fn main() -> Result<(), VmfError> {
//! let dim = 512;
//! let mut mean = vec![0.0f32; dim];
//! mean[0] = 1.0;
//! let truth = Vmf::new(&mean, 800.0)?;
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
//! let views = truth.sample(&mut rng, 2000); // row-major 2000 x 512
//!
//! // Stream the views into a place's statistics.
//! let mut place = VmfStats::new(dim);
//! for view in views.chunks_exact(dim) {
//!     place.push(view)?;
//! }
//! let fit = place.fit()?;
//! assert!((fit.kappa() - 800.0).abs() < 40.0);
//! assert!(fit.mean()[0] > 0.99);
//! assert_eq!(fit, Vmf::fit(dim, &views)?); // streaming == batch
//!
//! // A single view: no MLE, but a finite regularized kappa.
//! let mut one = VmfStats::new(dim);
//! one.push(&views[..dim])?;
//! assert!(matches!(one.fit(), Err(VmfError::NoMle { .. })));
//! let reg = one.fit_regularized(&VmfPrior::default())?;
//! assert!(reg.kappa().is_finite());
//!
//! // Densities.
//! let lp = fit.log_pdf(&views[..dim])?;
//! assert!(lp > fit.log_pdf(&views[dim..2 * dim])? - 100.0);
//! # Ok(())
//! # }
//! ```
//!
//! ## References
//!
//! - A. Banerjee, I. S. Dhillon, J. Ghosh, S. Sra. *Clustering on the Unit Hypersphere using von
//!   Mises-Fisher Distributions.* JMLR 6, 2005.
//! - A. T. A. Wood. *Simulation of the von Mises Fisher distribution.* Communications in
//!   Statistics - Simulation and Computation 23(1), 1994.
//! - S. Sra. *A short note on parameter approximation for von Mises-Fisher distributions.*
//!   Computational Statistics 27(1), 2012.
//! - P. Guttorp, R. A. Lockhart. *Finding the location of a signal: a Bayesian analysis.* JASA
//!   83, 1988; G. Nunez-Antonio, E. Gutierrez-Pena. *A Bayesian analysis of directional data
//!   using the von Mises-Fisher distribution.* Comm. Stat. Sim. Comp. 34, 2005 (conjugate prior).
//! - NIST DLMF, chapter 10 (10.25.2 series, 10.33.1 recurrence / continued fraction, 10.40.1
//!   Hankel expansion, 10.41 Debye expansion).

mod batch;
mod dist;
mod error;
mod kappa;
mod prior;
pub mod special;
mod stats;

pub use batch::{
    FitResults, fit_batch, fit_batch_into, fit_batch_regularized, fit_batch_regularized_into,
};
pub use dist::Vmf;
pub use error::VmfError;
pub use kappa::{KAPPA_MAX_ITER, KAPPA_REL_TOL, banerjee_kappa, solve_kappa};
pub use prior::{DEFAULT_PSEUDO_COUNT, VmfPrior};
pub use stats::{R_BAR_ONE_TOL, VmfStats};
