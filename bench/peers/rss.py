"""Runs a command and reports its peak resident set (getrusage RUSAGE_CHILDREN ru_maxrss, KiB).

usage: rss.py LOG -- CMD ARGS...   (the command's stdout and stderr go to LOG)
stdout: one JSON line {"rc", "wall_s", "maxrss_kib"}
"""
import json
import resource
import subprocess
import sys
import time


def main():
    log = sys.argv[1]
    cmd = sys.argv[sys.argv.index("--") + 1:]
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        rc = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT)
    wall = time.perf_counter() - t0
    print(json.dumps({"rc": rc, "wall_s": wall,
                      "maxrss_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))


if __name__ == "__main__":
    main()
