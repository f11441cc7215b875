"""Side-by-side timing of sl4-graph and gtsam 4.3 Levenberg-Marquardt on the same files.

Usage (from the workspace root): .venv/bin/python sl4-graph/scripts/compare_gtsam.py [--rings 50,500,2000]
Builds the `optimize` example in release mode, generates the SL(4) rings with gtsam.SL4
(tests/peers/make_sl4_ring.py), then for each file runs both (best of 3 wall times of the optimize
call alone; ours is the example's "seconds", which includes parsing) and prints one line each, plus
the peak RSS of our example on the largest ring (/usr/bin/time -v).
"""
import json
import os
import subprocess
import sys
import tempfile

import gtsam

HERE = os.path.dirname(os.path.abspath(__file__))
CRATE = os.path.dirname(HERE)
ROOT = os.path.dirname(CRATE)
PEERS = os.path.join(CRATE, "tests", "peers")
EXAMPLE = os.path.join(ROOT, "target", "release", "examples", "optimize")


def ours(path):
    best = None
    for _ in range(3):
        out = subprocess.run([EXAMPLE, path], check=True, capture_output=True, text=True).stdout
        r = json.loads(out)
        if best is None or r["seconds"] < best["seconds"]:
            best = r
    return best


def theirs(path):
    out = subprocess.run([sys.executable, os.path.join(PEERS, "gtsam_optimize.py"), path, "--repeat", "3"],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def peak_rss_mb(path):
    r = subprocess.run(["/usr/bin/time", "-v", EXAMPLE, path], capture_output=True, text=True)
    for line in r.stderr.splitlines():
        if "Maximum resident set size" in line:
            return int(line.split(":")[1]) / 1024.0
    return float("nan")


def main():
    rings = [50, 500, 2000]
    if "--rings" in sys.argv:
        rings = [int(x) for x in sys.argv[sys.argv.index("--rings") + 1].split(",")]
    subprocess.run(["cargo", "build", "--release", "-p", "sl4-graph", "--example", "optimize"], check=True, cwd=ROOT)
    data = os.path.join(os.path.dirname(gtsam.__file__), "Data")
    tmp = tempfile.mkdtemp()
    files = [os.path.join(data, "pose3example.txt"), os.path.join(data, "sphere2500.txt")]
    for n in rings:
        p = os.path.join(tmp, f"ring{n}.sl4")
        subprocess.run([sys.executable, os.path.join(PEERS, "make_sl4_ring.py"), str(n), p, "--seed", "3"], check=True)
        files.append(p)
    for f in files:
        a, b = ours(f), theirs(f)
        print(json.dumps({
            "file": os.path.basename(f), "nodes": a["nodes"], "factors": a["factors"],
            "ours_final_error": a["final_error"], "gtsam_final_error": b["final_error"],
            "error_ratio": a["final_error"] / b["final_error"],
            "ours_seconds": a["seconds"], "gtsam_seconds": b["seconds"],
            "time_ratio": a["seconds"] / b["seconds"],
            "ours_iterations": a["iterations"], "gtsam_iterations": b["iterations"],
        }))
    print(json.dumps({"peak_rss_mb_ours": peak_rss_mb(files[-1]), "file": os.path.basename(files[-1])}))


if __name__ == "__main__":
    main()
