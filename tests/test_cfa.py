"""Bayer mosaic, demosaicing (bilinear; Menon 2007 DDFAPD) and white balance."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simgen.camera.cfa import channel_map, demosaic, mosaic, white_balance_gains_from_patch
from simgen.camera.gsf import ParametricGSF
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.errors import InputError

# colour-demosaicing imports scipy.ndimage.filters (deprecated namespace): not ours
pytestmark = pytest.mark.filterwarnings("ignore:Please import:DeprecationWarning")


def band_limited_rgb(H=96, W=128, period_px=8.0):
    """A smooth colour test image: a luminance texture (period ~8 px, well below Nyquist of
    the Bayer sub-lattices' 4 px) times a slowly varying chroma (periods 70-90 px); like natural
    images its channels share their high frequencies, the prior Menon et al. exploit."""
    y, x = np.mgrid[0:H, 0:W].astype(float)
    lum = (0.45 + 0.15 * np.sin(2 * np.pi * x / period_px + 0.3)
           * np.cos(2 * np.pi * y / (1.25 * period_px))
           + 0.1 * np.sin(2 * np.pi * (x - y) / (2 * period_px)))
    chroma = np.stack([1 + 0.25 * np.sin(2 * np.pi * x / 90 + c) * np.cos(2 * np.pi * y / 70 + 2 * c)
                       for c in (0, 2, 4)], axis=2)
    return np.clip(lum[:, :, None] * chroma, 0.0, 1.0)


def psnr(a, b, peak=1.0):
    return 10 * np.log10(peak**2 / np.mean((np.asarray(a) - np.asarray(b)) ** 2))


def test_channel_map_and_mosaic_by_hand():
    rgb = np.zeros((4, 6, 3))
    rgb[:, :, 0], rgb[:, :, 1], rgb[:, :, 2] = 1.0, 2.0, 3.0
    assert mosaic(rgb, "RGGB")[:2, :2].tolist() == [[1, 2], [2, 3]]
    assert mosaic(rgb, "BGGR")[:2, :2].tolist() == [[3, 2], [2, 1]]
    assert mosaic(rgb, "GRBG")[:2, :2].tolist() == [[2, 1], [3, 2]]
    assert mosaic(rgb, "GBRG")[:2, :2].tolist() == [[2, 3], [1, 2]]
    m = mosaic(rgb, "RGGB")
    assert m.shape == (4, 6)
    assert np.array_equal(m[::2, ::2], np.ones((2, 3))) and np.array_equal(m[1::2, 1::2], 3 * np.ones((2, 3)))
    cm = channel_map((5, 7), "RGGB")  # odd sizes
    assert cm.shape == (5, 7) and cm[4, 6] == 0 and cm[4, 5] == 1
    assert [(cm == c).sum() for c in range(3)] == [12, 17, 6]  # R 3x4, G 17, B 2x3
    with pytest.raises(InputError, match="'RGBG'"):
        mosaic(rgb, "RGBG")


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_menon2007_psnr_above_35db(pattern):
    rgb = band_limited_rgb()
    raw = mosaic(rgb, pattern)
    menon = demosaic(raw, pattern, "menon2007")
    bilinear = demosaic(raw, pattern, "bilinear")
    assert menon.shape == rgb.shape and menon.dtype == np.float32
    p_menon, p_bil = psnr(menon, rgb), psnr(bilinear, rgb)
    assert p_menon > 35.0, p_menon
    # bilinear: lower, but sane (a wrong pattern or channel order would give < 15 dB)
    assert 22.0 < p_bil < p_menon, p_bil
    assert psnr(bilinear[4:-4, 4:-4], rgb[4:-4, 4:-4]) > 30.0
    # bilinear keeps the sampled sites (inside the frame; colour-demosaicing reflects at edges)
    cm = channel_map(raw.shape, pattern)
    kept = np.take_along_axis(bilinear, cm[:, :, None], 2)[:, :, 0]
    np.testing.assert_allclose(kept[1:-1, 1:-1], raw[1:-1, 1:-1], atol=1e-12)


def test_wrong_pattern_is_detectably_worse():
    rgb = band_limited_rgb()
    raw = mosaic(rgb, "RGGB")
    assert psnr(demosaic(raw, "BGGR", "menon2007"), rgb) < 25.0


def test_unknown_demosaic_method():
    with pytest.raises(InputError, match="'ahd'"):
        demosaic(np.zeros((4, 4)), "RGGB", "ahd")


def test_white_balance_gains_from_patch_by_hand():
    img = np.ones((10, 12, 3))
    img[2:6, 3:9] = [0.5, 0.8, 0.25]
    g = white_balance_gains_from_patch(img, (3, 2, 6, 4))
    np.testing.assert_allclose(g, [1.6, 1.0, 3.2])
    with pytest.raises(InputError, match="outside"):
        white_balance_gains_from_patch(img, (8, 2, 6, 4))
    img[2:6, 3:9, 2] = 0.0
    with pytest.raises(InputError, match="non-positive"):
        white_balance_gains_from_patch(img, (3, 2, 6, 4))


def test_given_white_balance_makes_neutral_radiance_neutral():
    """ids_ui3860cp through its Bayer CFA + Menon, with the profile's given gains: a uniform
    neutral (R = G = B, the D65 white) radiance comes out neutral. The gains, by hand: the
    profile's Gaussian sensitivities integrated over colour-science's D65 (1 nm steps) in photon
    units, ``g_c = w_G / w_c`` with ``w_c = int D65 eta_c lambda``."""
    import colour

    prof = load_profile("ids_ui3860cp")
    s = prof.sensor
    d65 = colour.SDS_ILLUMINANTS["D65"]
    wl = np.arange(380.0, 781.0)
    spd = np.interp(wl, d65.wavelengths, d65.values)
    sp = s.spectral
    eta = np.asarray(sp.peak_qe) * np.exp(-0.5 * ((wl[:, None] - np.asarray(sp.peak_nm))
                                                  / np.asarray(sp.sigma_nm)) ** 2)
    w = (spd * wl) @ eta
    qel = w / w[1]  # the camera response to white, relative to green
    np.testing.assert_allclose(prof.wb_gains, 1.0 / qel, rtol=2e-3)
    cam = Camera(prof, gsf=ParametricGSF.delta(), effects=[])
    exposure_ms = 10.0
    k = cam.dn_per_unit_radiance(exposure_ms)
    level = 0.4 * s.saturation_dn / k.max()
    rad = np.full((48, 64, 3), level, dtype=np.float32)
    cap = cam.expose(rad, exposure_ms, tf="linear", seed=3)
    means = cap.linear[4:-4, 4:-4].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(means / means[1], [1, 1, 1], rtol=0.01)
    # and without white balance the channels follow the response to white
    cap = cam.expose(rad, exposure_ms, tf="linear", seed=3, white_balance="none")
    means = cap.linear[4:-4, 4:-4].reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(means / means[1], qel / qel[1], rtol=0.01)


def test_cfa_capture_demosaics_to_rgb():
    prof = load_profile("ids_ui3860cp")
    cam = Camera(prof, gsf=ParametricGSF.delta(), effects=[])
    rad = np.full((32, 40, 3), 1.0, dtype=np.float32)
    cap = cam.expose(rad, 1.0, seed=0)
    assert cap.raw.shape == (32, 40) and cap.raw.dtype == np.uint16  # the mosaic
    assert cap.linear.shape == (32, 40, 3)
    mono = dataclasses.replace(prof, sensor=dataclasses.replace(prof.sensor, cfa=None))
    cap = Camera(mono, gsf=ParametricGSF.delta(), effects=[]).expose(rad, 1.0, seed=0)
    assert cap.raw.shape == (32, 40, 3)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_mosaic_with_matrix_equals_per_site_sums_bit_for_bit(pattern, dtype):
    # the colour-matrix mosaic (one cv2.transform pass for float64 images) against the sums
    # written out here site by site, in the image's precision, term order m0 a + m1 b + m2 c
    rng = np.random.default_rng(7)
    rgb = (rng.random((37, 51, 3)) * 4e3).astype(dtype)
    matrix = rng.uniform(-0.3, 1.5, (3, 3)).astype(np.float32)
    out = mosaic(rgb, pattern, matrix=matrix, dtype=np.float32)
    idx = {"R": 0, "G": 1, "B": 2}
    want = np.empty((37, 51), np.float32)
    for y in range(37):
        for x in range(51):
            k = idx[pattern[2 * (y % 2) + x % 2]]
            a, b, c = (rgb[y, x, j] for j in range(3))
            m = matrix[k].astype(dtype)
            want[y, x] = (a * m[0] + b * m[1]) + c * m[2]
    np.testing.assert_array_equal(out, want)


def test_colour_process_gains_bit_equal_to_float32_products():
    from simgen.camera.model import colour_process

    rng = np.random.default_rng(8)
    lin = (rng.random((9, 13, 3)) * 4000).astype(np.float32)
    gains = np.array([2.0239, 1.0, 1.6883])
    out, white = colour_process(lin, gains, None, 4000.0)
    g32 = gains.astype(np.float32)
    want = np.minimum(np.stack([lin[:, :, c] * g32[c] for c in range(3)], axis=2),
                      np.float32(4000.0))
    assert white == 4000.0 and out.dtype == np.float32
    np.testing.assert_array_equal(out, want)
