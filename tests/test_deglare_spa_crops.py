"""spa's work restricted to the rows and to crops around the saturated set gives what the
full-frame maps gave.

The speed work on spa (README, ``benchmarks/deglare.py``) replaced full-frame maps by the same
quantities at the rows or on crops. Each test here computes the full-frame quantity the way it
was computed before (written out in the test, with OpenCV / NumPy over the whole frame) and
checks the restricted one against it: equal numbers, or for the crop distance maps equal
threshold decisions (OpenCV's float arithmetic can differ by one unit in the last place off
integer distances). The last tests check that spa's per-channel threads give the serial result
bit for bit and that the stage timings are reported.
"""

import cv2
import numpy as np
import pytest
from scipy.signal import fftconvolve

from deglare.methods import common
from deglare.methods.spa import estimate, spa_estimate
from deglare.methods.spa.sources import (
    FLOOR_REACH,
    REACH,
    _distance,
    _distance_near,
    _immerkaer_at,
    _in_boxes,
    _Nearest,
    _off_floor,
    _row_bounds,
)
from simgen.camera.gsf import ParametricGSF

_IMM = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])


def _masks(n=40, seed=3):
    rng = np.random.default_rng(seed)
    for t in range(n):
        H, W = (int(v) for v in rng.integers(20, 160, 2))
        m = rng.uniform(size=(H, W)) < rng.choice([0.001, 0.005, 0.02, 0.08])
        m[rng.integers(0, H), rng.integers(0, W)] = True
        if t % 4 == 0:  # sets on the frame's edge
            m[0, :] |= rng.uniform(size=W) < 0.3
            m[:, -1] |= rng.uniform(size=H) < 0.3
        yield m


def test_crop_distance_decides_every_threshold_as_the_full_frame():
    for m in _masks():
        full = _distance(m)
        for reach in (REACH, 6.0):
            near, boxes = _distance_near(m, reach)
            ok = full <= reach
            assert (near[~ok] > reach).all()
            # within the reach: the same numbers to one float32 ulp, exact at integer distances
            np.testing.assert_allclose(near[ok], full[ok], rtol=2e-7, atol=0)
            at_int = ok & (full == np.round(full))
            assert np.array_equal(near[at_int], full[at_int])
            for th in (0.0, 1.0, 1.5, 2.0, 5.0, 6.0, FLOOR_REACH):
                if th <= reach:
                    assert np.array_equal(full <= th, near <= th)
                    assert np.array_equal(full < th, near < th)


def test_pixels_in_boxes_and_boundary_are_the_full_frame_ones_in_row_major_order():
    for m in _masks(20, seed=5):
        H, W = m.shape
        full = _distance(m)
        near, boxes = _distance_near(m, REACH)
        a = np.nonzero((full > 0) & (full < 1.5))
        b = _in_boxes(boxes, W, lambda bx, d=near: (d[bx] > 0) & (d[bx] < 1.5))
        assert all(np.array_equal(u, v) for u, v in zip(a, b))
        inner = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
        by, bx = np.nonzero(m & ~inner)
        nb = _Nearest(m, boxes)
        assert np.array_equal(nb.by, by) and np.array_equal(nb.bx, bx)


def test_noise_operator_at_the_points_equals_the_full_frame_filter():
    rng = np.random.default_rng(1)
    y = rng.gamma(0.5, 3.0, (70, 90)) ** 1.3
    e = cv2.filter2D(y, -1, _IMM, borderType=cv2.BORDER_REPLICATE)
    py = np.r_[rng.integers(0, 70, 500), 0, 69, 0, 69]
    px = np.r_[rng.integers(0, 90, 500), 0, 89, 89, 0]
    assert np.array_equal(_immerkaer_at(y, py, px), e[py, px])


def _bounds_full(y, sat, py, px, bound_px):
    """The row bounds as a full-frame map computed them (the previous implementation)."""
    H, W = y.shape
    yy = np.where(sat, -np.inf, y)
    b = np.full(py.size, -np.inf)
    for ey, ex in ((0, 1), (1, 0)):
        for r in range(1, bound_px + 1):
            ay, ax = np.clip(py - r * ey, 0, H - 1), np.clip(px - r * ex, 0, W - 1)
            cy, cx = np.clip(py + r * ey, 0, H - 1), np.clip(px + r * ex, 0, W - 1)
            b = np.maximum(b, np.minimum(yy[ay, ax], yy[cy, cx]))
    return np.maximum(b - y[py, px], 0.0)


