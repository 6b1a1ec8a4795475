"""Calls that cannot abort the interpreter or ignore Ctrl-C: an output too large to allocate
is a MemoryError naming its size; Ctrl-C stops a long render, bake or registration within one
submission and raises KeyboardInterrupt, leaving an interrupted bake resumable."""

import os
import signal
import threading
import time

import numpy as np
import pytest

import lfdrr


@pytest.fixture(scope="module")
def field(tmp_path_factory, adapter):
    d = tmp_path_factory.mktemp("safe")
    vol = lfdrr.Volume.phantom(8.0)
    return vol, lfdrr.bake(vol, d / "phantom.zarr", budget="2MiB", progress=False)


def interrupted_after(seconds, call):
    """Sends this process SIGINT `seconds` into `call()`; returns how long `call` took to raise
    KeyboardInterrupt."""
    timer = threading.Timer(seconds, lambda: os.kill(os.getpid(), signal.SIGINT))
    t = time.monotonic()
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            call()
    finally:
        timer.cancel()
    return time.monotonic() - t


def test_an_output_too_large_to_allocate_is_a_memory_error(field):
    vol, lf = field
    poses = np.zeros((100_000, 6))
    huge = lfdrr.Geometry(pixels=16384)
    with pytest.raises(MemoryError, match=r"100000 DRRs of 268435456 pixels need \d+ bytes"):
        lfdrr.render(vol, poses, huge)
    with pytest.raises(MemoryError, match="cannot be allocated"):
        lf.render(poses, huge)
    # The interpreter goes on.
    assert lf.render([0, 0, 0, 0, 0, 0]).shape[0] == 1


def test_ctrl_c_stops_a_long_light_field_render(field):
    _, lf = field
    poses = np.zeros((20_000, 6))
    g = lfdrr.Geometry(pixels=256)
    took = interrupted_after(1.0, lambda: lf.render(poses, g))
    assert took < 10, f"{took:.1f} s"
    assert lf.render(poses[:2], g).shape == (2, 256, 256)


def test_ctrl_c_stops_a_long_ct_render(field):
    vol, _ = field
    poses = np.zeros((20_000, 6))
    took = interrupted_after(1.0, lambda: lfdrr.render(vol, poses, lfdrr.Geometry(pixels=256)))
    assert took < 10, f"{took:.1f} s"


def test_ctrl_c_stops_a_bake_and_the_store_resumes(field, tmp_path):
    vol, _ = field
    out = tmp_path / "big.zarr"
    took = interrupted_after(
        1.0, lambda: lfdrr.bake(vol, out, budget="256MiB", sample="f32", progress=False)
    )
    assert took < 30, f"{took:.1f} s"
    partial = tmp_path / "big.zarr.partial"
    assert partial.exists() and not out.exists(), list(tmp_path.iterdir())
    # Baking again resumes the store and finishes it.
    lf = lfdrr.bake(vol, out, budget="256MiB", sample="f32", progress=False)
    assert out.exists() and not partial.exists()
    assert lf.render([0, 0, 0, 0, 0, 0]).shape[0] == 1
