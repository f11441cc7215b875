//! Special functions behind the vMF: the modified Bessel ratio `I_{nu+1}(x) / I_nu(x)`, its
//! complement, `ln I_nu(x)`, `ln Gamma(x)`, the mean resultant length `A_d(kappa)` and the log
//! normalizer `ln C_d(kappa)`.
//!
//! Every function works in `f64` and never forms `I_nu(x)` itself (it overflows for `x > ~700`
//! and underflows for large `nu` and small `x`). Each one picks one of four evaluations by the
//! regime of `(nu, x)`:
//!
//! | regime | ratio `I_{nu+1}/I_nu` | `ln I_nu` |
//! | --- | --- | --- |
//! | `nu >= 20`, `x <= nu` | Gauss continued fraction | Debye (uniform) expansion |
//! | `nu >= 20`, `x > nu` | Debye (uniform) expansion | Debye (uniform) expansion |
//! | `nu < 20`, `x < max(40, nu^2)` | Gauss continued fraction | power series (positive terms) |
//! | `nu < 20`, `x >= max(40, nu^2)` | Hankel (large-argument) expansion | Hankel expansion |
//!
//! - Gauss continued fraction (DLMF 10.33.1 iterated):
//!   `I_{nu+1}(x)/I_nu(x) = 1 / (2(nu+1)/x + 1 / (2(nu+2)/x + 1 / (2(nu+3)/x + ...)))`, evaluated
//!   with the modified Lentz algorithm. It needs about `6 sqrt(x)` terms when `x >> nu` and a few
//!   dozen when `x <= nu`, which is why it is used only there.
//! - Debye expansion (DLMF 10.41.3, 10.41.5), `z = x/nu`, `p = 1/sqrt(1+z^2)`,
//!   `eta = sqrt(1+z^2) + ln(z / (1 + sqrt(1+z^2)))`:
//!   `I_nu(nu z) ~ e^{nu eta} / (sqrt(2 pi nu) (1+z^2)^{1/4}) sum_k U_k(p)/nu^k` and
//!   `I'_nu(nu z) ~ (1+z^2)^{1/4} e^{nu eta} / (sqrt(2 pi nu) z) sum_k V_k(p)/nu^k`.
//!   The polynomials come from the recurrence DLMF 10.41.10/10.41.12, built once at first use.
//!   With `I_{nu+1}/I_nu = I'_nu/I_nu - nu/x` the exponentials cancel exactly:
//!   `r = (sqrt(1+z^2) (1 + q) - 1)/z` with `q = sum_k (V_k - U_k)/nu^k / sum_k U_k/nu^k`, and the
//!   complement `1 - r = (1 - 1/(z + sqrt(1+z^2)) - sqrt(1+z^2) q)/z` has no cancellation either,
//!   so `1 - A_d(kappa)` keeps full relative accuracy when `kappa -> infinity`.
//! - Hankel expansion (DLMF 10.40.1): `I_mu(x) ~ e^x / sqrt(2 pi x) sum_k (-1)^k a_k(mu)/x^k`,
//!   `a_k(mu) = prod_{j=1..k} (4mu^2 - (2j-1)^2) / (k! 8^k)`, summed to its smallest term; it is
//!   exact (finite) for half-integer `mu`, i.e. odd dimensions. The ratio of the two sums and the
//!   sum of the termwise differences give the ratio and its complement.
//! - Power series (DLMF 10.25.2): `I_nu(x) = (x/2)^nu / Gamma(nu+1) sum_k (x^2/4)^k / (k! (nu+1)_k)`.
//!
//! The thresholds (`nu = 20`, twelve Debye terms there and fewer for larger `nu`, the Hankel
//! switch at `x = max(40, nu^2)`) were chosen by comparing with `mpmath` at 50 digits; the tests in
//! `tests/peers.rs` check 1e-9 relative agreement on a grid with `d` up to 4096 and `kappa` from
//! 1e-8 to 1e8 (observed agreement is about 1e-14).
//!
//! Invalid arguments (`nu < 0`, `x < 0`, NaN) give NaN: these are mathematical functions, and the
//! public vMF API validates its inputs before calling them.

