"""OpenCV peer for the keyframe tracker: calcOpticalFlowPyrLK on the same 8-bit images and corners.

usage: opencv_lk.py A.u8 B.u8 WIDTH HEIGHT POINTS.f32   -> JSON {"next": [[x, y], ...], "status": [...]}
"""
import json
import sys

import cv2
import numpy as np


def main():
    a_path, b_path, w, h, p_path = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
    a = np.fromfile(a_path, dtype=np.uint8).reshape(h, w)
    b = np.fromfile(b_path, dtype=np.uint8).reshape(h, w)
    pts = np.fromfile(p_path, dtype="<f4").reshape(-1, 1, 2)
    nxt, st, _ = cv2.calcOpticalFlowPyrLK(
        a, b, pts, None, winSize=(21, 21), maxLevel=3,
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    corners = cv2.goodFeaturesToTrack(a, maxCorners=1000, qualityLevel=0.01, minDistance=8)
    print(json.dumps({"next": nxt.reshape(-1, 2).tolist(), "status": st.reshape(-1).tolist(),
                      "cv_corners": corners.reshape(-1, 2).tolist() if corners is not None else []}))


if __name__ == "__main__":
    main()
