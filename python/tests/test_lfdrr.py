"""The Python package against the CLI (bitwise), against itself (orders, directions, files vs
arrays), against the ray-march that baked a field (absolute errors), and its failure paths."""

import json
import threading
import time

import numpy as np
import pytest

import lfdrr
from conftest import blob_ct, run_cli

GEO = dict(pixels=(48, 32))  # non-square: rows and cols cannot be swapped unnoticed
POSES = np.array(
    [[0, 0, 0, 0, 0, 0], [2.5, -1.0, 0.5, 3.0, -4.0, 2.0], [-4.0, 3.0, -2.0, -8.0, 5.0, -6.0]]
)


def pose_arg(p):
    return ",".join(repr(float(v)) for v in p)


@pytest.fixture(scope="module")
def phantom_field(tmp_path_factory, adapter):
    """A tiny 2PP field (2 MiB of f16) of the phantom at 8 mm, baked once."""
    d = tmp_path_factory.mktemp("field")
    vol = lfdrr.Volume.phantom(8.0)
    lf = lfdrr.bake(vol, d / "phantom.zarr", budget="2MiB", progress=False)
    return vol, lf, d / "phantom.zarr"


def test_adapter_is_named(adapter):
    assert adapter and ("Vulkan" in adapter or "Metal" in adapter or "Dx12" in adapter)


@pytest.mark.parametrize("method", ["raymarch", "exact"])
def test_render_is_bitwise_the_cli(ct_files, cli, tmp_path, method, adapter):
    path = ct_files["plain"][0]
    vol = lfdrr.read_ct(path)
    poses_file = tmp_path / "poses.txt"
    poses_file.write_text("\n".join(pose_arg(p) for p in POSES) + "\n")
    out = tmp_path / "cli.npy"
    run_cli(cli, "render", "--ct", path, "--method", method, "--poses", poses_file,
            "--pixels", "48,32", "--quantity", "intensity", "--mu-water", "0.03", "--out", out)
    ours = lfdrr.render(vol, POSES, lfdrr.Geometry(**GEO), method=method,
                        quantity="intensity", mu_water=0.03)
    theirs = np.load(out)
    assert ours.dtype == np.float32 and ours.shape == (3, 32, 48) == theirs.shape
    assert np.array_equal(ours, theirs)
    # A path works where a Volume does, and one pose gives a stack of one.
    one = lfdrr.render(path, POSES[1], lfdrr.Geometry(**GEO), method=method,
                       quantity="intensity", mu_water=0.03)
    assert one.shape == (1, 32, 48) and np.array_equal(one[0], theirs[1])
    assert 0.0 < float(theirs.min()) < 0.5 and float(theirs.max()) <= 1.0  # attenuated, not empty


def test_from_numpy_in_both_orders_is_the_file(ct_files, adapter):
    path, origin, eye = ct_files["plain"]
    hu, spacing = ct_files["hu"], ct_files["spacing"]
    from_file = lfdrr.read_ct(path)
    zyx = lfdrr.Volume.from_numpy(hu, spacing, origin, eye)
    xyz = lfdrr.Volume.from_numpy(hu.transpose(2, 1, 0), spacing, origin, order="xyz")
    nz, ny, nx = hu.shape
    for v in (from_file, zyx, xyz):
        assert v.shape == (nx, ny, nz)
        assert np.allclose(v.spacing_mm, spacing) and np.allclose(v.origin_mm, origin)
        assert np.allclose(v.direction, eye)
        assert np.array_equal(v.to_numpy(), hu.astype(np.float32))
        assert np.array_equal(v.to_numpy(order="xyz"), hu.transpose(2, 1, 0))
    assert zyx.content_hash() == from_file.content_hash() == xyz.content_hash()
    g = lfdrr.Geometry(**GEO)
    ref = lfdrr.render(from_file, POSES, g)
    assert np.array_equal(lfdrr.render(zyx, POSES, g), ref)
    assert np.array_equal(lfdrr.render(xyz, POSES, g), ref)
    ex = lfdrr.render(from_file, POSES, g, method="exact")
    assert np.array_equal(lfdrr.render(xyz, POSES, g, method="exact"), ex)


