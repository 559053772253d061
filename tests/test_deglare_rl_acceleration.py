"""Richardson-Lucy: the default (Wiener start, Biggs-Andrews accelerated, 2 EM steps) is at least
as converged as 20 plain EM steps from the capture (the previous default), and keeps flux and
non-negativity."""

import numpy as np
import pytest

from deglare.methods.richardson_lucy import richardson_lucy
from simgen.camera.convolve import convolve
from simgen.camera.gsf import ParametricGSF
from simgen.errors import InputError

GSFS = [ParametricGSF.exp(0.9, 2e-3, 0.6, 0.6), ParametricGSF.exp(0.95, 3e-4, 0.5, 0.6)]


def scene(seed=1, H=96, W=128):
    """Blocky night scene (0-5, dark blocks) with 4 small bright disks (1e4)."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 1, (H // 8, W // 8, 3))
    base[base < 0.3] = 0.0
    X = np.kron(base, np.ones((8, 8, 1))) * 5.0
    yy, xx = np.mgrid[:H, :W]
    for _ in range(4):
        cy, cx = rng.integers(10, H - 10), rng.integers(10, W - 10)
        X[(yy - cy) ** 2 + (xx - cx) ** 2 <= 9] = 1e4
    return X


def loglik(x, Y, gsf):
    """Poisson log-likelihood (up to a constant) of the capture ``Y`` given ``x``."""
    p = np.maximum(convolve(x.astype(np.float64), gsf), 1e-300)
    return float(np.sum(Y * np.log(p) - p))


@pytest.mark.parametrize("gsf", GSFS)
def test_default_is_at_least_as_converged_as_20_plain_steps(gsf):
    X = scene()
    Y = convolve(X, gsf)
    L_true = loglik(X, Y, gsf)  # the maximum (noise-free data)
    plain = richardson_lucy(Y, gsf, iterations=20, accelerate=False, start="capture")
    fast = richardson_lucy(Y, gsf)
    gap_plain = L_true - loglik(plain, Y, gsf)
    gap_fast = L_true - loglik(fast, Y, gsf)
    # measured: 779 vs 26 (first GSF), 78 vs 1.9 (second)
    assert 0 <= gap_fast < 0.5 * gap_plain
    err = [np.linalg.norm(x - X) / np.linalg.norm(X) for x in (plain, fast)]
    assert err[1] < err[0]


@pytest.mark.parametrize("gsf", GSFS)
def test_acceleration_beats_plain_steps_from_the_capture(gsf):
    X = scene(2)
    Y = convolve(X, gsf)
    L = [loglik(richardson_lucy(Y, gsf, iterations=8, accelerate=a, start="capture"), Y, gsf)
         for a in (False, True)]
    assert L[1] > L[0]


def test_clipped_capture_matches_20_plain_steps():
    """Clipped data are outside the model; the default still reaches 20 plain steps' likelihood
    to 1e-7 relative (measured: 2e-8 below it)."""
    gsf = GSFS[0]
    Y = np.minimum(convolve(scene(3), gsf), 40.0)
    Lp = loglik(richardson_lucy(Y, gsf, iterations=20, accelerate=False, start="capture"), Y, gsf)
    Lf = loglik(richardson_lucy(Y, gsf), Y, gsf)
    assert Lf >= Lp - 1e-7 * abs(Lp)


@pytest.mark.parametrize("kw", [{}, {"start": "capture"}, {"accelerate": False},
                                {"iterations": 6}])
def test_flux_and_non_negativity(kw):
    gsf = GSFS[0]
    Y = np.minimum(convolve(scene(4), gsf), 40.0)
    x = richardson_lucy(Y, gsf, **kw).astype(np.float64)
    assert x.dtype == np.float64 and x.min() >= 0
    np.testing.assert_allclose(convolve(x, gsf).sum(), Y.sum(), rtol=1e-5)


def test_zero_iterations_return_the_start():
    gsf = GSFS[0]
    Y = convolve(scene(5), gsf)
    np.testing.assert_array_equal(richardson_lucy(Y, gsf, iterations=0, start="capture"),
                                  Y.astype(np.float32))
    x0 = richardson_lucy(Y, gsf, iterations=0)
    assert x0.min() >= 0 and not np.array_equal(x0, Y.astype(np.float32))


@pytest.mark.parametrize("kw", [{"start": "zero"}, {"start_floor": 0}, {"accelerate": "maybe"},
                                {"iterations": -1}])
def test_bad_parameters(kw):
    with pytest.raises(InputError):
        richardson_lucy(np.ones((8, 8, 1)), GSFS[0], **kw)


@pytest.mark.parametrize("peak", [1e4, 1e6])
@pytest.mark.parametrize("kw", [{}, {"start": "capture", "iterations": 6}])
def test_mixed_precision_matches_double(peak, kw):
    """The float32 transform of ``R - 1`` (module docstring's rule) changes no pixel by more than
    a few float32 roundings (``2^-24`` relative) against the all-float64 iteration, on an HDR
    capture (sources ``peak``, background 0-5, zeros) with and without clipping. Measured: at most
    2 roundings from the Wiener start, 8.1 after 6 steps from the capture at 1e6."""
    gsf = GSFS[1]
    X = scene(6) * (peak / 1e4)
    X[X > 5.0] = peak
    for Y in (convolve(X, gsf), np.minimum(convolve(X, gsf), 40.0)):
        a = richardson_lucy(Y, gsf, precision="double", **kw).astype(np.float64)
        b = richardson_lucy(Y, gsf, **kw).astype(np.float64)
        rel = np.abs(b - a) / np.maximum(a, 1e-6 * a.mean())
        assert rel.max() < 16 * 2.0 ** -24


def test_ratio_precision_rule(monkeypatch):
    """float32 exactly when rms(R - 1) <= 1 / log2(P Q): the Wiener start's ratios qualify (so
    the default is the fast path), the capture start's first ratio does not."""
    import deglare.methods.richardson_lucy as rl
    from simgen.camera.convolve import padded_shape

    H, W = 96, 128
    P, Q = padded_shape(H, W)
    lim = 1.0 / np.log2(P * Q)
    q = np.full((3, H, W), lim * (1 - 1e-9))
    assert rl.ratio_dtype(q, H, W) is np.float32
    assert rl.ratio_dtype(q * 1.01, H, W) is np.float64
    seen = []
    orig = rl.ratio_dtype

    def spy(q, H, W):
        seen.append((float(np.sqrt(np.mean(q ** 2))), orig(q, H, W)))
        return seen[-1][1]

    monkeypatch.setattr(rl, "ratio_dtype", spy)
    Y = np.minimum(convolve(scene(7), GSFS[1]), 40.0)
    richardson_lucy(Y, GSFS[1], iterations=3)
    assert [d for _, d in seen] == [np.float32] * 3
    seen.clear()
    richardson_lucy(Y, GSFS[0], start="capture", iterations=1)
    assert seen[0][0] > lim and seen[0][1] is np.float64


def test_bad_precision():
    with pytest.raises(InputError, match="precision"):
        richardson_lucy(np.ones((8, 8, 1)), GSFS[0], precision="half")
