"""A 2D/3D registration loop written in Python: scipy.optimize's Powell on light-field DRRs.

Bakes a small 2PP light field of a CT (the built-in phantom unless a CT file is given), makes an
"X-ray" by ray-marching the CT at a known pose, then searches the pose from a start 3 mm / 3 deg
away by maximising the normalised cross correlation (NCC) of light-field DRRs with it. Each cost
evaluation is one `LightField.render` call (the field stays on the device between calls).
Finally it runs lfdrr's own registration (`lfdrr.register`, Nelder-Mead coarse to fine with the
similarity reduced on the GPU) from the same start, for comparison.

    pip install scipy            # besides lfdrr (pip install ./python)
    python examples/python/register_scipy.py [CT] [--field FIELD.zarr] [--pixels 128]
"""

import argparse
import time

import numpy as np
from scipy.optimize import minimize

import lfdrr


def ncc(a, b):
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ct", nargs="?", help="CT file (default: the built-in phantom at 4 mm)")
    ap.add_argument("--field", default="register-example.zarr", help="light field to bake/reuse")
    ap.add_argument("--budget", default="16MiB")
    ap.add_argument("--pixels", type=int, default=128)
    a = ap.parse_args()

    print("adapter:", lfdrr.adapter())
    ct = lfdrr.read_ct(a.ct) if a.ct else lfdrr.Volume.phantom(4.0)
    try:
        field = lfdrr.LightField.open(a.field, ct=ct)
        print("reusing", a.field)
    except FileNotFoundError:
        t = time.perf_counter()
        field = lfdrr.bake(ct, a.field, budget=a.budget)
        print(f"baked {a.field} in {time.perf_counter() - t:.1f} s")
    print("field:", field.info["parameterization"], field.info["error_estimate"])

    geometry = lfdrr.Geometry(pixels=a.pixels)
    truth = np.array([2.0, -1.5, 1.0, 4.0, -3.0, 2.0])  # rx, ry, rz deg; tx, ty, tz mm
    xray = lfdrr.render(ct, truth, geometry)[0]  # the "X-ray": a ray-marched DRR
    start = truth + np.array([3.0, -3.0, 3.0, -3.0, 3.0, -3.0])

    evaluations = [0]

    def cost(x):
        evaluations[0] += 1
        # Clamp-free: a pose the field cannot serve costs the worst score.
        if not field.contains(x, geometry):
            return 2.0
        drr = field.render(x, geometry)[0]
        return 1.0 - ncc(drr, xray)

    t = time.perf_counter()
    res = minimize(cost, start, method="Powell", options={"xtol": 1e-3, "ftol": 1e-9})
    seconds = time.perf_counter() - t
    print(f"scipy Powell: pose {np.round(res.x, 3)} (truth {truth}), NCC {1 - res.fun:.6f}, "
          f"{evaluations[0]} DRRs in {seconds:.2f} s")
    print(f"  |error| max: {np.abs(res.x - truth)[:3].max():.3f} deg, "
          f"{np.abs(res.x - truth)[3:].max():.3f} mm")

    t = time.perf_counter()
    out = lfdrr.register(xray, fields=field, init=start)
    print(f"lfdrr.register: pose {np.round(out['pose'], 3)}, NCC {out['similarity']:.6f}, "
          f"{out['drrs']} DRRs in {time.perf_counter() - t:.2f} s, converged {out['converged']}")


if __name__ == "__main__":
    main()