use std::f64::consts::PI;
use std::sync::OnceLock;

/// Orders `nu` from which the Debye (uniform asymptotic) expansion is used.
const NU_DEBYE: f64 = 20.0;
/// Most Debye terms ever used (`k = 0..=DEBYE_MAX_TERMS`).
const DEBYE_MAX_TERMS: usize = 12;
/// Smallest argument for the Hankel expansion when `nu < NU_DEBYE` (the switch is at
/// `max(HANKEL_MIN_X, nu^2)`).
const HANKEL_MIN_X: f64 = 40.0;
/// Below this argument the ratio is `x / (2(nu+1))` to double precision (next term is `x^2`).
const TINY_X: f64 = 1e-150;
/// Stopping rule of the continued fraction and the series: relative size of the last change.
const SERIES_EPS: f64 = 1e-17;
/// A safety cap on continued-fraction and series terms; the regimes above need at most a few
/// hundred.
const MAX_TERMS: usize = 100_000;

/// `I_{nu+1}(x) / I_nu(x)` together with `1 - I_{nu+1}(x) / I_nu(x)`, each to full relative
/// accuracy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BesselRatio {
    /// `r = I_{nu+1}(x) / I_nu(x)`, in `[0, 1)`.
    pub ratio: f64,
    /// `1 - r`, computed without cancellation (it is about `(2 nu + 1)/(2 x)` for large `x`).
    pub complement: f64,
}

/// `I_{nu+1}(x) / I_nu(x)` and its complement `1 - I_{nu+1}(x)/I_nu(x)`, for `nu >= 0`, `x >= 0`.
///
/// See the module documentation for the method in each regime. Never overflows: the Bessel
/// functions themselves are never formed.
pub fn bessel_i_ratio_pair(nu: f64, x: f64) -> BesselRatio {
    if !(nu >= 0.0 && x >= 0.0) || nu.is_infinite() {
        return BesselRatio {
            ratio: f64::NAN,
            complement: f64::NAN,
        };
    }
    if x.is_infinite() {
        return BesselRatio {
            ratio: 1.0,
            complement: 0.0,
        };
    }
    if x < TINY_X {
        let r = x / (2.0 * (nu + 1.0));
        return BesselRatio {
            ratio: r,
            complement: 1.0 - r,
        };
    }
    if nu >= NU_DEBYE {
        if x <= nu {
            from_ratio(gauss_cf(nu, x))
        } else {
            debye_ratio(nu, x)
        }
    } else if x < hankel_threshold(nu) {
        from_ratio(gauss_cf(nu, x))
    } else {
        hankel(nu, x).ratio
    }
}

/// `I_{nu+1}(x) / I_nu(x)` for `nu >= 0`, `x >= 0` (NaN otherwise).
pub fn bessel_i_ratio(nu: f64, x: f64) -> f64 {
    bessel_i_ratio_pair(nu, x).ratio
}

/// `ln I_nu(x)` for `nu >= 0`, `x >= 0` (NaN otherwise; `-inf` at `x = 0` for `nu > 0`).
pub fn ln_bessel_i(nu: f64, x: f64) -> f64 {
    if !(nu >= 0.0 && x >= 0.0) || nu.is_infinite() {
        return f64::NAN;
    }
    if x.is_infinite() {
        return f64::INFINITY;
    }
    if x == 0.0 {
        return if nu == 0.0 { 0.0 } else { f64::NEG_INFINITY };
    }
    if nu >= NU_DEBYE {
        debye_ln_i(nu, x)
    } else if x < hankel_threshold(nu) {
        series_ln_i(nu, x)
    } else {
        hankel(nu, x).ln_i
    }
}

/// Mean resultant length of a vMF in dimension `dim`: `A_d(kappa) = I_{d/2}(kappa) / I_{d/2-1}(kappa)`
/// (the expected cosine `E[mu^T x]`). NaN for `dim < 2` or `kappa < 0`.
pub fn mean_resultant_length(dim: usize, kappa: f64) -> f64 {
    if dim < 2 {
        return f64::NAN;
    }
    bessel_i_ratio(order(dim), kappa)
}