def test_non_identity_direction_is_the_file(ct_files, adapter):
    path, origin, rot = ct_files["rotated"]
    hu, spacing = ct_files["hu"], ct_files["spacing"]
    from_file = lfdrr.read_ct(path)
    assert np.allclose(from_file.direction, rot)
    v = lfdrr.Volume.from_numpy(hu, spacing, origin, rot)
    assert np.allclose(v.direction, rot)
    # The centre of the box: origin + R (spacing * (n - 1) / 2).
    n = np.array(hu.shape[::-1], dtype=float)
    centre = np.array(origin) + rot @ (np.array(spacing) * (n - 1) / 2)
    assert np.allclose(v.center_mm, centre)
    g = lfdrr.Geometry(**GEO)
    for method in ("raymarch", "exact"):
        a = lfdrr.render(v, POSES, g, method=method)
        assert np.array_equal(a, lfdrr.render(from_file, POSES, g, method=method))
    # Not vacuous: the rotated CT's DRR is not the plain one's.
    plain = lfdrr.render(ct_files["plain"][0], POSES, g)
    assert np.abs(a - plain).max() > 0.1


def test_bake_open_render_against_the_ray_march(phantom_field, cli, tmp_path):
    vol, lf, path = phantom_field
    info = lf.info
    assert info["parameterization"] == "2pp" and info["sample_type"] == "f16"
    assert info["has_ct"] and info["total_samples"] > 0 and info["bytes_on_disk"] > 0
    est = info["error_estimate"]
    assert set(est) == {"eps1_mean_dev_mm", "eps1_p99_dev_mm", "rays"}, est
    assert 0 < est["eps1_mean_dev_mm"] <= est["eps1_p99_dev_mm"] < 10 and est["rays"] > 1000
    assert info["ct"]["content_hash"] == vol.content_hash()
    g = lfdrr.Geometry(pixels=64)
    # The interior and the bounds of the reference space (|t| <= 20 mm, rotation <= 10 deg).
    poses = np.array([
        [0, 0, 0, 0, 0, 0],
        [3, -2, 1, 5, -4, 2],
        [9.9, 0, 0, 0, 0, 0],
        [0, 0, -9.9, 0, 0, 0],
        [0, 0, 0, 19.9, 0, 0],
        [0, 0, 0, 0, -19.9, 19.9],
    ])
    for p in poses:
        assert lf.contains(p)
    a = lf.render(poses, g)
    r = lfdrr.render(vol, poses, g)
    for i in range(len(poses)):
        d = a[i] - r[i]
        rel_l2 = np.linalg.norm(d) / np.linalg.norm(r[i])
        sum_ratio = a[i].sum() / r[i].sum()
        assert rel_l2 < 0.02, (poses[i], rel_l2)
        assert abs(sum_ratio - 1) < 0.005, (poses[i], sum_ratio)
        assert np.abs(d).max() < 0.25 * r[i].max(), (poses[i], np.abs(d).max())
    # Reopened without its CT: the same images; and bitwise the CLI's.
    again = lfdrr.LightField.open(path)
    assert np.array_equal(again.render(poses, g), a)
    assert not again.info["has_ct"]
    out = tmp_path / "lf.npy"
    # Both choose the renderer as "auto" does (the CPU renderer on a CPU adapter).
    run_cli(cli, "render", "--lf", path, "--pose", pose_arg(poses[1]), "--pixels", "64",
            "--out", out)
    assert np.array_equal(np.load(out), a[1])
    assert lf.last_render_seconds > 0


