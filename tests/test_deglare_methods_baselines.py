"""Baselines: Talvala glare subtraction, Richardson-Lucy, unsharp masking, fast local Laplacian,
and the method registry with its plug-in point."""

import sys
import types

import cv2
import numpy as np
import pytest
from scipy.signal import fftconvolve

from deglare.methods import METHODS, get_method
from deglare.methods.local_laplacian import (
    fast_local_laplacian,
    gaussian_pyramid,
    laplacian_pyramid,
    local_laplacian,
    n_pyramid_levels,
    remap,
)
from deglare.methods.richardson_lucy import richardson_lucy
from deglare.methods.talvala import talvala
from deglare.methods.unsharp import unsharp
from simgen.camera.gsf import ParametricGSF
from simgen.errors import InputError

GSF = ParametricGSF.exp(0.9, 2e-3, 0.6, 0.6)  # glare tail sum 0.32, ratio to p1 = 0.36


def direct_capture(X, gsf):
    H, W, C = X.shape
    k = gsf.kernel(H, W)
    return np.stack([fftconvolve(X[:, :, c], k, mode="full")[H - 1:2 * H - 1, W - 1:2 * W - 1]
                     for c in range(C)], axis=-1)


@pytest.fixture(scope="module")
def latent():
    return np.random.default_rng(5).uniform(0.0, 10.0, (32, 40, 3))


def rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_talvala_converges_geometrically_to_the_latent_image(latent):
    Y = direct_capture(latent, GSF)
    rho = (GSF.transmission(32, 40) - GSF.sample(np.zeros(1), np.zeros(1))[0]) / 0.9
    assert 0.2 < rho < 1
    errs = [rel(talvala(Y, GSF, iterations=n).astype(np.float64), latent) for n in (0, 4, 16)]
    assert errs[0] > 0.05
    # Neumann series: the error shrinks at least as fast as rho^n (float32 output floor)
    assert errs[1] < 1.2 * errs[0] * rho ** 4
    assert errs[2] < max(1.2 * errs[0] * rho ** 16, 1e-6)


def test_richardson_lucy_conserves_flux_and_converges(latent):
    Y = direct_capture(latent, GSF)
    e = []
    for n in (1, 10, 40):
        x = richardson_lucy(Y, GSF, iterations=n).astype(np.float64)
        assert x.min() >= 0
        # RL with the G^T 1 normalisation: sum over the frame of G x equals sum of Y
        np.testing.assert_allclose(direct_capture(x, GSF).sum(), Y.sum(), rtol=1e-5)
        e.append(rel(x, latent))
    assert e[0] > e[1] > e[2]
    assert e[2] < 0.5 * rel(Y, latent)


def test_unsharp_frequency_response():
    """Gain 1 + amount (1 - exp(-2 pi^2 sigma^2 f^2)) for a sinusoid of f cycles/pixel."""
    H, W, f, sigma, amount = 64, 256, 1 / 16, 3.0, 0.8
    x = np.arange(W)
    img = 0.5 + 0.1 * np.cos(2 * np.pi * f * x)
    img = np.broadcast_to(img[None, :, None], (H, W, 1)).copy()
    out = unsharp(img, None, amount=amount, sigma_px=sigma).astype(np.float64)
    row = out[H // 2, 64:192, 0] - 0.5
    gain = np.abs(np.fft.rfft(row))[8] / np.abs(np.fft.rfft(img[H // 2, 64:192, 0] - 0.5))[8]
    expected = 1 + amount * (1 - np.exp(-2 * np.pi ** 2 * sigma ** 2 * f ** 2))
    assert gain == pytest.approx(expected, rel=0.01)


def test_local_laplacian_identity_for_alpha_beta_one():
    img = np.random.default_rng(0).uniform(0, 1, (48, 64, 3))
    out = local_laplacian(img, None, alpha=1.0, beta=1.0)
    np.testing.assert_allclose(out, img, atol=1e-5)


def naive_local_laplacian(I, sigma_r, alpha, beta):
    """Paris et al. 2011 Algorithm 1 literally: one remapped pyramid per coefficient."""
    n = n_pyramid_levels(*I.shape)
    gI = gaussian_pyramid(I, n)
    out = [np.zeros_like(g) for g in gI]
    out[-1] = gI[-1]
    for k in range(n - 1):
        for yy in range(gI[k].shape[0]):
            for xx in range(gI[k].shape[1]):
                lap = laplacian_pyramid(remap(I, gI[k][yy, xx], sigma_r, alpha, beta), n)
                out[k][yy, xx] = lap[k][yy, xx]
    res = out[-1]
    for k in range(n - 2, -1, -1):
        h, w = out[k].shape
        res = out[k] + cv2.pyrUp(res, dstsize=(w, h), borderType=cv2.BORDER_REFLECT101)
    return res


def test_fast_local_laplacian_matches_paris_reference():
    rng = np.random.default_rng(1)
    I = np.clip(np.kron(rng.uniform(0, 1, (4, 4)), np.ones((6, 6)))
                + 0.03 * rng.normal(size=(24, 24)), 0, 1)
    # smooth remapping (alpha = 2, detail smoothing): the fast variant converges quickly
    ref = naive_local_laplacian(I, 0.2, 2.0, 0.6)
    assert np.abs(ref - I).max() > 0.05  # the filter did something
    assert np.abs(fast_local_laplacian(I, 0.2, 2.0, 0.6, levels=40) - ref).max() < 0.005
    # detail enhancement (alpha = 0.5, d^alpha is steep at 0): slower, but it converges
    ref = naive_local_laplacian(I, 0.2, 0.5, 0.6)
    e10, e160 = (np.abs(fast_local_laplacian(I, 0.2, 0.5, 0.6, levels=n) - ref).max()
                 for n in (10, 160))
    assert e160 < 0.02 and e160 < 0.3 * e10


def test_registry_stages_and_plugins(tmp_path, monkeypatch):
    assert {"spa", "wiener", "talvala", "dehaze", "unsharp", "local_laplacian",
            "richardson_lucy"} <= set(METHODS)
    assert {m.stage for m in METHODS.values()} == {"linear", "encoded"}
    assert all(METHODS[n].stage == "linear" and METHODS[n].needs_gsf
               for n in ("spa", "wiener", "talvala", "richardson_lucy"))
    mod = types.ModuleType("my_glare_net")

    def net(image, gsf, *, saturation=None, gain=1.0):
        """A user's network (here: a gain)."""
        return (np.asarray(image) * gain).astype(np.float32)

    mod.net = net
    monkeypatch.setitem(sys.modules, "my_glare_net", mod)
    m = get_method("my_glare_net:net")
    assert m.stage == "encoded" and m.doc.startswith("A user's network")
    np.testing.assert_allclose(m(np.ones((2, 2, 3)), None, gain=0.5), 0.5)
    with pytest.raises(InputError, match="cannot import module 'no_such_module_xyz'"):
        get_method("no_such_module_xyz:f")
    with pytest.raises(InputError, match="has no attribute 'nope'"):
        get_method("my_glare_net:nope")
    with pytest.raises(InputError, match="unknown"):
        get_method("nonexistent")
