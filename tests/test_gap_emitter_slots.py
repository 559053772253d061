"""Which emitters the photo-pair starburst offers (:func:`simgen.gap.emitters.find_emitters`,
:func:`simgen.gap.emitters.line_owners`), on arrays written here (no photo pipeline): a lamp
with three thin streaks, four larger clipped blobs without streaks, and sixteen small glints
on a thin bright edge. The glints see the edge end-on (a sharp angular profile), so the
``MAX_SOURCES`` sharpest centres are all on the edge; one glint also lies on the extension of
a lamp streak. The lamp must still be offered a free emitter (it is one of the
``BRIGHT_SOURCES`` largest regions) and its streaks kept; the glint must not keep the lamp's
streak (the line brightens towards the lamp: :data:`simgen.gap.emitters.LINE_OWNERS`)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import soft_ray

H, W, TILE = 160, 240, 16
LAMP = (60.4, 170.7)  # a clipped lamp of radius 3 px (the 5th largest region) ...
RAYS = [(118.0, 0.06), (205.0, 0.05), (300.0, 0.04)]  # ... its streaks: direction, peak
BLOBS = [(25.0, 40.0), (30.0, 120.0), (135.0, 60.0), (140.0, 200.0)]  # radius 4, no streaks
EDGE_Y = 112.0  # a thin edge (peak 0.08, x < 160) with glints of 1-2 px along it, 9 px apart
GLINT_ON_RAY = (113.0, 142.0)  # the glint on the extension of the lamp's 118-degree streak


_FITS: dict = {}


def _fit(bright: int, owners: bool):
    """The fit (:func:`simgen.gap.streaks.fit_source_spikes`) on the scene of the module
    docstring with noise 0.002 on a smooth background, fit pixels the checkerboard of
    ``TILE`` px tiles, with ``BRIGHT_SOURCES`` = ``bright`` and ``LINE_OWNERS`` = ``owners``
    (restored after; each fit once per session); returns the fit and the held-out share of
    the streaks' light (more than 4 px from the lamp, where a streak is above 0.01) that its
    field explains."""
    if (bright, owners) not in _FITS:
        import simgen.gap.emitters as emitters

        before = emitters.BRIGHT_SOURCES, emitters.LINE_OWNERS
        emitters.BRIGHT_SOURCES, emitters.LINE_OWNERS = bright, owners
        try:
            _FITS[bright, owners] = _fit_now()
        finally:
            emitters.BRIGHT_SOURCES, emitters.LINE_OWNERS = before
    return _FITS[bright, owners]


def _fit_now():
    from simgen.gap.streaks import fit_source_spikes

    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    src = np.hypot(yy - LAMP[0], xx - LAMP[1]) <= 3.0
    for by, bx in BLOBS:
        src |= np.hypot(yy - by, xx - bx) <= 4.0
    for gx in np.arange(10.0, 150.0, 9.0):
        src |= (np.abs(yy - EDGE_Y) <= 0.5) & (np.abs(xx - gx) <= 0.5 + gx % 2)
    edge = 0.08 * np.exp(-0.5 * ((yy - EDGE_Y - 0.3) / 0.6) ** 2) * (xx < 160)
    streak = sum(soft_ray((H, W), *LAMP, d, a) for d, a in RAYS)
    sim0 = np.repeat((0.05 + 0.02 * np.sin(xx / 23.0) * np.cos(yy / 17.0))[:, :, None], 3, 2)
    real = sim0 + (edge + streak)[:, :, None] + rng.normal(0.0, 0.002, sim0.shape)
    real[src] = sim0[src] = 1.0
    fit = ((yy // TILE + xx // TILE) % 2 == 0) & ~src
    m = fit_source_spikes(real, sim0, np.repeat(fit[:, :, None], 3, 2), src, TILE)
    got = m["field"].mean(axis=2)
    on = ~fit & ~src & (np.hypot(yy - LAMP[0], xx - LAMP[1]) > 4) & (streak > 0.01)
    return m, float(1.0 - ((streak - got)[on] ** 2).sum() / (streak[on] ** 2).sum())


def _near(items, centre, r=1.5):
    return [e for e in items if np.hypot(e["centre"][0] - centre[0], e["centre"][1] - centre[1])
            <= r]


def _has(angles_deg, deg, tol=2.0) -> bool:
    a = np.asarray(angles_deg, float)
    return bool(a.size) and float(np.min(np.abs((a - deg + 180.0) % 360.0 - 180.0))) <= tol


def test_the_sharpest_centres_alone_miss_the_lamp():
    """The rule before (``BRIGHT_SOURCES`` 0, no line owners): every free slot is on the edge,
    the lamp gets no free emitter, and under 0.7 of its streaks' held-out light is explained
    (measured 2026-12-22: 0.60, the 118-degree streak taken from the glint on its extension)."""
    from simgen.gap.emitters import MAX_SOURCES

    m, share = _fit(0, False)
    free = [e for e in m["emitters"] if e["kind"] == "free" and "parallel_of" not in e]
    assert len(free) >= MAX_SOURCES
    assert not _near(free, LAMP), [e["centre"] for e in free]
    assert share < 0.7, share


@pytest.mark.parametrize("owners", [False, True])
def test_a_bright_lamp_is_offered_and_its_streaks_kept(owners):
    """With the ``BRIGHT_SOURCES`` largest regions offered a free emitter at their centroid
    (the default 8), the lamp has one within 1.5 px, all three streaks are kept from it to
    2 degrees, and they explain at least 0.85 of their held-out light (measured 2026-12-22:
    0.92 without the line owners, 0.93 with)."""
    from simgen.gap.emitters import BRIGHT_SOURCES

    assert BRIGHT_SOURCES >= 5
    m, share = _fit(BRIGHT_SOURCES, owners)
    offered = _near([e for e in m["emitters"] if e["kind"] == "free"], LAMP)
    assert offered
    kept = [a for s in _near(m["spikes"], LAMP) if s["kind"] == "free" for a in s["angles_deg"]]
    for deg, _ in RAYS:
        assert _has(kept, deg), (deg, kept)
    assert share >= 0.85, share


def test_a_glint_on_a_streak_does_not_keep_the_lamps_line():
    """The glint on the extension of the lamp's 118-degree streak sees it at 298 degrees;
    the line brightens towards the lamp (a spike falls along its length from its source), so
    with ``LINE_OWNERS`` that direction is no candidate of the glint's, and the lamp's
    emitter has the streak's direction; without, the glint keeps a spike on it (measured
    2026-12-22)."""
    from simgen.gap.emitters import BRIGHT_SOURCES

    m0, _ = _fit(BRIGHT_SOURCES, False)
    kept0 = [a for s in _near(m0["spikes"], GLINT_ON_RAY) for a in s["angles_deg"]]
    assert _has(kept0, 298.0, 3.0), kept0
    m, _ = _fit(BRIGHT_SOURCES, True)
    glint = [e for e in _near(m["emitters"], GLINT_ON_RAY) if e["kind"] != "region"]
    assert glint
    for e in glint:
        assert not _has(np.degrees(e["angles"]), 298.0, 3.0), np.degrees(e["angles"])
    lamp = _near([e for e in m["emitters"] if e["kind"] == "free"], LAMP)
    assert any(_has(np.degrees(e["angles"]), 118.0, 3.0) for e in lamp)
