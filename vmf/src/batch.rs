//! Fitting many places at once.
//!
//! With the default `rayon` feature the fits run on rayon's global pool (all cores); without
//! it they run sequentially. Each place's result is independent: one failing place does not
//! affect the others.

use crate::dist::Vmf;
use crate::error::VmfError;
use crate::prior::VmfPrior;
use crate::stats::VmfStats;

/// Places handed to one rayon task at a time (a 1024-d fit takes about a microsecond, so
/// smaller tasks would cost more in scheduling than they save).
#[cfg(feature = "rayon")]
const MIN_PLACES_PER_TASK: usize = 64;

/// [`VmfStats::fit`] for every element of `stats`, in order.
pub fn fit_batch(stats: &[VmfStats]) -> Vec<Result<Vmf, VmfError>> {
    map_all(stats, VmfStats::fit)
}

/// [`VmfStats::fit_regularized`] with the same prior for every element of `stats`, in order.
pub fn fit_batch_regularized(stats: &[VmfStats], prior: &VmfPrior) -> Vec<Result<Vmf, VmfError>> {
    map_all(stats, |s| s.fit_regularized(prior))
}

#[cfg(feature = "rayon")]
fn map_all<F>(stats: &[VmfStats], f: F) -> Vec<Result<Vmf, VmfError>>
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
fn map_all<F>(stats: &[VmfStats], f: F) -> Vec<Result<Vmf, VmfError>>
where
    F: Fn(&VmfStats) -> Result<Vmf, VmfError>,
{
    stats.iter().map(f).collect()
}
