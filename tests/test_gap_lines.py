"""Thin-line streak detection (:mod:`simgen.gap.lines`): faint thin lines through a lamp over a
textured background, both drawn by code written here (not through the module's ray geometry),
must be found to 1 degree with nothing found off them; and a photo pair with such lines must
be named ``starburst`` with the detector on (``simgen.gap.streaks.LINE_DETECT``)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import line_clutter

from simgen.camera.transfer import encode, quantise
from simgen.gap.lines import line_directions
from simgen.io.png import write_png

H, W = 150, 220
LAMP = (61.3, 97.6)  # (y, x)
LINES_DEG = (14.0, 101.0, 163.0)  # full lines through the lamp (both rays of each)


def _lines(shape, cy, cx, degs, amp, fwhm):
    """Full lines through ``(cy, cx)``: distance of each pixel to the line, a Gaussian of FWHM
    ``fwhm`` across, constant along."""
    yy, xx = np.mgrid[: shape[0], : shape[1]].astype(np.float64)
    out = np.zeros(shape)
    s = fwhm / 2.3548
    for d in np.deg2rad(degs):
        dist = np.abs((xx - cx) * np.sin(d) - (yy - cy) * np.cos(d))
        out += amp * np.exp(-0.5 * (dist / s) ** 2)
    return out


def _ang_err(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_thin_lines_over_texture_are_found_to_one_degree():
    rng = np.random.default_rng(11)
    # lines of peak 2 sigma of the texture (its dots are 4 sigma, its bars 3), 1.3 px wide
    ex = line_clutter(rng, (H, W), 1.0, 0.7) + _lines((H, W), *LAMP, LINES_DEG, 2.0, 1.3)
    use = np.ones((H, W), bool)
    yy, xx = np.mgrid[:H, :W]
    use &= np.hypot(yy - LAMP[0], xx - LAMP[1]) > 3  # the clipped core
    (found,) = line_directions(ex, use, [LAMP])
    got = [np.degrees(f["angle"]) % 360 for f in found]
    rays = [d % 360 for d in LINES_DEG] + [(d + 180) % 360 for d in LINES_DEG]
    for r in rays:
        assert min(_ang_err(g, r) for g in got) <= 1.0, (r, got)
    # nothing off the lines
    for g in got:
        assert min(_ang_err(g, r) for r in rays) <= 1.0, (g, rays)
    # the widths from the across-profile: about the drawn 1.3 px
    assert all(0.5 <= f["fwhm_px"] <= 3.0 for f in found), [f["fwhm_px"] for f in found]


def test_texture_alone_has_no_line():
    rng = np.random.default_rng(12)
    ex = line_clutter(rng, (H, W), 1.0, 0.7)
    (found,) = line_directions(ex, np.ones((H, W), bool), [LAMP])
    assert len(found) <= 1, found  # z >= 4 over 720 directions: at most a rare false one


@pytest.mark.slow
def test_a_pair_with_thin_lines_through_its_lamps_is_starburst(tmp_path, monkeypatch):
    """A clear shot with a textured wall and two small lamps; the flare shot adds thin lines
    through both lamps (independent code) on the textured part. The verdict names ``starburst``
    with the detector off and on, and on it explains at least 0.8 of the held-out excess, no
    less than off (to 0.02)."""
    import simgen.gap.streaks as streaks
    from simgen.gap.pairs import diagnose_pair

    rng = np.random.default_rng(5)
    base = 0.08 + 0.02 * line_clutter(rng, (H, W), 1.0, 2.0)
    clear = np.repeat(np.clip(base, 0.01, None)[:, :, None], 3, axis=2) * \
        np.array([1.0, 0.9, 0.8])
    yy, xx = np.mgrid[:H, :W]
    add = np.zeros((H, W))
    for (cy, cx), degs in (((40.4, 60.7), (8.0, 77.0, 131.0)), ((95.2, 160.3), (24.0, 118.0))):
        clear[np.hypot(yy - cy, xx - cx) <= 1.2] = 1.0  # small lamps: point emitters
        add += _lines((H, W), cy, cx, degs, 0.03, 1.2)
    flare = clear + add[:, :, None] * np.array([0.9, 1.0, 1.2])
    paths = []
    noise = np.random.default_rng(6)
    for name, img in (("flare.png", flare), ("clear.png", clear)):
        e = encode(np.clip(img, 0, 1), "srgb") + noise.normal(0.0, 1.0 / 255, img.shape)
        write_png(tmp_path / name, quantise(np.clip(e, 0, 1), 8))
        paths.append(tmp_path / name)
    shares = {}
    for on in (False, True):
        monkeypatch.setattr(streaks, "LINE_DETECT", on)
        _, rep = diagnose_pair(paths[0], paths[1], W, ("starburst", "extra_glare", "ghosts"))
        v = rep["verdict"]
        assert "starburst" in (v.get("effects") or []), (on, v["text"])
        sb = next(r for r in rep["candidates"] if r["effect"] == "starburst")
        shares[on] = sb["explained_test"]
    # measured 2026-12-22: 0.82 off, 0.82 on (the angular profile already finds lines this
    # clean; the detector must not take the fit elsewhere)
    assert shares[True] >= 0.8 and shares[True] >= shares[False] - 0.02, shares
