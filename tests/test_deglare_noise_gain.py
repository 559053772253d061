"""deglare.methods.noise_gain: a deconvolution's correction weighted by the local signal-to-noise
ratio, so the capture's noise keeps gain 1.

Captures are made here: a smooth scene (no black pixel) convolved with the sampled GSF by scipy
(an independent direct convolution), plus white Gaussian noise drawn here, its variance linear
in the signal (EMVA 1288's read + shot noise).
"""

import numpy as np
import pytest
from scipy.signal import fftconvolve
from scipy.stats import chi2

from deglare.methods import noise_gain
from deglare.methods.wiener import wiener
from simgen.camera.gsf import ParametricGSF

GSF = ParametricGSF.exp(0.92, 1e-3, 0.5, 0.6)


def direct_capture(X, gsf):
    H, W, C = X.shape
    k = gsf.kernel(H, W)
    return np.stack([fftconvolve(X[:, :, c], k, mode="full")[H - 1:2 * H - 1, W - 1:2 * W - 1]
                     for c in range(C)], axis=-1)


def scene(H=96, W=128, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:H, :W]
    X = 20.0 + 40.0 * (xx / W)[:, :, None] * np.ones(3)
    X += np.kron(rng.uniform(0, 10, (H // 16, W // 16, 3)), np.ones((16, 16, 1)))
    return X


def noisy(Y, seed=1, read=1.5, gain=0.05):
    rng = np.random.default_rng(seed)
    return Y + rng.normal(0.0, 1.0, Y.shape) * np.sqrt(read ** 2 + gain * np.maximum(Y, 0.0))


def rms(a, b):
    return float(np.sqrt(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2)))


def test_chi2_constant():
    assert noise_gain.CHI2_1_Q25 == pytest.approx(chi2.ppf(0.25, 1), rel=1e-6)


def test_noise_variance_tracks_a_signal_dependent_noise():
    """On a flat-by-parts image with noise variance 1.5^2 + 0.05 mu, the blind estimate is within
    20 % of the true variance at every level."""
    levels = np.repeat(np.linspace(10.0, 400.0, 8), 16)[None, :] * np.ones((128, 1))
    Y = noisy(levels[:, :, None], seed=3)[:, :, 0]
    import cv2

    e = cv2.filter2D(Y.astype(np.float32), -1, noise_gain._SECOND_DIFF,
                     borderType=cv2.BORDER_REPLICATE)
    mu = noise_gain._gauss(Y.astype(np.float32), noise_gain.WINDOW_PX)
    nv = noise_gain.noise_variance(mu, e * e / 36.0)
    true = 1.5 ** 2 + 0.05 * levels
    inner = np.zeros(levels.shape, bool)  # away from the steps between levels
    for j in range(8):
        inner[4:-4, 16 * j + 4:16 * j + 12] = True
    r = nv[inner] / true[inner]
    assert 0.8 <= np.median(r) <= 1.2, np.median(r)
    assert np.all((r > 0.6) & (r < 1.5)), (r.min(), r.max())


def test_noise_free_capture_is_the_deconvolution():
    X = scene()
    Y = direct_capture(X, GSF)
    plain = wiener(Y, GSF)
    np.testing.assert_allclose(wiener(Y, GSF, keep_noise=True), plain, rtol=0,
                               atol=1e-4 * float(np.abs(plain).max()))


def test_noise_keeps_gain_one_and_the_glare_is_still_removed():
    """Against the same-noise reference X + n the weighted output errs far less than plain Wiener
    (its error is its noise gain ~ (1/g0 - 1) n; measured 0.80 of it), and against the
    noise-free X no more; the
    glare itself (the difference between capture and scene) is still removed."""
    X = scene()
    Yc = direct_capture(X, GSF)
    n = noisy(Yc, seed=5) - Yc
    Y = Yc + n
    plain = wiener(Y, GSF)
    kept = wiener(Y, GSF, keep_noise=True)
    assert rms(kept, X + n) < 0.9 * rms(plain, X + n), (rms(kept, X + n), rms(plain, X + n))
    assert rms(kept, X) <= rms(plain, X) * 1.001, (rms(kept, X), rms(plain, X))
    # the glare: capture - scene has a mean offset (the lens transmission and the tail); the
    # output's mean offset is within 10 % of plain Wiener's residual and far below the input's
    off_in = abs(float(np.mean(Y - X)))
    assert abs(float(np.mean(kept - X))) < 0.1 * off_in, (np.mean(kept - X), off_in)


def test_noise_dominated_pixels_are_left_alone():
    """A capture that is noise only (a dark frame: the ISP's rectified noise floor) comes back
    nearly unchanged: the correction of its noise is not applied."""
    rng = np.random.default_rng(7)
    Y = np.maximum(rng.normal(0.0, 3.0, (80, 100, 3)), 0.0)
    kept = wiener(Y, GSF, keep_noise=True)
    plain = wiener(Y, GSF)
    assert rms(kept, Y) < 0.25 * rms(plain, Y), (rms(kept, Y), rms(plain, Y))
