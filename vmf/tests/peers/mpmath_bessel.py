"""High-precision reference for the vmf crate's special functions (run by tests/peers.rs).

For every (d, kappa) of the grid, prints with 40-digit mpmath arithmetic:
  ratio       A_d(kappa) = I_{d/2}(kappa) / I_{d/2-1}(kappa)
  complement  1 - A_d(kappa)
  log_norm    ln C_d(kappa) = (d/2-1) ln kappa - (d/2) ln(2 pi) - ln I_{d/2-1}(kappa)
  slope       A_d'(kappa) = 1 - A^2 - (d-1)/kappa A (conditioning of the kappa solve)
as one JSON document on stdout (floats rounded to the nearest double).
"""
import json
import sys

import mpmath as mp

mp.mp.dps = 40

DIMS = [2, 3, 4, 5, 10, 41, 42, 43, 64, 65, 100, 512, 1024, 1536, 2048, 4096]
KAPPAS = [1e-8, 1e-4, 1e-2, 0.1, 0.5, 1.0, 5.0, 10.0, 39.0, 40.0, 41.0, 100.0, 400.0,
          1e3, 3e3, 1e4, 1e5, 1e6, 1e7, 1e8]


def row(d, kappa):
    nu = mp.mpf(d) / 2 - 1
    k = mp.mpf(kappa)
    i_nu = mp.besseli(nu, k)
    i_nu1 = mp.besseli(nu + 1, k)
    r = i_nu1 / i_nu
    log_norm = nu * mp.log(k) - (mp.mpf(d) / 2) * mp.log(2 * mp.pi) - mp.log(i_nu)
    slope = 1 - r * r - (d - 1) / k * r
    return {"d": d, "kappa": kappa, "ratio": float(r), "complement": float(1 - r),
            "log_norm": float(log_norm), "slope": float(slope)}


def main():
    rows = [row(d, k) for d in DIMS for k in KAPPAS]
    json.dump({"mpmath": mp.__version__, "dps": mp.mp.dps, "rows": rows}, sys.stdout)


if __name__ == "__main__":
    main()
