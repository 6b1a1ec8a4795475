#!/usr/bin/env python3
"""Plots speed against error from the CSV `lfdrr bench` writes (docs/bench.csv -> docs/bench.png):
ms per DRR (log) against relative L2 error vs the exact renderer (log), one marker per method.

    python3 tools/plot_bench.py [docs/bench.csv] [docs/bench.png]

Needs matplotlib.
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(src: str, dst: str) -> None:
    rows = list(csv.DictReader(open(src)))
    fig, ax = plt.subplots(figsize=(9, 6), dpi=110)
    styles = {"exact": ("k", "*"), "ray-march": ("tab:blue", "o"), "2PP": ("tab:red", "s"), "DPP": ("tab:green", "^")}
    device = rows[0]["device"] if rows else ""
    for r in rows:
        ms = float(r["ms"])
        err = float(r["rel_l2_vs_exact"]) or 1e-6
        kind = next((k for k in styles if r["method"].startswith(k)), "ray-march")
        color, marker = styles[kind]
        ax.scatter(ms, err, c=color, marker=marker, s=50)
        label = f'{r["method"]}\n{r["params"]}'
        ax.annotate(label, (ms, err), fontsize=5.5, xytext=(4, 2), textcoords="offset points")
        device = r["device"] if kind != "exact" else device
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("ms per DRR (median, log)")
    ax.set_ylabel("relative L2 error vs exact renderer (log; exact plotted at 1e-6)")
    ax.set_title(f"lfdrr: speed against error on the chest CT ({device})", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(dst)


if __name__ == "__main__":
    args = sys.argv[1:] + ["docs/bench.csv", "docs/bench.png"][len(sys.argv[1:]):]
    main(args[0], args[1])
