"""Gap diagnosis against captures whose effect is injected by code written here, not through
``simgen.camera.effects``: the diagnosis must name the effect with a held-out explained share of
at least 80 %, give "no gap" when nothing is withheld, and never "explained by" for an effect
outside the registry."""

import json

import numpy as np
import pytest
from scipy import ndimage

from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.cli import main
from simgen.gap.diagnose import GapProblem
from simgen.render.analytic import night_scene

W, H, T = 128, 80, 30.0


@pytest.fixture(scope="module")
def scene():
    prof = load_profile("ids_ui3860cp")
    rad = night_scene(W, H, seed=7)
    opt = Camera(prof, effects=[]).optical_image(rad)  # the simulator's optics, nothing added
    return prof, rad, opt


def _capture(prof, opt, seed=5):
    return Camera(prof, effects=[]).capture(opt, T, seed=seed, white_balance="none").linear


def _cos4(opt, prof, strength):
    """Natural vignetting by hand: cos^(4 s) of the field angle, f in image pixels from the
    profile's focal length and the image width."""
    f_px = prof.focal_length_px(W)
    y = np.arange(H)[:, None] - (H - 1) / 2
    x = np.arange(W)[None, :] - (W - 1) / 2
    cos_t = f_px / np.sqrt(f_px**2 + x**2 + y**2)
    return opt * (cos_t ** (4 * strength))[:, :, None]


def _point_ghost(opt, reflectance, sigma):
    """A ghost mirrored through the image centre (m = -1: a 180 degree rotation of the frame),
    Gaussian-blurred with scipy (not cv2), scaled by the double-bounce reflectance."""
    g = opt[::-1, ::-1, :]
    g = np.stack([ndimage.gaussian_filter(g[:, :, c], sigma, mode="constant")
                  for c in range(3)], 2)
    return opt + reflectance * g


def _diagnose(prof, rad, real):
    prob = GapProblem(rad, real, Camera(prof, effects=[]), T)
    return prob.diagnose(["vignetting", "ghosts", "starburst", "extra_glare", "defocus"])


@pytest.mark.slow
@pytest.mark.parametrize("name,inject", [
    ("vignetting", lambda opt, prof: _cos4(opt, prof, 1.3)),
    ("ghosts", lambda opt, prof: _point_ghost(opt, 2.5e-3, 3.0)),
])
def test_independently_injected_effect_is_named(scene, name, inject):
    prof, rad, opt = scene
    rep = _diagnose(prof, rad, _capture(prof, inject(opt, prof)))
    v = rep["verdict"]
    assert v["kind"] == "explained", v["text"]
    assert v["effects"] == [name]
    assert rep["candidates"][0]["effect"] == name
    assert v["explained_test"] >= 0.8


def test_null_capture_is_no_gap(scene):
    """A capture made by the camera model itself with nothing withheld: the measured floor
    covers its noise (demosaiced R/B, fixed patterns), so the verdict is "no gap"."""
    prof, rad, opt = scene
    for seed in (1, 2, 3):
        prob = GapProblem(rad, _capture(prof, opt, seed), Camera(prof, effects=[]), T)
        rep = prob.diagnose()
        assert rep["verdict"]["kind"] == "no gap", rep["verdict"]["text"]
        assert rep["candidates"] == [] and rep["best"] is None
        # the measured floor sits at the gap; the EMVA 1288 prediction misses the CFA part
        assert rep["noise_floor"] == pytest.approx(rep["gap_before"], rel=0.1)


@pytest.mark.slow
def test_row_offsets_are_unexplained_with_row_structure(scene):
    prof, rad, opt = scene
    rng = np.random.default_rng(3)
    bg = float(np.median(opt))
    real = _capture(prof, np.clip(opt + (0.4 * bg * rng.standard_normal(H))[:, None, None], 0, None))
    rep = _diagnose(prof, rad, real)
    v = rep["verdict"]
    assert v["kind"] == "unexplained", v["text"]
    assert "row" in v["structure"]


@pytest.mark.slow
def test_column_gain_step_is_not_explained(scene):
    prof, rad, opt = scene
    img = opt.copy()
    img[:, 80:] *= 1.3
    v = _diagnose(prof, rad, _capture(prof, img))["verdict"]
    assert v["kind"] in ("unexplained", "partly explained"), v["text"]
    assert "column" in v["structure"]


def test_validate_cli_null_case(capsys):
    rc = main(["gap", "validate", "--trials", "2", "--cases", "null", "--json"])
    res = json.loads(capsys.readouterr().out)
    for key in ("top1_accuracy", "median_explained", "null_correct", "unexplained_correct",
                "pair_recall", "confusion"):
        assert key in res
    assert res["null_correct"] == 1.0
    assert res["confusion"] == {"null": {"no gap": 2}}
    assert rc == 0


def test_validation_ring_is_visible_on_the_signal_it_crosses():
    """The out-of-registry ring is scaled to the signal it lies on: crossing a bright source's
    halo it still changes that halo by a visible share (at the background level it was ~0.02 %,
    and the correct verdict was "no gap")."""
    from simgen.gap.validation import inject_out_of_registry

    prof = load_profile("ids_ui3860cp")
    for seed in range(6):
        opt = Camera(prof, effects=[]).optical_image(night_scene(W, H, seed=seed))
        out = inject_out_of_registry("ring", opt, np.random.default_rng(seed))
        added = (out - opt).sum(axis=2)
        on = added > 0.5 * added.max()
        assert np.median(added[on] / opt.sum(axis=2)[on]) > 0.5


