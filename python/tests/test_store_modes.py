"""``bake(mode=...)``: "create" refuses a finished field, "resume" keeps one of the same
settings (and refuses one of others, naming what differs), "overwrite" replaces it; the
deprecated ``overwrite=True`` still replaces, with a warning."""

import pytest

import lfdrr


def test_bake_modes(tmp_path, adapter):
    vol = lfdrr.Volume.phantom(8.0)
    out = tmp_path / "phantom.zarr"
    small = dict(budget="1MiB", progress=False)
    first = lfdrr.bake(vol, out, **small)
    stamp = (out / "zarr.json").stat().st_mtime_ns

    with pytest.raises(lfdrr.FormatError, match="already exists.*mode resume.*overwrite"):
        lfdrr.bake(vol, out, **small)
    kept = lfdrr.bake(vol, out, mode="resume", **small)
    assert (out / "zarr.json").stat().st_mtime_ns == stamp, "kept as it was"
    assert kept.info["total_samples"] == first.info["total_samples"]

    with pytest.raises(lfdrr.FormatError, match=r"different settings.*mode overwrite"):
        lfdrr.bake(vol, out, mode="resume", budget="2MiB", progress=False)
    bigger = lfdrr.bake(vol, out, mode="overwrite", budget="2MiB", progress=False)
    assert bigger.info["total_samples"] > first.info["total_samples"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["phantom.zarr"], "nothing beside it"

    with pytest.warns(DeprecationWarning, match='mode="overwrite"'):
        again = lfdrr.bake(vol, out, overwrite=True, **small)
    assert again.info["total_samples"] == first.info["total_samples"]

    with pytest.raises(ValueError, match="`mode`: `append` is not create, resume or overwrite"):
        lfdrr.bake(vol, out, mode="append", **small)