/// `(A_d(kappa), 1 - A_d(kappa))`, both to full relative accuracy.
pub fn mean_resultant_length_pair(dim: usize, kappa: f64) -> BesselRatio {
    if dim < 2 {
        return bessel_i_ratio_pair(f64::NAN, kappa);
    }
    bessel_i_ratio_pair(order(dim), kappa)
}

/// Log normalizer of the vMF density on the unit sphere `S^{d-1}`:
/// `ln C_d(kappa) = (d/2 - 1) ln kappa - (d/2) ln(2 pi) - ln I_{d/2-1}(kappa)`,
/// with the limit `ln C_d(0) = ln Gamma(d/2) - ln 2 - (d/2) ln pi` (minus the log area of the sphere).
///
/// For small `kappa` (series regime) the leading `nu ln kappa` terms cancel analytically, so the
/// value stays exact down to `kappa = 1e-300`. NaN for `dim < 2` or `kappa < 0`.
pub fn log_normalizer(dim: usize, kappa: f64) -> f64 {
    if dim < 2 || kappa.is_nan() || kappa < 0.0 {
        return f64::NAN;
    }
    let nu = order(dim);
    let half_d = dim as f64 / 2.0;
    let ln_area = (2.0f64).ln() + half_d * PI.ln() - ln_gamma(half_d);
    if kappa == 0.0 {
        return -ln_area;
    }
    if kappa.is_infinite() {
        return f64::INFINITY;
    }
    if nu < NU_DEBYE && kappa < hankel_threshold(nu) {
        // ln C = nu ln k - (d/2) ln 2pi - [nu ln(k/2) - lnGamma(nu+1) + ln S]
        //      = nu ln 2 - (d/2) ln 2pi + lnGamma(d/2) - ln S = -ln(area) - ln S.
        return -ln_area - series_ln_sum(nu, kappa);
    }
    nu * kappa.ln() - half_d * (2.0 * PI).ln() - ln_bessel_i(nu, kappa)
}

/// `ln Gamma(x)` for `x > 0` (NaN otherwise): Stirling's series for `x >= 15`, shifted up by the
/// recurrence `Gamma(x+1) = x Gamma(x)` below. Relative accuracy about 1e-15.
pub fn ln_gamma(x: f64) -> f64 {
    if x.is_nan() || x <= 0.0 {
        return f64::NAN;
    }
    if x.is_infinite() {
        return f64::INFINITY;
    }
    const STIRLING_MIN: f64 = 15.0;
    let mut shift = 0.0;
    let mut y = x;
    if y < STIRLING_MIN {
        let mut prod = 1.0;
        while y < STIRLING_MIN {
            prod *= y;
            y += 1.0;
        }
        shift = prod.ln();
    }
    // Bernoulli terms B_{2k} / (2k (2k-1) y^{2k-1}), k = 1..7.
    const B: [f64; 7] = [
        1.0 / 12.0,
        -1.0 / 360.0,
        1.0 / 1260.0,
        -1.0 / 1680.0,
        1.0 / 1188.0,
        -691.0 / 360_360.0,
        1.0 / 156.0,
    ];
    let inv = 1.0 / y;
    let inv2 = inv * inv;
    let mut corr = 0.0;
    for b in B.iter().rev() {
        corr = corr * inv2 + b;
    }
    corr *= inv;
    (y - 0.5) * y.ln() - y + 0.5 * (2.0 * PI).ln() + corr - shift
}

/// Bessel order of the vMF normalizer in dimension `dim`: `nu = d/2 - 1`.
pub(crate) fn order(dim: usize) -> f64 {
    dim as f64 / 2.0 - 1.0
}

fn hankel_threshold(nu: f64) -> f64 {
    (nu * nu).max(HANKEL_MIN_X)
}

