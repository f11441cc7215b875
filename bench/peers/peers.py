"""The Python peers of the bench report, timed the way bench/src/measure.rs times ours.

usage: peers.py CASE REPS ARGS...   (the input files are written by the report: measure::prepare_peer)
stdout: one JSON line {"times_s": [...], "maxrss_kib": int, "info": {...}, "versions": {...}}

Timing: one warm-up call, then REPS repetitions; a repetition runs `inner` calls back to back,
`inner` chosen from the warm-up so that a repetition lasts at least 5 ms; per-call time = the
repetition's time / inner. Building the peer's data structures from the files is not timed.
Peak memory: getrusage(RUSAGE_SELF).ru_maxrss (KiB on Linux), interpreter and imports included.

Cases (the Rust case of the same name is measured on the same files):
  sl4_lm FILE                      gtsam 4.3 LevenbergMarquardtOptimizer (default params), the
                                   loading, odometry start and prior of sl4-graph/tests/peers/gtsam_optimize.py
  gmm FILE TOL MAXITER REG         scikit-learn GaussianMixture(2, full, tol, max_iter, reg_covar, random_state=0)
  louvain FILE                     networkx louvain_communities(weight, resolution 1, seed 0)
  dijkstra FILE A B                networkx single_source_dijkstra(A, target=B)
  vmf_fit FILE DIM                 scipy.stats.vonmises_fisher.fit (rows normalized in float64, not timed)
  plane FILE THRESHOLD ITERS       open3d PointCloud.segment_plane(THRESHOLD, ransac_n 3, ITERS)
  obb_pca FILE                     open3d PointCloud.get_oriented_bounding_box()
  obb_min FILE                     open3d PointCloud.get_minimal_oriented_bounding_box()
  lk A B W H PTS                   OpenCV calcOpticalFlowPyrLK(win 21, maxLevel 3, 30 iterations, eps 0.01)
"""
import json
import os
import resource
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
MIN_REP_S = 0.005


def time_reps(reps, f):
    t0 = time.perf_counter()
    last = f()
    warm = max(time.perf_counter() - t0, 1e-9)
    inner = int(min(max(np.ceil(MIN_REP_S / warm), 1), 100000))
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        for _ in range(inner):
            last = f()
        times.append((time.perf_counter() - t) / inner)
    return times, last


def edges_graph(path):
    import networkx as nx
    with open(path) as fh:
        n, _ = map(int, fh.readline().split())
        g = nx.Graph()
        g.add_nodes_from(range(n))
        for line in fh:
            i, j, w = line.split()
            g.add_edge(int(i), int(j), weight=float(w))
    return g


def points(path):
    import open3d as o3d
    p = np.fromfile(path, dtype="<f8").reshape(-1, 3)
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))


def main():
    case, reps, args = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    info, versions = {}, {}
    if case == "sl4_lm":
        import gtsam
        sys.path.insert(0, os.path.join(ROOT, "sl4-graph", "tests", "peers"))
        import gtsam_optimize as go
        versions["gtsam"] = getattr(gtsam, "__version__", "4.3")
        graph, values, edges, cls, prior, dim = go.load(args[0])
        if values.size() == 0:
            values = go.chain_init(edges, cls)
        first = min(values.keys())
        x0 = values.atSL4(first) if cls is gtsam.SL4 else values.atPose3(first)
        graph.add(prior(first, x0, gtsam.noiseModel.Isotropic.Sigma(dim, 1e-6)))
        state = {}

        def f():
            opt = gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams())
            state["opt"] = opt
            return opt.optimize()
        times, result = time_reps(reps, f)
        info["final_error"] = graph.error(result)
        info["initial_error"] = graph.error(values)
        info["iterations"] = state["opt"].iterations()
    elif case == "gmm":
        import sklearn
        from sklearn.mixture import GaussianMixture
        versions["scikit-learn"] = sklearn.__version__
        x = np.fromfile(args[0], dtype="<f8").reshape(-1, 1)
        tol, max_iter, reg = float(args[1]), int(args[2]), float(args[3])
        times, gm = time_reps(reps, lambda: GaussianMixture(
            n_components=2, covariance_type="full", tol=tol, max_iter=max_iter,
            reg_covar=reg, random_state=0).fit(x))
        info["means"] = sorted(gm.means_.ravel().tolist())
        info["iterations"] = int(gm.n_iter_)
    elif case == "louvain":
        import networkx as nx
        versions["networkx"] = nx.__version__
        g = edges_graph(args[0])
        times, comms = time_reps(reps, lambda: nx.community.louvain_communities(
            g, weight="weight", resolution=1.0, seed=0))
        info["modularity"] = nx.community.modularity(g, comms, weight="weight", resolution=1.0)
        info["communities"] = len(comms)
    elif case == "dijkstra":
        import networkx as nx
        versions["networkx"] = nx.__version__
        g = edges_graph(args[0])
        a, b = int(args[1]), int(args[2])
        times, (length, path) = time_reps(reps, lambda: nx.single_source_dijkstra(g, a, target=b, weight="weight"))
        info["length"] = length
        info["path_nodes"] = len(path)
    elif case == "vmf_fit":
        import scipy
        from scipy.stats import vonmises_fisher
        versions["scipy"] = scipy.__version__
        dim = int(args[1])
        x = np.fromfile(args[0], dtype="<f4").astype(np.float64).reshape(-1, dim)
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        times, (_, kappa) = time_reps(reps, lambda: vonmises_fisher.fit(x))
        info["kappa"] = float(kappa)
    elif case == "plane":
        import open3d as o3d
        versions["open3d"] = o3d.__version__
        pcd = points(args[0])
        thr, iters = float(args[1]), int(args[2])
        o3d.utility.random.seed(0)
        times, (model, inl) = time_reps(reps, lambda: pcd.segment_plane(
            distance_threshold=thr, ransac_n=3, num_iterations=iters))
        n = np.asarray(model[:3])
        info["normal"] = (n / np.linalg.norm(n)).tolist()
        info["inliers"] = len(inl)
    elif case in ("obb_pca", "obb_min"):
        import open3d as o3d
        versions["open3d"] = o3d.__version__
        pcd = points(args[0])
        f = pcd.get_oriented_bounding_box if case == "obb_pca" else pcd.get_minimal_oriented_bounding_box
        times, box = time_reps(reps, f)
        info["volume"] = float(box.volume())
    elif case == "lk":
        import cv2
        versions["opencv"] = cv2.__version__
        w, h = int(args[2]), int(args[3])
        a = np.fromfile(args[0], dtype=np.uint8).reshape(h, w)
        b = np.fromfile(args[1], dtype=np.uint8).reshape(h, w)
        pts = np.fromfile(args[4], dtype="<f4").reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        times, (nxt, st, _) = time_reps(reps, lambda: cv2.calcOpticalFlowPyrLK(
            a, b, pts, None, winSize=(21, 21), maxLevel=3, criteria=crit))
        info["next"] = nxt.reshape(-1, 2).tolist()
        info["status"] = st.reshape(-1).tolist()
    else:
        sys.exit(f"unknown case {case}")
    versions["numpy"] = np.__version__
    print(json.dumps({"times_s": times,
                      "maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                      "info": info, "versions": versions}))


if __name__ == "__main__":
    main()