def test_the_renderer_is_chosen_as_the_cli_chooses_it(phantom_field, cli, tmp_path):
    vol, lf, path = phantom_field
    g = lfdrr.Geometry(pixels=48)
    poses = np.array([[0, 0, 0, 0, 0, 0], [3, -2, 1, 5, -4, 2], [-4, 3, 2, -9, 6, 4]])
    adapter_is_cpu = "(Cpu," in lfdrr.adapter()
    assert lf.info["device"] == ("cpu" if adapter_is_cpu else "gpu")
    images = {}
    for device in ["gpu", "cpu"]:
        f = lfdrr.LightField.open(path, device=device)
        info = f.info
        assert info["device"] == device and device.upper() in info["renderer"], info
        assert (info["device_bytes"] > 0) == (device == "gpu"), info
        assert (info["host_bytes"] > 0) == (device == "cpu"), info
        images[device] = f.render(poses, g)
        # Bitwise the CLI's images with the same --device.
        out = tmp_path / f"{device}.npy"
        np.savetxt(tmp_path / "p.txt", poses, delimiter=",")
        run_cli(cli, "render", "--lf", path, "--poses", tmp_path / "p.txt", "--pixels", "48",
                "--device", device, "--out", out)
        assert np.array_equal(np.load(out), images[device]), device
    # The two renderers agree (the CPU renderer is the GPU renderer's CPU twin bit for bit; the
    # WGSL's plane crossings may round differently in the last bit).
    d = images["cpu"] - images["gpu"]
    assert np.abs(d).max() <= 1e-3 * np.abs(images["gpu"]).max(), np.abs(d).max()
    with pytest.raises(ValueError, match="one of auto, gpu, cpu"):
        lfdrr.LightField.open(path, device="tpu")


def test_outside_the_space(phantom_field):
    vol, lf, path = phantom_field
    g = lfdrr.Geometry(pixels=32)
    far = [30, 0, 0, 0, 0, 0]
    assert not lf.contains(far)
    with pytest.raises(lfdrr.OutOfSpaceError, match="tau") as e:
        lf.render(far, g)
    assert isinstance(e.value, ValueError)
    # Ray-marched on request, as the library's ray-march renders it.
    fb = lf.render([far, [0] * 6], g, fallback="raymarch")
    assert np.array_equal(fb[0], lfdrr.render(vol, far, g)[0])
    with pytest.raises(ValueError, match="needs the CT"):
        lfdrr.LightField.open(path).render(far, g, fallback="raymarch")
    # Another gantry than the field's is refused by name.
    with pytest.raises(lfdrr.OutOfSpaceError):
        lf.render([0] * 6, lfdrr.Geometry(pixels=32, gantry_deg=90))


