//! Fitting many places at once.
//!
//! With the default `rayon` feature the fits run on rayon's global pool (all cores); without
//! it they run sequentially. Each place's result is independent: one failing place does not
//! affect the others.
//!
//! A fit of a 1024-d place reads its 8 KiB `f64` resultant and writes a 4 KiB `f32` mean; the
//! kappa solve itself takes a fraction of a microsecond. So batch fits are bound by memory
//! traffic, and the `_into` variants, which write each mean into the buffer of the previous
//! fit of the same slot (no allocation, no fresh pages to fault in), are the fast path for
//! refitting all places of a map.

use crate::dist::Vmf;
use crate::error::VmfError;
use crate::prior::VmfPrior;
use crate::stats::VmfStats;

/// Places handed to one rayon task at a time (a 1024-d fit takes about a microsecond, so
/// smaller tasks would cost more in scheduling than they save).
#[cfg(feature = "rayon")]
const MIN_PLACES_PER_TASK: usize = 64;

/// One fit result per place.
pub type FitResults = Vec<Result<Vmf, VmfError>>;

/// [`VmfStats::fit`] for every element of `stats`, in order.
pub fn fit_batch(stats: &[VmfStats]) -> FitResults {
    map_all(stats, VmfStats::fit)
}

/// [`VmfStats::fit_regularized`] with the same prior for every element of `stats`, in order.
pub fn fit_batch_regularized(stats: &[VmfStats], prior: &VmfPrior) -> FitResults {
    map_all(stats, |s| s.fit_regularized(prior))
}

/// [`fit_batch`] into `out` (resized to `stats.len()`), reusing the mean buffers of the
/// `Ok` fits already in `out`: the results equal `fit_batch(stats)`.
pub fn fit_batch_into(stats: &[VmfStats], out: &mut FitResults) {
    refit_all(stats, out, |s, buf| s.fit_reusing(buf));
}

/// [`fit_batch_regularized`] into `out`, reusing its mean buffers like [`fit_batch_into`].
pub fn fit_batch_regularized_into(stats: &[VmfStats], prior: &VmfPrior, out: &mut FitResults) {
    refit_all(stats, out, |s, buf| s.fit_regularized_reusing(prior, buf));
}

fn take_buffer(slot: &mut Result<Vmf, VmfError>) -> Vec<f32> {
    match std::mem::replace(slot, Err(VmfError::Empty)) {
        Ok(v) => v.into_mean(),
        Err(_) => Vec::new(),
    }
}

#[cfg(feature = "rayon")]
fn map_all<F>(stats: &[VmfStats], f: F) -> FitResults
where
    F: Fn(&VmfStats) -> Result<Vmf, VmfError> + Sync + Send,
{
    use rayon::prelude::*;
    stats
        .par_iter()
        .with_min_len(MIN_PLACES_PER_TASK)
        .map(f)
        .collect()
}

#[cfg(not(feature = "rayon"))]
fn map_all<F>(stats: &[VmfStats], f: F) -> FitResults
where
    F: Fn(&VmfStats) -> Result<Vmf, VmfError>,
{
    stats.iter().map(f).collect()
}

#[cfg(feature = "rayon")]
fn refit_all<F>(stats: &[VmfStats], out: &mut FitResults, f: F)
where
    F: Fn(&VmfStats, Vec<f32>) -> Result<Vmf, VmfError> + Sync + Send,
{
    use rayon::prelude::*;
    out.resize_with(stats.len(), || Err(VmfError::Empty));
    stats
        .par_iter()
        .zip(out.par_iter_mut())
        .with_min_len(MIN_PLACES_PER_TASK)
        .for_each(|(s, slot)| {
            let buf = take_buffer(slot);
            *slot = f(s, buf);
        });
}

#[cfg(not(feature = "rayon"))]
fn refit_all<F>(stats: &[VmfStats], out: &mut FitResults, f: F)
where
    F: Fn(&VmfStats, Vec<f32>) -> Result<Vmf, VmfError>,
{
    out.resize_with(stats.len(), || Err(VmfError::Empty));
    for (s, slot) in stats.iter().zip(out.iter_mut()) {
        let buf = take_buffer(slot);
        *slot = f(s, buf);
    }
}
