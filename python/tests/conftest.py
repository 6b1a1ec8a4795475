"""Fixtures of the Python package's tests: a small CT written by the tests (MetaImage, whose
geometry is plain text), the `lfdrr` CLI binary to compare with, and the adapter, printed.

GPU tests fail (never skip) when there is no adapter: `lfdrr.adapter()` raises GpuError.
"""

import os
import pathlib
import shutil
import signal
import subprocess

import numpy as np
import pytest

import lfdrr

ROOT = pathlib.Path(__file__).resolve().parents[2]


def pytest_report_header(config):
    try:
        return f"lfdrr {lfdrr.__version__}, adapter: {lfdrr.adapter()}"
    except lfdrr.GpuError as e:  # the GPU tests fail with this message
        return f"lfdrr {lfdrr.__version__}, NO ADAPTER: {e}"


@pytest.fixture(scope="session", autouse=True)
def ctrl_c_is_keyboard_interrupt():
    """Python's own SIGINT handler for the whole run. A process that a shell without job control
    starts in the background (`cmd &` in a script) inherits SIGINT ignored, and Python then
    installs no KeyboardInterrupt handler: the Ctrl-C tests would see nothing."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture(scope="session")
def adapter():
    name = lfdrr.adapter()
    print(f"adapter: {name}")
    return name


@pytest.fixture(scope="session")
def cli():
    """The `lfdrr` binary `cargo test` / `cargo build` left (LFDRR_BIN overrides); missing is
    a failure, not a skip: the bitwise comparisons are the point of these tests."""
    env = os.environ.get("LFDRR_BIN")
    candidates = [pathlib.Path(env)] if env else [
        ROOT / "target" / "debug" / "lfdrr",
        ROOT / "target" / "release" / "lfdrr",
    ]
    found = shutil.which("lfdrr")
    if found and not env:
        candidates.append(pathlib.Path(found))
    for c in candidates:
        if c.is_file():
            return c
    raise AssertionError(
        f"no lfdrr binary at {[str(c) for c in candidates]}: run `cargo build` first "
        "(or set LFDRR_BIN)"
    )


def run_cli(binary, *args):
    p = subprocess.run([str(binary), *map(str, args)], capture_output=True, text=True)
    assert p.returncode == 0, f"lfdrr {' '.join(map(str, args))}\n{p.stderr}"
    return p


def write_mha(path, hu_zyx, spacing_mm, origin_mm, direction):
    """A MetaImage of int16 HU `hu_zyx[k, j, i]`. `direction`'s columns are the axes i, j, k;
    MetaImage's TransformMatrix lists the axes one after the other (ITK's reading)."""
    nz, ny, nx = hu_zyx.shape
    tm = " ".join(repr(float(v)) for v in np.asarray(direction).T.ravel())
    header = (
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n"
        f"TransformMatrix = {tm}\n"
        f"Offset = {' '.join(repr(float(v)) for v in origin_mm)}\n"
        f"ElementSpacing = {' '.join(repr(float(v)) for v in spacing_mm)}\n"
        f"DimSize = {nx} {ny} {nz}\nElementType = MET_SHORT\nElementDataFile = LOCAL\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(np.ascontiguousarray(hu_zyx, dtype="<i2").tobytes())


def blob_ct(shape_zyx=(24, 20, 28)):
    """A lumpy body of water with a bone and an air pocket, in whole HU (exact in int16)."""
    nz, ny, nx = shape_zyx
    k, j, i = np.meshgrid(
        np.linspace(-1, 1, nz), np.linspace(-1, 1, ny), np.linspace(-1, 1, nx), indexing="ij"
    )
    hu = np.full(shape_zyx, -1000.0)
    body = (i / 0.9) ** 2 + (j / 0.8) ** 2 + (k / 0.95) ** 2 < 1
    hu[body] = 20.0 + 30.0 * np.sin(5 * i + 3 * k)[body]
    hu[(i - 0.3) ** 2 + (j + 0.2) ** 2 < 0.04] = 900.0
    hu[(i + 0.4) ** 2 + (j - 0.1) ** 2 + (k - 0.3) ** 2 < 0.05] = -800.0
    return np.round(hu).astype(np.int16)


@pytest.fixture(scope="session")
def ct_files(tmp_path_factory):
    """The blob CT as MetaImage twice: identity axes, and rotated axes (i along -y, j along +x,
    k along +z) with a non-trivial origin."""
    d = tmp_path_factory.mktemp("ct")
    hu = blob_ct()
    spacing = (6.0, 7.0, 8.0)
    plain = d / "plain.mha"
    origin = (-81.0, -66.5, -92.0)
    write_mha(plain, hu, spacing, origin, np.eye(3))
    rot = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rotated = d / "rotated.mha"
    write_mha(rotated, hu, spacing, (30.0, 75.0, -92.0), rot)
    return {
        "hu": hu,
        "spacing": spacing,
        "plain": (plain, origin, np.eye(3)),
        "rotated": (rotated, (30.0, 75.0, -92.0), rot),
    }
