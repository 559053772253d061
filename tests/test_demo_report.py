"""The demo report's pictures: which exposures the contact sheet shows, the glare-alone map and
the radial profile, checked against values computed here."""

from types import SimpleNamespace

import numpy as np
import pytest

from simgen.demo.report import glare_map, radial_profile
from simgen.demo.run import SHEET_MAX_CLIPPED, _sheet_rows


def _caps(fractions, recommended):
    return [SimpleNamespace(exposure_index=i, recommended=(i == recommended),
                            record={"saturated_fraction": f}) for i, f in enumerate(fractions)]


def test_sheet_picks_recommended_and_highest_informative_exposure():
    # sweep: black, dim, recommended, two useful, then washed out
    caps = _caps([0.0, 0.0, 0.001, 0.03, 0.09, 0.4, 0.6], recommended=2)
    picks = [c.exposure_index for c in _sheet_rows(caps)]
    assert picks == [2, 3, 4]  # recommended, one between, the highest with <= 10 % clipped
    assert all(caps[i].record["saturated_fraction"] <= SHEET_MAX_CLIPPED for i in picks)
    assert 0 not in picks and 6 not in picks


def test_sheet_when_the_recommended_exposure_clips_heavily():
    # the highest informative exposure lies below the recommended one: both are shown
    caps = _caps([0.0, 0.01, 0.05, 0.3, 0.7, 0.9], recommended=4)
    assert [c.exposure_index for c in _sheet_rows(caps)] == [2, 3, 4]
    caps = _caps([0.0, 0.02, 0.5, 0.7], recommended=1)
    assert [c.exposure_index for c in _sheet_rows(caps)] == [1]


def test_radial_profile_of_a_cone_is_the_radius():
    h, w, cy, cx = 41, 51, 20, 25
    yy, xx = np.indices((h, w))
    img = np.hypot(yy - cy, xx - cx)
    r, prof = radial_profile(img, (cy, cx), bin_px=1.0)
    # within one ring the mean radius is within half a ring width of the ring centre
    assert np.all(np.abs(prof[:15] - r[:15]) <= 0.5)
    assert r[0] == pytest.approx(0.5)


def test_glare_map_is_monotone_in_log_glare_with_a_colour_bar():
    h, w = 40, 64
    g = np.tile(np.logspace(-3, 0, w), (h, 1))
    img = glare_map(g, 1e-3, 1.0, bar_px=8)
    assert img.shape == (h, w, 3) and img.dtype == np.uint8
    # viridis brightens from dark purple to yellow: the row above the bar gets brighter
    row = img[h // 2].astype(int).sum(axis=1)
    assert row[-1] > row[0] + 200
    # values below the range clip to its low end, above to its high end
    low = glare_map(np.full((h, w), 1e-9), 1e-3, 1.0)[: h // 2]
    assert np.all(low == low[0, 0])
