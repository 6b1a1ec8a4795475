"""X-ray physics from Python: lfdrr's NIST attenuation tables against xraydb's (Elam et al.,
an independent tabulation of the same physics), and DRRs at an energy or of a spectrum that
equal the CLI's bitwise, with the same refusals."""

import json

import numpy as np
import pytest
import xraydb

import lfdrr
from conftest import run_cli

# Mass fractions (NIST SRD 126's compositions of the two basis materials).
COMPOSITION = {
    "water": {"H": 0.111894, "O": 0.888106},
    "bone": {"H": 0.034, "C": 0.155, "N": 0.042, "O": 0.435, "Na": 0.001, "Mg": 0.002,
             "P": 0.103, "S": 0.003, "Ca": 0.225},
}


def xraydb_mu_rho(material, energy_kev):
    """mu/rho (cm²/g) of the mixture by the mixture rule over xraydb's elemental tables."""
    return sum(w * xraydb.mu_elam(el, energy_kev * 1000.0)
               for el, w in COMPOSITION[material].items())


@pytest.mark.parametrize("material", ["water", "bone"])
def test_the_tables_agree_with_xraydb_within_one_percent(material):
    table = lfdrr.attenuation_table(material)
    assert table[0, 0] == 1.0 and table[-1, 0] == 150.0
    worst = 0.0
    for i, (e, mu) in enumerate(table):
        # At an edge (an energy listed twice) compare just below, then just above it (0.2%
        # away: xraydb places the edges to within a few eV of NIST's).
        if i + 1 < len(table) and table[i + 1, 0] == e:
            e_at = e * (1 - 2e-3)
        elif i > 0 and table[i - 1, 0] == e:
            e_at = e * (1 + 2e-3)
        else:
            e_at = e
        if e_at != e:
            mu = lfdrr.mass_attenuation(material, e_at)
        ref = xraydb_mu_rho(material, e_at)
        rel = abs(mu / ref - 1)
        assert rel < 0.01, f"{material} at {e} keV: lfdrr {mu}, xraydb {ref:.4g} ({rel:.2%})"
        worst = max(worst, rel)
    print(f"{material}: worst deviation from xraydb {worst:.3%} over {len(table)} points")
    # Between the points lfdrr interpolates log-log; xraydb's own tables agree there too.
    e = np.array([12.0, 25.0, 45.0, 70.0, 90.0, 120.0, 140.0])
    got = lfdrr.mass_attenuation(material, e)
    ref = np.array([xraydb_mu_rho(material, x) for x in e])
    assert np.abs(got / ref - 1).max() < 0.005, (got, ref)


def test_energy_and_spectrum_renders_equal_the_clis(tmp_path, ct_files, cli, adapter):
    path = ct_files["plain"][0]
    vol = lfdrr.read_ct(path)
    g = lfdrr.Geometry(pixels=(24, 20), field_mm=250)
    pose = [2.0, -1.0, 3.0, 4.0, 0.0, -2.0]
    pose_arg = "--pose=" + ",".join(map(str, pose))
    for method in ("exact", "raymarch"):
        for args, kwargs in [
            (["--energy", "60"], {"energy_kev": 60.0}),
            (["--spectrum", "120kvp"], {"spectrum": "120kvp"}),
            (["--spectrum", "70kvp", "--detector", "photon-counting", "--quantity", "intensity"],
             {"spectrum": "70kvp", "detector": "photon-counting", "quantity": "intensity"}),
        ]:
            out = tmp_path / "drr.npy"
            run_cli(cli, "render", "--ct", path, "--method", method, pose_arg, "--pixels", "24,20",
                    "--field", "250", "--out", out, *args)
            got = lfdrr.render(vol, pose, g, method=method, **kwargs)[0]
            np.testing.assert_array_equal(got, np.load(out), err_msg=f"{method} {args}")


def test_a_spectrum_is_a_name_a_csv_or_an_array(tmp_path, adapter):
    vol = lfdrr.Volume.phantom(8.0)
    g = lfdrr.Geometry(pixels=24, field_mm=300)
    by_name = lfdrr.render(vol, [0] * 6, g, method="exact", spectrum="70kvp")[0]
    rows = [(20.0, 1.0), (40.0, 3.0), (60.0, 2.0)]
    csv = tmp_path / "s.csv"
    csv.write_text("# three bins\nenergy_kev,fluence\n" + "".join(f"{e},{f}\n" for e, f in rows))
    from_csv = lfdrr.render(vol, [0] * 6, g, method="exact", spectrum=csv)[0]
    from_array = lfdrr.render(vol, [0] * 6, g, method="exact", spectrum=np.array(rows))[0]
    np.testing.assert_array_equal(from_csv, from_array)
    assert np.abs(from_csv - by_name).max() > 0.01, "another spectrum, another DRR"
    # Harder than the 70 kVp tube: lower attenuation through the same phantom.
    one_bin = lfdrr.render(vol, [0] * 6, g, method="exact", spectrum=[[60.0, 1.0]])[0]
    mono = lfdrr.render(vol, [0] * 6, g, method="exact", energy_kev=60.0)[0]
    np.testing.assert_allclose(one_bin, mono, rtol=1e-4, atol=1e-5)


