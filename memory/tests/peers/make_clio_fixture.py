"""Generates tests/fixtures/clio_{gt,pred}_<name>.yaml (deterministic). Run once; outputs committed."""
import sys

import numpy as np
import yaml
from scipy.spatial.transform import Rotation


def box(rng, center, size, yaw_only=False):
    if yaw_only:
        q = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)).as_quat()
    else:
        q = Rotation.random(random_state=rng.integers(1 << 30)).as_quat()
    x, y, z, w = [float(v) for v in q]
    return {"center": [float(c) for c in center], "extents": [float(s) for s in size],
            "rotation": {"w": w, "x": x, "y": y, "z": z}}


def main(out_dir, seed, name):
    rng = np.random.default_rng(seed)
    gt, pred = {}, {}
    for t in range(8):
        task = f"get object {t}"
        n_gt = int(rng.integers(1, 4))
        gts = []
        for _ in range(n_gt):
            c = rng.uniform(-3, 3, 3)
            s = rng.uniform(0.1, 1.0, 3)
            gts.append(box(rng, c, s, yaw_only=bool(rng.integers(2))))
        gt[task] = gts
        if t == 7:
            continue  # a task without predictions
        preds = []
        for g in gts:
            for _ in range(int(rng.integers(0, 3))):
                c = np.array(g["center"]) + rng.normal(0, 0.15, 3)
                s = np.array(g["extents"]) * rng.uniform(0.6, 1.5, 3)
                b = box(rng, c, s, yaw_only=bool(rng.integers(2)))
                b["score"] = float(np.round(rng.uniform(-0.05, 0.4), 2))  # rounding makes ties
                preds.append(b)
        for _ in range(int(rng.integers(0, 3))):
            b = box(rng, rng.uniform(-3, 3, 3), rng.uniform(0.1, 1.0, 3))
            b["score"] = float(np.round(rng.uniform(0, 0.4), 2))
            preds.append(b)
        if t == 3 and preds:
            q = preds[0]["rotation"]
            preds[0]["rotation"] = [q["w"], q["x"], q["y"], q["z"]]  # list form [w,x,y,z]
        if t == 4 and gts:
            dup = dict(gts[0])
            dup["score"] = 0.5  # exact copy of a GT box (coincident faces)
            preds.append(dup)
        pred[task] = preds
    pred["not a gt task"] = [dict(box(rng, [0, 0, 0], [1, 1, 1]), score=0.9)]
    yaml.safe_dump(gt, open(f"{out_dir}/clio_gt_{name}.yaml", "w"), sort_keys=False)
    yaml.safe_dump(pred, open(f"{out_dir}/clio_pred_{name}.yaml", "w"), sort_keys=False)


if __name__ == "__main__":
    for seed, name in [(1, "a"), (2, "b"), (3, "c")]:
        main(sys.argv[1], seed, name)
