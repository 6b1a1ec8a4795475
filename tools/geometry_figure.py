#!/usr/bin/env python3
"""Annotates a DRR that lfdrr rendered (a .npy from `lfdrr render --out x.npy`) with the beam's-eye
conventions: patient left on the image's right, superior at the top (HFS, gantry 0).

    lfdrr render --ct lfdrr-demo/phantom.mha --out /tmp/drr.npy
    python3 tools/geometry_figure.py /tmp/drr.npy docs/geometry.png

Needs numpy and matplotlib.
"""
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main(src: str, dst: str) -> None:
    img = np.load(src)
    fig, ax = plt.subplots(figsize=(6.4, 6.4), dpi=100)
    ax.imshow(img, cmap="gray", origin="upper")
    ax.set_title("lfdrr DRR, HFS at gantry 0: beam's-eye view (source anterior)")
    ax.set_xlabel("column (x_b)  →  patient LEFT (+x LPS)")
    ax.set_ylabel("row 0 at the top  ←  y_b = SUPERIOR (+z LPS)")
    h, w = img.shape
    ax.annotate("patient left", xy=(w * 0.97, h * 0.5), ha="right", color="yellow", fontsize=11)
    ax.annotate("patient right", xy=(w * 0.03, h * 0.5), ha="left", color="yellow", fontsize=11)
    ax.annotate("superior", xy=(w * 0.5, h * 0.05), ha="center", color="yellow", fontsize=11)
    ax.annotate("inferior", xy=(w * 0.5, h * 0.97), ha="center", color="yellow", fontsize=11)
    fig.tight_layout()
    fig.savefig(dst)


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
