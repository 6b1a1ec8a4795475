"""The documentation's Python runs: every ``python`` block of README.md and docs/python.md is
executed on small data (the thorax phantom at 8 mm, written as a NIfTI file, stands for
``chest.nii.gz``; budgets become 2 MiB), so a renamed function or argument fails here. Blocks that
talk to a running service (``requests``) are docs/service.md's and are not run."""

import pathlib
import re

import nibabel as nib
import numpy as np
import pytest

import lfdrr

ROOT = pathlib.Path(__file__).resolve().parents[2]
DOCS = ["README.md", "docs/python.md"]


def python_blocks(text):
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def write_nifti(path, vol):
    """``vol`` as a NIfTI file (nibabel: RAS affine, ``hu[i, j, k]``)."""
    ras = np.diag([-1.0, -1.0, 1.0])
    affine = np.eye(4)
    affine[:3, :3] = ras @ vol.direction @ np.diag(vol.spacing_mm)
    affine[:3, 3] = ras @ np.array(vol.origin_mm)
    nib.save(nib.Nifti1Image(vol.to_numpy("xyz"), affine), path)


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
    ct = tmp_path / "chest.nii.gz"
    write_nifti(ct, lfdrr.Volume.phantom(8.0))
    code = block.replace('"chest.nii.gz"', repr(str(ct)))
    code = code.replace('"chest.zarr"', repr(str(tmp_path / "chest.zarr")))
    code = re.sub(r'budget="[0-9]+[KMG]iB"', 'budget="2MiB"', code)
    scope = {}
    exec(compile(code, f"{doc} block {i}", "exec"), scope)
    # The README's promise: two 512² DRRs.
    if "drrs" in scope:
        assert scope["drrs"].shape == (2, 512, 512)
        assert np.isfinite(scope["drrs"]).all()
