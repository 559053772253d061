"""The sensor after the EMVA 1288 linear model, checked by photon transfer: flat-field series
simulated through the camera model and analysed with the EMVA 1288 reference implementation
(PyPI ``emva1288``, GPL: a test dependency only, imported inside the test), plus hand checks of
the photometry, Poisson statistics and fixed patterns."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.camera.sensor import (
    SensorParams,
    electrons_to_dn,
    fixed_patterns,
    photons_per_unit_radiance,
    simulate_electrons,
)

H_PLANCK, C_LIGHT, K_M = 6.62607015e-34, 299792458.0, 683.0

# A sensor chosen so that every EMVA 1288 quantity is well conditioned at a small frame size:
# * temporal dark noise K*sigma_d = 1.6 DN and DSNU K*25 = 1 DN, well above the 1/sqrt(12) DN
#   quantisation noise that EMVA 1288 only corrects to first order;
# * a 250 ke- full well and 0.1 % PRNU: EMVA 1288 defines the saturation capacity as the mean
#   signal at the maximum of the temporal variance, which lies ~2-3 sigma of the per-pixel signal
#   spread (shot noise 1/sqrt(250e3) = 0.2 %, PRNU 0.1 %) below the clip; with IMX290-like values
#   (14.6 ke-, 0.5 % PRNU, 1 % spread) it lands ~3 % below the full well, outside a 2 % check;
# * dark current 0 (the dark frames are pure offset + read noise).
EMVA_SENSOR = SensorParams(
    pixel_pitch_um=5.5, qe=(0.45, 0.6, 0.4), wavelength_nm=(610.0, 540.0, 465.0),
    full_well_e=250000.0, conversion_gain_dn_per_e=0.04, read_noise_e=40.0,
    dark_current_e_per_s=0.0, dsnu_e=25.0, prnu=0.001, black_level_dn=100.0, adc_bits=14,
    cfa=None, mono=True, fpn_seed=1288)


def photons_per_pixel_by_hand(L, pitch_um, f_number, t_s, lambda_nm):
    """Camera equation: E = pi L / (4 N^2) (lm/m^2 per cd/m^2), times pixel area and exposure,
    at 1/683 W per lm (SI candela) and h c / lambda per photon."""
    lumen_s = math.pi * L / (4 * f_number**2) * (pitch_um * 1e-6) ** 2 * t_s
    return lumen_s / K_M / (H_PLANCK * C_LIGHT / (lambda_nm * 1e-9))


def test_photometry_by_hand():
    ppu = photons_per_unit_radiance(2.9, 2.0, 0.010, [610.0, 540.0, 465.0])
    for c, lam in enumerate([610.0, 540.0, 465.0]):
        assert ppu[c] == pytest.approx(photons_per_pixel_by_hand(1.0, 2.9, 2.0, 0.010, lam),
                                       rel=1e-12)
    # 1 cd/m^2, f/2, 2.9 um, 10 ms: pi/16 * 8.41e-12 m^2 * 0.01 s = 1.65e-14 lm s = 2.42e-17 J,
    # at 3.68e-19 J per 540 nm photon: ~66 photons
    assert 64 < ppu[1] < 67


def test_saturation_dn():
    """The white level: K (FW - 6 hypot(sigma_d, DSNU)) or the ADC range, whichever is lower."""
    s = dataclasses.replace(EMVA_SENSOR, full_well_e=1000.0, conversion_gain_dn_per_e=2.0,
                            read_noise_e=3.0, dsnu_e=4.0)
    assert s.saturation_dn == pytest.approx(2.0 * (1000.0 - 6 * 5.0))  # full well first
    s = dataclasses.replace(s, adc_bits=10, black_level_dn=64)
    assert s.max_dn == 1023 and s.saturation_dn == 1023 - 64  # ADC range first
    s = dataclasses.replace(EMVA_SENSOR, full_well_e=1000.0, conversion_gain_dn_per_e=2.0,
                            read_noise_e=0.0, dsnu_e=0.0)
    assert s.saturation_dn == 2000.0  # no readout noise: the full-well reading itself


def test_electrons_to_dn_by_hand():
    s = dataclasses.replace(EMVA_SENSOR, full_well_e=1000.0, conversion_gain_dn_per_e=0.5,
                            black_level_dn=10.0, adc_bits=10)
    e = np.array([-30.0, 0.0, 1.0, 3.0, 999.0, 1000.0, 5000.0])
    dn = electrons_to_dn(e, s)
    # K e + black, rounded half to even, clipped to [0, 1023]; the full well is not applied
    # here (read_out clips the charge before the read noise)
    assert dn.tolist() == [0.0, 10.0, 10.0, 12.0, 510.0, 510.0, 1023.0]
    s = dataclasses.replace(s, conversion_gain_dn_per_e=2.0)
    assert electrons_to_dn(np.array([600.0]), s).tolist() == [1023.0]


def test_full_well_clip_before_read_noise():
    """Charge above the full well is clipped before the readout adds DSNU and read noise: a
    saturated pixel keeps the temporal read-noise variance and the spatial DSNU variance, and
    reads around K * FW (not below the clip)."""
    s = dataclasses.replace(EMVA_SENSOR, full_well_e=1000.0, read_noise_e=3.0, dsnu_e=2.0,
                            prnu=0.0, conversion_gain_dn_per_e=1.0)
    mean = np.full((256, 256), 5000.0)  # 5x the full well
    fpn = fixed_patterns(s, mean.shape)
    frames = [simulate_electrons(mean, s, 0.0, np.random.default_rng(i), fpn) for i in range(8)]
    a = np.stack(frames)
    temporal = a.var(axis=0, ddof=1).mean()  # per pixel over frames
    assert temporal == pytest.approx(3.0**2, rel=0.05)
    spatial = a.mean(axis=0).var()  # the DSNU pattern (+ read noise / 8)
    assert spatial == pytest.approx(2.0**2 + 3.0**2 / 8, rel=0.08)
    assert a.mean() == pytest.approx(1000.0, abs=0.1)


def test_shot_noise_is_poisson_applied_once():
    s = dataclasses.replace(EMVA_SENSOR, read_noise_e=0.0, dsnu_e=0.0, prnu=0.0,
                            dark_current_e_per_s=100.0)
    rng = np.random.default_rng(5)
    mean = np.full((200, 200), 50.0)
    e = simulate_electrons(mean, s, 0.1, rng)  # + 10 dark electrons
    assert e.mean() == pytest.approx(60.0, rel=0.01)
    assert e.var() == pytest.approx(60.0, rel=0.03)  # once: not 2x, not 0
    assert np.all(e == np.round(e))
    e0 = simulate_electrons(mean, s, 0.1, rng, noise=False)
    assert np.all(e0 == 60.0)


def test_fixed_patterns_seeded_per_instance():
    a_dsnu, a_prnu = fixed_patterns(EMVA_SENSOR, (128, 128))
    b_dsnu, b_prnu = fixed_patterns(EMVA_SENSOR, (128, 128))
    np.testing.assert_array_equal(a_dsnu, b_dsnu)
    np.testing.assert_array_equal(a_prnu, b_prnu)
    c_dsnu, _ = fixed_patterns(dataclasses.replace(EMVA_SENSOR, fpn_seed=7), (128, 128))
    assert not np.allclose(a_dsnu, c_dsnu)
    assert a_dsnu.std() == pytest.approx(EMVA_SENSOR.dsnu_e, rel=0.03)
    assert a_prnu.mean() == pytest.approx(1.0, abs=1e-4)
    assert a_prnu.std() == pytest.approx(EMVA_SENSOR.prnu, rel=0.03)


def test_noise_seed_changes_noise_not_fixed_pattern():
    prof = dataclasses.replace(load_profile("ids_ui3860cp"), sensor=EMVA_SENSOR, effects=())
    cam = Camera(prof, effects=[])
    dark = np.zeros((64, 64, 3))
    a = cam.capture(dark, 1.0, seed=1, tf="linear").raw.astype(float)
    b = cam.capture(dark, 1.0, seed=2, tf="linear").raw.astype(float)
    a2 = cam.capture(dark, 1.0, seed=1, tf="linear").raw.astype(float)
    np.testing.assert_array_equal(a, a2)
    assert not np.array_equal(a, b)
    # the DSNU pattern is common to both frames: their pixel-wise correlation ~ DSNU^2/total
    dsnu2, read2 = (25.0 * 0.04) ** 2, (40.0 * 0.04) ** 2 + 1 / 12
    assert np.corrcoef(a.ravel(), b.ravel())[0, 1] == pytest.approx(dsnu2 / (dsnu2 + read2),
                                                                    abs=0.05)


def _temporal(frames):
    """EMVA 1288 temporal statistics of one pair (``emva1288.process.routines.get_int_imgs``
    reduced as its ``LoadImageData`` does for temporal data): sum, pseudo-variance, mean diff."""
    a, b = (f.astype(np.int64) for f in frames)
    s = a + b
    sq = a * a + b * b
    return {"sum": int(s.sum()), "pvar": int((2 * (2 * sq - s * s)).sum()),
            "dmean": float(b.mean() - a.mean())}


def _spatial(frames):
    """EMVA 1288 spatial statistics of a stack of L frames: L, sum image, pseudo-variance image."""
    st = np.stack([f.astype(np.int64) for f in frames])
    L = len(frames)
    s = st.sum(axis=0)
    return {"L": L, "sum": s, "pvar": L * (L * (st * st).sum(axis=0) - s * s)}


@pytest.mark.slow
def test_photon_transfer_recovers_sensor_parameters(monkeypatch):
    """EMVA 1288 photon transfer: ~40 flat-field levels from dark to beyond saturation (two
    frames each, dense near saturation), a 16-frame dark and 16-frame 50 % stack for the spatial
    nonuniformities; K within 2 %, read noise 5 %, saturation capacity 2 %, DSNU/PRNU 10 %."""
    # emva1288 1.x calls np.asfarray, removed in NumPy 2.0: provide it for the duration
    monkeypatch.setattr(np, "asfarray", lambda a, dtype=float: np.asarray(a, dtype=dtype),
                        raising=False)
    from emva1288.process import Data1288, Results1288

    s = EMVA_SENSOR
    prof = dataclasses.replace(load_profile("ids_ui3860cp"), sensor=s, effects=())
    cam = Camera(prof, effects=[])
    H, W, t_ms = 128, 256, 10.0
    # photons per pixel per unit (green) radiance, by hand (independent of simgen.camera.sensor)
    ppu = photons_per_pixel_by_hand(1.0, s.pixel_pitch_um, prof.f_number, t_ms * 1e-3, 540.0)

    def frames(mu_p, seeds):
        optical = np.zeros((H, W, 3))
        optical[:, :, 1] = mu_p / ppu  # mono sensor: only the green contribution
        return [cam.capture(optical, t_ms, seed=int(sd), tf="linear").raw for sd in seeds]

    mu_p_sat = s.full_well_e / s.qe[1]
    levels = np.concatenate([np.linspace(0.02, 0.9, 24), np.arange(0.97, 1.01, 0.0025)]) * mu_p_sat
    temporal = {t_ms: {0.0: _temporal(frames(0.0, [1, 2]))}}
    for i, mu_p in enumerate(levels):
        temporal[t_ms][float(mu_p)] = _temporal(frames(mu_p, [10 + 2 * i, 11 + 2 * i]))
    spatial = {t_ms: {0.0: _spatial(frames(0.0, range(1000, 1016))),
                      float(0.5 * mu_p_sat): _spatial(frames(0.5 * mu_p_sat, range(2000, 2016)))}}
    data = Data1288({"width": W, "height": H, "temporal": temporal, "spatial": spatial},
                    loglevel=logging.WARNING)
    res = Results1288(data.data, pixel_area=s.pixel_pitch_um**2, loglevel=logging.WARNING)

    assert res.K == pytest.approx(s.conversion_gain_dn_per_e, rel=0.02)
    assert res.sigma_d == pytest.approx(s.read_noise_e, rel=0.05)
    assert res.u_e_sat == pytest.approx(s.saturation_dn / s.conversion_gain_dn_per_e, rel=0.02)
    assert res.DSNU1288 == pytest.approx(s.dsnu_e, rel=0.10)
    assert res.PRNU1288 == pytest.approx(100 * s.prnu, rel=0.10)  # emva1288 reports percent
    # the photometry too: quantum efficiency from responsivity R / K, with hand-computed photons
    assert res.QE == pytest.approx(100 * s.qe[1], rel=0.02)
