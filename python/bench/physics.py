"""DRRs of one CT through the beam models side by side: the water-equivalent model, 60 keV,
and the 70 and 120 kVp tube spectra (energy-integrating detector), with the bone contrast of
each measured on the same two regions and the time per DRR of each renderer.

    python python/bench/physics.py --ct ../shared/data/chest_ct.nii.gz \
        --out docs/results/physics.md

Writes the report (Markdown) and its figure (the same name, .png). Bone contrast: the mean line
integral over the bone region over that of the tissue region, less one. The bone region holds
the 5% of pixels with the longest bone path; the tissue region the pixels with less than 2% of
that bone path and a water-equivalent path within 10% of the bone region's median (so that the
two differ in bone, not in thickness). The bone path comes from two 60 keV renders, with the
default bone fraction and with none.
"""

import argparse
import os
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

import lfdrr

BEAMS = [
    ("water-equivalent, mu_water 0.02 /mm", {}),
    ("60 keV", {"energy_kev": 60.0}),
    ("70 kVp", {"spectrum": "70kvp"}),
    ("120 kVp", {"spectrum": "120kvp"}),
]


def cpu_name():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def commit():
    try:
        root = pathlib.Path(__file__).resolve().parents[2]
        return subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown commit"


def per_drr(f, n):
    """Seconds per DRR of `f(poses)` over n poses (after one warm-up call), and its images."""
    poses = np.zeros((n, 6))
    poses[:, 3] = np.linspace(-2.0, 2.0, n)
    f(poses[:1])
    t = time.perf_counter()
    out = f(poses)
    return (time.perf_counter() - t) / n, out


def regions(vol, g):
    """Boolean masks (bone, tissue) on the detector, and the bone path image (mm g/cm3)."""
    pose = [0.0] * 6
    mono = lfdrr.render(vol, pose, g, method="exact", energy_kev=60.0)[0]
    no_bone = vol.with_bone_fraction([[0.0, 0.0], [1.0, 0.0]])
    water = lfdrr.render(no_bone, pose, g, method="exact", energy_kev=60.0)[0]
    mu = lfdrr.mass_attenuation("bone", 60.0) / 10 - lfdrr.mass_attenuation("water", 60.0) / 10
    bone_path = (mono - water) / mu
    wepl = lfdrr.render(vol, pose, g, method="exact", quantity="wepl")[0]
    bone = bone_path >= np.quantile(bone_path, 0.95)
    median_w = np.median(wepl[bone])
    tissue = (bone_path < 0.02 * bone_path[bone].min()) & (np.abs(wepl / median_w - 1) < 0.1)
    return bone, tissue, bone_path


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ct", required=True)
    ap.add_argument("--out", default="docs/results/physics.md")
    ap.add_argument("--pixels", type=int, default=512)
    ap.add_argument("--raymarch-drrs", type=int, default=8, help="DRRs timed per ray-march row")
    a = ap.parse_args()
    vol = lfdrr.read_ct(a.ct)
    g = lfdrr.Geometry(pixels=a.pixels)
    bone, tissue, bone_path = regions(vol, g)
    rows, images = [], []
    for name, kw in BEAMS:
        t_exact, exact = per_drr(lambda p: lfdrr.render(vol, p, g, method="exact", **kw), 1)
        t_march, march = per_drr(
            lambda p: lfdrr.render(vol, p, g, method="raymarch", **kw), a.raymarch_drrs)
        img = exact[0]
        contrast = img[bone].mean() / img[tissue].mean() - 1
        d = march[0] - img
        rel = np.sqrt((d ** 2).sum() / (img ** 2).sum())
        rows.append((name, contrast, img[bone].mean(), img[tissue].mean(), t_exact, t_march, rel))
        images.append((name, img, contrast))
        print(f"{name}: contrast {contrast:.3f}, exact {t_exact * 1e3:.0f} ms/DRR, ray-march "
              f"{t_march * 1e3:.0f} ms/DRR (rel L2 {rel:.2e})", flush=True)
    out = pathlib.Path(a.out)
    figure(images, bone, tissue, out.with_suffix(".png"))
    write(out, a, rows, bone, tissue, bone_path)
    print(out)


def figure(images, bone, tissue, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(images), figsize=(4 * len(images), 4.8))
    for ax, (name, img, contrast) in zip(axes, images):
        lo, hi = np.quantile(img, [0.01, 0.995])
        ax.imshow(img, cmap="gray", vmin=lo, vmax=hi)
        ax.contour(bone, levels=[0.5], colors="tab:orange", linewidths=0.6)
        ax.contour(tissue, levels=[0.5], colors="tab:cyan", linewidths=0.6)
        ax.set_title(f"{name}\nbone contrast {contrast:.3f}", fontsize=9)
        ax.set_axis_off()
    fig.tight_layout(pad=1.5)
    fig.savefig(path, dpi=110)


def write(out, a, rows, bone, tissue, bone_path):
    cmd = "python " + " ".join([pathlib.Path(sys.argv[0]).as_posix()] + sys.argv[1:])
    lines = [
        "# DRRs through two materials: water model, 60 keV, 70 and 120 kVp",
        "",
        f"Written by `{cmd}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
        f"(lfdrr {lfdrr.__version__} ({commit()})).",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores; adapter: {lfdrr.adapter()}.",
        "",
        f"CT `{a.ct}` (water HU calibration, default bone fraction: none up to 100 HU, all bone "
        f"from 1000 HU); reference geometry (SAD 1000 mm, SID 1600 mm, gantry 0), "
        f"{a.pixels}x{a.pixels} pixels over 200 mm, identity pose. Spectra: the built-in "
        "`70kvp` and `120kvp` (spekpy, W anode, 2.5 mm Al), energy-integrating detector. Pixels "
        "are line integrals, `-ln(I/I0)`.",
        "",
        "![the four DRRs, bone region in orange, tissue region in cyan](physics.png)",
        "",
        f"Bone region: {bone.sum()} pixels (bone path {bone_path[bone].min():.1f}-"
        f"{bone_path[bone].max():.1f} mm g/cm3); tissue region: {tissue.sum()} pixels. Contrast "
        "= mean line integral of the bone region / that of the tissue region - 1, on the exact "
        "renderer's DRR. Time per DRR: in-process (Python), the exact renderer over 1 DRR and "
        f"the ray-march (r16float, h = 0.5 voxel) over {a.raymarch_drrs}, after a warm-up DRR; a "
        "spectrum's line-integral table is built once per CT and call (in the times). Ray-march "
        "error: rel L2 against the exact DRR of the same beam.",
        "",
        "| beam | bone contrast | bone mean | tissue mean | exact, ms/DRR | ray-march, ms/DRR "
        "| ray-march rel L2 |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, c, b, t, te, tm, rel in rows:
        lines.append(f"| {name} | {c:.3f} | {b:.3f} | {t:.3f} | {te * 1e3:.0f} | {tm * 1e3:.0f} "
                     f"| {rel:.2e} |")
    order = ", ".join(f"{name} {c:.3f}" for name, c, *_ in sorted(rows, key=lambda r: r[1]))
    lines += [
        "",
        f"Bone contrast, lowest to highest: {order}. The water model attenuates bone by its "
        "density alone; through two materials bone also attenuates by its own mass attenuation, "
        "which exceeds water's most at low energies.",
        "",
    ]
    out.write_text("\n".join(lines))


if __name__ == "__main__":
    main()
