"""PyTorch in and out: tensors (and anything that speaks DLPack) are accepted wherever arrays
are, and ``array="torch"`` returns a CPU tensor sharing the DRRs' memory."""

import numpy as np
import pytest
import torch

import lfdrr


class DlpackOnly:
    """An array of another package that numpy reads only through DLPack."""

    def __init__(self, a):
        self._a = np.ascontiguousarray(a)

    def __dlpack__(self, **kwargs):
        return self._a.__dlpack__(**kwargs)

    def __dlpack_device__(self):
        return self._a.__dlpack_device__()


@pytest.fixture(scope="module")
def field(tmp_path_factory, adapter):
    vol = lfdrr.Volume.phantom(8.0)
    return vol, lfdrr.bake(vol, tmp_path_factory.mktemp("torch") / "f.zarr", budget="2MiB", progress=False)


def test_tensors_in(field):
    vol, lf = field
    g = lfdrr.Geometry(pixels=24)
    poses = np.array([[0, 0, 0, 0, 0, 0], [2, -1, 3, 4, 0, -2]])
    ref = lf.render(poses, g)
    for given in (torch.from_numpy(poses), torch.tensor(poses, dtype=torch.float32), DlpackOnly(poses)):
        np.testing.assert_allclose(lf.render(given, g), ref, rtol=1e-6, atol=1e-6)
    hu = torch.from_numpy(vol.to_numpy())
    again = lfdrr.Volume.from_numpy(hu, vol.spacing_mm, vol.origin_mm)
    np.testing.assert_array_equal(again.to_numpy(), vol.to_numpy())
    covered = lf.contains(torch.from_numpy(poses))
    assert covered.tolist() == [True, True]
    with pytest.raises(ValueError, match="dtype"):
        lf.render(torch.zeros(6, dtype=torch.complex64), g)


def test_tensors_out(field):
    vol, lf = field
    g = lfdrr.Geometry(pixels=24)
    out = lf.render([0, 0, 0, 0, 0, 0], g, array="torch")
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float32 and out.shape == (1, 24, 24)
    assert out.device.type == "cpu"
    np.testing.assert_array_equal(out.numpy(), lf.render([0, 0, 0, 0, 0, 0], g))
    ct = lfdrr.render(vol, [0, 0, 0, 0, 0, 0], g, method="exact", array="torch")
    assert isinstance(ct, torch.Tensor)
    with pytest.raises(ValueError, match='array: `jax` is not "numpy" or "torch"'):
        lf.render([0] * 6, g, array="jax")
    # A registration takes a rendered tensor as its X-ray.
    res = lfdrr.register(out[0], ct=vol, method="raymarch", geometry=g, levels=[1], max_drrs=20)
    assert len(res["pose"]) == 6
