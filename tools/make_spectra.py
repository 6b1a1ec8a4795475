#!/usr/bin/env python3
"""Writes the built-in X-ray tube spectra, data/spectra/<kvp>kvp.csv, with spekpy.

Tungsten anode, 12 deg anode angle, 2.5 mm Al total filtration (the least IEC 60601-1-3
allows above 70 kVp), 1 keV bins, fluence per bin at 1 m per mAs as spekpy gives it:
  python3 tools/make_spectra.py   (needs `pip install spekpy`)
"""
import pathlib

import spekpy

OUT = pathlib.Path(__file__).resolve().parent.parent / "data" / "spectra"


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    for kvp in (70, 120):
        s = spekpy.Spek(kvp=kvp, th=12, dk=1.0)
        s.filter("Al", 2.5)
        energies, fluence = s.get_spectrum()
        hvl = s.get_hvl1()
        lines = [
            f"# {kvp} kVp tungsten-anode spectrum: spekpy {spekpy.__version__}, anode angle 12 deg,",
            "# 2.5 mm Al filtration, 1 keV bins; fluence per keV at 1 m per mAs (photons/cm2).",
            f"# First half-value layer {hvl:.2f} mm Al. Regenerate: python3 tools/make_spectra.py",
            "energy_kev,fluence",
        ]
        floor = 1e-9 * max(fluence)
        lines += [f"{e:g},{f:.6e}" for e, f in zip(energies, fluence) if f > floor]
        (OUT / f"{kvp}kvp.csv").write_text("\n".join(lines) + "\n")
        print(OUT / f"{kvp}kvp.csv", f"HVL {hvl:.2f} mm Al")


if __name__ == "__main__":
    main()
