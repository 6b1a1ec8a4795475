"""DRRs of one CT through the beam models side by side: the water-equivalent model, 60 keV,
and the 70 and 120 kVp tube spectra (energy-integrating detector), with the bone contrast of
each measured on the same two regions and the time per DRR of each renderer: the exact
renderer, the ray-march, and two-material light fields (2PP and DPP) on the CPU renderer
against the ray-march that baked them and a one-material field of the same lattice.

    (cd python && maturin develop --release)   # timings need a release build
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
import subprocess
import sys
import time

import numpy as np

import lfdrr
from machine import cpu_name  # noqa: E402  (python/bench/machine.py, beside this script)

BEAMS = [
    ("water-equivalent, mu_water 0.02 /mm", {}),
    ("60 keV", {"energy_kev": 60.0}),
    ("70 kVp", {"spectrum": "70kvp"}),
    ("120 kVp", {"spectrum": "120kvp"}),
]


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


def field_rows(vol, a):
    """Per parameterization, per beam: ms/DRR of the two-material field on the CPU renderer
    (medians of interleaved rounds), of a one-material field of the same lattice (the water
    model), and the field's agreement with the two-material ray-march at the same poses."""
    d = pathlib.Path(a.lf_dir)
    d.mkdir(parents=True, exist_ok=True)
    g = lfdrr.Geometry(pixels=a.pixels)
    rng = np.random.default_rng(1)
    poses = np.zeros((a.lf_drrs, 6))
    poses[:, :3] = rng.uniform(-3, 3, (a.lf_drrs, 3))
    poses[:, 3:] = rng.uniform(-8, 8, (a.lf_drrs, 3))
    rows = []
    for param in ("2pp", "dpp"):
        kw = dict(budget=a.lf_budget, param=param, progress=False, mode="resume")
        two = lfdrr.bake(vol, d / f"physics-{param}-two.zarr", materials="water,bone", **kw)
        one = lfdrr.bake(vol, d / f"physics-{param}-one.zarr", **kw)
        two = lfdrr.LightField.open(two.path, device="cpu")
        one = lfdrr.LightField.open(one.path, device="cpu")
        calls = [("one-material field, water model", one, {})] + [
            (name, two, beam) for name, beam in BEAMS]
        for _, lf, beam in calls:
            lf.render(poses[:2], g, **beam)
        times = {name: [] for name, _, _ in calls}
        for _ in range(a.rounds):
            for name, lf, beam in calls:
                t = time.perf_counter()
                lf.render(poses, g, **beam)
                times[name].append((time.perf_counter() - t) / len(poses))
        check = poses[: a.check_drrs]
        for name, lf, beam in calls:
            got = lf.render(check, g, **beam)
            ref = lfdrr.render(vol, check, g, method="raymarch", **beam)
            d_ = got - ref
            rows.append((param, name, float(np.median(times[name])), got.sum() / ref.sum(),
                         np.sqrt((d_ ** 2).sum() / (ref ** 2).sum()), np.abs(d_).max()))
            print(f"{param} {name}: {rows[-1][2] * 1e3:.2f} ms/DRR, rel L2 {rows[-1][4]:.2e}",
                  flush=True)
    return rows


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
    ap.add_argument("--lf-budget", default="32MiB", help="light-field budget per channel")
    ap.add_argument("--lf-drrs", type=int, default=32, help="DRRs per timed light-field call")
    ap.add_argument("--rounds", type=int, default=6, help="interleaved rounds of those calls")
    ap.add_argument("--check-drrs", type=int, default=8, help="DRRs compared with the ray-march")
    ap.add_argument("--lf-dir", default="target/bench-fields", help="where fields are kept")
    a = ap.parse_args()
    if lfdrr.__build_profile__ != "release":
        print("warning: a debug build of the extension: build it with "
              "`maturin develop --release` for timings", file=sys.stderr)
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
    lf_rows = field_rows(vol, a)
    out = pathlib.Path(a.out)
    figure(images, bone, tissue, out.with_suffix(".png"))
    write(out, a, rows, bone, tissue, bone_path, lf_rows)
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


def write(out, a, rows, bone, tissue, bone_path, lf_rows):
    cmd = "python " + " ".join([pathlib.Path(sys.argv[0]).as_posix()] + sys.argv[1:])
    lines = [
        "# DRRs through two materials: water model, 60 keV, 70 and 120 kVp",
        "",
        f"Written by `{cmd}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} "
        f"(lfdrr {lfdrr.__version__} ({commit()})).",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores; adapter: {lfdrr.adapter()}; the "
        f"extension a {lfdrr.__build_profile__} build.",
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
        f"the ray-march (r16float, h = 0.5 voxel) over {a.raymarch_drrs}, after a warm-up DRR (a "
        "spectrum's line-integral table is built on a CT's first call, the warm-up, and kept). "
        "Ray-march error: rel L2 against the exact DRR of the same beam.",
        "",
        "| beam | bone contrast | bone mean | tissue mean | exact, ms/DRR | ray-march, ms/DRR "
        "| ray-march rel L2 |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, c, b, t, te, tm, rel in rows:
        lines.append(f"| {name} | {c:.3f} | {b:.3f} | {t:.3f} | {te * 1e3:.0f} | {tm * 1e3:.0f} "
                     f"| {rel:.2e} |")
    lines += [
        "",
        "## Light fields through two materials",
        "",
        f"Fields baked with `materials=\"water,bone\"` ({a.lf_budget} per channel, f16, the "
        "planner's layout) and, of the same lattice, with one material; both rendered by the "
        f"CPU renderer, {a.lf_drrs} random poses of the space per call, medians of {a.rounds} "
        "rounds that interleave every row (one run, so the ratios compare like with like). "
        f"Agreement: {a.check_drrs} of those poses against the ray-march of the same beam "
        "(r16float, h = 0.5 voxel; the bake's own sampling differs slightly).",
        "",
        "| field | beam | ms/DRR | vs the one-material field | sum ratio | rel L2 | max abs |",
        "|---|---|---|---|---|---|---|",
    ]
    for param in ("2pp", "dpp"):
        mine = [r for r in lf_rows if r[0] == param]
        base = mine[0][2]
        for _, name, ms, ratio, rel, mx in mine:
            lines.append(f"| {param} | {name} | {ms * 1e3:.2f} | {ms / base:.2f}x | {ratio:.5f} | "
                         f"{rel:.2e} | {mx:.3f} |")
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
