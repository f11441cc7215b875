#!/usr/bin/env python3
"""Time the peers on the same inputs as regions/benches/regions.rs and print the ratios.

Inputs (bit-identical to benches/common/mod.rs through tests/peers/fixtures.py):
- GMM: fixtures.bimodal(6000, 4000, 1), scikit-learn GaussianMixture(n_components=2, tol=1e-3,
  max_iter=100, reg_covar=1e-6) both with its default k-means init and with a given init (EM only).
- Louvain: fixtures.places_like_graph(100, 20, walls=False, seed=1) (10,000 nodes, weight 1/distance),
  networkx.community.louvain_communities(weight="weight", resolution=1, seed=0).

Usage: .venv/bin/python regions/scripts/compare_peers.py [--rust-gmm-ms X --rust-louvain-ms Y]
(pass the criterion medians to get the ratios printed).
"""
import argparse
import json
import os
import sys
import time

import networkx as nx
import numpy as np
from sklearn.mixture import GaussianMixture

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "peers"))
import fixtures  # noqa: E402


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times)), 1e3 * min(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rust-gmm-ms", type=float)
    ap.add_argument("--rust-louvain-ms", type=float)
    ap.add_argument("--repeats", type=int, default=10)
    a = ap.parse_args()

    x = np.asarray(fixtures.bimodal(6000, 4000, 1)).reshape(-1, 1)
    gm_kw = dict(n_components=2, tol=1e-3, max_iter=100, reg_covar=1e-6, random_state=0)
    gmm_default = best_of(lambda: GaussianMixture(**gm_kw).fit(x), a.repeats)
    init = GaussianMixture(**gm_kw).fit(x)
    gm_init = dict(gm_kw, means_init=init.means_, weights_init=init.weights_, precisions_init=init.precisions_)
    gmm_given = best_of(lambda: GaussianMixture(**gm_init).fit(x), a.repeats)

    pos, edges, _ = fixtures.places_like_graph(100, 20, False, 1)
    g = nx.Graph()
    g.add_nodes_from(range(len(pos)))
    g.add_weighted_edges_from(edges)
    louv = best_of(lambda: nx.community.louvain_communities(g, weight="weight", resolution=1.0, seed=0),
                   max(3, a.repeats // 3))

    out = {
        "sklearn_gmm_10000_kmeans_init_ms": {"median": gmm_default[0], "min": gmm_default[1]},
        "sklearn_gmm_10000_given_init_ms": {"median": gmm_given[0], "min": gmm_given[1]},
        "networkx_louvain_10000_ms": {"median": louv[0], "min": louv[1]},
        "graph": {"nodes": g.number_of_nodes(), "edges": g.number_of_edges()},
    }
    if a.rust_gmm_ms:
        out["gmm_ratio_vs_sklearn_kmeans_init"] = gmm_default[0] / a.rust_gmm_ms
        out["gmm_ratio_vs_sklearn_given_init"] = gmm_given[0] / a.rust_gmm_ms
    if a.rust_louvain_ms:
        out["louvain_ratio_vs_networkx"] = louv[0] / a.rust_louvain_ms
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
