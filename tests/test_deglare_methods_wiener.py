"""Wiener deconvolution: exact recovery without noise, and the noise error its NSR predicts."""

import numpy as np
import pytest
from scipy.signal import fftconvolve

from deglare.methods.common import wiener_filter
from deglare.methods.wiener import wiener
from simgen.camera.convolve import padded_shape
from simgen.camera.gsf import ParametricGSF
from simgen.errors import InputError

# realistic: 4 % of the light in the glare tail; glary: 32 % (transmission 1.22)
REALISTIC = ParametricGSF.exp(0.95, 3e-4, 0.5, 0.6)
GLARY = ParametricGSF.exp(0.9, 2e-3, 0.6, 0.6)


def direct_capture(X, gsf):
    """Independent reference: linear convolution with the sampled (2H-1)x(2W-1) kernel, crop."""
    H, W, C = X.shape
    k = gsf.kernel(H, W)
    return np.stack([fftconvolve(X[:, :, c], k, mode="full")[H - 1:2 * H - 1, W - 1:2 * W - 1]
                     for c in range(C)], axis=-1)


def rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def latent():
    return np.random.default_rng(3).uniform(0.0, 10.0, (40, 56, 3))


def test_noise_free_recovery_true_gsf(latent):
    Y = direct_capture(latent, REALISTIC)
    assert rel(Y, latent) > 0.02  # the glare is there to be removed
    assert rel(wiener(Y, REALISTIC), latent) < 1e-3


def test_refinement_removes_the_out_of_frame_bias(latent):
    Y = direct_capture(latent, GLARY)
    plain = rel(wiener(Y, GLARY), latent)
    assert plain > 1e-3  # glare that left the frame is missing from the capture
    assert rel(wiener(Y, GLARY, refine=3), latent) < 1e-6


def test_noise_error_matches_analytic_wiener_prediction(latent):
    """E||W n||^2 = sigma^2 * sum_i sum_j w(i - j)^2 ~= sigma^2 H W mean_f |W_f|^2 (Parseval)."""
    H, W, C = latent.shape
    Y = direct_capture(latent, GLARY)
    rng = np.random.default_rng(7)
    for nsr, sigma in ((1e-4, 0.05), (1e-4, 0.2), (0.5, 0.2)):
        bias = wiener(Y, GLARY, nsr=nsr).astype(np.float64) - latent
        f = wiener_filter(GLARY, H, W, 0, nsr)
        P, Q = padded_shape(H, W)
        full = np.abs(f) ** 2
        # rfft half-spectrum -> mean over the full spectrum (double the interior columns)
        w = np.ones(full.shape[1])
        w[1:-1 if Q % 2 == 0 else None] = 2.0
        mean_w2 = float((full * w[None, :]).sum() / (P * Q))
        predicted = sigma ** 2 * H * W * C * mean_w2
        measured = []
        for _ in range(6):
            noise = rng.normal(0.0, sigma, Y.shape)
            err = wiener(Y + noise, GLARY, nsr=nsr).astype(np.float64) - latent
            measured.append(float(((err - bias) ** 2).sum()))
        assert np.mean(measured) == pytest.approx(predicted, rel=0.05), (nsr, sigma)
        if nsr == 0.5:  # a large NSR trades noise gain for bias
            assert mean_w2 < 1.0


def test_noise_degrades_error_in_proportion_to_sigma(latent):
    Y = direct_capture(latent, REALISTIC)
    rng = np.random.default_rng(11)
    errs = []
    for sigma in (0.01, 0.1):
        n = rng.normal(0.0, sigma, Y.shape)
        errs.append(rel(wiener(Y + n, REALISTIC), latent))
    # noise gain ~1/p1 per pixel: error ~ sigma / (p1 * rms(latent))
    rms = float(np.sqrt((latent ** 2).mean()))
    assert errs[1] == pytest.approx(0.1 / (0.95 * rms), rel=0.1)
    assert errs[1] > 5 * errs[0]


def test_bad_input():
    with pytest.raises(InputError, match="GSF"):
        wiener(np.ones((8, 8, 3)), None)
    img = np.ones((8, 8, 3))
    img[2, 3, 1] = np.nan
    with pytest.raises(InputError, match="non-finite.*y=2, x=3, c=1"):
        wiener(img, REALISTIC)
    with pytest.raises(InputError, match="nsr"):
        wiener(np.ones((8, 8, 3)), REALISTIC, nsr=-1)
