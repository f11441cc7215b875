"""Peer for places' plane fit: back-project the real RGB-D office frame and fit the dominant plane
with open3d's segment_plane. Prints JSON {normal, offset, inliers, points}.

usage: plane_open3d.py DATA_DIR THRESHOLD
"""
import json
import sys

import numpy as np
import open3d as o3d


def main():
    data, thr = sys.argv[1], float(sys.argv[2])
    k = json.load(open(f"{data}/intrinsics.json"))
    depth = np.asarray(o3d.io.read_image(f"{data}/depth.png")).astype(np.float64) / k["depth_scale"]
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w]
    ok = depth > 0
    z = depth[ok]
    # integer-pixel convention (no +0.5), as intrinsics.json states
    x = (u[ok] - k["cx"]) * z / k["fx"]
    y = (v[ok] - k["cy"]) * z / k["fy"]
    pts = np.stack([x, y, z], axis=1)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.utility.random.seed(0)
    (a, b, c, d), inl = pcd.segment_plane(distance_threshold=thr, ransac_n=3, num_iterations=2000)
    n = np.array([a, b, c])
    s = np.linalg.norm(n)
    print(json.dumps({"normal": (n / s).tolist(), "offset": d / s, "inliers": len(inl), "points": len(pts)}))


if __name__ == "__main__":
    main()
