"""The camera stage's fast paths equal the plain computations they replace, bit for bit:

* Menon 2007's decision in float32 (integer DN) equals the float64 decision;
* ``demosaic_rows`` (a slab with ``ROW_HALO`` rows around the band) equals the whole frame's rows;
* ``read_dn`` (noise drawn a few rows at a time) equals ``electrons_to_dn(read_out(
  simulate_charge(...)))`` with the same generator;
* the streamed convolution equals :func:`forward` x kernel spectrum -> :func:`inverse`;
* a capture processed in row bands equals the same capture in one band, and ``encoded`` made
  from the codes equals the codes over ``2**bits - 1``.
"""

from __future__ import annotations

import numpy as np
import pytest

from simgen.camera import model
from simgen.camera.cfa import (
    PATTERNS,
    ROW_HALO,
    _decision_dtype,
    demosaic,
    demosaic_menon2007,
    demosaic_rows,
    mosaic,
)
from simgen.camera.convolve import Convolver, forward, inverse
from simgen.camera.gsf import ParametricGSF
from simgen.camera.profile import load_profile
from simgen.camera.sensor import (
    _bands,
    chunk_rows,
    electrons_to_dn,
    fixed_patterns,
    read_dn,
    read_out,
    simulate_charge,
)


def clipped_integer_mosaic(H, W, pattern, seed, white=4031.0):
    """Integer DN mosaic of a smooth scene with bright discs clipped at ``white`` (plateaus with
    steep edges: where exact ties d_H = d_V occur)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:H, 0:W]
    rgb = 200.0 + 150.0 * rng.random((H, W, 3))
    for _ in range(5):
        cy, cx, r = rng.uniform(0, H), rng.uniform(0, W), rng.uniform(2, 9)
        rgb += (np.exp(-((y - cy) ** 2 + (x - cx) ** 2) / r**2)[:, :, None]
                * rng.uniform(1e3, 1e5, 3))
    return np.clip(np.rint(mosaic(rgb, pattern)), 0.0, white).astype(np.float32)


@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("shape", [(40, 56), (37, 51), (2, 5), (3, 3)])
def test_float32_decision_equals_float64_on_integer_dn(pattern, shape):
    raw = clipped_integer_mosaic(*shape, pattern, seed=PATTERNS.index(pattern))
    assert _decision_dtype(raw) == np.float32
    for refining in (True, False):
        fast = demosaic_menon2007(raw, pattern, refining)
        exact = demosaic_menon2007(raw, pattern, refining, decision_dtype=np.float64)
        np.testing.assert_array_equal(fast, exact)


def test_decision_dtype_rule():
    ints = np.array([[0.0, 4095.0], [-3.0, 2.0**15]], np.float32)
    assert _decision_dtype(ints) == np.float32
    assert _decision_dtype(ints + np.float32(0.5)) == np.float64  # fractional
    assert _decision_dtype(ints * 2) == np.float64  # 2**16: beyond the exact range
    assert _decision_dtype(np.array([[1.0, np.nan], [0, 0]], np.float32)) == np.float64
    assert _decision_dtype(np.array([[1.0, np.inf], [0, 0]], np.float32)) == np.float64


@pytest.mark.parametrize("method", ["menon2007", "bilinear"])
@pytest.mark.parametrize("pattern", ["RGGB", "GBRG"])
def test_demosaic_rows_equal_the_whole_frame(method, pattern):
    H, W = 3 * ROW_HALO + 7, 45  # odd height: the last band meets the frame's odd border
    raw = clipped_integer_mosaic(H, W, pattern, seed=11)
    noisy = raw + np.random.default_rng(2).random(raw.shape, dtype=np.float32)  # fractional
    for r in (raw, noisy):
        whole = demosaic(r, pattern, method)
        for band in (2, 6, 10, 2 * ROW_HALO):
            parts = [demosaic_rows(r, y0, min(H, y0 + band), pattern, method)
                     for y0 in range(0, H, band)]
            np.testing.assert_array_equal(np.concatenate(parts), whole)
    with pytest.raises(Exception, match="even"):
        demosaic_rows(raw, 3, 9, pattern, method)


def sensor():
    return load_profile("ids_ui3860cp").sensor


@pytest.mark.parametrize("shape", [(300, 1000), (257, 900, 3), (9, 7), (5000,)])
def test_read_dn_equals_the_composed_stages(shape):
    s = sensor()
    rng = np.random.default_rng(4)
    mean = (rng.random(shape) * 3e4).astype(np.float32)  # dark to far beyond full well
    mean[..., :3] = 0.2
    fpn = fixed_patterns(s, shape)
    g = np.random.default_rng(9)
    ref = electrons_to_dn(read_out(simulate_charge(mean, s, 0.01, g, fpn), s, g, fpn), s)
    calls = []

    def rows(r0, r1):
        calls.append((r0, r1))
        return mean[r0:r1]

    got = read_dn(rows, shape, s, 0.01, np.random.default_rng(9), fpn)
    np.testing.assert_array_equal(got, ref)
    assert sorted(calls)[0][0] == 0 and max(r1 for _, r1 in calls) == shape[0]
    # each band in steps of chunk_rows rows: never the whole frame at once
    _, edges = _bands(shape)
    step = chunk_rows(shape)
    assert len(calls) == sum(-(-(b - a) // step) for a, b in zip(edges[:-1], edges[1:]))
    assert all(r1 - r0 <= step for r0, r1 in calls)
    assert len(calls) > 4 or shape[0] < 4 * step


def test_chunked_draws_equal_one_draw_per_band():
    # the noise stream's definition: band i of the rows drawn from child stream i of the
    # generator, in one call per band (what the camera drew before the draws were chunked)
    s, shape = sensor(), (300, 1000)
    mean = (np.random.default_rng(1).random(shape) * 2e4).astype(np.float32)
    dsnu, prnu = fpn = fixed_patterns(s, shape)
    n, edges = _bands(shape)
    g = np.random.default_rng(3)
    qs, rs = g.spawn(n), g.spawn(n)
    ref = np.empty(shape, np.float32)
    for i in range(n):
        sl = slice(edges[i], edges[i + 1])
        lam = mean[sl] * prnu[sl]
        lam += np.float32(s.dark_current_e_per_s * 0.01)
        ref[sl] = qs[i].poisson(lam)
    charge = simulate_charge(mean, s, 0.01, np.random.default_rng(3), fpn)
    np.testing.assert_array_equal(charge, ref)
    np.minimum(ref, np.float32(s.full_well_e), out=ref)
    for i in range(n):
        sl = slice(edges[i], edges[i + 1])
        ref[sl] += dsnu[sl]
        ref[sl] += rs[i].standard_normal(ref[sl].shape, dtype=np.float32) * np.float32(
            s.read_noise_e)
    g = np.random.default_rng(3)
    g.spawn(n)  # the charge's streams
    np.testing.assert_array_equal(read_out(charge, s, g, fpn), ref)


@pytest.mark.parametrize("chromatic", [False, True])
def test_streamed_convolution_equals_forward_inverse(chromatic):
    H, W = 70, 90
    rng = np.random.default_rng(1)
    img = (rng.random((H, W, 3)) ** 8 * 1e5).astype(np.float32)
    gsf = (ParametricGSF.exp([0.9, 0.92, 0.88], [0.02, 0.015, 0.03], [4.0, 3.0, 5.0],
                             [0.25, 0.3, 0.2]) if chromatic
           else ParametricGSF.exp(0.92, 0.02, 4.0, 0.25))
    assert gsf.chromatic == chromatic
    conv = Convolver()
    X = forward(img.astype(np.float64))
    for c in range(3):
        X[c] *= conv.spectrum(gsf, H, W, c)
    ref = np.moveaxis(inverse(X, H, W), 0, 2)
    for _ in range(2):  # the second call reuses the spectrum buffer
        np.testing.assert_array_equal(conv(img, gsf), ref)
    if not chromatic:  # a 2-D image: one channel
        np.testing.assert_array_equal(conv(img[:, :, 1], gsf), ref[:, :, 1])


@pytest.mark.parametrize("camera", ["ids_ui3860cp", "ids_ui3140cp", "canon_eos2000d"])
def test_banded_capture_equals_one_band(monkeypatch, camera):
    cam = model.Camera(load_profile(camera), effects=[])
    rng = np.random.default_rng(5)
    rad = (0.5 + 3 * rng.random((70, 64, 3))).astype(np.float32)
    rad[20:26, 30:36] = 5e5  # clipped: Menon's over- and undershoots next to it
    opt = cam.optical_image(rad)
    monkeypatch.setattr(model, "PROCESS_ROWS", 16)
    banded = [cam.capture(opt, t, tf=tf, seed=3, bits=b)
              for t, tf, b in ((2.0, "gamma", 8), (40.0, "log", 16))]
    monkeypatch.setattr(model, "PROCESS_ROWS", 10**6)
    whole = [cam.capture(opt, t, tf=tf, seed=3, bits=b)
             for t, tf, b in ((2.0, "gamma", 8), (40.0, "log", 16))]
    for a, b in zip(banded, whole):
        for field in ("linear", "code", "raw", "saturated", "encoded"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        bits = a.meta["bits"]
        assert a.encoded.dtype == np.float32
        np.testing.assert_array_equal(
            a.encoded, a.code.astype(np.float32) * np.float32(1.0 / (2**bits - 1)))
    assert banded[1].saturated.any()