fn from_ratio(r: f64) -> BesselRatio {
    BesselRatio {
        ratio: r,
        complement: 1.0 - r,
    }
}

/// Gauss continued fraction for `I_{nu+1}(x)/I_nu(x)` (modified Lentz), `x > 0`.
fn gauss_cf(nu: f64, x: f64) -> f64 {
    // g = b1 + 1/(b2 + 1/(b3 + ...)), b_k = 2(nu+k)/x; the ratio is 1/g.
    const TINY: f64 = 1e-300;
    let inv_x2 = 2.0 / x;
    let mut g = (nu + 1.0) * inv_x2;
    let mut c = g;
    let mut d = 0.0;
    for k in 2..MAX_TERMS {
        let b = (nu + k as f64) * inv_x2;
        d += b;
        if d.abs() < TINY {
            d = TINY;
        }
        d = 1.0 / d;
        c = b + 1.0 / c;
        if c.abs() < TINY {
            c = TINY;
        }
        let delta = c * d;
        g *= delta;
        if (delta - 1.0).abs() < SERIES_EPS {
            break;
        }
    }
    1.0 / g
}

/// Polynomials of the Debye expansion in the variable `t = p^2`:
/// `U_k(p) = p^k u_k(p^2)` and `V_k(p) - U_k(p) = p^k w_k(p^2)` (both have the parity of `k`).
struct DebyeTables {
    /// `u[k][j]`: coefficient of `t^j` in `u_k`.
    u: Vec<Vec<f64>>,
    /// `w[k][j]`: coefficient of `t^j` in `w_k` (`w_0 = 0`).
    w: Vec<Vec<f64>>,
}

fn debye_tables() -> &'static DebyeTables {
    static TABLES: OnceLock<DebyeTables> = OnceLock::new();
    TABLES.get_or_init(build_debye_tables)
}

/// Dense polynomial helpers in `p` (index = power), used only to build the tables.
fn poly_deriv(c: &[f64]) -> Vec<f64> {
    c.iter()
        .enumerate()
        .skip(1)
        .map(|(i, a)| i as f64 * a)
        .collect()
}

fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut r = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            r[i + j] += x * y;
        }
    }
    r
}

fn poly_add(a: &[f64], b: &[f64]) -> Vec<f64> {
    let n = a.len().max(b.len());
    (0..n)
        .map(|i| a.get(i).copied().unwrap_or(0.0) + b.get(i).copied().unwrap_or(0.0))
        .collect()
}

fn build_debye_tables() -> DebyeTables {
    // DLMF 10.41.10: U_{k+1}(p) = 1/2 p^2 (1-p^2) U_k'(p) + 1/8 int_0^p (1 - 5 t^2) U_k(t) dt.
    // DLMF 10.41.12: V_k(p) = U_k(p) + p (p^2 - 1) (1/2 U_{k-1}(p) + p U_{k-1}'(p)).
    let mut u_dense: Vec<Vec<f64>> = vec![vec![1.0]];
    for k in 0..DEBYE_MAX_TERMS {
        let uk = &u_dense[k];
        let t1 = poly_mul(&[0.0, 0.0, 0.5, 0.0, -0.5], &poly_deriv(uk));
        let integrand = poly_mul(&[1.0, 0.0, -5.0], uk);
        let mut t2 = vec![0.0];
        t2.extend(
            integrand
                .iter()
                .enumerate()
                .map(|(i, a)| a / (8.0 * (i as f64 + 1.0))),
        );
        u_dense.push(poly_add(&t1, &t2));
    }
    let mut w_dense: Vec<Vec<f64>> = vec![vec![0.0]];
    for k in 1..=DEBYE_MAX_TERMS {
        let prev = &u_dense[k - 1];
        // V_k - U_k = -1/2 p (1-p^2) U_{k-1} - p^2 (1-p^2) U'_{k-1}
        let a = poly_mul(&[0.0, -0.5, 0.0, 0.5], prev);
        let b = poly_mul(&[0.0, 0.0, -1.0, 0.0, 1.0], &poly_deriv(prev));
        w_dense.push(poly_add(&a, &b));
    }
    // Factor p^k out and re-index by t = p^2 (odd/even powers beyond parity are exactly zero).
    let to_t = |k: usize, dense: &[f64]| -> Vec<f64> {
        (0..=k)
            .map(|j| dense.get(k + 2 * j).copied().unwrap_or(0.0))
            .collect()
    };
    DebyeTables {
        u: u_dense
            .iter()
            .enumerate()
            .map(|(k, c)| to_t(k, c))
            .collect(),
        w: w_dense
            .iter()
            .enumerate()
            .map(|(k, c)| to_t(k, c))
            .collect(),
    }
}

