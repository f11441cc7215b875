"""Peer for memory's oriented-box intersection: scipy HalfspaceIntersection + ConvexHull volume.

stdin: JSON list of pairs [[boxA, boxB], ...], box = {"center": [3], "rotation": [9 row-major,
columns = box axes], "extents": [3 full lengths]}. stdout: JSON list of {"inter": v, "iou": v}.
Written independently of the Rust code (half-space form, Chebyshev centre by linear programming).
"""
import json
import sys

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection


def halfspaces(box):
    c = np.asarray(box["center"], float)
    r = np.asarray(box["rotation"], float).reshape(3, 3)
    e = np.asarray(box["extents"], float)
    rows = []
    for k in range(3):
        axis = r[:, k]
        for s in (1.0, -1.0):
            n = s * axis
            d = n @ c + 0.5 * e[k]
            rows.append(np.concatenate([n, [-d]]))  # n.x - d <= 0
    return np.array(rows)


def inter_volume(a, b):
    hs = np.vstack([halfspaces(a), halfspaces(b)])
    A, bb = hs[:, :3], -hs[:, 3]
    norms = np.linalg.norm(A, axis=1)
    # maximize r s.t. A x + r |A_i| <= b
    res = linprog(np.array([0, 0, 0, -1.0]), A_ub=np.hstack([A, norms[:, None]]), b_ub=bb,
                  bounds=[(None, None)] * 3 + [(0, None)], method="highs")
    if not res.success or res.x[3] < 1e-10:
        return 0.0
    inner = res.x[:3]
    hsi = HalfspaceIntersection(hs, inner)
    return float(ConvexHull(hsi.intersections).volume)


def volume(b):
    return float(np.prod(b["extents"]))


def main():
    pairs = json.load(sys.stdin)
    out = []
    for a, b in pairs:
        v = inter_volume(a, b)
        u = volume(a) + volume(b) - v
        out.append({"inter": v, "iou": v / u if u > 0 else 0.0})
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
