"""Optimize a graph file with gtsam 4.3's Levenberg-Marquardt (the peer for sl4-graph).

Usage: gtsam_optimize.py FILE [--repeat N]
Formats (from the content): g2o VERTEX_SE3:QUAT/EDGE_SE3:QUAT (gtsam.readG2o), TORO EDGE3/VERTEX3
(gtsam.load3D), and sl4-graph's VERTEX_SL4/EDGE_SL4 (parsed here, BetweenFactorSL4).
Conventions matched to sl4-graph's `Problem::from_file`: the first vertex is held by a prior with
sigma 1e-6 (sl4-graph holds it fixed); a file without vertices is initialized by composing the
odometry (0-1 BFS preferring consecutive ids, from the smallest id at the identity).
Prints one JSON line: nodes, factors, initial_error, final_error, iterations, seconds (min over
--repeat runs of optimize() alone).
"""
import collections
import json
import sys
import time

import gtsam
import numpy as np


def upper(vals, n):
    m = np.zeros((n, n))
    k = 0
    for i in range(n):
        for j in range(i, n):
            m[i, j] = m[j, i] = vals[k]
            k += 1
    return m


def read_sl4(path):
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    edges = []
    for line in open(path):
        t = line.split("#")[0].split()
        if not t:
            continue
        if t[0] == "VERTEX_SL4":
            values.insert(int(t[1]), gtsam.SL4(np.array(t[2:18], float).reshape(4, 4)))
        elif t[0] == "EDGE_SL4":
            i, j = int(t[1]), int(t[2])
            z = gtsam.SL4(np.array(t[3:19], float).reshape(4, 4))
            info = upper(np.array(t[19:139], float), 15)
            graph.add(gtsam.BetweenFactorSL4(i, j, z, gtsam.noiseModel.Gaussian.Information(info)))
            edges.append((i, j, z))
    return graph, values, edges, gtsam.SL4, gtsam.PriorFactorSL4, 15


def chain_init(edges, cls):
    adj = collections.defaultdict(list)
    for k, (i, j, _) in enumerate(edges):
        adj[i].append((k, True))
        adj[j].append((k, False))
    root = min(min(i, j) for i, j, _ in edges)
    dist = {root: 0}
    parent = {}
    out = {}
    dq = collections.deque([root])
    while dq:
        u = dq.popleft()
        if u in out:
            continue
        if u in parent:
            k, fwd = parent[u]
            i, j, z = edges[k]
            out[u] = out[i].compose(z) if fwd else out[j].compose(z.inverse())
        else:
            out[u] = cls()
        for k, fwd in adj[u]:
            i, j, _ = edges[k]
            v = j if fwd else i
            if v in out:
                continue
            w = 0 if abs(i - j) == 1 else 1
            if v not in dist or dist[u] + w < dist[v]:
                dist[v] = dist[u] + w
                parent[v] = (k, fwd)
                (dq.appendleft if w == 0 else dq.append)(v)
    values = gtsam.Values()
    for k, x in out.items():
        values.insert(k, x)
    return values


def load(path):
    text = open(path).read()
    if "EDGE_SL4" in text or "VERTEX_SL4" in text:
        return read_sl4(path)
    if "EDGE3" in text.split(None, 1)[0] or "VERTEX3 " in text:
        graph, values = gtsam.load3D(path)
    else:
        graph, values = gtsam.readG2o(path, True)
    edges = []
    for k in range(graph.size()):
        f = graph.at(k)
        ks = f.keys()
        edges.append((ks[0], ks[1], f.measured()))
    return graph, values, edges, gtsam.Pose3, gtsam.PriorFactorPose3, 6


def main():
    path = sys.argv[1]
    repeat = int(sys.argv[sys.argv.index("--repeat") + 1]) if "--repeat" in sys.argv else 1
    graph, values, edges, cls, prior, dim = load(path)
    if values.size() == 0:
        values = chain_init(edges, cls)
    first = min(values.keys())
    x0 = values.atSL4(first) if cls is gtsam.SL4 else values.atPose3(first)
    graph.add(prior(first, x0, gtsam.noiseModel.Isotropic.Sigma(dim, 1e-6)))
    initial_error = graph.error(values)
    best = None
    for _ in range(repeat):
        params = gtsam.LevenbergMarquardtParams()
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        t0 = time.perf_counter()
        result = opt.optimize()
        dt = time.perf_counter() - t0
        best = dt if best is None else min(best, dt)
    print(json.dumps({
        "nodes": values.size(),
        "factors": graph.size() - 1,
        "initial_error": initial_error,
        "final_error": graph.error(result),
        "iterations": opt.iterations(),
        "seconds": best,
    }))


if __name__ == "__main__":
    main()