/// Number of Debye terms needed for ~1e-16 at order `nu` (checked against mpmath).
fn debye_terms(nu: f64) -> usize {
    if nu >= 400.0 {
        6
    } else if nu >= 100.0 {
        8
    } else if nu >= 40.0 {
        10
    } else {
        DEBYE_MAX_TERMS
    }
}

/// `(sum_k U_k(p)/nu^k, sum_k (V_k(p) - U_k(p))/nu^k)`.
fn debye_sums(nu: f64, p: f64) -> (f64, f64) {
    let tables = debye_tables();
    let t = p * p;
    let step = p / nu;
    let mut scale = 1.0;
    let mut su = 1.0;
    let mut sd = 0.0;
    for k in 1..=debye_terms(nu) {
        scale *= step;
        let mut u = 0.0;
        for c in tables.u[k].iter().rev() {
            u = u * t + c;
        }
        let mut w = 0.0;
        for c in tables.w[k].iter().rev() {
            w = w * t + c;
        }
        su += u * scale;
        sd += w * scale;
    }
    (su, sd)
}

fn debye_ratio(nu: f64, x: f64) -> BesselRatio {
    let z = x / nu;
    let sq = z.hypot(1.0);
    let (su, sd) = debye_sums(nu, 1.0 / sq);
    let q = sd / su;
    let ratio = (sq * (1.0 + q) - 1.0) / z;
    let complement = (1.0 - 1.0 / (z + sq) - sq * q) / z;
    BesselRatio { ratio, complement }
}

fn debye_ln_i(nu: f64, x: f64) -> f64 {
    let z = x / nu;
    let sq = z.hypot(1.0);
    let (su, _) = debye_sums(nu, 1.0 / sq);
    let eta = sq + z.ln() - (1.0 + sq).ln();
    nu * eta - 0.5 * (2.0 * PI * nu).ln() - 0.5 * sq.ln() + su.ln()
}

struct HankelResult {
    ratio: BesselRatio,
    ln_i: f64,
}

/// Hankel expansion of `I_nu` and `I_{nu+1}` at the same `x`, summed to the smallest term.
fn hankel(nu: f64, x: f64) -> HankelResult {
    let m0 = 4.0 * nu * nu;
    let m1 = 4.0 * (nu + 1.0) * (nu + 1.0);
    let (mut t0, mut t1) = (1.0f64, 1.0f64);
    let (mut s0, mut s1, mut sdiff) = (1.0f64, 1.0f64, 0.0f64);
    let mut prev = f64::INFINITY;
    for k in 1..MAX_TERMS {
        let odd = (2 * k - 1) as f64;
        let denom = 8.0 * k as f64 * x;
        let n0 = t0 * (-(m0 - odd * odd) / denom);
        let n1 = t1 * (-(m1 - odd * odd) / denom);
        let size = n0.abs().max(n1.abs());
        // Past the hump (k > nu + 1) the terms grow again: stop at the smallest one.
        if k as f64 > nu + 2.0 && size > prev {
            break;
        }
        t0 = n0;
        t1 = n1;
        s0 += t0;
        s1 += t1;
        sdiff += t0 - t1;
        if size <= SERIES_EPS * s0.abs().min(s1.abs()) {
            break;
        }
        prev = size;
    }
    HankelResult {
        ratio: BesselRatio {
            ratio: s1 / s0,
            complement: sdiff / s0,
        },
        ln_i: x - 0.5 * (2.0 * PI * x).ln() + s0.ln(),
    }
}

