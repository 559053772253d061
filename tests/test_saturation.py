"""Full-well clip before readout and the white level: a saturated pixel keeps the
read-noise variance in the raw data, every sample at or above the white level is flagged
saturated and clipped to it, and the flag covers every clipped pixel."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simgen.camera.gsf import ParametricGSF
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile


def camera(pid, **sensor):
    prof = load_profile(pid)
    if sensor:
        prof = dataclasses.replace(prof, sensor=dataclasses.replace(prof.sensor, **sensor))
    return Camera(prof, gsf=ParametricGSF.delta(), effects=[])


def flat_at(cam, charge_over_full_well, shape=(64, 64), t=10.0):
    """A neutral flat field whose brightest channel collects ``charge_over_full_well`` x FW."""
    s = cam.profile.sensor
    e1 = float(cam.raw_mean(np.ones((1, 1, 3)), t).max()) / s.conversion_gain_dn_per_e
    return np.full(shape + (3,), charge_over_full_well * s.full_well_e / e1), t


@pytest.mark.parametrize("pid", ["canon_eos2000d", "sony_a7r_50mm", "ids_ui3140cp"])
def test_saturated_pixels_keep_the_read_noise_variance(pid):
    """Full-well-limited profiles: a flat field at 3x the full well reads K (FW + n) with n the
    read noise (temporal variance K^2 sigma_d^2 + 1/12 DN^2 of the ADC rounding), not a constant;
    above black it is at or over the white level, so every pixel is flagged and the linear
    capture sits exactly at the white level."""
    cam = camera(pid)
    s = cam.profile.sensor
    assert s.saturation_dn < s.max_dn - s.black_level_dn  # the full well clips, not the ADC
    rad, t = flat_at(cam, 3.0)
    caps = [cam.capture(rad, t, seed=i, tf="linear") for i in range(8)]
    raw = np.stack([c.raw.astype(np.float64) for c in caps])
    raw = raw.reshape(raw.shape[0], -1)
    var = raw.var(axis=0, ddof=1).mean()
    want = (s.conversion_gain_dn_per_e * s.read_noise_e) ** 2 + 1.0 / 12.0
    assert var == pytest.approx(want, rel=0.08), (var, want)
    # the mean reading is K * FW (+ black), above the white level by 6 readout sigmas
    assert raw.mean() - s.black_level_dn == pytest.approx(
        s.conversion_gain_dn_per_e * s.full_well_e, abs=0.2)
    for c in caps:
        assert c.saturated.all()
        assert np.all(c.linear == np.float32(c.meta["linear_white_dn"][0]))


def test_flag_is_exactly_the_white_clip():
    """A ramp through the full well on a 3-plane sensor (no CFA, no white balance): a pixel is
    flagged iff one of its channels is at the white level, no channel exceeds it, and the raw
    sample at or above ``black + white`` is what sets the flag."""
    cam = camera("canon_eos2000d", cfa=None)
    s = cam.profile.sensor
    rad, t = flat_at(cam, 1.0, shape=(48, 400))
    rad *= np.linspace(0.9, 1.1, 400)[None, :, None]
    cap = cam.capture(rad, t, seed=5, tf="linear", white_balance="none")
    white = s.saturation_dn
    above = cap.raw.astype(np.float64) - s.black_level_dn
    np.testing.assert_array_equal(cap.saturated, (above >= white).any(axis=2))
    np.testing.assert_array_equal(cap.saturated, (cap.linear >= np.float32(white)).any(axis=2))
    assert cap.linear.max() <= np.float32(white)
    assert 0.1 < cap.saturated.mean() < 0.9  # both regimes
    # every pixel whose charge reached the full well in some channel is flagged (a miss needs
    # the readout 6 sigma below the mean: probability 1e-9 per sample)
    mean_e = cam.raw_mean(rad, t) / s.conversion_gain_dn_per_e
    surely = (mean_e >= 1.02 * s.full_well_e).any(axis=2)
    assert surely.any() and cap.saturated[surely].mean() > 0.999


def test_cfa_white_clip_before_demosaic():
    """Bayer sensor: the sites at or above the white level are the flag, and they are clipped
    before demosaicing, so a saturated flat field demosaics to the white level exactly, and the
    white-balanced, colour-corrected output of a pixel saturated in all channels is neutral at
    the linear white level."""
    cam = camera("canon_eos2000d")
    s = cam.profile.sensor
    rad, t = flat_at(cam, 0.6, shape=(32, 64))
    rad[:, 32:] *= 20.0  # right half well over the full well in every channel
    cap = cam.capture(rad, t, seed=2, tf="linear")
    above = cap.raw.astype(np.float64) - s.black_level_dn
    np.testing.assert_array_equal(cap.saturated, above >= s.saturation_dn)
    assert cap.saturated[:, 36:].all() and not cap.saturated[:, :28].any()
    white = np.float32(cap.meta["linear_white_dn"][0])
    assert white == np.float32(s.saturation_dn)  # the D65 gains are all >= 1
    np.testing.assert_array_equal(cap.linear[2:-2, 38:-2], white)
    raw_cam = cam.capture(rad, t, seed=2, tf="linear", white_balance="none").linear
    np.testing.assert_array_equal(raw_cam[2:-2, 38:-2], np.float32(s.saturation_dn))
