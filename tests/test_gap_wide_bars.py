"""Wide, soft spikes of the photo-pair starburst (:data:`simgen.gap.streaks.WIDE_WIDTHS_PX`):
bars of a Gaussian cross-section 6-7 px wide (FWHM) from a lamp of 5 px, drawn by code written
here (not through :mod:`simgen.camera.effects` or :mod:`simgen.gap.spikes`), are wider than
the thin part keeps (the excess less its 5 px median) and must still be explained by the
starburst fitted on the part that keeps them; a smooth veil round the lamp must not be
explained by it."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import fit_spikes_direct, soft_ray, write_phone_pair

from simgen.gap.pairs import diagnose_pair

H, W, TILE = 160, 240, 16
LAMP = (72.3, 104.6)  # a clipped lamp of radius 2.5 px on a fit tile


def _bar(cy, cx, deg, amp, fwhm, fall=0.5):
    """One soft bar (:func:`conftest.soft_ray` with its flat core out to 3 px)."""
    return soft_ray((H, W), cy, cx, deg, amp, fwhm, fall, r0=3.0)


def _bars(fwhm, cy=LAMP[0], cx=LAMP[1]):
    return (_bar(cy, cx, 30.0, 0.05, fwhm) + _bar(cy, cx, 200.0, 0.04, fwhm)
            + _bar(cy, cx, 290.0, 0.03, fwhm))


@pytest.mark.parametrize("fwhm", [3.0, 4.5, 6.0, 8.0])
def test_the_wide_part_keeps_a_wide_bar(fwhm):
    """The excess less its median over :func:`simgen.gap.emitters.part_window` keeps a bar of
    that FWHM (at least 85 % of its peak on its axis, away from its ends; measured 2026-12-22
    0.90-0.96: above 5 px the median is taken on the image binned 2 x 2), the thin part (5 px
    median) does not (under 60 %; measured 0.07-0.39)."""
    from simgen.gap.emitters import RIDGE_PX, part_window, thin_part

    bar = _bar(LAMP[0], 20.0, 0.0, 1.0, fwhm, fall=0.0)  # horizontal, from x = 20
    use = np.ones((H, W), bool)
    axis = (int(round(LAMP[0])), slice(80, 200))
    keep = thin_part(bar, use, part_window(fwhm))[axis].min()
    thin = thin_part(bar, use, RIDGE_PX)[axis].max()
    peak = bar[axis].max()
    assert keep >= 0.85 * peak, (keep, peak)
    assert thin < 0.6 * peak, (thin, peak)


def test_wide_soft_bars_are_fitted_wide(monkeypatch):
    """Three bars of FWHM 7 px (peak 0.03-0.05) from the lamp: the fit takes all three
    directions to 2 degrees with a width of 4.5-8 px and explains at least 0.97 of their
    held-out light; without the wide widths (the rule before) the width stops at the thin
    grid's 2 px and it explains less (measured 2026-12-22: 0.995 against 0.85)."""
    import simgen.gap.streaks as streaks

    add = _bars(7.0)
    m, share = fit_spikes_direct(add, LAMP, TILE)
    got = np.array([a for s in m["spikes"] for a in s["angles_deg"]])
    for deg in (30.0, 200.0, 290.0):
        assert np.min(np.abs((got - deg + 180) % 360 - 180)) <= 2.0, (deg, got)
    assert 4.5 <= m["width_px"] <= 8.0, m["width_px"]
    assert share >= 0.97, share
    monkeypatch.setattr(streaks, "WIDE_WIDTHS_PX", ())
    m0, share0 = fit_spikes_direct(add, LAMP, TILE)
    assert m0["width_px"] <= 2.0
    assert share0 < share - 0.05, (share0, share)


def test_thin_rays_stay_thin():
    """Rays of FWHM 1.2 px keep a width of the thin grid (at most 2 px): the wide part is an
    option of the fine grid, chosen on the fit tiles' log gap, not a default."""
    add = _bars(1.2)
    m, share = fit_spikes_direct(add, LAMP, TILE)
    assert m["width_px"] <= 2.0, m["width_px"]
    assert share >= 0.9, share


