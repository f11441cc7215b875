"""Numpy reproduction of Clio's compute_recall_and_iou / compute_precision on a tasks YAML and a
predictions YAML (each prediction carries `score` = its similarity to the task it is listed under).

argv: gt.yaml pred.yaml. stdout: JSON {weak_recall, strict_recall, avg_iou, weak_precision,
strict_precision}. Follows clio_eval/evaluate_helpers.py and clio_eval/utils.py (scipy rotation from
{w,x,y,z}; `center +- extent` containment; top-k by similarity; greedy max-IoU matching); the
oriented-box IoU is the convex-hull intersection volume of obb_iou.py.
"""
import json
import sys

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from obb_iou import inter_volume  # noqa: E402


def to_box(d):
    q = d["rotation"]
    if isinstance(q, dict):
        xyzw = [q["x"], q["y"], q["z"], q["w"]]
    else:
        xyzw = list(q[1:]) + [q[0]]
    r = Rotation.from_quat(xyzw).as_matrix()
    return {"center": np.array(d["center"], float), "rotation": r.reshape(-1).tolist(),
            "extents": np.array(d["extents"], float), "score": d.get("score")}


def iou(a, b):
    v = inter_volume(a, b)
    u = np.prod(a["extents"]) + np.prod(b["extents"]) - v
    return v / u if u > 0 else 0.0


def inside(p, c, e):
    lo, hi = c - e, c + e
    return bool(lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1] and lo[2] <= p[2] <= hi[2])


def greedy(gt, est):
    gt, est = list(gt), list(est)
    weak = strict = 0
    s = 0.0
    while gt and est:
        best, pair = 0.0, None
        for gi, g in enumerate(gt):
            for ei, e in enumerate(est):
                v = iou(e, g)
                if v > best:
                    best, pair = v, (gi, ei)
        if best == 0:
            break
        s += best
        g, e = gt[pair[0]], est[pair[1]]
        if inside(g["center"], e["center"], e["extents"]):
            weak += 1
            if inside(e["center"], g["center"], g["extents"]):
                strict += 1
        del gt[pair[0]]
        del est[pair[1]]
    return weak, strict, s


def main():
    gt = {t: [to_box(b) for b in (v or [])] for t, v in yaml.safe_load(open(sys.argv[1])).items()}
    pr = {t: [to_box(b) for b in (v or [])] for t, v in yaml.safe_load(open(sys.argv[2])).items()}
    total = sum(len(v) for v in gt.values())
    weak = strict = 0
    s = 0.0
    for t, g in gt.items():
        est = sorted(pr.get(t, []), key=lambda b: b["score"], reverse=True)[: len(g)]
        w, st, i = greedy(g, est)
        weak, strict, s = weak + w, strict + st, s + i
    tot_est = pw = ps = 0
    for t, g in gt.items():
        est = pr.get(t, [])
        mx = 0
        for b in est:
            if b["score"] > mx:
                mx = b["score"]
        rel = [b for b in est if b["score"] > 0.9 * mx]
        tot_est += len(rel)
        w, st, _ = greedy(g, rel)
        pw, ps = pw + w, ps + st
    out = {"weak_recall": weak / total, "strict_recall": strict / total, "avg_iou": s / total,
           "weak_precision": pw / tot_est if tot_est else 0.0,
           "strict_precision": ps / tot_est if tot_est else 0.0}
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
