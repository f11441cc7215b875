"""OpenCV timing peer for the tracking bench: calcOpticalFlowPyrLK on the bench's frames and corners.

usage: opencv_lk_timing.py DIR   (DIR from `cargo bench -p gfm --bench tracking`: a.u8, b.u8, p.f32,
size.txt) -> JSON with median/min milliseconds of
  - "full": calcOpticalFlowPyrLK on the two 8-bit images (builds both pyramids and gradients inside),
  - "pyramid": buildOpticalFlowPyramid of one frame with derivatives (the Python binding cannot pass
    prebuilt pyramids to calcOpticalFlowPyrLK, so tracking alone is not timed separately),
and the number of threads OpenCV used.
"""
import json
import os
import sys
import time

import cv2
import numpy as np


def timed(f, reps=200):
    f()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f()
        ts.append((time.perf_counter() - t) * 1e3)
    ts.sort()
    return {"median_ms": ts[len(ts) // 2], "min_ms": ts[0]}


def main():
    d = sys.argv[1]
    w, h = map(int, open(os.path.join(d, "size.txt")).read().split())
    a = np.fromfile(os.path.join(d, "a.u8"), dtype=np.uint8).reshape(h, w)
    b = np.fromfile(os.path.join(d, "b.u8"), dtype=np.uint8).reshape(h, w)
    pts = np.fromfile(os.path.join(d, "p.f32"), dtype="<f4").reshape(-1, 1, 2)
    win, lvl = (21, 21), 3
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    full = timed(lambda: cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=win, maxLevel=lvl, criteria=crit))
    pyr = timed(lambda: cv2.buildOpticalFlowPyramid(a, win, lvl, withDerivatives=True))
    _, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=win, maxLevel=lvl, criteria=crit)
    print(json.dumps({"points": int(pts.shape[0]), "ok": int(st.sum()), "threads": cv2.getNumThreads(),
                      "opencv": cv2.__version__, "full": full, "pyramid": pyr}))


if __name__ == "__main__":
    main()