def test_errors_name_the_problem(tmp_path, ct_files):
    with pytest.raises(FileNotFoundError, match="nope.nii"):
        lfdrr.read_ct(tmp_path / "nope.nii")
    with pytest.raises(FileNotFoundError, match="nope.zarr"):
        lfdrr.LightField.open(tmp_path / "nope.zarr")
    (tmp_path / "empty.zarr").mkdir()  # a directory, but no store: its zarr.json is named
    with pytest.raises(FileNotFoundError, match="empty.zarr/zarr.json"):
        lfdrr.LightField.open(tmp_path / "empty.zarr")
    (tmp_path / "empty.zarr" / "zarr.json").write_text("{not json")
    with pytest.raises(lfdrr.FormatError, match="zarr.json"):
        lfdrr.LightField.open(tmp_path / "empty.zarr")
    bad = tmp_path / "truncated.mha"
    raw = ct_files["plain"][0].read_bytes()
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(lfdrr.FormatError, match="truncated.mha"):
        lfdrr.read_ct(bad)
    assert issubclass(lfdrr.FormatError, ValueError)
    assert issubclass(lfdrr.GpuError, RuntimeError)
    v = lfdrr.Volume.phantom(16.0)
    with pytest.raises(ValueError, match=r"poses\[0\]\.rx = NaN is not finite"):
        lfdrr.render(v, [np.nan, 0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"shape \[6\] or \[n, 6\]"):
        lfdrr.render(v, np.zeros((2, 5)))
    with pytest.raises(ValueError, match="no poses"):
        lfdrr.render(v, np.zeros((0, 6)))
    with pytest.raises(ValueError, match="not a real number type"):
        lfdrr.render(v, ["a"] * 6)
    with pytest.raises(ValueError, match="method"):
        lfdrr.render(v, [0] * 6, method="siddon")
    with pytest.raises(ValueError, match="quantity"):
        lfdrr.render(v, [0] * 6, quantity="dose")
    with pytest.raises(ValueError, match="mu_water"):
        lfdrr.render(v, [0] * 6, mu_water=0)
    with pytest.raises(TypeError, match="Volume or a path"):
        lfdrr.render(42, [0] * 6)
    hu = np.zeros((4, 5, 6))
    with pytest.raises(ValueError, match="dtype complex128"):
        lfdrr.Volume.from_numpy(hu.astype(complex), (1, 1, 1))
    with pytest.raises(ValueError, match="dtype bool"):
        lfdrr.Volume.from_numpy(hu > 0, (1, 1, 1))
    with pytest.raises(ValueError, match="3-D array"):
        lfdrr.Volume.from_numpy(hu[0], (1, 1, 1))
    with pytest.raises(ValueError, match="order"):
        lfdrr.Volume.from_numpy(hu, (1, 1, 1), order="yxz")
    with pytest.raises(ValueError, match="orthonormal"):
        lfdrr.Volume.from_numpy(hu, (1, 1, 1), direction=np.diag([1.0, 2.0, 1.0]))
    with pytest.raises(ValueError, match="3x3"):
        lfdrr.Volume.from_numpy(hu, (1, 1, 1), direction=np.eye(2))
    nan = hu.copy()
    nan[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match="NaN|nan|finite"):
        lfdrr.Volume.from_numpy(nan, (1, 1, 1))
    with pytest.raises(ValueError, match="spacing"):
        lfdrr.Volume.from_numpy(hu, (1, 0, 1))
    with pytest.raises(ValueError, match="pixels"):
        lfdrr.Geometry(pixels=0)
    with pytest.raises(ValueError, match="pitch"):
        lfdrr.Geometry(pitch_mm=-0.5)
    with pytest.raises(ValueError, match="sid|sad|SID|SAD"):
        lfdrr.Geometry(sad_mm=2000, sid_mm=1500)
    with pytest.raises(ValueError, match="param"):
        lfdrr.bake(v, tmp_path / "x.zarr", param="3pp")
    with pytest.raises(ValueError, match="parsecs"):
        lfdrr.bake(v, tmp_path / "x.zarr", budget="12parsecs")
    with pytest.raises(ValueError, match="sample"):
        lfdrr.bake(v, tmp_path / "x.zarr", sample="f8")
    with pytest.raises(ValueError, match="step_vox"):
        lfdrr.bake(v, tmp_path / "x.zarr", step_vox=0.0)
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.parametrize(
    "poses, n",
    [
        ([0, 0, 0, 1, 2, 3], 1),
        ((0, 0, 0, 1, 2, 3), 1),
        (np.array([0, 0, 0, 1, 2, 3], dtype=np.float32), 1),
        (np.array([0, 0, 0, 1, 2, 3], dtype=np.int64), 1),
        (np.zeros((4, 6)), 4),
        (np.asfortranarray(np.zeros((3, 6), dtype=np.float32)), 3),
        (np.array([0, 9, 0, 9, 0, 9, 1, 9, 2, 9, 3, 9.0])[::2], 1),  # a strided view
    ],
)
def test_pose_forms(poses, n, adapter):
    v = lfdrr.Volume.phantom(16.0)
    out = lfdrr.render(v, poses, lfdrr.Geometry(pixels=(20, 12)))
    assert out.shape == (n, 12, 20) and out.dtype == np.float32
    assert out.flags["C_CONTIGUOUS"] and out.flags["WRITEABLE"]
    one = lfdrr.render(v, [0, 0, 0, 1, 2, 3] if n == 1 else [0] * 6, lfdrr.Geometry(pixels=(20, 12)))
    assert np.array_equal(out[0], one[0])


@pytest.mark.parametrize("dtype", [np.int16, np.int32, np.int64, np.float32, np.float64, np.uint16])
def test_hu_dtypes(dtype, adapter):
    hu = blob_ct((10, 9, 11)).astype(np.float64)
    if dtype == np.uint16:
        hu = np.clip(hu, 0, None)  # unsigned: the non-negative part
    ref = lfdrr.Volume.from_numpy(hu.astype(np.float32), (9.0, 9.0, 9.0))
    v = lfdrr.Volume.from_numpy(hu.astype(dtype), (9.0, 9.0, 9.0))
    assert np.array_equal(v.to_numpy(), ref.to_numpy())
    g = lfdrr.Geometry(pixels=16)
    assert np.array_equal(lfdrr.render(v, [0] * 6, g), lfdrr.render(ref, [0] * 6, g))


def test_the_gil_is_released_while_rendering(adapter):
    v = lfdrr.Volume.phantom(4.0)
    g = lfdrr.Geometry(pixels=192)
    poses = np.zeros((6, 6))
    lfdrr.render(v, poses[:1], g, method="exact")  # warm
    count = [0]
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            count[0] += 1

    t = threading.Thread(target=spin)
    t.start()
    try:
        time.sleep(0.05)
        before = count[0]
        t0 = time.perf_counter()
        lfdrr.render(v, poses, g, method="exact")
        seconds = time.perf_counter() - t0
        during = count[0] - before
    finally:
        stop.set()
        t.join()
    # Holding the GIL, the spinning thread could not run at all during the call.
    assert seconds > 0.05, seconds
    assert during > 1000, (during, seconds)


@pytest.mark.parametrize("method", ["raymarch", "lightfield"])
def test_register_is_the_cli(phantom_field, cli, tmp_path, method):
    vol, lf, field_path = phantom_field
    ct_path = tmp_path / "phantom.mha"
    # The CLI needs the CT as a file: the same voxels as MetaImage.
    from conftest import write_mha

    write_mha(ct_path, np.round(vol.to_numpy()).astype(np.int16), vol.spacing_mm, vol.origin_mm,
              vol.direction)
    v = lfdrr.read_ct(ct_path)
    assert np.array_equal(v.to_numpy(), np.round(vol.to_numpy()))
    truth = [1.5, -1.0, 2.0, 2.0, -3.0, 1.5]
    xray = lfdrr.render(v, truth, lfdrr.Geometry(pixels=64))[0]
    xray_path = tmp_path / "xray.npy"
    np.save(xray_path, xray)
    init = [0, 0, 0, 0, 0, 0]
    out = tmp_path / "result.json"
    if method == "raymarch":
        run_cli(cli, "register", "--ct", ct_path, "--method", "raymarch", "--xray", xray_path,
                "--pixels", "64", "--init", pose_arg(init), "--out", out)
        ours = lfdrr.register(xray, ct=v, method="raymarch", init=init)
    else:
        # The field was baked from the unrounded phantom: open it without a CT. Both choose
        # the renderer as "auto" does (on a CPU adapter the CPU renderer, scored on the host).
        run_cli(cli, "register", "--lf", field_path, "--xray", xray_path, "--pixels", "64",
                "--init", pose_arg(init), "--out", out)
        ours = lfdrr.register(xray_path, fields=lfdrr.LightField.open(field_path), init=init)
    theirs = json.loads(out.read_text())
    assert set(ours) == set(theirs)
    assert ours["pose"] == theirs["pose"], (ours["pose"], theirs["pose"])
    assert ours["similarity"] == theirs["similarity"] and ours["method"] == method
    assert ours["converged"]
    err = np.abs(np.array(ours["pose"]) - truth)
    assert err.max() < 0.5, ours["pose"]


def test_register_refuses_bad_inputs(phantom_field):
    vol, lf, _ = phantom_field
    img = np.zeros((64, 64), dtype=np.float32)
    with pytest.raises(ValueError, match="one or two views"):
        lfdrr.register([img, img, img], ct=vol)
    with pytest.raises(ValueError, match="needs the light fields"):
        lfdrr.register(img, method="lightfield")
    with pytest.raises(ValueError, match="method raymarch needs the CT"):
        lfdrr.register(img, method="raymarch")
    with pytest.raises(ValueError, match="strictly decreasing"):
        lfdrr.register(img + 1, ct=vol, levels=[1, 2])
    with pytest.raises(ValueError, match="`method`: `siddon` is not lightfield, raymarch or exact"):
        lfdrr.register(img + 1, ct=vol, method="siddon")
    with pytest.raises(ValueError, match="2-D image"):
        lfdrr.register(np.zeros((2, 64, 64)), ct=vol)
    bad = img.copy()
    bad[3, 4] = np.inf
    with pytest.raises(ValueError, match=r"row 3, col 4"):
        lfdrr.register(bad, ct=vol)
    with pytest.raises(ValueError, match="must be > 0"):
        lfdrr.register(img, ct=vol, xray_quantity="intensity")
    with pytest.raises(ValueError, match="gantry2"):
        lfdrr.register([img, img], ct=vol)
    with pytest.raises(ValueError, match="similarity|ncc"):
        lfdrr.register(img + 1, ct=vol, similarity="mi")


def _long_registration_args(vol):
    """A registration of minutes: full resolution only, the tightest tolerance, the most
    iterations, from a start far from the truth."""
    xray = lfdrr.render(vol, [2, -1, 1, 4, -3, 2], lfdrr.Geometry(pixels=128))[0]
    return dict(xrays=xray, ct=vol, method="raymarch", levels=[1], tolerance=1e-12,
                max_iters=100000, initial_step=(4, 4))


def test_a_drr_budget_stops_a_registration_with_its_best_pose(phantom_field):
    vol, _, _ = phantom_field
    t = time.monotonic()
    r = lfdrr.register(**_long_registration_args(vol), max_drrs=60)
    assert time.monotonic() - t < 60
    assert r["budget_spent"] is True and r["converged"] is False
    # The solver's 60 and one to score the view at the result.
    assert r["drrs"] <= 61, r["drrs"]
    assert r["levels"][0]["stopped"] == "the DRR budget (max_drrs) was spent"
    with pytest.raises(ValueError, match="max_drrs"):
        lfdrr.register(**_long_registration_args(vol), max_drrs=0)


def test_ctrl_c_stops_a_registration_with_keyboard_interrupt(phantom_field):
    import os
    import signal

    vol, _, _ = phantom_field
    args = _long_registration_args(vol)
    timer = threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT))
    t = time.monotonic()
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        lfdrr.register(**args)
    waited = time.monotonic() - t
    timer.cancel()
    assert waited < 10, f"Ctrl-C took {waited:.1f} s to stop the registration"
    # The package still works after the interrupt.
    assert lfdrr.register(**args, max_drrs=30)["budget_spent"]