def test_thin_rays_and_a_wide_bar_take_their_own_widths(monkeypatch):
    """One soft bar of FWHM 7 px and two rays of 1.2 px from the same lamp, drawn here: with a
    width per spike (:data:`simgen.gap.streaks.PER_SPIKE_WIDTH`) the bar's spike is fitted
    4.5-8 px wide and every spike on a ray at most 2 px, and more of their held-out light is
    explained than with one width for all (measured 2026-12-22: 0.986 against 0.893, one width
    of 6 px)."""
    import simgen.gap.streaks as streaks

    add = (_bar(*LAMP, 30.0, 0.05, 7.0) + _bar(*LAMP, 200.0, 0.04, 1.2)
           + _bar(*LAMP, 290.0, 0.03, 1.2))
    monkeypatch.setattr(streaks, "PER_SPIKE_WIDTH", True)
    m, share = fit_spikes_direct(add, LAMP, TILE)
    got = [(a, w) for s in m["spikes"] for a, w in zip(s["angles_deg"], s["widths_px"])]

    def near(a, deg):
        return abs((a - deg + 180.0) % 360.0 - 180.0) <= 2.0

    bar = [w for a, w in got if near(a, 30.0)]
    rays = [w for a, w in got if near(a, 200.0) or near(a, 290.0)]
    assert bar and all(4.5 <= w <= 8.0 for w in bar), got
    assert len(rays) >= 2 and all(w <= 2.0 for w in rays), got
    assert share >= 0.95, share
    monkeypatch.setattr(streaks, "PER_SPIKE_WIDTH", False)
    _, share1 = fit_spikes_direct(add, LAMP, TILE)
    assert share1 < share - 0.03, (share1, share)


def _scene():
    """A dim room with a clipped round lamp of radius 2.5 px (linear, H x W x 3)."""
    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    base = 0.04 + 0.03 * np.sin(xx / 31.0 + 0.5) * np.cos(yy / 19.0) + 0.02 * (yy / H)
    tex = rng.normal(0.0, 1.0, (H, W))
    import cv2

    tex = cv2.GaussianBlur(tex.astype(np.float32), (0, 0), 2.0).astype(np.float64)
    base = base * (1.0 + 0.15 * tex / tex.std())
    clear = np.repeat(np.clip(base, 0.005, None)[:, :, None], 3, 2) * np.array([1.0, 0.95,
                                                                                  0.85])
    lamp = np.hypot(yy - LAMP[0], xx - LAMP[1]) <= 2.5
    clear[lamp] = 1.0
    return clear


@pytest.mark.slow
def test_soft_wide_bars_in_a_photo_pair_are_starburst(tmp_path):
    """A photo pair (both shots with their own noise, 8-bit sRGB) whose flare shot adds three
    soft bars of FWHM 6 px from the lamp: ``starburst`` is in the verdict with a held-out
    explained share of at least 0.8. (A guard of the whole path: the rule before passes it too,
    measured 2026-12-22 1.14 against 1.18 with the wide widths, width 2.0 against 4.5 px;
    :func:`test_wide_soft_bars_are_fitted_wide` is the one that tells them apart.)"""
    clear = _scene()
    flare = clear + 2.0 * _bars(6.0)[:, :, None] * np.array([1.0, 1.0, 0.9])
    fl, cl = write_phone_pair(tmp_path, flare, clear)
    _, rep = diagnose_pair(fl, cl, W, ("starburst", "extra_glare", "ghosts"))
    v = rep["verdict"]
    assert "starburst" in v["effects"] and v["explained_test"] >= 0.8, v["text"]


@pytest.mark.slow
def test_a_smooth_veil_is_not_explained_by_starburst(tmp_path):
    """A smooth veil round the lamp (a Gaussian of sigma 25 px, peak 0.1, written here; glare,
    not spikes): the wide spikes must not be named the explanation (measured 2026-12-22:
    ``explained by ghosts + extra_glare``, the starburst alone 0.18, 0.05 before)."""
    clear = _scene()
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    veil = 0.1 * np.exp(-0.5 * ((yy - LAMP[0]) ** 2 + (xx - LAMP[1]) ** 2) / 25.0 ** 2)
    fl, cl = write_phone_pair(tmp_path, clear + veil[:, :, None], clear)
    _, rep = diagnose_pair(fl, cl, W, ("starburst", "extra_glare", "ghosts"))
    v = rep["verdict"]
    assert not (v["kind"] == "explained" and v["effects"][:1] == ["starburst"]), v["text"]
    sb = next(r for r in rep["candidates"] if r["effect"] == "starburst")
    assert sb["explained_test"] < 0.8, sb["explained_test"]
