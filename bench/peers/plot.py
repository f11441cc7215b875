"""Draws one log-log scaling plot for the bench report.

usage: plot.py SPEC.json   SPEC = {"out": PNG path, "title", "xlabel", "ylabel",
        "series": [{"label", "x": [...], "y": [...], "fit": [b, a] or null}]}
Each series is drawn with markers; with "fit", the line y = a x^b is drawn dashed (the exponent b
is computed by the report, bench::stats::loglog_fit, and is part of the label).
"""
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main():
    spec = json.load(open(sys.argv[1]))
    fig, ax = plt.subplots(figsize=(6.4, 4.4), dpi=110)
    for s in spec["series"]:
        x, y = np.asarray(s["x"], float), np.asarray(s["y"], float)
        (line,) = ax.loglog(x, y, "o-", label=s["label"])
        if s.get("fit"):
            b, a = s["fit"]
            xs = np.geomspace(x.min(), x.max(), 50)
            ax.loglog(xs, a * xs ** b, "--", color=line.get_color(), alpha=0.6)
    ax.set_xlabel(spec["xlabel"])
    ax.set_ylabel(spec["ylabel"])
    ax.set_title(spec["title"], fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(spec["out"])


if __name__ == "__main__":
    main()
