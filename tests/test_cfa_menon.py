"""Float32 OpenCV Menon 2007 (DDFAPD) demosaicing vs colour-demosaicing's independent reference
``demosaicing_CFA_Bayer_Menon2007`` (float64, scipy.ndimage), whole image including borders."""

from __future__ import annotations

import colour_demosaicing as cd
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from simgen.camera.cfa import PATTERNS, demosaic, demosaic_menon2007, mosaic
from simgen.errors import InputError

# colour-demosaicing imports scipy.ndimage.filters (deprecated namespace): not ours
pytestmark = pytest.mark.filterwarnings("ignore:Please import:DeprecationWarning")


def smooth_rgb(H, W, seed, sigma_px=1.5):
    """Random smooth colour image in [0, 1] (independent channels: a hard case for the
    colour-difference prior, so the direction decisions vary over the image)."""
    rng = np.random.default_rng(seed)
    img = gaussian_filter(rng.random((H, W, 3)), (sigma_px, sigma_px, 0))
    return (img - img.min()) / (img.max() - img.min())


def hdr_rgb(H, W, seed, white_dn=4000.0):
    """HDR scene in DN: smooth background plus bright discs (sources) clipped at ``white_dn``,
    so large flat saturated plateaus with steep edges occur (the camera model's case)."""
    rng = np.random.default_rng(seed)
    img = 300.0 * smooth_rgb(H, W, seed, sigma_px=2.0)
    y, x = np.mgrid[0:H, 0:W]
    for _ in range(6):
        cy, cx, r = rng.uniform(0, H), rng.uniform(0, W), rng.uniform(3, 12)
        disc = np.exp(-(((y - cy) ** 2 + (x - cx) ** 2) / r**2) ** 2)
        img += disc[:, :, None] * rng.uniform(2e3, 2e5, 3)
    img[:3, :8] = 1e5  # a saturated corner: the borders see the clip too
    return np.clip(img, 0.0, white_dn)


def assert_matches_reference(raw, pattern, refining_step, signal_range):
    ref = cd.demosaicing_CFA_Bayer_Menon2007(np.asarray(raw, np.float64), pattern, refining_step)
    out = demosaic_menon2007(raw, pattern, refining_step)
    assert out.dtype == np.float32 and out.shape == raw.shape + (3,)
    err = np.abs(out.astype(np.float64) - ref)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= 1e-5 * signal_range, (err.max(), worst, raw.shape)


@pytest.mark.parametrize("refining_step", [True, False])
@pytest.mark.parametrize("pattern", PATTERNS)
@pytest.mark.parametrize("shape", [(48, 64), (37, 51)])  # even and odd sizes
def test_equals_colour_demosaicing_on_smooth_random(pattern, refining_step, shape):
    raw = mosaic(smooth_rgb(*shape, seed=hash((pattern, shape)) % 1000), pattern)
    assert_matches_reference(raw, pattern, refining_step, signal_range=1.0)


@pytest.mark.parametrize("refining_step", [True, False])
@pytest.mark.parametrize("pattern", PATTERNS)
def test_equals_colour_demosaicing_on_clipped_hdr(pattern, refining_step):
    rgb = hdr_rgb(72, 96, seed=PATTERNS.index(pattern))
    assert (rgb >= 4000).mean() > 0.02  # clipped plateaus are present
    raw = mosaic(rgb, pattern).astype(np.float32)  # the camera hands float32 DN
    assert_matches_reference(raw, pattern, refining_step, signal_range=4000.0)


def test_exact_ties_decided_as_the_reference():
    # this scene has exact ties d_H = d_V (in float64) next to a clipped plateau, at
    # (70, 95); a float32 decision flips it there (error ~200 DN); ours must not
    raw = mosaic(hdr_rgb(72, 96, seed=18), "GRBG").astype(np.float32)
    assert_matches_reference(raw, "GRBG", True, signal_range=4000.0)


def test_colour_demosaicing_docstring_example():
    # the reference's own published example (2 x 4 RGGB mosaic)
    cfa = np.array([[0.30980393, 0.36078432, 0.30588236, 0.3764706],
                    [0.35686275, 0.39607844, 0.36078432, 0.40000001]])
    row = [[0.30980393, 0.35686275, 0.39215687], [0.30980393, 0.36078432, 0.39607844],
           [0.30588236, 0.36078432, 0.39019608], [0.32156864, 0.3764706, 0.40000001]]
    np.testing.assert_allclose(demosaic_menon2007(cfa), np.array([row, row]), atol=1e-6)


@pytest.mark.parametrize("pattern", PATTERNS)
def test_constant_and_grey_ramp_reproduced(pattern):
    # a grey image has zero colour differences: every step returns the samples exactly
    np.testing.assert_array_equal(demosaic_menon2007(np.full((10, 14), 123.0), pattern), 123.0)
    # a grey linear ramp: every filter is exact on it (h_0 + h_1 sums to 1 with zero first
    # moment), so away from the mirrored corners the samples and the interpolants agree
    ramp = np.add.outer(np.arange(24.0), 2 * np.arange(32.0))
    out = demosaic_menon2007(ramp, pattern)
    np.testing.assert_allclose(out[8:-8, 8:-8], np.repeat(ramp[8:-8, 8:-8, None], 3, 2),
                               atol=1e-4)


def band_limited_rgb(H=96, W=128, period_px=8.0):
    """As tests/test_cfa.py: luminance texture (period 8 px) times slowly varying chroma."""
    y, x = np.mgrid[0:H, 0:W].astype(float)
    lum = (0.45 + 0.15 * np.sin(2 * np.pi * x / period_px + 0.3)
           * np.cos(2 * np.pi * y / (1.25 * period_px))
           + 0.1 * np.sin(2 * np.pi * (x - y) / (2 * period_px)))
    chroma = np.stack([1 + 0.25 * np.sin(2 * np.pi * x / 90 + c) * np.cos(2 * np.pi * y / 70 + 2 * c)
                       for c in (0, 2, 4)], axis=2)
    return np.clip(lum[:, :, None] * chroma, 0.0, 1.0)


@pytest.mark.parametrize("pattern", PATTERNS)
def test_psnr_above_35db_and_refining_helps(pattern):
    rgb = band_limited_rgb()
    raw = mosaic(rgb, pattern)

    def psnr(a):
        return 10 * np.log10(1.0 / np.mean((a - rgb) ** 2))

    p_ref, p_noref = psnr(demosaic_menon2007(raw, pattern)), psnr(
        demosaic_menon2007(raw, pattern, refining_step=False))
    assert p_ref > 35.0, p_ref
    assert p_noref > 30.0, p_noref
    # through the camera-model entry point (float64 as it always returned)
    via = demosaic(raw, pattern, "menon2007")
    assert via.dtype == np.float32
    np.testing.assert_allclose(via, cd.demosaicing_CFA_Bayer_Menon2007(raw, pattern), atol=1e-5)


def test_bad_input():
    with pytest.raises(InputError, match="'RGBG'"):
        demosaic_menon2007(np.zeros((8, 8)), "RGBG")
    with pytest.raises(InputError, match="2-D"):
        demosaic_menon2007(np.zeros((8, 8, 3)))