/// `ln sum_k (x^2/4)^k / (k! (nu+1)_k)`, all terms positive (no cancellation). Used for
/// `x < max(40, nu^2) <= 400`, where the sum stays far below overflow.
fn series_ln_sum(nu: f64, x: f64) -> f64 {
    let q = 0.25 * x * x;
    let mut term = 1.0;
    let mut sum = 1.0;
    for k in 1..MAX_TERMS {
        let kf = k as f64;
        term *= q / (kf * (nu + kf));
        sum += term;
        if term <= SERIES_EPS * sum {
            break;
        }
    }
    sum.ln()
}

fn series_ln_i(nu: f64, x: f64) -> f64 {
    nu * (0.5 * x).ln() - ln_gamma(nu + 1.0) + series_ln_sum(nu, x)
}

#[cfg(test)]
#[allow(clippy::expect_used, clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn ratio_half_integer_closed_form() {
        // d = 3: A_3(k) = coth k - 1/k.
        for &k in &[1e-3f64, 0.01, 0.5, 1.0, 3.0, 10.0, 50.0, 500.0, 1e5] {
            // coth k - 1/k cancels for small k: use its series there.
            let exact = if k < 0.1 {
                k / 3.0 - k.powi(3) / 45.0 + 2.0 * k.powi(5) / 945.0 - k.powi(7) / 4725.0
            } else {
                1.0 / k.tanh() - 1.0 / k
            };
            let r = mean_resultant_length(3, k);
            assert!(
                (r - exact).abs() <= 1e-13 * exact,
                "k={k} r={r} exact={exact}"
            );
        }
    }

    #[test]
    fn log_normalizer_d3_closed_form() {
        // C_3(k) = k / (4 pi sinh k)
        for &k in &[1e-6f64, 0.1, 1.0, 10.0, 100.0] {
            let exact = k.ln() - (4.0 * PI).ln() - k.sinh().ln();
            let v = log_normalizer(3, k);
            assert!((v - exact).abs() <= 1e-12 * exact.abs().max(1.0), "k={k}");
        }
        assert!((log_normalizer(3, 0.0) + (4.0 * PI).ln()).abs() < 1e-14);
    }

    #[test]
    fn ln_gamma_integers() {
        let mut f = 1.0f64;
        for n in 1..30u32 {
            // Gamma(n) = (n-1)!
            let v = ln_gamma(n as f64);
            assert!((v - f.ln()).abs() <= 1e-14 * f.ln().abs().max(1.0), "n={n}");
            f *= n as f64;
        }
        assert!((ln_gamma(0.5) - PI.sqrt().ln()).abs() < 1e-15);
    }

    #[test]
    fn debye_u1_v1() {
        let t = debye_tables();
        assert!((t.u[1][0] - 0.125).abs() < 1e-16);
        assert!((t.u[1][1] + 5.0 / 24.0).abs() < 1e-16);
        // V1 - U1 = -p/2 + p^3/2
        assert!((t.w[1][0] + 0.5).abs() < 1e-16);
        assert!((t.w[1][1] - 0.5).abs() < 1e-16);
    }

    #[test]
    fn regimes_agree_at_switches() {
        for &nu in &[0.0, 0.5, 7.0, 19.5] {
            let xh = hankel_threshold(nu);
            let a = gauss_cf(nu, xh);
            let b = hankel(nu, xh).ratio.ratio;
            assert!((a - b).abs() <= 1e-14 * a, "nu={nu}");
            let la = series_ln_i(nu, xh);
            let lb = hankel(nu, xh).ln_i;
            assert!((la - lb).abs() <= 1e-13 * la.abs(), "nu={nu}");
        }
        for &nu in &[20.0, 50.5, 511.0, 2047.0] {
            let a = gauss_cf(nu, nu);
            let b = debye_ratio(nu, nu).ratio;
            assert!((a - b).abs() <= 1e-14 * a, "nu={nu}");
        }
    }
}
