#!/usr/bin/env python3
"""Plot of `lfdrr experiment registration`: the similarity landscapes (one panel per degree of
freedom and measure, every method's profile through the true pose) and, per view count, every
registration's final mTRE against its initial mTRE (the standard protocol's starts).

Usage: python3 tools/plot_registration.py [--landscapes docs/results/registration-landscapes.csv]
       [--csv docs/results/registration.csv] [--out docs/results/registration.png]
(needs matplotlib: python3 -m venv v && v/bin/pip install matplotlib)
"""

import argparse
import csv
import math
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

DOF = ["rx", "ry", "rz", "tx", "ty", "tz"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--landscapes", default="docs/results/registration-landscapes.csv")
    ap.add_argument("--csv", default="docs/results/registration.csv")
    ap.add_argument("--out", default="docs/results/registration.png")
    a = ap.parse_args()

    prof = defaultdict(list)  # (method, measure, dof) -> [(x, s)]
    with open(a.landscapes) as f:
        for r in csv.DictReader(f):
            s = float(r["similarity"])
            prof[(r["method"], r["measure"], r["dof"])].append((float(r["offset"]), s))
    methods = sorted({k[0] for k in prof}, key=lambda m: (not m.startswith("ray-march"), m))
    measures = sorted({k[1] for k in prof})

    rows = []
    with open(a.csv) as f:
        rows = list(csv.DictReader(f))

    fig = plt.figure(figsize=(18, 4 * len(measures) + 4))
    gs = fig.add_gridspec(len(measures) + 1, 6)
    for mi, ms in enumerate(measures):
        for di, dof in enumerate(DOF):
            ax = fig.add_subplot(gs[mi, di])
            for m in methods:
                pts = prof.get((m, ms, dof), [])
                xs = [p[0] for p in pts]
                ys = [p[1] if not math.isnan(p[1]) else float("nan") for p in pts]
                ax.plot(xs, ys, label=m, lw=1.2 if m.startswith("ray-march") else 0.9)
            ax.set_title(f"{ms.upper()} along {dof}")
            ax.set_xlabel("deg" if dof.startswith("r") else "mm")
            ax.axvspan(-5, 5, color="0.93", zorder=-1)
            if di == 0:
                ax.set_ylabel("similarity")
    fig.axes[0].legend(fontsize=7)

    views = sorted({r["views"] for r in rows})
    for vi, nv in enumerate(views):
        ax = fig.add_subplot(gs[len(measures), vi * 3 : vi * 3 + 3])
        order = list(dict.fromkeys(r["method"] for r in rows))
        for m in order:
            sel = [r for r in rows if r["method"] == m and r["views"] == nv]
            ax.scatter(
                [float(r["mtre_start_mm"]) for r in sel],
                [float(r["mtre_mm"]) for r in sel],
                s=10,
                label=m,
            )
        ax.set_yscale("log")
        ax.axhline(1.0, color="r", lw=0.8, ls="--")
        ax.set_xlabel("initial mTRE (mm)")
        ax.set_ylabel("final mTRE (mm)")
        ax.set_title(f"{nv} view(s): every registration (dashed: 1 mm)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print(a.out)


if __name__ == "__main__":
    main()
