"""scipy.stats.vonmises_fisher peer for the vmf crate (run by tests/peers.rs).

Reads one JSON document on stdin:
  {"cases": [{"dim": d, "samples": [n*d floats, row-major], "mu": [d], "kappa": k,
              "points": [m*d floats]}]}
and prints {"scipy": version, "cases": [{"fit_mu": [d], "fit_kappa": k, "logpdf": [m]}]}:
scipy's maximum-likelihood fit of the samples, and scipy's log-density at the points for the
given (mu, kappa). Samples, points and mu are normalized here in float64 (the crate normalizes
its f32 inputs in f64 the same way). scipy's fit is only reliable for d <= 64 (for d >= 70 it
returns kappa = 0), so the Rust test only sends d <= 64.
"""
import json
import sys

import numpy as np
import scipy
from scipy.stats import vonmises_fisher


def unit_rows(flat, dim):
    x = np.asarray(flat, dtype=np.float64).reshape(-1, dim)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def main():
    request = json.load(sys.stdin)
    out = []
    for case in request["cases"]:
        dim = case["dim"]
        samples = unit_rows(case["samples"], dim)
        fit_mu, fit_kappa = vonmises_fisher.fit(samples)
        mu = np.asarray(case["mu"], dtype=np.float64)
        mu = mu / np.linalg.norm(mu)
        points = unit_rows(case["points"], dim)
        logpdf = vonmises_fisher.logpdf(points, mu, case["kappa"])
        out.append({"fit_mu": [float(v) for v in fit_mu], "fit_kappa": float(fit_kappa),
                    "logpdf": [float(v) for v in np.atleast_1d(logpdf)]})
    json.dump({"scipy": scipy.__version__, "cases": out}, sys.stdout)


if __name__ == "__main__":
    main()