def test_independently_injected_pair_is_diagnosed_as_a_combination(scene):
    """Vignetting and a ghost, both injected by the code above (not the registry): the
    vignetting dominates the gap and the ghost is what remains of it, so the ghost alone
    explains ~0 of the total; both must end in the combination, each step accepted by the
    stated rule (a significant share of the *remaining* held-out excess)."""
    from simgen.gap.verdict import COMBO_REMAINING_SHARE, Z_COMBO

    prof, rad, opt = scene
    real = _capture(prof, _point_ghost(_cos4(opt, prof, 1.2), 1.5e-3, 3.0))
    prob = GapProblem(rad, real, Camera(prof, effects=[]), T)
    rep = prob.diagnose(["vignetting", "ghosts", "defocus"])
    v = rep["verdict"]
    assert set(v["effects"]) == {"vignetting", "ghosts"}, v["text"]
    assert v["kind"] == "explained" and v["explained_test"] >= 0.8
    step = rep["combination"]["steps"][0]
    assert step["accepted"] and step["share_of_remaining"] >= COMBO_REMAINING_SHARE
    assert step["z"] >= Z_COMBO


def test_combination_rule_is_on_the_remaining_excess():
    """The stated rule: a further effect joins when it removes >= 30 % of the held-out excess
    still remaining, with a significant paired tile test; a rule on the total would refuse a
    second effect under a first that explains 95 %."""
    from simgen.gap.verdict import combo_step

    assert combo_step(0.95, 0.97, {"z": 5.0})["accepted"]  # 40 % of the remaining 5 %
    assert not combo_step(0.95, 0.955, {"z": 5.0})["accepted"]  # 10 % of it
    assert not combo_step(0.95, 0.97, {"z": 2.0})["accepted"]  # not significant
    assert combo_step(0.5, 0.7, {"z": 9.0})["share_of_remaining"] == pytest.approx(0.4)


def test_validation_keeps_only_visible_draws():
    """``visible``: an extra glare term that changes the capture far below the noise (decay
    a = 5, c = 0.5) tests nothing and is redrawn; a strong vignetting is kept; a pair needs
    each effect to show on top of the other."""
    from simgen.gap.validation import visible

    prof = load_profile("ids_ui3860cp")
    rad = night_scene(W, H, seed=4)
    faint = ("extra_glare", {"b": 5e-3, "a": 5.0, "c": 0.5})
    vig = ("vignetting", {"strength": 1.5})
    assert not visible(prof, rad, T, [faint])
    assert visible(prof, rad, T, [vig])
    assert not visible(prof, rad, T, [faint, vig])


def _exp_veil(rad, share, radius_px):
    """A wide veiling glare by hand: the radiance convolved (scipy FFT) with an exponential
    kernel ``exp(-r / radius_px)`` carrying ``share`` of the flux (not the registry's
    ``b exp(-a r^c)`` GSF term)."""
    from scipy import signal

    yy, xx = np.mgrid[-(H - 1):H, -(W - 1):W].astype(float)
    k = np.exp(-np.hypot(yy, xx) / radius_px)
    k *= share / k.sum()
    return np.stack([signal.fftconvolve(rad[:, :, c], k, mode="same") for c in range(3)], 2)


@pytest.mark.slow
def test_independent_vignetting_and_veil_need_the_joint_refit(scene, monkeypatch):
    """cos^4 vignetting and a wide exponential veil, both written here (20 ms): a blurred ghost
    fitted alone stands in for most of the veil, and vignetting then fitted on its fixed
    residual removes only ~16 % of what remains (refused). With the joint refit
    (:func:`simgen.gap.combo.joint_refit`: the ghost refitted on top of the vignetting, then
    the vignetting again) the vignetting and then the glare term both join. Without it
    (``JOINT_TOP = 0``) the combination stops at the ghost."""
    import simgen.gap.combo as combo

    prof, rad, opt = scene
    t = 20.0
    o = _cos4(opt, prof, 1.0) + _cos4(_exp_veil(rad, 0.005, 15.0), prof, 1.0)
    real = Camera(prof, effects=[]).capture(o, t, seed=5, white_balance="none").linear
    cands = ["vignetting", "ghosts", "starburst", "extra_glare", "defocus"]
    rep = GapProblem(rad, real, Camera(prof, effects=[]), t).diagnose(cands)
    v = rep["verdict"]
    assert {"vignetting", "extra_glare"} <= set(v["effects"]), v["text"]
    assert v["explained_test"] >= 0.9
    assert any(s["accepted"] and s["joint"] for s in rep["combination"]["steps"])
    monkeypatch.setattr(combo, "JOINT_TOP", 0)
    rep0 = GapProblem(rad, real, Camera(prof, effects=[]), t).diagnose(cands)
    assert not {"vignetting", "extra_glare"} <= set(rep0["verdict"]["effects"])


def test_parsimonious_step_takes_the_fewest_parameters_among_ties():
    """The stated tie rule of :func:`simgen.gap.combo.parsimonious`: shares within 10 % of the
    remaining excess tie, the fewest parameters win among the fits that would join; a fit
    that would not join never wins, and a clear winner stays."""
    from simgen.gap.combo import parsimonious

    class Prob:  # every difference significant: only the share window makes ties
        def improvement_test(self, a, b, part):
            return {"z": 50.0}

    def fit(name, share, n, ok=True):
        return {"effect": name, "explained_test": share, "n_params": n, "sim": None,
                "step": {"accepted": ok}}

    fits = [fit("starburst", 1.004, 4), fit("extra_glare", 1.002, 3)]
    assert parsimonious(Prob(), fits, 0.972)["effect"] == "extra_glare"  # 0.002 < 0.0028
    assert parsimonious(Prob(), fits, 0.99)["effect"] == "starburst"  # window 0.001
    fits = [fit("ghosts", 0.723, 3), fit("blooming", 0.70, 1, ok=False)]
    assert parsimonious(Prob(), fits, 0.69)["effect"] == "ghosts"
