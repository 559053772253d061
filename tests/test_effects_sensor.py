"""The sensor effects temporal row noise, gain and read-noise mismatch (with
its photon-transfer estimate) and PWM flicker of LED light; and the effects package split."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from simgen.camera.effects import EFFECTS, EffectContext, pwm_captured_fraction, resolve
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.errors import InputError


@pytest.fixture(scope="module")
def prof():
    return load_profile("ids_ui3860cp")


def test_new_effects_are_registered_with_sources_and_bounds():
    import simgen.camera.effects.core as core

    assert core.EFFECTS is EFFECTS  # one table, importable from the old path
    stages = {"row_temporal": "readout", "noise_mismatch": "readout", "led_flicker": "electrons",
              "row_fpn": "readout", "column_fpn": "readout", "blooming": "electrons"}
    assert {n: EFFECTS[n].stage for n in stages} == stages
    for name in ("row_temporal", "noise_mismatch", "led_flicker"):
        eff = EFFECTS[name]
        assert "(" in eff.apply.__doc__  # a cited source
        for p in eff.params.values():
            assert p.lo <= p.default <= p.hi
    with pytest.raises(InputError, match="duty"):
        resolve("led_flicker", {"duty": 0.0})


def _flat(h=64, w=48, level=20.0):
    return np.full((h, w, 3), level, np.float64)


def test_row_temporal_changes_every_frame_and_has_zero_mean(prof):
    cam = Camera(prof, effects=[("row_temporal", {"sigma_e": 30.0})])
    opt = _flat()
    # the noise-free mean is untouched (temporal noise has mean 0)
    np.testing.assert_array_equal(cam.mean_linear(opt, 10.0),
                                  Camera(prof, effects=[]).mean_linear(opt, 10.0))
    base = Camera(prof, effects=[])
    rows = []
    for seed in (1, 2):
        a = cam.capture(opt, 10.0, seed=seed, white_balance="none").linear.astype(float)
        b = base.capture(opt, 10.0, seed=seed, white_balance="none").linear.astype(float)
        rows.append((a - b).mean(axis=(1, 2)))
    K = prof.sensor.conversion_gain_dn_per_e
    for r in rows:  # per-row offsets of ~30 e (the capture's own noise cancels: same seed)
        assert 0.6 * 30 * K < r.std() < 1.5 * 30 * K
    # ... and not the same offsets in the next frame (row FPN would repeat them)
    assert abs(np.corrcoef(rows[0], rows[1])[0, 1]) < 0.5


def _pwm_reference(t_ms, period, duty, phase, n=200_000):
    """Independent: sample the PWM square wave densely over the exposure window."""
    t = (phase * period) + np.linspace(0.0, t_ms, n, endpoint=False) + t_ms / (2 * n)
    on = (np.mod(t, period) < duty * period).mean()
    return on / duty


@pytest.mark.parametrize("t_ms,period,duty,phase", [
    (0.5, 5.0, 0.3, 0.0), (0.5, 5.0, 0.3, 0.5), (1.0, 5.0, 0.3, 0.25), (12.3, 5.0, 0.3, 0.7),
    (100.0, 2.5, 0.1, 0.33), (4.0, 10.0, 0.5, 0.9)])
def test_pwm_captured_fraction_matches_a_sampled_square_wave(t_ms, period, duty, phase):
    assert pwm_captured_fraction(t_ms, period, duty, phase) == pytest.approx(
        _pwm_reference(t_ms, period, duty, phase), abs=2e-3)


def test_pwm_limits_and_flicker_over_a_sequence(prof):
    assert pwm_captured_fraction(1000.0, 5.0, 0.3, 0.1) == pytest.approx(1.0, abs=0.01)
    assert pwm_captured_fraction(0.1, 5.0, 0.3, 0.0) == pytest.approx(1 / 0.3)
    assert pwm_captured_fraction(0.1, 5.0, 0.3, 0.5) == 0.0
    cam = Camera(prof, effects=[("led_flicker", {"share": 1.0, "period_ms": 5.0, "duty": 0.3,
                                                 "frame_interval_ms": 33.0})])
    plain = Camera(prof, effects=[]).mean_linear(_flat(level=2.0), 0.5)
    ratios = [float((cam.mean_linear(_flat(level=2.0), 0.5, frame=k) / plain).mean())
              for k in range(6)]
    # the phase advances 33/5 = 6.6 periods per frame: the lamp is caught on, partly or off
    expect = [pwm_captured_fraction(0.5, 5.0, 0.3, k * 33.0 / 5.0) for k in range(6)]
    np.testing.assert_allclose(ratios, expect, rtol=1e-6)
    assert max(ratios) > 2 and min(ratios) < 0.5
    with pytest.raises(InputError, match="exposure"):
        EFFECTS["led_flicker"].apply(np.ones((2, 2)), EffectContext(2, 2), 1.0, 5.0, 0.3, 0.0,
                                     33.0)


def _ramp(h=160, w=240):
    """A smooth ramp over two decades of radiance: many flat tiles at many signal levels."""
    x = np.geomspace(0.2, 40.0, w)
    return np.repeat(np.repeat(x[None, :, None], h, axis=0), 3, axis=2)


T_MS = 30.0  # the ramp's brightest tile ~1600 DN on the simulator, ~2500 on the x1.6 camera:
# a photon transfer curve over three decades, well below the white level (a ramp that stays
# read-noise dominated leaves the slope, hence the gain ratio, poorly determined)


def test_gain_and_read_noise_mismatch_recovered_by_photon_transfer(prof):
    """The 'real' camera is the profile with its conversion gain x1.6 and 12 e more read noise,
    changed in the profile itself (independent of the noise_mismatch effect's code)."""
    from simgen.gap.diagnose import GapProblem
    from simgen.gap.ptc import compare_noise

    s = prof.sensor
    rn = math.hypot(s.read_noise_e, 12.0)
    real_prof = dataclasses.replace(prof, sensor=dataclasses.replace(
        s, conversion_gain_dn_per_e=1.6 * s.conversion_gain_dn_per_e, read_noise_e=rn,
        full_well_e=s.full_well_e / 1.6))
    rad = _ramp()
    sim_cam = Camera(prof, effects=[])
    real = Camera(real_prof, effects=[]).expose(rad, T_MS, seed=4, white_balance="none").linear
    r = compare_noise(GapProblem(rad, real, sim_cam, T_MS))
    assert r["tiles"] > 300
    assert r["gain_ratio_ci"][0] <= 1.6 <= r["gain_ratio_ci"][1]
    assert abs(r["gain_ratio"] - 1.6) < 0.2 and r["mismatch"]
    assert 6.0 < r["read_noise_e"] < 20.0
    # the matched camera: no mismatch
    same = Camera(prof, effects=[]).expose(rad, T_MS, seed=5, white_balance="none").linear
    r0 = compare_noise(GapProblem(rad, same, sim_cam, T_MS))
    # precision ~5 % here (the two simulated draws are one realisation; see ptc's intervals)
    assert abs(r0["gain_ratio"] - 1.0) < 0.08 and r0["gain_ratio_ci"][1] > 0.97
    assert r0["read_noise_e"] < 6.0
    # the registry effect does what the profile change did
    eff = Camera(prof, effects=[("noise_mismatch", {"gain_ratio": 1.6, "read_noise_e": 12.0})])
    real2 = eff.expose(rad, T_MS, seed=4, white_balance="none").linear
    r2 = compare_noise(GapProblem(rad, real2, sim_cam, T_MS))
    assert abs(r2["gain_ratio"] - 1.6) < 0.2 and 6.0 < r2["read_noise_e"] < 20.0


def _saturating_profile(prof, full_well_e):
    """The profile without CFA, read noise, DSNU and dark current (so a full pixel reads exactly
    ``K (FW + offset) + black``), with the given full well."""
    s = dataclasses.replace(prof.sensor, cfa=None, read_noise_e=0.0, dsnu_e=0.0,
                            dark_current_e_per_s=0.0, full_well_e=full_well_e)
    return dataclasses.replace(prof, sensor=s)


@pytest.mark.parametrize("fw_margin_e", [3000.0, 60.0])
def test_row_offsets_act_after_the_full_well_clip(prof, fw_margin_e):
    """Rule (EMVA 1288 Release 4.0, sec. 2.1-2.2): the full well limits the charge; row offsets
    are added by the readout after it. So a pixel at full well reads ``K (FW + offset_row) +
    black``, rounded and clipped to the ADC range, and its linear value is that above black
    clipped at the white level. ``fw_margin_e``: the full well this far below the ADC's top (in
    electrons): 3000 keeps every row inside the ADC range, 60 sends the rows with offsets above
    ~60 e into the ADC clip."""
    K = prof.sensor.conversion_gain_dn_per_e
    top_e = (prof.sensor.max_dn - prof.sensor.black_level_dn) / K
    p = _saturating_profile(prof, top_e - fw_margin_e)
    s = p.sensor
    sigma, H, W = 100.0, 96, 8
    cam = Camera(p, effects=[("row_fpn", {"sigma_e": sigma, "seed": 7})])
    opt = np.full((H, W, 3), 1e5, np.float64)  # > 100 x the full well in every channel
    t_ms = 10.0
    assert (cam.raw_mean(opt, t_ms) / K).min() > 50 * s.full_well_e
    cap = cam.capture(opt, t_ms, seed=3, white_balance="none")
    # the row offsets as the effect draws them (on zeros: the offsets alone)
    ctx = cam.context(H, W)
    off = EFFECTS["row_fpn"].apply(np.zeros((H, W, 3), np.float32), ctx, sigma, 7)[:, 0, 0]
    assert off.std() > 50.0
    raw_expect = np.clip(np.rint(K * (s.full_well_e + off.astype(np.float64))
                                 + s.black_level_dn), 0, s.max_dn)
    raw = cap.raw.astype(np.float64)
    assert raw.shape == (H, W, 3)
    # float32 arithmetic of the capture: within one DN of the float64 expectation
    np.testing.assert_allclose(raw, np.broadcast_to(raw_expect[:, None, None], raw.shape),
                               atol=1.0)
    # the rows differ only through their offsets: every pixel of a row reads the same
    assert (raw.max(axis=(1, 2)) - raw.min(axis=(1, 2)) == 0).all()
    # the camera's white level keeps the 6-sigma margin with the offsets' spread in it
    # (hypot(read noise, DSNU, sigma) = sigma here), so every pixel at full well, whatever its
    # row's offset, is at or above it: flagged saturated (the sensor's own white level, with
    # read noise and DSNU only, would leave the rows with a negative offset unflagged)
    sat = cam.white_level_dn
    assert sat == pytest.approx(K * (s.full_well_e - 6.0 * sigma))
    assert s.saturation_dn - sat == pytest.approx(6.0 * sigma * K)
    assert (raw_expect - s.black_level_dn >= sat).all()
    assert ((raw_expect - s.black_level_dn) < s.saturation_dn - 1.0).any()
    lin_expect = np.clip(raw - s.black_level_dn, 0.0, sat)
    np.testing.assert_array_equal(cap.linear, lin_expect.astype(np.float32))
    assert cap.saturated.all() and cap.meta["saturation_dn"] == pytest.approx(sat)
    if fw_margin_e < 100:  # the ADC clip reached by the rows with a large positive offset
        assert (raw_expect == s.max_dn).any()
        assert (raw[raw_expect == s.max_dn] == s.max_dn).all()
    # the noise-free mean follows the same order: min(K (FW + offset), white level)
    mean = cam.mean_linear(opt, t_ms)
    np.testing.assert_allclose(
        mean[:, 0, 0], np.minimum(K * (s.full_well_e + off.astype(np.float64)), sat), rtol=1e-6)
    # before (offsets on the charge, then the full-well clip) the positive-offset rows would all
    # have read K FW: their spread here is the offsets' own
    pos = off > 0
    assert np.std(raw[pos, 0, 0]) > 0.5 * K * np.std(off[pos]) * (fw_margin_e > 100)


@pytest.mark.parametrize("g", [1.5, 0.5])
def test_noise_mismatch_gain_acts_on_the_readout_signal(prof, g):
    """The gain mismatch is the conversion gain's (readout, not the charge well's): a saturated
    pixel reads ``g K FW`` (clipped by the ADC and white level), and below saturation the
    noise-free mean is ``g`` times the plain one. The camera's white level scales with ``g``
    too, so a full pixel is flagged saturated also when ``g < 1`` (it reads below the
    sensor's own white level then)."""
    K = prof.sensor.conversion_gain_dn_per_e
    top_e = (prof.sensor.max_dn - prof.sensor.black_level_dn) / K
    p = _saturating_profile(prof, 0.5 * top_e)
    s = p.sensor
    cam = Camera(p, effects=[("noise_mismatch", {"gain_ratio": g})])
    opt = np.full((8, 8, 3), 1e5, np.float64)
    cap = cam.capture(opt, 10.0, seed=1, white_balance="none")
    raw = cap.raw.astype(np.float64)
    expect = min(np.rint(g * K * s.full_well_e + s.black_level_dn), s.max_dn)
    np.testing.assert_allclose(raw, expect, atol=1.0)
    assert cam.white_level_dn == pytest.approx(min(g * K * s.full_well_e,
                                                   s.max_dn - s.black_level_dn))
    # with read noise (the margin then exceeds the ADC's rounding) every full pixel is flagged
    pn = dataclasses.replace(p, sensor=dataclasses.replace(s, read_noise_e=3.0))
    noisy = Camera(pn, effects=[("noise_mismatch", {"gain_ratio": g})])
    assert noisy.white_level_dn == pytest.approx(min(g * K * (s.full_well_e - 18.0),
                                                     s.max_dn - s.black_level_dn))
    assert noisy.capture(opt, 10.0, seed=1, white_balance="none").saturated.all()
    assert cap.meta["saturation_dn"] == pytest.approx(cam.white_level_dn)
    dim = np.full((8, 8, 3), 0.05, np.float64)
    plain = Camera(p, effects=[]).mean_linear(dim, 10.0)
    assert plain.max() < 0.3 * s.saturation_dn
    np.testing.assert_allclose(cam.mean_linear(dim, 10.0), g * plain, rtol=1e-6)
