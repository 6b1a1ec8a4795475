"""The documentation's Python runs: every ``python`` block of README.md and docs/python.md is
executed on small data (the thorax phantom at 8 mm, written as a MetaImage, stands for
``chest.nii.gz``; budgets become 2 MiB), so a renamed function or argument fails here. Blocks that
talk to a running service (``requests``) are docs/service.md's and are not run."""

import pathlib
import re

import numpy as np
import pytest

import lfdrr

ROOT = pathlib.Path(__file__).resolve().parents[2]
DOCS = ["README.md", "docs/python.md"]


def python_blocks(text):
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def write_mha(path, vol):
    hu = vol.to_numpy("zyx").astype("<f4")
    nx, ny, nz = vol.shape
    sx, sy, sz = vol.spacing_mm
    ox, oy, oz = vol.origin_mm
    d = vol.direction
    matrix = " ".join(str(d[r, c]) for c in range(3) for r in range(3))
    header = (
        "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n"
        f"TransformMatrix = {matrix}\nOffset = {ox} {oy} {oz}\n"
        f"ElementSpacing = {sx} {sy} {sz}\nDimSize = {nx} {ny} {nz}\n"
        "ElementType = MET_FLOAT\nElementDataFile = LOCAL\n"
    )
    path.write_bytes(header.encode() + hu.tobytes())


CASES = [
    (doc, i, block)
    for doc in DOCS
    for i, block in enumerate(python_blocks((ROOT / doc).read_text()))
    if "requests" not in block
]


def test_the_documents_have_python_blocks():
    assert len(CASES) >= 2, CASES


@pytest.mark.parametrize("doc,i,block", CASES, ids=[f"{d}#{i}" for d, i, _ in CASES])
def test_a_documented_python_block_runs(doc, i, block, tmp_path, adapter):
    ct = tmp_path / "chest.mha"
    write_mha(ct, lfdrr.Volume.phantom(8.0))
    code = block.replace('"chest.nii.gz"', repr(str(ct)))
    code = code.replace('"chest.zarr"', repr(str(tmp_path / "chest.zarr")))
    code = re.sub(r'budget="[0-9]+[KMG]iB"', 'budget="2MiB"', code)
    scope = {}
    exec(compile(code, f"{doc} block {i}", "exec"), scope)
    # The README's promise: two 512² DRRs.
    if "drrs" in scope:
        assert scope["drrs"].shape == (2, 512, 512)
        assert np.isfinite(scope["drrs"]).all()
