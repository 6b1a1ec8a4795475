#!/usr/bin/env python3
"""Plot of `lfdrr experiment view-dependence` (docs/results/view-dependence.csv): per parameterization
and budget, the view-dependent spread of one pose's DRR across light-field frames and the mean
error against the ray-march, both relative to the reference DRR; and, when the experiment's
std-maps.npy is given, the per-pixel spread at the largest budget.

Usage: python3 tools/plot_view_dependence.py [--csv docs/results/view-dependence.csv]
       [--maps target/view-dependence/std-maps.npy] [--out docs/results/view-dependence.png]
"""

import argparse
import csv
import os
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

KINDS = ["2PP", "DPP", "DPP-equal-area"]
COLORS = {"2PP": "tab:blue", "DPP": "tab:orange", "DPP-equal-area": "tab:green"}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--csv", default="docs/results/view-dependence.csv")
    ap.add_argument("--maps", default="target/view-dependence/std-maps.npy")
    ap.add_argument("--out", default="docs/results/view-dependence.png")
    a = ap.parse_args()

    summary = defaultdict(dict)  # kind -> budget -> row
    with open(a.csv, newline="") as f:
        for row in csv.DictReader(f):
            if row["frame"] == "all":
                summary[row["parameterization"]][int(row["budget_bytes"])] = row
    budgets = sorted({b for k in summary.values() for b in k})
    maps = None
    if a.maps and os.path.exists(a.maps):
        import numpy as np

        maps = np.load(a.maps)

    n_maps = len(KINDS) if maps is not None else 0
    fig, axes = plt.subplots(
        1, 1 + n_maps, figsize=(4.8 + 3.4 * n_maps, 4.2), squeeze=False
    )
    ax = axes[0][0]
    for kind in KINDS:
        rows = summary.get(kind, {})
        bs = [b for b in budgets if b in rows]
        mib = [b / 2**20 for b in bs]
        ax.plot(
            mib,
            [float(rows[b]["spread_rel"]) for b in bs],
            "o-",
            color=COLORS[kind],
            label=f"{kind}: spread across frames",
        )
        ax.plot(
            mib,
            [float(rows[b]["rel_l2_vs_raymarch"]) for b in bs],
            "s--",
            color=COLORS[kind],
            alpha=0.6,
            label=f"{kind}: error vs ray-march",
        )
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("light-field budget (MiB)")
    ax.set_ylabel("relative to the reference DRR (RMS)")
    ax.set_title("view dependence vs budget")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper right", framealpha=0.85)

    if maps is not None:
        # maps[0] is the reference; then 3 maps per budget, in KINDS order.
        last = 1 + 3 * (len(budgets) - 1)
        vmax = float(maps[last : last + 3].max())
        for i, kind in enumerate(KINDS):
            axm = axes[0][1 + i]
            im = axm.imshow(maps[last + i], cmap="magma", vmin=0.0, vmax=vmax)
            axm.set_title(f"{kind}, {budgets[-1] / 2**20:g} MiB:\nper-pixel std (mm)", fontsize=9)
            axm.set_xticks([])
            axm.set_yticks([])
        fig.colorbar(im, ax=axes[0][1:].tolist(), shrink=0.8)
    fig.savefig(a.out, dpi=120, bbox_inches="tight")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
