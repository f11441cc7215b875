//! The concentration estimate: solve `A_d(kappa) = R_bar` (Banerjee et al. 2005, Sra 2012).

use crate::error::VmfError;
use crate::special::mean_resultant_length_pair;

/// Relative step size at which the Newton/Halley iteration stops. The last step taken is at
/// most this large and the iteration converges at least quadratically, so the returned kappa
/// solves `A_d(kappa) = R_bar` to far better than the 1e-10 relative accuracy promised.
pub const KAPPA_REL_TOL: f64 = 1e-13;
/// Iteration cap of the solver (it needs 2-4 steps from Banerjee's start in practice).
pub const KAPPA_MAX_ITER: usize = 100;

/// Banerjee et al. (2005) approximation `kappa ~ R_bar (d - R_bar^2) / (1 - R_bar^2)`, the
/// solver's starting point. `R_bar` must be in `[0, 1)`.
pub fn banerjee_kappa(dim: usize, r_bar: f64) -> f64 {
    let d = dim as f64;
    let one_minus_r2 = (1.0 - r_bar) * (1.0 + r_bar);
    r_bar * (d - r_bar * r_bar) / one_minus_r2
}

/// Maximum-likelihood concentration in dimension `dim` for a mean resultant length `R_bar`:
/// the root of `A_d(kappa) = I_{d/2}(kappa) / I_{d/2-1}(kappa) = R_bar`.
///
/// Starts from [`banerjee_kappa`] and refines with Halley steps (falling back to Newton steps,
/// then to bisection of a maintained bracket), using
/// `A'(k) = 1 - A^2 - (d-1)/k A` and `A''(k) = -2 A A' - (d-1)(A'/k - A/k^2)`.
/// For `R_bar > 1/2` the residual is written as `(1 - R_bar) - (1 - A_d(kappa))` with the
/// complement computed directly, so large concentrations keep full relative accuracy.
///
/// `R_bar = 0` gives `kappa = 0`. Errors: `dim < 2`, `R_bar` outside `[0, 1)` or NaN, or (never
/// observed) no convergence within [`KAPPA_MAX_ITER`] steps.
pub fn solve_kappa(dim: usize, r_bar: f64) -> Result<f64, VmfError> {
    if dim < 2 {
        return Err(VmfError::InvalidDimension(dim));
    }
    if !(0.0..1.0).contains(&r_bar) {
        return Err(VmfError::InvalidResultantLength(r_bar));
    }
    if r_bar == 0.0 {
        return Ok(0.0);
    }
    let dm1 = dim as f64 - 1.0;
    let one_minus_rbar = 1.0 - r_bar;
    let use_complement = r_bar > 0.5;
    // residual f(k) = A(k) - R_bar, increasing in k; bracket [lo, hi] with f(lo) < 0 < f(hi).
    let residual = |k: f64| -> (f64, f64, f64) {
        let a = mean_resultant_length_pair(dim, k);
        let f = if use_complement {
            one_minus_rbar - a.complement
        } else {
            a.ratio - r_bar
        };
        (f, a.ratio, a.complement)
    };
    let mut lo = 0.0f64;
    let mut hi = f64::INFINITY;
    let mut kappa = banerjee_kappa(dim, r_bar);
    if !(kappa.is_finite() && kappa > 0.0) {
        kappa = 1.0;
    }
    for _ in 0..KAPPA_MAX_ITER {
        let (f, a, c) = residual(kappa);
        if f == 0.0 {
            return Ok(kappa);
        }
        if f < 0.0 {
            lo = lo.max(kappa);
        } else {
            hi = hi.min(kappa);
        }
        // A' = (1 - A)(1 + A) - (d - 1) A / k. At large k (A near 1) the two terms nearly
        // cancel; when rounding leaves a slope below half the asymptote A' ~ (d - 1) / (2 k^2)
        // (a lower bound there), use the asymptote.
        let mut d1 = c * (2.0 - c) - dm1 * a / kappa;
        let asymptote = dm1 / (2.0 * kappa * kappa);
        let slope_is_rough = d1.is_nan() || d1 <= 0.0 || (c < 0.1 && d1 < 0.5 * asymptote);
        if slope_is_rough {
            d1 = asymptote.max(f64::MIN_POSITIVE);
        }
        let newton = -f / d1;
        let mut step = newton;
        if !slope_is_rough {
            let d2 = -2.0 * a * d1 - dm1 * (d1 / kappa - a / (kappa * kappa));
            let denom = 2.0 * d1 * d1 - f * d2;
            if denom > 0.0 {
                let halley = -2.0 * f * d1 / denom;
                // Halley's step has the Newton step's sign; keep it only when it does.
                if halley.signum() == newton.signum() {
                    step = halley;
                }
            }
        }
        let mut next = kappa + step;
        if !(next > lo && next < hi && next.is_finite()) {
            next = if hi.is_finite() {
                if lo > 0.0 { (lo * hi).sqrt() } else { 0.5 * hi }
            } else {
                4.0 * kappa
            };
        }
        let change = (next - kappa).abs();
        kappa = next;
        if change <= KAPPA_REL_TOL * kappa {
            return Ok(kappa);
        }
    }
    Err(VmfError::NotConverged { kappa, r_bar })
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::special::mean_resultant_length;

    #[test]
    fn solves_round_trip() {
        for &d in &[2usize, 3, 10, 64, 512, 1024, 1536, 4096] {
            for &k in &[1e-6, 0.01, 1.0, 10.0, 100.0, 1e3, 1e4, 1e6, 1e8] {
                let pair = mean_resultant_length_pair(d, k);
                let r = pair.ratio;
                if r >= 1.0 || r == 0.0 {
                    continue;
                }
                let got = solve_kappa(d, r).expect("solves");
                // Conditioning: rounding R_bar to a double moves the root by
                // eps / (kappa A'(kappa)) relative, large when 1 - R_bar is near eps.
                let h = 1e-4;
                let c2 = mean_resultant_length_pair(d, k * (1.0 + h)).complement;
                let slope = (pair.complement - c2) / (k * h);
                let cond = 2.0 * f64::EPSILON / (k * slope);
                let tol = 1e-10f64.max(cond);
                assert!(
                    (got - k).abs() <= tol * k,
                    "d={d} k={k} got={got} tol={tol}"
                );
            }
        }
    }

    #[test]
    fn extreme_concentrations() {
        // 1 - R_bar down to 1e-12 (kappa ~ (d-1) 5e11): the complement form keeps the solve exact.
        for &d in &[2usize, 3, 64, 1024, 4096] {
            for &gap in &[1e-3, 1e-6, 1e-9, 1e-12] {
                let k = solve_kappa(d, 1.0 - gap).expect("solves");
                let c = mean_resultant_length_pair(d, k).complement;
                // 1 - (1 - gap) is exact in f64 for these gaps up to rounding of the literal.
                let exact_gap = 1.0 - (1.0 - gap);
                assert!(
                    (c - exact_gap).abs() <= 1e-12 * exact_gap,
                    "d={d} gap={gap}: {c}"
                );
            }
        }
    }

    #[test]
    fn zero_and_invalid() {
        assert_eq!(solve_kappa(5, 0.0), Ok(0.0));
        assert!(solve_kappa(5, 1.0).is_err());
        assert!(solve_kappa(5, -0.1).is_err());
        assert!(solve_kappa(5, f64::NAN).is_err());
        assert!(solve_kappa(1, 0.5).is_err());
        // tiny R_bar: kappa ~ d R_bar
        let k = solve_kappa(100, 1e-9).expect("solves");
        assert!((mean_resultant_length(100, k) - 1e-9).abs() < 1e-22);
    }
}
