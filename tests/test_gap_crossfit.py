"""Two-fold cross-fitting of the photo pairs' diagnosis (:mod:`simgen.gap.crossfit`), on a
synthetic pair whose streaks and tone change are written in this test: the composite is held
out on every pixel, each fold is fitted on its own tiles only, and the score does not depend
on which colour of the checkerboard is called "fit"."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import soft_ray, write_phone_pair

from simgen.gap.crossfit import CrossFit, FoldParams
from simgen.gap.photo import RobustPairGapProblem, load_pair_robust
from simgen.render.analytic import night_scene

AMP = 0.3  # the rays' peak (linear, against lamps at 1 and a scene of 0.01-0.2)


def _write_pair(d, amp: float = AMP) -> list:
    """A night scene and the same scene with streaks on its brightest lamp, drawn here: four
    rays at 40, 130, 220 and 310 degrees (the checkerboard's diagonals, where one split sees a
    ray's bright start on one colour), a phone-like tone change and 8-bit sRGB."""
    from scipy import ndimage

    rad = night_scene(200, 130, seed=5, headlamp_cd_m2=2e5, lamp_cd_m2=2e5, sign_cd_m2=2.0) * 0.2
    clear = np.clip(rad, 0, None)
    src = (clear >= 0.97).any(axis=2)
    lab, n = ndimage.label(src)
    sizes = ndimage.sum(src, lab, range(1, n + 1))
    cy, cx = ndimage.center_of_mass(src, lab, int(np.argmax(sizes)) + 1)
    add = sum(soft_ray(src.shape, cy, cx, a, amp, fwhm=1.5, fall=0.6) for a in (40, 130, 220, 310))
    lg = np.log(np.clip(clear + add[:, :, None], 1e-6, None))
    flare = np.exp(lg + 0.05 * np.tanh((lg + 2.5) / 1.5)) * 0.95
    return write_phone_pair(d, flare, clear, seed=7, noise_codes=0.4)


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    paths = _write_pair(tmp_path_factory.mktemp("crossfit"))
    return load_pair_robust(paths[0], paths[1], width=None)


def _problem(loaded, phase: int = 0, cross: bool = True) -> RobustPairGapProblem:
    F, C, S, _ = loaded
    p = RobustPairGapProblem(F, C, S)
    p.split_phase, p.CROSS_FIT = phase, cross
    return p


def test_the_two_colours_are_complementary(loaded):
    p0, p1 = _problem(loaded, 0), _problem(loaded, 1)
    assert np.array_equal(p0.tile_split("fit"), p1.tile_split("test"))
    assert np.array_equal(p0.tile_split("test"), p1.tile_split("fit"))
    assert not (p0.part("fit") & p0.part("test")).any()


def test_the_composite_is_held_out_everywhere_and_scored_on_every_pixel(loaded):
    prob = _problem(loaded)
    cf = CrossFit(prob)
    r = cf.fit_effect("extra_glare")
    f0, f1 = cf.folds
    assert isinstance(r["params"], FoldParams) and len(r["params"].folds) == 2
    s0, s1 = (f.simulate(c) for f, c in zip(cf.folds, r["camera"].cams))
    held = np.broadcast_to(prob.tile_split("test"), s0.shape)
    # each pixel comes from the fold that was not fitted on it
    np.testing.assert_array_equal(r["sim"][held], s0[held])
    np.testing.assert_array_equal(r["sim"][~held], s1[~held])
    # the explained share over all valid pixels, computed here
    m = prob.mask
    d0 = np.log(prob.real[m]) - np.log(prob.base_sim[m])
    d1 = np.log(prob.real[m]) - np.log(np.clip(r["sim"][m], 1e-12, None))
    n2 = prob.noise_sq()[m].mean()
    want = 1.0 - ((d1**2).mean() - n2) / ((d0**2).mean() - n2)
    assert cf.explained_share(r["sim"], "test") == pytest.approx(want, rel=1e-9)
    assert r["gap_test"] == pytest.approx(np.sqrt((d1**2).mean()), rel=1e-9)


@pytest.mark.parametrize("effect", ["starburst", "extra_glare"])
def test_a_fold_never_sees_its_held_out_pixels(loaded, effect):
    """Fold 1's fit is the same whatever its held-out pixels hold (here: fold 0's fit tiles
    scrambled): it was fitted on its own tiles only."""
    prob = _problem(loaded)
    cf = CrossFit(prob)
    got = cf.folds[1].fit_effect(effect)["params"]
    scrambled = _problem(loaded)
    cf2 = CrossFit(scrambled)
    f1 = cf2.folds[1]
    held1 = np.broadcast_to(f1.tile_split("test"), f1.real.shape)
    real = f1.real.copy()
    rng = np.random.default_rng(1)
    real[held1] = real[held1] * rng.uniform(0.5, 2.0, int(held1.sum()))
    f1.real = real
    again = f1.fit_effect(effect)["params"]
    for k, v in got.items():
        assert again[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k


@pytest.mark.parametrize("polar", [True, False])
def test_the_score_does_not_depend_on_which_colour_is_fit(loaded, polar):
    """Cross-fitted, the diagnosis is the same with the colours swapped, on the polar tiles
    (the photo pairs' default) and on the checkerboard. One split alone: on the checkerboard
    the colour decides (the rays' bright starts lie on one colour; measured 0.65 against
    0.03); on the polar tiles either colour finds the rays (measured 0.82 and 1.05)."""
    reps = {}
    for ph in (0, 1):
        for cross in (True, False):
            p = _problem(loaded, ph, cross)
            p.POLAR_SPLIT = polar
            reps[(ph, cross)] = p.diagnose(["starburst", "extra_glare"])
    a, b = reps[(0, True)], reps[(1, True)]
    assert a["verdict"]["kind"] == b["verdict"]["kind"]
    assert a["verdict"]["explained_test"] == pytest.approx(b["verdict"]["explained_test"],
                                                           abs=1e-9)
    ea = {r["effect"]: r["explained_test"] for r in a["candidates"]}
    eb = {r["effect"]: r["explained_test"] for r in b["candidates"]}
    assert ea == pytest.approx(eb, abs=1e-9)
    one = [{r["effect"]: r["explained_test"] for r in reps[(ph, False)]["candidates"]}
           for ph in (0, 1)]
    if polar:
        assert min(o["starburst"] for o in one) >= 0.7, one
        assert ea["starburst"] >= 0.8 and "starburst" in a["verdict"]["effects"], ea
    else:
        assert abs(one[0]["starburst"] - one[1]["starburst"]) > 0.3, one


def test_cli_flags_choose_the_split(tmp_path, capsys):
    """``gap pair`` cross-fits on the polar tiles by default; ``--one-split --checkerboard``
    is the earlier scoring (no folds in the report)."""
    import json

    from simgen.cli import main

    flare, clear = _write_pair(tmp_path)
    reps = []
    for extra in ([], ["--one-split", "--checkerboard"]):
        assert main(["gap", "pair", str(flare), str(clear), "--width", "200", "--candidates",
                     "extra_glare", "--json", *extra]) == 0
        reps.append(json.loads(capsys.readouterr().out))
    assert reps[0]["cross_fit"] is True and "folds" in reps[0]["candidates"][0]
    assert reps[1]["cross_fit"] is False and "folds" not in reps[1]["candidates"][0]