def test_simulated_xrays_follow_the_exposure_and_register(phantom_field):
    vol, lf, _ = phantom_field
    g = lfdrr.Geometry(pixels=64)
    truth = [1.0, -0.5, 0.5, 2.0, -1.0, 1.5]
    wepl = lfdrr.render(vol, truth, g, quantity="wepl")[0]
    photons, gain, offset = 2e4, 0.25, 50.0
    x = lfdrr.simulate_xray(wepl, photons, gain=gain, offset=offset, seed=3)
    assert x.shape == wepl.shape and x.dtype == np.float32
    # The same seed draws the same image; another seed another.
    assert np.array_equal(x, lfdrr.simulate_xray(wepl, photons, gain=gain, offset=offset, seed=3))
    assert not np.array_equal(x, lfdrr.simulate_xray(wepl, photons, gain=gain, offset=offset, seed=4))
    # Its mean reading is the exposure's expectation, computed here with numpy.
    expected = gain * photons * np.exp(-0.02 * wepl.astype(np.float64)) + offset
    assert abs(x.mean() - expected.mean()) / expected.mean() < 2e-3
    # Poisson noise: the variance of (reading - offset) / gain is the expected count.
    counts = (x.astype(np.float64) - offset) / gain
    resid = counts - photons * np.exp(-0.02 * wepl.astype(np.float64))
    ratio = resid.var() / (photons * np.exp(-0.02 * wepl.astype(np.float64))).mean()
    assert 0.9 < ratio < 1.1, ratio
    with pytest.raises(ValueError, match="photons"):
        lfdrr.simulate_xray(wepl, -1.0)
    # And a registration on the light field finds the in-plane pose (tx, ty, rz: what one view
    # determines; depth and out-of-plane tilts need a second view) from the noisy intensity.
    res = lfdrr.register(x, fields=lf, geometry=g, xray_quantity="intensity",
                         i0=gain * photons + offset)
    err = np.abs(np.array(res["pose"]) - truth)
    assert err[3] < 0.5 and err[4] < 0.5 and err[2] < 0.5, res["pose"]
    board = lfdrr.checkerboard(lf.render(res["pose"], g)[0], x)
    assert board.shape == (64, 64) and 0.0 <= board.min() and board.max() <= 1.0
    with pytest.raises(ValueError, match="shape"):
        lfdrr.checkerboard(np.zeros((4, 4)), np.zeros((4, 5)))
