"""Times scipy.stats.vonmises_fisher.fit for the vmf bench (benches/vmf.rs).

Usage: time_scipy_fit.py SAMPLES_F32LE DIM REPEATS
Reads a row-major little-endian float32 file of n x DIM samples, normalizes the rows in float64
(not timed), then times `vonmises_fisher.fit` on them and prints JSON with the best and median
seconds per fit and scipy's kappa.
"""
import json
import sys
import time

import numpy as np
import scipy
from scipy.stats import vonmises_fisher


def main():
    path, dim, repeats = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    x = np.fromfile(path, dtype="<f4").astype(np.float64).reshape(-1, dim)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    times = []
    kappa = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, kappa = vonmises_fisher.fit(x)
        times.append(time.perf_counter() - t0)
    times.sort()
    json.dump({"scipy": scipy.__version__, "n": x.shape[0], "dim": dim,
               "best_s": times[0], "median_s": times[len(times) // 2],
               "kappa": float(kappa)}, sys.stdout)


if __name__ == "__main__":
    main()
