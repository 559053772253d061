"""Sim-to-real gap diagnosis, checked on data whose effect was withheld from the simulator."""

import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.cli import main
from simgen.errors import InputError
from simgen.gap.diagnose import GapProblem
from simgen.io.exr import write_exr
from simgen.render.analytic import night_scene

W, H, T = 128, 80, 30.0
CANDIDATES = ["ghosts", "starburst", "vignetting", "extra_glare"]


@pytest.fixture(scope="module")
def setup():
    prof = load_profile("ids_ui3860cp")
    return prof, night_scene(W, H, seed=3)


def _real(prof, rad, effects, seed=1):
    return Camera(prof, effects=effects).expose(rad, T, seed=seed, white_balance="none").linear


@pytest.mark.slow
@pytest.mark.parametrize("name,truth,key", [
    ("ghosts", {"reflectance": 2e-3, "blur_px": 4.0}, "reflectance"),
    ("vignetting", {"strength": 1.5}, "strength"),
    ("starburst", {"strength": 5e-3, "blades": 6, "width_px": 1.5}, "strength"),
])
def test_withheld_effect_is_identified_and_closes_the_gap(setup, name, truth, key):
    prof, rad = setup
    real = _real(prof, rad, [(name, truth)])
    prob = GapProblem(rad, real, Camera(prof, effects=[]), T)
    rep = prob.diagnose(CANDIDATES)
    best = rep["best"]
    assert best["effect"] == name
    # most of the excess over the noise floor is explained, and the runner-up explains far less
    assert best["explained"] > 0.8
    assert rep["candidates"][1]["explained"] < 0.5 * best["explained"]
    # the fitted parameter recovers the withheld one
    assert best["params"][key] == pytest.approx(truth[key], rel=0.2)  # fitted on half the pixels
    assert rep["gap_before"] > 1.3 * rep["noise_floor"]


def test_matching_simulator_sits_at_the_noise_floor(setup):
    prof, rad = setup
    real = _real(prof, rad, [])
    prob = GapProblem(rad, real, Camera(prof, effects=[]), T)
    g, floor = prob.gap(prob.base_sim), prob.noise_floor()
    # the predicted floor (EMVA 1288 noise model) matches the measured residual within 25 %;
    # CFA interpolation adds a little on top
    assert floor == pytest.approx(g, rel=0.25)
    # a clearly wrong simulator is far above it
    wrong = prob.simulate(Camera(prof, effects=[("vignetting", {"strength": 2.0})]))
    assert prob.gap(wrong) > 2 * g


def test_localisation_points_at_the_ghost(setup):
    prof, rad = setup
    real = _real(prof, rad, [("ghosts", {"reflectance": 3e-3, "blur_px": 3.0})])
    prob = GapProblem(rad, real, Camera(prof, effects=[]), T)
    where = prob.localise(prob.base_sim)
    # the headlamps sit at (0.46..0.54 W, 0.62 H); their point-reflected ghost at 0.38 H: the
    # top-centre / middle-centre cells must carry most of the gap
    shares = {b["bin"]: b["share_of_gap"] for b in where["region"]}
    assert shares.get("middle-centre", 0) + shares.get("top-centre", 0) > 0.6


def test_bad_input(setup, tmp_path, capsys):
    prof, rad = setup
    with pytest.raises(InputError, match="shape"):
        GapProblem(rad, np.zeros((10, 10, 3)), Camera(prof), T)
    with pytest.raises(InputError, match="valid pixels"):
        GapProblem(rad, np.zeros((H, W, 3)), Camera(prof), T)
    r, q = tmp_path / "rad.exr", tmp_path / "real.exr"
    write_exr(r, rad)
    write_exr(q, np.zeros((10, 10, 3), np.float32))
    rc = main(["gap", "diagnose", "--radiance", str(r), "--real", str(q), "--camera",
               "ids_ui3860cp", "--exposure-ms", "30", "--out", str(tmp_path / "rep")])
    assert rc == 2
    assert "shape" in capsys.readouterr().err
    assert not (tmp_path / "rep").exists()
    rc = main(["gap", "diagnose", "--radiance", str(r), "--real", str(r), "--camera",
               "ids_ui3860cp", "--exposure-ms", "30", "--candidates", "nonesuch"])
    assert rc == 2


def test_report_markdown_of_a_localisation():
    from simgen.gap.report import where_markdown

    where = {"summary": {"breakdown": "region", "bin": "top-centre", "share_of_gap": 0.5,
                         "pixels": 10, "concentration": 4.0},
             "region": [{"bin": "top-centre", "share_of_gap": 0.5, "concentration": 4.0,
                         "rms_log": 0.1}],
             "channel": [{"channel": "R", "mean_log_ratio": 0.01}]}
    md = where_markdown(where)
    assert md.startswith("Most concentrated: **region / top-centre** (50 % of the squared gap")
    assert "| top-centre | 50.0 % | 4.00 | 0.100 |" in md
    assert md.endswith("Per channel mean log ratio: R +0.010")


@pytest.fixture(scope="module")
def large_ghost():
    """A 480x270 capture (above PYRAMID_MIN_PIXELS) with a withheld ghost."""
    prof = load_profile("ids_ui3860cp")
    rad = night_scene(480, 270, seed=3)
    real = _real(prof, rad, [("ghosts", {"reflectance": 2e-3, "blur_px": 6.0})])
    return prof, GapProblem(rad, real, Camera(prof, effects=[]), T)


def test_pyramid_level_holds_only_fit_tiles(large_ghost):
    """The coarse level is the 2 x 2-binned image restricted to bins whose four pixels are all
    valid *fit* samples: nothing of the held-out tiles reaches the fit."""
    from simgen.gap.diagnose import PYRAMID_MIN_PIXELS

    _, prob = large_ghost
    assert prob.mask.shape[0] * prob.mask.shape[1] >= PYRAMID_MIN_PIXELS
    c = prob.coarse()
    assert c is not None and c.mask.shape == (135, 240, 3) and c.mask.any()
    up = np.repeat(np.repeat(c.mask, 2, axis=0), 2, axis=1)
    assert not (up & ~prob.part("fit")).any()
    assert c.tile_px * 2 == prob.tile_px


@pytest.mark.slow
def test_pyramid_fit_recovers_the_ghost(large_ghost):
    _, prob = large_ghost
    r = prob.fit_effect("ghosts")
    assert r["params"]["reflectance"] == pytest.approx(2e-3, rel=0.2)
    assert r["params"]["blur_px"] == pytest.approx(6.0, rel=0.2)
    assert prob.explained_share(r["sim"], "test") > 0.9
