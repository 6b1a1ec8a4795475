#!/usr/bin/env python3
"""Plots speed against error from the CSV `lfdrr bench` writes (docs/results/bench.csv -> docs/results/bench.png):
ms per DRR (log) against relative L2 error vs the exact renderer (log), one marker per method.

    python3 tools/plot_bench.py [docs/results/bench.csv] [docs/results/bench.png]

Needs matplotlib.
"""
import csv
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def short(method: str, params: str) -> str:
    """A compact label: `2PP f16 512MiB`, `RM r32 hw h=0.5`, `exact`."""
    if method.startswith("exact"):
        return "exact"
    if method.startswith("ray-march"):
        tex = "r16" if "r16" in method else "r32"
        samp = "hw" if "hardware" in method else "manual"
        return f"RM {tex} {samp} {params.replace(' vox', '').replace(' ', '')}"
    kind = method.split()[0]
    typ = method[method.find("(") + 1 : method.find(")")]
    budget = params.split(":")[0].replace("budget ", "").replace(" ", "")
    return f"{kind} {typ} {budget}"


def main(src: str, dst: str) -> None:
    rows = list(csv.DictReader(open(src)))
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5.5), dpi=110)
    styles = {"exact": ("k", "*"), "ray-march": ("tab:blue", "o"), "2PP": ("tab:red", "s"), "DPP": ("tab:green", "^")}
    device = next((r["device"] for r in rows if not r["method"].startswith("exact")), "")
    for r in rows:
        ms = float(r["ms"])
        kind = next((k for k in styles if r["method"].startswith(k)), "ray-march")
        color, marker = styles[kind]
        label = short(r["method"], r["params"])
        err = float(r["rel_l2_vs_exact"])
        ax1.scatter(ms, err, c=color, marker=marker, s=40)
        ax1.annotate(label, (ms, err), fontsize=6, rotation=30, xytext=(3, 3), textcoords="offset points")
        if r["cc_vs_raymarch"] and kind != "ray-march":
            one_minus_cc = max(1.0 - float(r["cc_vs_raymarch"]), 1e-8)
            ax2.scatter(ms, one_minus_cc, c=color, marker=marker, s=40)
            ax2.annotate(label, (ms, one_minus_cc), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax1.set_xscale("log")
    ax1.set_xlabel("ms per 512x512 DRR (median, log)")
    ax1.set_ylabel("relative L2 vs the exact renderer")
    ax1.set_title("against the exact (piecewise-constant) renderer", fontsize=9)
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("ms per 512x512 DRR (median, log)")
    ax2.set_ylabel("1 - CC (worst pose) vs the ray-march that baked the field")
    ax2.set_title("light fields against their own interpolation model", fontsize=9)
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(f"lfdrr speed against error, chest CT, {device}", fontsize=10)
    fig.tight_layout()
    fig.savefig(dst)


if __name__ == "__main__":
    args = sys.argv[1:] + ["docs/results/bench.csv", "docs/results/bench.png"][len(sys.argv[1:]):]
    main(args[0], args[1])
