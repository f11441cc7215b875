"""Reads a PLY with open3d and prints its point count, bounds and first point/colour as JSON."""
import json
import sys

import numpy as np
import open3d as o3d


def main() -> None:
    pc = o3d.io.read_point_cloud(sys.argv[1])
    pts = np.asarray(pc.points)
    cols = np.asarray(pc.colors)
    out = {"count": int(pts.shape[0]), "has_colors": bool(pc.has_colors())}
    if pts.shape[0]:
        out["first"] = pts[0].tolist()
        out["last"] = pts[-1].tolist()
        out["first_color"] = (cols[0] * 255.0).round().tolist() if cols.shape[0] else None
        out["min"] = pts.min(axis=0).tolist()
        out["max"] = pts.max(axis=0).tolist()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
