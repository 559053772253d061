"""Stacked (parallel) streaks (:func:`simgen.gap.lines.parallel_offsets`; on by default,
``simgen.gap.lines.STACK_DETECT``): parallel thin lines beside a line through a lamp, drawn over
a textured background by code written here (point-and-direction geometry, not the module's ray
binning), must be found at their offsets to 1 px with nothing found beside a lone line or on
texture; a photo pair whose lamp is a row of small emitters hidden in one clipped blob, each
with its own thin spike, must be named ``starburst`` and explain more of the held-out excess
with the stacked lines than without; and a ring must still not be explained by starburst."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import line_clutter, write_phone_pair

H, W = 150, 220
LAMP = (61.3, 97.6)  # (y, x)
DIR_DEG = 17.0  # the lines' direction
OFFSETS = (0.0, 5.5, -6.0)  # across-offsets of the drawn parallel lines (px, +y side of +x)


def _line_points(cy, cx, deg, offsets):
    """A point (y, x) on each line of direction ``deg`` at the normal offsets ``offsets`` from
    ``(cy, cx)`` (the normal (-sin, cos) in (x, y))."""
    d = np.deg2rad(deg)
    return [(cy + o * np.cos(d), cx - o * np.sin(d)) for o in offsets]


def _full_lines(shape, points, deg, amp, fwhm):
    """Full lines of direction ``deg`` through ``points``: a Gaussian of FWHM ``fwhm`` of the
    distance to each line."""
    yy, xx = np.mgrid[: shape[0], : shape[1]].astype(np.float64)
    d = np.deg2rad(deg)
    s = fwhm / 2.3548
    out = np.zeros(shape)
    for py, px in points:
        dist = np.abs((xx - px) * np.sin(d) - (yy - py) * np.cos(d))
        out += amp * np.exp(-0.5 * (dist / s) ** 2)
    return out


def _expected_offset(cy, cx, ray_rad, point):
    """The signed distance of ``point`` from the ray's line through ``(cy, cx)``, positive on
    the ray's left in image axes (y down): the rotated x coordinate's partner."""
    py, px = point
    return -(px - cx) * np.sin(ray_rad) + (py - cy) * np.cos(ray_rad)


def _detect(ex, monkeypatch):
    import simgen.gap.lines as lines

    monkeypatch.setattr(lines, "STACK_DETECT", True)
    use = np.ones(ex.shape, bool)
    yy, xx = np.mgrid[: ex.shape[0], : ex.shape[1]]
    use &= np.hypot(yy - LAMP[0], xx - LAMP[1]) > 3
    (found,) = lines.line_directions(ex, use, [LAMP])
    return found


def test_stacked_lines_are_found_at_their_offsets(monkeypatch):
    rng = np.random.default_rng(21)
    pts = _line_points(*LAMP, DIR_DEG, OFFSETS)
    ex = line_clutter(rng, (H, W), 1.0, 0.7) + _full_lines((H, W), pts, DIR_DEG, 2.0, 1.3)
    found = _detect(ex, monkeypatch)
    rays = [f for f in found if min(abs((np.degrees(f["angle"]) - r + 180) % 360 - 180)
                                    for r in (DIR_DEG, DIR_DEG + 180)) <= 1.0]
    assert len(rays) == 2, [np.degrees(f["angle"]) for f in found]
    for f in rays:
        # the line through the lamp is the ray's own; the other two are its parallel lines
        want = [_expected_offset(*LAMP, f["angle"], p) for p in pts[1:]]
        got = [p["offset_px"] for p in f["parallel"]]
        for w in want:
            assert min(abs(g - w) for g in got) <= 1.0, (np.degrees(f["angle"]), want, got)
        for g in got:  # nothing beside them
            assert min(abs(g - w) for w in want) <= 1.0, (np.degrees(f["angle"]), want, got)


def test_a_lone_line_and_texture_have_no_parallel_line(monkeypatch):
    rng = np.random.default_rng(22)
    ex = line_clutter(rng, (H, W), 1.0, 0.7)
    found = _detect(ex, monkeypatch)
    assert sum(len(f["parallel"]) for f in found) <= 1, found
    pts = _line_points(*LAMP, DIR_DEG, (0.0,))
    found = _detect(ex + _full_lines((H, W), pts, DIR_DEG, 2.0, 1.3), monkeypatch)
    lone = [f for f in found if min(abs((np.degrees(f["angle"]) - r + 180) % 360 - 180)
                                    for r in (DIR_DEG, DIR_DEG + 180)) <= 1.0]
    assert len(lone) == 2 and all(not f["parallel"] for f in lone), lone


def _led_pair(tmp_path):
    """A textured wall, a lamp that is a row of three small emitters 6 px apart clipped into
    one blob, each emitter with full thin lines in two directions (so the lines are parallel,
    6 px apart), and a second small lamp with one thin line."""
    rng = np.random.default_rng(7)
    base = 0.08 + 0.02 * line_clutter(rng, (H, W), 1.0, 2.0)
    clear = np.repeat(np.clip(base, 0.01, None)[:, :, None], 3, axis=2) * np.array([1.0, 0.9, 0.8])
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    cy, cx = 70.3, 90.6
    leds = [(cy - 6.0 * k * np.sin(np.deg2rad(80.0)), cx - 6.0 * k * np.cos(np.deg2rad(80.0)))
            for k in (-1, 0, 1)]  # a row across the lines (direction 80 deg)
    add = np.zeros((H, W))
    for ly, lx in leds:
        clear[np.hypot(yy - ly, xx - lx) <= 2.5] = 1.0  # overlapping: one clipped blob
        add += _full_lines((H, W), [(ly, lx)], 170.0, 0.03, 1.2)
        add += _full_lines((H, W), [(ly, lx)], 35.0, 0.012, 1.2)
    clear[np.hypot(yy - 120.2, xx - 170.4) <= 1.2] = 1.0
    add += _full_lines((H, W), [(120.2, 170.4)], 120.0, 0.03, 1.2)
    flare = clear + add[:, :, None] * np.array([1.0, 1.0, 1.1])
    return write_phone_pair(tmp_path, flare, clear)


@pytest.mark.slow
def test_a_lamp_of_several_emitters_is_starburst_with_stacked_lines(tmp_path, monkeypatch):
    """The stacked lines of a multi-emitter lamp: ``starburst`` in the verdict with the
    stacked-line candidates on and a higher held-out share than without (by 0.05)."""
    import simgen.gap.lines as lines
    from simgen.gap.pairs import diagnose_pair

    fl, cl = _led_pair(tmp_path)
    shares = {}
    for on in (False, True):
        monkeypatch.setattr(lines, "STACK_DETECT", on)
        _, rep = diagnose_pair(fl, cl, W, ("starburst", "extra_glare", "ghosts"))
        sb = next(r for r in rep["candidates"] if r["effect"] == "starburst")
        shares[on] = (sb["explained_test"], rep["verdict"])
    v = shares[True][1]
    assert "starburst" in (v.get("effects") or []), v["text"]
    assert shares[True][0] >= shares[False][0] + 0.05, {k: s[0] for k, s in shares.items()}


@pytest.mark.slow
def test_a_ring_is_not_starburst_with_stacked_lines(tmp_path, monkeypatch):
    """The ring guard of ``tests/test_gap_streaks.py`` with the stacked-line candidates on: a
    ring (written here) round a lamp over texture is never ``explained`` by starburst (concentric
    arcs are locally parallel: the guard that they do not become stacked spikes)."""
    import simgen.gap.lines as lines
    from simgen.gap.pairs import diagnose_pair

    monkeypatch.setattr(lines, "STACK_DETECT", True)
    rng = np.random.default_rng(8)
    base = 0.08 + 0.02 * line_clutter(rng, (H, W), 1.0, 2.0)
    clear = np.repeat(np.clip(base, 0.01, None)[:, :, None], 3, axis=2)
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    clear[np.hypot(yy - 70.3, xx - 90.6) <= 4.0] = 1.0
    r = np.hypot(yy - 70.3, xx - 90.6)
    ring = 0.04 * (np.exp(-0.5 * ((r - 25.0) / 1.5) ** 2) + np.exp(-0.5 * ((r - 31.0) / 1.5) ** 2))
    fl, cl = write_phone_pair(tmp_path, clear + ring[:, :, None], clear)
    _, rep = diagnose_pair(fl, cl, W, ("starburst",))
    v = rep["verdict"]
    assert not (v["kind"] == "explained" and "starburst" in v["effects"]), v["text"]