def test_bad_beams_are_refused_with_the_clis_words(tmp_path, ct_files, cli, adapter):
    vol = lfdrr.Volume.phantom(8.0)
    for kwargs, words in [
        ({"energy_kev": 60.0, "quantity": "wepl"}, "wepl is the water-equivalent path length"),
        ({"energy_kev": 200.0}, "200 keV: within 1-150 keV"),
        ({"energy_kev": 60.0, "spectrum": "70kvp"}, "not both"),
        ({"spectrum": "80kvp"}, "neither a built-in spectrum (70kvp, 120kvp)"),
        ({"spectrum": [[10.0, 1.0], [5.0, 1.0]]}, "energies must increase strictly"),
        ({"detector": "photon-counting"}, "give a spectrum"),
        ({"spectrum": "70kvp", "detector": "film"}, "`film` is not energy-integrating or photon-counting"),
    ]:
        with pytest.raises(ValueError) as e:
            lfdrr.render(vol, [0] * 6, method="exact", **kwargs)
        assert words in str(e.value), (kwargs, str(e.value))
    path = ct_files["plain"][0]
    p = __import__("subprocess").run(
        [str(cli), "render", "--ct", str(path), "--energy", "200", "--out", str(tmp_path / "x.npy")],
        capture_output=True, text=True)
    assert p.returncode != 0 and "200 keV: within 1-150 keV" in p.stderr, p.stderr


def test_bone_fraction_moves_density_between_the_materials(adapter):
    vol = lfdrr.Volume.phantom(8.0)
    assert vol.bone_fraction == "default"
    g = lfdrr.Geometry(pixels=24, field_mm=300)
    at = lambda v: lfdrr.render(v, [0] * 6, g, method="exact", energy_kev=30.0)[0]
    none = vol.with_bone_fraction([[0.0, 0.0], [1.0, 0.0]])
    water_model = lfdrr.render(vol, [0] * 6, g, method="exact", quantity="wepl")[0]
    # All water: 30 keV through water is the water model at water's 30 keV attenuation.
    mu30 = lfdrr.mass_attenuation("water", 30.0) / 10.0
    np.testing.assert_allclose(at(none), mu30 * water_model, rtol=1e-5, atol=1e-5)
    # The phantom's bone, as bone, attenuates more at 30 keV.
    assert at(vol).sum() > at(none).sum() * 1.01
    with pytest.raises(ValueError, match="fraction 2 > 1"):
        vol.with_bone_fraction([[0.0, 0.0], [1000.0, 2.0]])


def test_a_field_of_two_materials_renders_beams_as_the_cli(tmp_path, ct_files, cli, adapter):
    path = ct_files["plain"][0]
    vol = lfdrr.read_ct(path)
    lf = lfdrr.bake(vol, tmp_path / "two.zarr", budget="2MiB", progress=False,
                    materials="water,bone")
    assert lf.info["materials"]["channels"] == ["total", "bone"]
    g = lfdrr.Geometry(pixels=(24, 20))
    pose = [1.0, -2.0, 0.5, 3.0, -1.0, 2.0]
    for args, kwargs in [
        (["--energy", "60"], {"energy_kev": 60.0}),
        (["--spectrum", "120kvp", "--detector", "photon-counting"],
         {"spectrum": "120kvp", "detector": "photon-counting"}),
        ([], {}),
    ]:
        out = tmp_path / "drr.npy"
        run_cli(cli, "render", "--lf", tmp_path / "two.zarr", "--pose=" + ",".join(map(str, pose)),
                "--pixels", "24,20", "--out", out, *args)
        got = lf.render(pose, g, **kwargs)[0]
        np.testing.assert_array_equal(got, np.load(out), err_msg=str(args))
        if kwargs:
            # Close to the two-material ray-march of the CT.
            ref = lfdrr.render(vol, pose, g, **kwargs)[0]
            rel = np.sqrt(((got - ref) ** 2).sum() / (ref ** 2).sum())
            assert rel < 0.03, (args, rel)
    one = lfdrr.bake(vol, tmp_path / "one.zarr", budget="2MiB", progress=False)
    assert "materials" not in one.info
    with pytest.raises(ValueError, match="water-equivalent path lengths only"):
        one.render(pose, g, energy_kev=60.0)
    with pytest.raises(ValueError, match=r"stores water \(one material\) or water,bone \(two\)"):
        lfdrr.bake(vol, tmp_path / "x.zarr", budget="2MiB", progress=False, materials="bone")


