"""Robust real photo pairs (:mod:`simgen.gap.photo`): registration, the tone-curve nuisance,
scene change and the measured processing floor, on a synthetic pair whose confounders are all
written in this test (a phone-like tone curve, a sub-pixel shift, a "person" walking in, streaks
drawn as lines), and on the shared real pairs when present."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import write_phone_pair

from simgen.camera.transfer import encode, quantise
from simgen.errors import InputError
from simgen.gap.photo import (
    RobustPairGapProblem,
    fit_tone,
    load_pair_robust,
    point_sources,
    scene_change_mask,
)
from simgen.io.png import write_png
from simgen.render.analytic import night_scene

REAL = "real/flare7kpp_fork_pairs"


def _streaks(shape, centres, angles_deg, amp, width=1.0):
    """Lines through each centre at the given angles (an independent streak flare): a
    Gaussian cross-section of FWHM ``width`` and constant intensity along the line."""
    H, W = shape
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    out = np.zeros(shape)
    s = width / 2.3548
    for (cy, cx), a in zip(centres, amp):
        for t in np.deg2rad(angles_deg):
            dist = (xx - cx) * np.sin(t) - (yy - cy) * np.cos(t)
            out += a * np.exp(-0.5 * (dist / s) ** 2)
    return out


def _tone(lin):
    """A phone-like global tone change (independent of the module's curve): a gentle S-curve in
    log plus 0.9x exposure."""
    lg = np.log(np.clip(lin, 1e-6, None))
    return np.exp(lg + 0.08 * np.tanh((lg + 2.5) / 1.5)) * 0.9


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("photo")
    rad = night_scene(240, 160, seed=5, headlamp_cd_m2=2e5, lamp_cd_m2=2e5, sign_cd_m2=2.0) * 0.2
    clear = np.clip(rad, 0, None)
    src = (clear >= 0.97).any(axis=2)
    from scipy import ndimage

    lab, n = ndimage.label(src)
    cents = ndimage.center_of_mass(src, lab, range(1, n + 1))
    sizes = ndimage.sum(src, lab, range(1, n + 1))
    amp = 0.03 * np.sqrt(sizes) / np.sqrt(sizes).max()
    flare = clear + _streaks(clear.shape[:2], cents, (30.0, 120.0), amp)[:, :, None]
    flare = _tone(flare)
    # a sub-pixel shift of the flare shot (0.4, -0.3 px)
    M = np.float32([[1, 0, 0.4], [0, 1, -0.3]])
    flare = cv2.warpAffine(flare.astype(np.float32), M, (240, 160), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT).astype(np.float64)
    # a "person": a dark-then-bright blob in the flare shot only, far from the sources
    person = np.zeros((160, 240), bool)
    person[110:150, 30:48] = True
    flare[person] = flare[person] * 0.3 + 0.05
    paths = []
    for name, img in (("flare.png", flare), ("clear.png", clear)):
        write_png(d / name, quantise(encode(np.clip(img, 0, 1), "srgb"), 8))
        paths.append(d / name)
    return paths, person


def test_registration_tone_and_scene_change(pair):
    (flare, clear), person = pair
    F, C, S, info = load_pair_robust(flare, clear, width=None)
    # phase correlation finds the injected sub-pixel shift (clear onto flare)
    assert info["shift_px"][0] == pytest.approx(0.4, abs=0.15)
    assert info["shift_px"][1] == pytest.approx(-0.3, abs=0.15)
    prob = RobustPairGapProblem(F, C, S)
    # the tone curve is monotone and follows the injected one away from the sources
    x = np.geomspace(0.01, 0.9, 50)[None, :, None].repeat(3, axis=2)
    y = prob.tone(x)
    assert np.all(np.diff(y[0, :, 1]) > 0)
    np.testing.assert_allclose(np.log(y[0, :, 1]), np.log(_tone(x)[0, :, 1]), atol=0.08)
    # the person is found as scene change; little else is
    sc = prob.scene_change
    assert (sc & person).sum() >= 0.8 * person.sum()
    assert (sc & ~person).sum() <= 1.5 * person.sum()
    assert prob.scene_change_report()["regions"] >= 1
    # and its pixels are out of the fit and the score
    assert not prob.mask[person].any()
    # opt-in misregistration nuisance: the pair is registered by one shift, so the refined
    # field stays small, and fewer edge pixels are set aside, the person still out
    ref = RobustPairGapProblem(F, C, S, misreg_tiles=8)
    assert ref.misreg["max_px"] < 0.5
    assert ref.mask.sum() > prob.mask.sum()
    assert not ref.mask[person].any()


@pytest.mark.slow
def test_independent_streaks_are_explained_by_starburst(pair, tmp_path, capsys):
    import json

    from simgen.cli import main

    (flare, clear), _ = pair
    assert main(["gap", "pair", str(flare), str(clear), "--width", "240", "--candidates",
                 "starburst,extra_glare", "--out", str(tmp_path / "rep"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert (tmp_path / "rep" / "scene_change.png").is_file()
    assert "scene change set aside" in (tmp_path / "rep" / "report.md").read_text()
    assert "starburst" in rep["verdict"]["effects"], rep["verdict"]["text"]
    assert rep["verdict"]["explained_test"] >= 0.5
    assert rep["scene_change"]["area_fraction"] > 0.01
    assert "scene change" in rep["verdict"]["text"]
    assert rep["verdict"]["scene_change"]["area_fraction"] == rep["scene_change"]["area_fraction"]


def test_tone_fit_ignores_outliers():
    """Tukey IRLS: 20 % of the pixels moved (gross outliers) do not bend the curve."""
    rng = np.random.default_rng(0)
    clear = rng.uniform(0.01, 0.8, (60, 80, 3))
    flare = clear ** 0.9 * 1.1 * np.exp(0.01 * rng.standard_normal(clear.shape))
    bad = rng.random((60, 80)) < 0.2
    flare[bad] = rng.uniform(0.01, 0.8, (bad.sum(), 3))
    tone, w = fit_tone(flare, clear, np.ones((60, 80), bool))
    x = np.geomspace(0.02, 0.7, 20)[None, :, None].repeat(3, axis=2)
    np.testing.assert_allclose(np.log(tone(x)), np.log(x ** 0.9 * 1.1), atol=0.03)
    assert w[bad].mean() < 0.2 and w[~bad].mean() > 0.8


def test_scene_change_keeps_thin_lines_and_drops_blobs():
    z = np.zeros((100, 200))
    z[50, :] = 10.0  # a one-pixel streak: glare, not scene change
    z[10:40, 20:45] = -8.0  # a blob
    m = scene_change_mask(z, np.ones_like(z, bool))
    assert m[10:40, 20:45].all()
    assert not m[50, 100:].any()


def test_scene_change_keeps_brighter_blobs_at_a_source():
    """A blob brighter in the flare shot that touches a light source is its glare (a wide bar,
    the veil) and stays in; the same blob darker, or brighter away from any source, is set
    aside."""
    z = np.zeros((100, 200))
    src = np.zeros((100, 200), bool)
    src[45:55, 95:105] = True  # a lamp
    z[40:60, 105:160] = 8.0  # a wide bar out of it
    z[10:40, 20:45] = 8.0  # a blob far from it
    for sign, kept in ((1.0, True), (-1.0, False)):
        m = scene_change_mask(np.abs(z), ~src, sign * z, src)
        assert m[45:55, 120:150].any() != kept
        assert m[10:40, 20:45].all()


def test_edge_rule_keeps_edges_while_the_residual_stays_near_the_smooth_one():
    """The measured edge rule (``_edge_rule``): a residual whose spread is 0.01 up to the
    gradient's median and 0.05 above (written here) keeps the lower half of the gradient
    (within a decile) and gives those pixels an edge factor of about 1."""
    from simgen.gap.photo import _edge_rule

    rng = np.random.default_rng(1)
    grad = rng.uniform(0.0, 1.0, (200, 200))
    d = rng.standard_normal(grad.shape) * np.where(grad < 0.5, 0.01, 0.05)
    lim, fac, rec = _edge_rule(grad, d, np.ones(grad.shape, bool), 2.0)
    assert 0.45 <= lim <= 0.55, rec
    assert np.all(np.abs(fac[grad < 0.4] - 1.0) < 0.15)
    assert rec["kept_share"] == pytest.approx((grad <= lim).mean())


def test_point_sources_conserve_the_assumed_flux():
    clipped = np.zeros((100, 100), bool)
    clipped[40:50, 60:70] = True  # 100 px at full resolution, centroid (44.5, 64.5)
    img = point_sources(clipped, 0.5, (50, 50))
    assert img.sum() == pytest.approx(100.0 * 100.0 * 0.25)  # SOURCE_LEVEL * a_ref * scale^2
    cy, cx = np.unravel_index(np.argmax(img), img.shape)
    assert (cy, cx) in ((22, 32), (22, 31), (21, 32), (21, 31))


def test_no_source_is_an_error(tmp_path):
    img = np.full((40, 60, 3), 80, np.uint8)
    write_png(tmp_path / "a.png", img)
    write_png(tmp_path / "b.png", img)
    with pytest.raises(InputError, match="b.png: no clipped light source"):
        load_pair_robust(tmp_path / "a.png", tmp_path / "b.png", 40)


@pytest.mark.slow
def test_real_pair_robust_steps(shared_data):
    from simgen.gap.pairs import diagnose_pair, read_pairs

    flare, clear = read_pairs(shared_data(REAL))[1]  # flare/2.jpg: a + of streaks on a lamp
    prob, rep = diagnose_pair(flare, clear, 160, ("starburst",))
    info = rep["preprocessing"]
    assert info["registration_response"] > 0.5
    assert abs(info["shift_px"][0]) < 3 and abs(info["shift_px"][1]) < 3
    sc = rep["scene_change"]
    assert 0.0 <= sc["area_fraction"] < 0.2  # a few moving clouds, not the frame
    assert rep["verdict"]["kind"] in ("no gap", "explained", "partly explained", "unexplained")
    # the measured processing floor lies between the 8-bit/JPEG model and the gap
    assert rep["noise_floor"] <= rep["gap_before"]
    assert "tone" in rep and len(rep["tone"]["slopes"]) == 3


def test_a_white_balance_change_alone_is_not_starburst(tmp_path):
    """A white-balance change between the shots (per-channel gains written here, with the
    phone-like tone change of :func:`_tone`, no glare): the per-channel tone curve takes it
    into the baseline (its offsets recover the gains' ratios), and the verdict names no
    ``starburst``."""
    from simgen.gap.pairs import diagnose_pair

    rad = night_scene(240, 160, seed=5, headlamp_cd_m2=2e5, lamp_cd_m2=2e5, sign_cd_m2=2.0) * 0.2
    clear = np.clip(rad, 0, None)
    gains = np.array([1.12, 1.0, 0.85])  # the flare shot cooler, as in a phone's auto WB
    flare = _tone(clear * gains[None, None, :])
    paths = write_phone_pair(tmp_path, flare, clear, seed=3, noise_codes=0.5)
    prob, rep = diagnose_pair(paths[0], paths[1], 240, ("starburst", "extra_glare"))
    x = np.full((1, 1, 3), 0.05)
    ratio = prob.tone(x)[0, 0] / prob.tone(x)[0, 0, 1]
    np.testing.assert_allclose(ratio, gains / gains[1], rtol=0.03)
    v = rep["verdict"]
    assert v["kind"] == "no gap" or "starburst" not in (v.get("effects") or []), v["text"]
