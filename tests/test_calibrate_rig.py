"""The simulated rig and end-to-end recovery of known GSFs from noisy captures.

The rig's ``l_in`` is checked against the analytic disk (area ``pi (d/2)^2`` px^2 of the imaged
aperture, centroid at the pinhole projection). Recovery: every shipped profile is captured (raw
8-exposure stacks through the camera model with shot/read/dark noise, DSNU, PRNU, full-well clip
and ADC) in a 160 x 112 window at the sensor's native pitch with **the profile's own GSF at native
scale** (``reference_width_px`` dropped: radii in full-resolution pixels), merged and fitted; the
fitted g(r) must be within 3 % of the profile's g(r) at every radius where the true glare is above
the capture's noise floor (5 sigma of the merge).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from simgen.calibrate import rig
from simgen.calibrate.fit import fit_samples, sample_pairs
from simgen.calibrate.validate import g_error, glare_radii, lens_family, simulated_pair
from simgen.camera.profile import list_profiles, load_profile
from simgen.cli import main
from simgen.errors import InputError

WIN = {"width": 160, "height": 112}


def test_rig_disk_area_and_position():
    prof = load_profile("canon_eos2000d")
    img, info = rig.render_rig(prof, (0.4, -0.3), distance_m=2.0, radiance=1000.0, spp=256,
                               **WIN)
    d = rig.aperture_diameter_px(prof, 2.0)
    assert math.isclose(d, 50e-3 * 2e-3 / 2.0 / 4.69e-6, rel_tol=1e-12)
    area = img[:, :, 1].sum() / 1000.0
    # off axis the disk faces the camera, so its image is the circle foreshortened by cos^3
    ray = np.array([(info["centre_px"][0] + 0.5 - WIN["width"] / 2) / prof.focal_length_px(),
                    (info["centre_px"][1] + 0.5 - WIN["height"] / 2) / prof.focal_length_px(),
                    1.0])
    cos = 1 / np.linalg.norm(ray)
    assert abs(area / (math.pi * d * d / 4 * cos ** 3) - 1) < 0.01
    yy, xx = np.indices(img.shape[:2])
    w = img[:, :, 1]
    assert abs((xx * w).sum() / w.sum() - info["centre_px"][0]) < 0.05
    assert abs((yy * w).sum() / w.sum() - info["centre_px"][1]) < 0.05
    assert np.all(img[:, :, 0] == img[:, :, 2])  # white source
    assert info["intensity_cd"] == pytest.approx(1000.0 * math.pi * 1e-6)


def test_rig_aperture_larger_than_frame():
    prof = load_profile("sony_a7r_55mm")
    with pytest.raises(InputError, match="aperture larger than the frame"):
        rig.render_rig(prof, (0, 0), distance_m=0.05, **WIN)


@pytest.mark.slow
@pytest.mark.parametrize("name", [p.stem for p in list_profiles()])
def test_recovery_every_profile_within_3_percent(name):
    prof = load_profile(name)
    pair, _ = simulated_pair(prof, (0.0, 0.0), seed=1, **WIN)
    model = "exp" if prof.gsf.model == "exp" else "exp-sum"
    r = fit_samples(sample_pairs([pair]), model)
    true = rig.true_gsf(prof)
    radii = glare_radii(pair, true)
    assert radii.max() >= 40  # the stack sees the glare far from the source
    err, at = g_error(r.gsf, true, radii)
    assert err <= 0.03, f"{name}: max relative error {err:.4f} at r = {at}"


@pytest.mark.slow
def test_recovery_error_falls_with_the_number_of_exposures():
    prof = load_profile("ids_ui3860cp")
    true = rig.true_gsf(prof)
    l_in, _ = rig.render_rig(prof, (0.0, 0.0), **WIN)
    errs = {}
    fixed = None
    for n in (8, 4, 2):
        pair, _ = simulated_pair(prof, (0.0, 0.0), n_exposures=n, seed=3, l_in=l_in, **WIN)
        if fixed is None:
            fixed = glare_radii(pair, true)  # radii where the deepest stack sees glare
        r = fit_samples(sample_pairs([pair]), "exp")
        errs[n] = g_error(r.gsf, true, fixed)[0]
    assert errs[2] > errs[4] > errs[8]
    assert errs[8] < 0.03


def _family():
    """Four real profiles (their sensors and noise) with exp GSFs of one lens family: a common
    GSF with small per-camera deviations -- the case a joint GSF is meant for."""
    return lens_family(["ids_ui3860cp", "gopro_hero5", "ids_ui3140cp", "canon_eos2000d"])


@pytest.mark.slow
def test_joint_fit_over_four_cameras():
    gsfs = _family()
    samples = {}
    for i, (name, g) in enumerate(gsfs.items()):
        prof = load_profile(name)
        pair, _ = simulated_pair(prof, (0.0, 0.0), gsf=g, seed=10 + i, **WIN)
        samples[name] = sample_pairs([pair], seed=i)
    from simgen.calibrate.fit import score

    allS = [s for v in samples.values() for s in v]
    joint = fit_samples(allS, "exp")
    sc = score(joint.gsf, allS)
    for name, s in samples.items():
        single = fit_samples(s, "exp").rmse_log
        # the compromise adds little to each camera's own (noise-limited) fit: excess RMS log
        # error below 0.1 (10 %) and never better than the camera's own fit
        excess = math.sqrt(max(0.0, sc[name] ** 2 - single ** 2))
        assert sc[name] >= single * 0.999 and excess < 0.1, (name, sc[name], single)
        print(f"joint {name}: rmse_log joint {sc[name]:.4f} single {single:.4f}")
    out = "gopro_hero5"  # the most deviating camera
    loo = fit_samples([s for s in allS if s.name != out], "exp")
    left = score(loo.gsf, samples[out])[out]
    print(f"left out {out}: {left:.4f} vs included {sc[out]:.4f}")
    assert left > sc[out], (left, sc[out])


@pytest.mark.slow
def test_cli_simulate_merge_fit(tmp_path, capsys):
    d = tmp_path / "sim"
    assert main(["calibrate", "simulate", "--camera", "cameras/ids_ui3140cp.toml",
                 "--position", "0,0", "--position", "0.5,0.4", "--width", "128", "--height",
                 "96", "--exposures", "6", "--out", str(d), "--json"]) == 0
    man = json.loads(capsys.readouterr().out)
    names = [c["name"] for c in man["captures"]]
    for n in names:
        assert (d / f"{n}_in.exr").is_file() and (d / f"{n}_capt.exr").is_file()
        assert (d / f"{n}_stack" / "stack.json").is_file()
        assert len(json.loads((d / f"{n}_stack" / "stack.json").read_text())["frames"]) == 6
    # the merge command reproduces the simulated capture from the raw stack
    from simgen.io.exr import read_exr

    m = tmp_path / "m.exr"
    assert main(["calibrate", "merge", str(d / f"{names[0]}_stack"), "--no-demosaic",
                 "--out", str(m)]) == 0
    np.testing.assert_array_equal(read_exr(m), read_exr(d / f"{names[0]}_capt.exr"))
    capsys.readouterr()
    out = tmp_path / "g.toml"
    args = ["calibrate", "fit", "--out", str(out), "--json"]
    for n in names:
        args += ["--pair", "ids", str(d / f"{n}_in.exr"), str(d / f"{n}_capt.exr")]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    true = load_profile("ids_ui3140cp").gsf.params
    assert abs(doc["params"]["p4"] / true["p4"] - 1) < 0.05
    from simgen.camera.gsf import load_gsf

    g = load_gsf(out)
    assert g.reference_width_px == 1280  # native-pitch window: radii in full-sensor pixels


def test_cli_simulate_aperture_larger_than_frame(tmp_path, capsys):
    rc = main(["calibrate", "simulate", "--camera", "sony_a7r_55mm", "--distance-m", "0.05",
               "--width", "64", "--height", "48", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "aperture larger than the frame" in err and "\n" not in err
    assert not list((tmp_path / "s").glob("*.exr"))


def test_cli_simulate_defaults_are_the_rig_defaults():
    from simgen.cli import build_parser

    a = build_parser().parse_args(["calibrate", "simulate", "--camera", "x", "--out", "o"])
    assert (a.distance_m, a.aperture_mm, a.radiance, a.exposures, a.ratio, a.spp) == (
        rig.DEFAULT_DISTANCE_M, rig.APERTURE_DIAMETER_MM, rig.DEFAULT_RADIANCE,
        rig.DEFAULT_EXPOSURES, rig.DEFAULT_RATIO, rig.DEFAULT_SPP)
