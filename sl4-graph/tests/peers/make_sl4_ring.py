"""Generate an SL(4) ring with loop closures using gtsam.SL4 (sl4-graph's SL(4) file format).

Usage: make_sl4_ring.py N OUT [--seed S] [--noise 0.05] [--loops-every 10]
Ground truth X_i = Expmap(cos(2 pi i/N) a + sin(2 pi i/N) b) (a, b random, a closed ring);
edges: odometry i -> i+1 (the last one closes the ring to 0) plus one loop closure every
`loops-every` nodes to a random node at least 5 steps away; each measurement is
between(X_i, X_j).retract(n) with n ~ N(0, noise^2 I_15) (gtsam's BetweenFactorSL4 chart), information
I / noise^2. Vertices (the initial values): gtsam.fastSyncSL4 on the between factors plus a prior
on X_0 (default, `--init sync`), or the measured odometry composed from X_0 (`--init chain`; far
from the optimum for long rings: gtsam's LM gives up from there at 500+ nodes).
"""
import sys

import gtsam
import numpy as np


def main():
    n = int(sys.argv[1])
    out = sys.argv[2]
    opt = lambda name, default: type(default)(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else default
    seed = opt("--seed", 1)
    noise = opt("--noise", 0.05)
    every = opt("--loops-every", 10)
    rng = np.random.default_rng(seed)
    a = rng.normal(size=15) * 0.4
    b = rng.normal(size=15) * 0.4
    truth = [gtsam.SL4.Expmap(np.cos(2 * np.pi * i / n) * a + np.sin(2 * np.pi * i / n) * b) for i in range(n)]
    edges = [(i, (i + 1) % n) for i in range(n)]
    for i in range(0, n, every):
        while True:
            j = int(rng.integers(n))
            d = min(abs(i - j), n - abs(i - j))
            if d >= 5:
                break
        edges.append((i, j))
    info = np.eye(15) / noise**2
    lines = []
    meas = {}
    for i, j in edges:
        z = truth[i].between(truth[j]).retract(rng.normal(size=15) * noise)
        meas[(i, j)] = z
    init = [truth[0]]
    for i in range(n - 1):
        init.append(init[-1].compose(meas[(i, i + 1)]))
    if opt("--init", "sync") == "sync":
        g = gtsam.NonlinearFactorGraph()
        model = gtsam.noiseModel.Gaussian.Information(info)
        for (i, j), z in meas.items():
            g.add(gtsam.BetweenFactorSL4(i, j, z, model))
        g.add(gtsam.PriorFactorSL4(0, truth[0], gtsam.noiseModel.Isotropic.Sigma(15, 1e-6)))
        v = gtsam.fastSyncSL4(g)
        init = [v.atSL4(i) for i in range(n)]
    fmt = lambda m: " ".join(repr(float(v)) for v in np.asarray(m).reshape(-1))
    for i, x in enumerate(init):
        lines.append(f"VERTEX_SL4 {i} {fmt(x.matrix())}")
    iu = np.triu_indices(15)
    for (i, j) in edges:
        lines.append(f"EDGE_SL4 {i} {j} {fmt(meas[(i, j)].matrix())} {fmt(info[iu])}")
    with open(out, "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