def _floor_full(y, lit, floor_px, da, dark, ring, pairs):
    """The floor rule with full-frame maps (the previous implementation)."""
    bad = (y <= 0) & lit
    if not bad.any():
        return dark, ring, pairs
    if floor_px > 0:
        bad = _distance(bad) <= floor_px
    bad &= da <= FLOOR_REACH
    (dy, dx), (ry, rx), (ny, nx, fy, fx) = dark, ring, pairs
    kd, kr, kp = ~bad[dy, dx], ~bad[ry, rx], ~bad[ny, nx] & ~bad[fy, fx]
    if not kd.any():
        kd[:] = True
    return (dy[kd], dx[kd]), (ry[kr], rx[kr]), (ny[kp], nx[kp], fy[kp], fx[kp])


@pytest.mark.parametrize("floor_px", [0.0, 1.0, 1.5, 2.3])
def test_row_bounds_and_floor_rule_at_the_rows_equal_the_full_frame_maps(floor_px):
    rng = np.random.default_rng(int(10 * floor_px))
    H, W = 80, 100
    sat = np.zeros((H, W), bool)
    sat[30:36, 40:47] = True
    sat[60:62, 10:12] = True
    y = rng.uniform(0.0, 1.0, (H, W))
    y[rng.uniform(size=(H, W)) < 0.08] = 0.0  # zeros (the ISP's floor) everywhere
    other = rng.uniform(0.0, 1.0, (H, W))
    lit_map = other > 0.3
    da, _ = _distance_near(sat, REACH)
    pts = [rng.integers(0, n, 300) for n in (H, W)]
    assert np.array_equal(_row_bounds(y, sat, *pts, 1), _bounds_full(y, sat, *pts, 1))
    dark = (rng.integers(0, H, 200), rng.integers(0, W, 200))
    ring = np.nonzero((da > 0) & (da < 1.5))
    near = np.nonzero((da >= 1) & (da <= 2))
    pairs = (near[0], near[1], np.clip(near[0] + 4, 0, H - 1), np.clip(near[1] - 3, 0, W - 1))
    got = _off_floor(y, lambda qy, qx: lit_map[qy, qx], floor_px, da, dark, ring, pairs)
    want = _floor_full(y, lit_map, floor_px, _distance(sat), dark, ring, pairs)
    for g, w in zip(got, want):
        assert all(np.array_equal(u, v) for u, v in zip(g, w))
    assert sum(a.size for a in got[1]) < sum(a.size for a in ring)  # the rule dropped rows


def _capture():
    gsf = ParametricGSF.exp(0.92, 1e-3, 0.5, 0.6)
    rng = np.random.default_rng(0)
    H, W = 120, 150
    X = np.kron(rng.uniform(0, 1, (H // 8 + 1, W // 8 + 1, 3)), np.ones((8, 8, 1)))[:H, :W]
    X *= 4.0
    yy, xx = np.mgrid[:H, :W]
    for cy, cx, r, L in ((40, 50, 2, 3e4), (90, 110, 1, 2e5), (30, 120, 3, 8e3)):
        X[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = L * np.array([1.0, 0.6, 0.3])
    k = gsf.kernel(H, W)
    Y = np.stack([fftconvolve(X[:, :, c], k, mode="full")[H - 1:2 * H - 1, W - 1:2 * W - 1]
                  for c in range(3)], axis=-1)
    Y += rng.normal(0, 0.02, Y.shape)
    return np.minimum(Y, 50.0), gsf


def test_threads_give_the_serial_result_bit_for_bit(monkeypatch):
    Y, gsf = _capture()
    monkeypatch.setattr(common, "WORKERS", 3)  # map_channels: one thread per channel
    threaded = spa_estimate(Y, gsf, saturation=50.0)
    monkeypatch.setattr(common, "WORKERS", 1)  # the serial loop
    serial = spa_estimate(Y, gsf, saturation=50.0)
    assert np.array_equal(threaded.output, serial.output)
    assert threaded.info == serial.info
    assert [s.integrated for s in threaded.sources] == [s.integrated for s in serial.sources]


def test_map_channels_keeps_the_order(monkeypatch):
    monkeypatch.setattr(common, "WORKERS", 3)
    assert common.map_channels(lambda i: i * i, range(7)) == [i * i for i in range(7)]


def test_stage_timings_are_reported_and_kept_out_of_info():
    Y, gsf = _capture()
    res = spa_estimate(Y, gsf, saturation=50.0)
    want = {"input", "dark_points", "avoid_band", "sources", "problems", "solve", "scene_glare",
            "fill", "wiener", "keep_noise", "output_on_s", "output_float32"}
    assert set(res.timing) == want
    assert all(v["wall"] >= 0 and v["cpu"] >= 0 for v in res.timing.values())
    assert "timing" not in res.info
    plain = spa_estimate(np.minimum(Y, 1e9), gsf, saturation=1e9)  # nothing clips: Wiener
    assert set(plain.timing) == {"input", "wiener", "keep_noise", "output_float32"}
    assert isinstance(estimate._Stages().timing, dict)
