"""spa on a lamp whose halo rows carry the demosaicing's undershoot (``bound_px``, ``floor_px``).

A colour camera's red and blue a few pixels outside a lamp's clipped set read far below the
light underneath in alternate columns (the Bayer mosaic's period-2 zipper left by the
demosaicing next to clipped photosites) and the colour matrix takes some of them to the ISP's
0 floor. The capture here is built in the test: ``min(X conv g, s)`` by a direct (scipy)
convolution, then that pattern written into it by hand, so the check does not rest on the
project's camera model or demosaicing.
"""

import numpy as np
import pytest
from scipy import ndimage
from scipy.signal import fftconvolve

from deglare.methods.spa import spa_estimate
from simgen.camera.gsf import ParametricGSF

GSF = ParametricGSF.exp(0.92, 1e-3, 0.5, 0.6)
SAT = 50.0
LAMP = (64, 80, 2, 6e4)  # centre y, x, radius px, radiance (1200 x the clip level)


def _capture(H=128, W=160, seed=3):
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 1, (H // 8, W // 8, 3))
    base[base < 0.35] = 0.0
    X = np.kron(base, np.ones((8, 8, 1))) * 4.0
    yy, xx = np.mgrid[:H, :W]
    cy, cx, r, L = LAMP
    disk = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    X[disk] = L
    k = GSF.kernel(H, W)
    Y = np.stack([fftconvolve(X[:, :, c], k, mode="full")[H - 1:2 * H - 1, W - 1:2 * W - 1]
                  for c in range(3)], axis=-1)
    Y = np.minimum(Y, SAT)
    return X, Y, float(L * disk.sum())


def _undershoot(Y):
    """Red and blue 2.5-6 px outside the clipped set: every other column at 0.1 of its value
    (the zipper), and a few red pixels next to it at the 0 floor (the colour matrix)."""
    Z = Y.copy()
    d = ndimage.distance_transform_edt(~(Y >= SAT).any(axis=2))
    band = (d > 2.5) & (d <= 6.0)
    cols = np.zeros(band.shape, bool)
    cols[:, ::2] = True
    for c in (0, 2):
        Z[:, :, c][band & cols] *= 0.1
    floor = (d > 2.5) & (d <= 3.5)
    floor[1::3, :] = False
    Z[:, :, 0][floor] = 0.0
    return Z


def _lamp(res, c):
    cy, cx = LAMP[:2]
    got = [s for s in res.sources if s.channel == c and not s.merged
           and abs(s.centroid_yx[0] - cy) < 10 and abs(s.centroid_yx[1] - cx) < 10]
    assert len(got) == 1, got
    return got[0].integrated


@pytest.fixture(scope="module")
def lamp():
    return _capture()


def test_lamp_beside_undershoot_rows_is_recovered(lamp):
    X, Y, true = lamp
    Z = _undershoot(Y)
    assert (Z[:, :, 0] == 0).sum() > 20
    old = spa_estimate(Z, GSF, saturation=SAT, bound_px=0, floor_px=-1)
    new = spa_estimate(Z, GSF, saturation=SAT)
    assert new.info["bound_px"] == 1 and new.info["floor_px"] == 1.5
    for c in (0, 2):
        # the undershoot rows cap the lamp without the row bounds ...
        assert _lamp(old, c) / true < 0.75, (c, _lamp(old, c) / true)
        # ... and with them it is recovered within 25 % (the acceptance)
        assert _lamp(new, c) / true == pytest.approx(1.0, abs=0.25), (c, _lamp(new, c) / true)
    assert _lamp(new, 1) / true == pytest.approx(1.0, abs=0.25)  # green had no undershoot


def test_row_bounds_leave_a_smooth_capture_alone(lamp):
    """On the capture without the pattern (monotone halo, no zero) the bounds and the floor
    change nothing: the same estimate as without them."""
    X, Y, true = lamp
    a = spa_estimate(Y, GSF, saturation=SAT, bound_px=0, floor_px=-1)
    b = spa_estimate(Y, GSF, saturation=SAT)
    for c in range(3):
        assert _lamp(b, c) == pytest.approx(_lamp(a, c), rel=1e-9)
        assert _lamp(b, c) / true == pytest.approx(1.0, abs=0.10)


def test_mono_capture_keeps_its_rows():
    """Identical channels (a mono sensor, never demosaiced): no row bound by default."""
    X, Y, true = _capture()
    M = np.repeat(Y[:, :, 1:2], 3, axis=2)
    r = spa_estimate(M, GSF, saturation=SAT)
    assert r.info["bound_px"] == 0


def test_a_dark_zero_stays_a_datum(lamp):
    """A 0 in every channel (the rectified noise floor of a dark pixel, not the colour
    matrix's undershoot beside a lit channel) is not censored: the same rows as without the
    floor rule."""
    X, Y, true = lamp
    Z = Y.copy()
    d = ndimage.distance_transform_edt(~(Y >= SAT).any(axis=2))
    dark = (d > 2.5) & (d <= 3.5)
    dark[1::3, :] = False
    Z[dark] = 0.0
    a = spa_estimate(Z, GSF, saturation=SAT, floor_px=-1)
    b = spa_estimate(Z, GSF, saturation=SAT)
    for c in range(3):
        assert _lamp(b, c) == pytest.approx(_lamp(a, c), rel=1e-9)