def test_a_polychromatic_xray_registers_with_its_beam_as_the_cli(tmp_path, ct_files, cli,
                                                                  adapter):
    path = ct_files["plain"][0]
    vol = lfdrr.read_ct(path)
    lf = lfdrr.bake(vol, tmp_path / "two.zarr", budget="2MiB", progress=False,
                    materials="water,bone")
    g = lfdrr.Geometry(pixels=(24, 24))
    truth = [1.0, 0.0, -1.0, 2.0, 0.0, 1.0]
    xray = lf.render(truth, g, spectrum="70kvp")[0]
    np.save(tmp_path / "xray.npy", xray)
    init = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    res = lfdrr.register(xray, fields=lf, init=init, spectrum="70kvp")
    assert "70kvp" in res["beam"] and res["converged"]
    off = max(abs(a - b) for a, b in zip(res["pose"][:5], truth[:5]))
    assert off < 0.25, res["pose"]
    out = tmp_path / "result.json"
    run_cli(cli, "register", "--lf", tmp_path / "two.zarr", "--xray", tmp_path / "xray.npy",
            "--init=" + ",".join(map(str, init)), "--pixels", "24", "--spectrum", "70kvp",
            "--out", out)
    assert json.loads(out.read_text())["pose"] == res["pose"]
    # By the ray-march of the CT's parts too, the spectrum given as an array.
    bins = np.array([[40.0, 1.0], [50.0, 2.0], [60.0, 1.0]])
    res = lfdrr.register(xray, ct=vol, geometry=g, init=init, spectrum=bins, method="raymarch")
    assert "an array spectrum" in res["beam"] and res["converged"]
    one = lfdrr.bake(vol, tmp_path / "one.zarr", budget="2MiB", progress=False)
    with pytest.raises(ValueError, match="water-equivalent path lengths only"):
        lfdrr.register(xray, fields=one, energy_kev=60.0)


def test_a_radiograph_simulates_noise_blur_scatter_and_flat_field():
    li = np.full((96, 128), 0.5, np.float32)
    r = lfdrr.simulate_radiograph(li, 0.4, photons=4000.0, gain=2.0, offset=50.0, seed=3)
    assert r.shape == li.shape and r.dtype == np.float32
    lam = 4000.0 * np.exp(-0.5)
    assert abs(r.mean() - (2 * lam + 50)) < 1.0
    assert abs(r.var() / (4 * lam) - 1) < 0.05
    # The same seed, the same image; no noise: the expected reading.
    np.testing.assert_array_equal(
        r, lfdrr.simulate_radiograph(li, 0.4, photons=4000.0, gain=2.0, offset=50.0, seed=3))
    quiet = lfdrr.simulate_radiograph(li, 0.4, noise=False)
    np.testing.assert_allclose(quiet, 1e4 * np.exp(-0.5), rtol=1e-6)
    # Scatter: its fraction of the primary, whatever the image.
    edge = np.where(np.arange(128) < 64, 0.2, 2.0).astype(np.float32)[None, :].repeat(96, 0)
    p = lfdrr.simulate_radiograph(edge, (0.4, 0.4), noise=False)
    s = lfdrr.simulate_radiograph(edge, (0.4, 0.4), noise=False, scatter_to_primary=0.3,
                                  scatter_width_mm=8.0)
    assert abs((s.sum() - p.sum()) / p.sum() - 0.3) < 1e-5
    # The realistic preset blurs the edge and keeps the mean within its flat field's reach.
    real = lfdrr.simulate_radiograph(edge, 0.4, noise=False, realistic=True)
    assert real[:, 60:68].std() > 0 and abs(real.mean() / s.mean() - 1.5 / 1.3) < 0.05
    # An effect given explicitly overrides the preset.
    sharp = lfdrr.simulate_radiograph(edge, 0.4, noise=False, realistic=True,
                                      focal_blur_mm=0.0, detector_blur_mm=0.0,
                                      scatter_to_primary=0.0, flat_field=0.0)
    np.testing.assert_allclose(sharp, p, rtol=1e-6)
    with pytest.raises(ValueError, match="flat_field"):
        lfdrr.simulate_radiograph(li, 0.4, flat_field=1.5)
    with pytest.raises(ValueError, match="2-D image"):
        lfdrr.simulate_radiograph(li[0], 0.4)
    with pytest.raises(ValueError, match="pitch_mm"):
        lfdrr.simulate_radiograph(li, 0.0)
