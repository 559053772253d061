"""Sensor colour from spectra: the Rec.709 -> spectrum basis, the profiles' spectral
sensitivities, white-balance gains under D65 and illuminant A, and the ColorChecker after the
CCM. Reference values are computed here from colour-science's own data (1 nm CIE tables, the
NPL-measured Nikon D5100 curves, colour's delta E 2000), not by simgen.camera.spectral."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from simgen.camera.gsf import ParametricGSF
from simgen.camera.model import Camera
from simgen.camera.profile import list_profiles, load_profile
from simgen.camera.spectral import build_data, fit_ccm, white_balance_gains
from simgen.camera.spectral_data import DATA

COLOUR_PROFILES = [p.stem for p in list_profiles() if not load_profile(p.stem).sensor.mono]
# The range of real Bayer sensors' grey-patch gains (green 1). Daylight: real Bayer sensors need
# "about 1.8-2.2 for red"; raw converters' daylight multipliers of DSLRs (dcraw / DNG AsShotNeutral)
# lie at R ~1.8-2.5, B ~1.2-1.8. Illuminant A (2856 K) is redder: the red gain falls and the blue
# gain rises (B ~2.2-4). The A/D65 gain ratio depends only on the curves' shapes; the measured
# Nikon D5100 (NPL) gives it by the same integral, the check below allows 10 % from it.
D65_R, D65_B = (1.5, 2.5), (1.2, 2.0)
A_B = (2.2, 4.0)
CCM_MEAN_DE00 = 3.0  # threshold on the mean CIEDE2000 of the 24 patches after the CCM


def colour_data():
    import colour

    wl = np.arange(380.0, 781.0)
    on = lambda sd: np.interp(wl, sd.wavelengths, sd.values)  # noqa: E731
    nik = colour.MSDS_CAMERA_SENSITIVITIES["Nikon 5100 (NPL)"]
    cc = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    return {"wl": wl, "D65": on(colour.SDS_ILLUMINANTS["D65"]),
            "A": on(colour.SDS_ILLUMINANTS["A"]),
            "nikon": np.stack([np.interp(wl, nik.wavelengths, nik.values[:, k])
                               for k in range(3)], 1),
            "checker": np.stack([on(cc[n]) for n in cc], 0)}


def gauss_eta(spectral, wl):
    """The profile's Gaussian sensitivities, written out here."""
    return np.asarray(spectral.peak_qe) * np.exp(
        -0.5 * ((wl[:, None] - np.asarray(spectral.peak_nm)) / np.asarray(spectral.sigma_nm)) ** 2)


def grey_gains(spd, eta, wl):
    w = (spd * wl) @ eta  # photon-weighted response to a grey patch
    return w[1] / w


def test_data_module_matches_colour_science():
    got = build_data()
    np.testing.assert_allclose(np.asarray(DATA["emission_basis"]), got["emission_basis"],
                               rtol=1e-8)
    np.testing.assert_allclose(DATA["nikon_d5100_npl"], got["nikon_d5100_npl"], atol=1e-6)


def test_basis_reproduces_rec709_xyz_and_luminance():
    """Integrating the basis with the CIE 1931 CMFs gives the XYZ of each Rec.709 primary
    (colour-science's sRGB matrix), Y in cd/m^2 (683 lm/W), and white (1, 1, 1) is D65."""
    import colour

    B = np.asarray(DATA["emission_basis"])
    wl = np.asarray(DATA["wavelengths_nm"])
    cmf = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    cmf = np.stack([np.interp(wl, cmf.wavelengths, cmf.values[:, i]) for i in range(3)], 1)
    xyz = 683.0 * 5.0 * (cmf.T @ B)  # column c: XYZ of unit channel c
    np.testing.assert_allclose(xyz, colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ,
                               atol=3e-4)
    assert xyz[1] == pytest.approx([0.2126, 0.7152, 0.0722], abs=2e-4)
    assert np.all(B > 0)
    d65 = colour.SDS_ILLUMINANTS["D65"]
    d65 = np.interp(wl, d65.wavelengths, d65.values)
    white = B.sum(axis=1)
    np.testing.assert_allclose(white / white[wl == 560], d65 / d65[wl == 560], rtol=2e-5)


def test_generic_curves_are_the_gaussian_fit_of_the_measured_nikon_d5100():
    from scipy.optimize import curve_fit

    cd = colour_data()
    g = lambda x, mu, sig: np.exp(-0.5 * ((x - mu) / sig) ** 2)  # noqa: E731
    fit = [curve_fit(g, cd["wl"], cd["nikon"][:, k], p0=(560.0, 40.0))[0] for k in range(3)]
    for pid in COLOUR_PROFILES:
        sp = load_profile(pid).sensor.spectral
        assert sp is not None and sp.model == "gaussian", pid
        np.testing.assert_allclose(sp.peak_nm, [f[0] for f in fit], atol=0.5)
        np.testing.assert_allclose(sp.sigma_nm, [f[1] for f in fit], atol=0.5)


@pytest.mark.parametrize("pid", COLOUR_PROFILES)
def test_profile_gains_and_ccm_are_derived_from_the_curves(pid):
    p = load_profile(pid)
    np.testing.assert_allclose(p.wb_gains, white_balance_gains(p.sensor, "D65"), atol=1e-4)
    np.testing.assert_allclose(p.ccm, fit_ccm(p.sensor), atol=1e-4)
    np.testing.assert_allclose(np.asarray(p.ccm).sum(axis=1), 1.0, atol=2e-4)  # white kept


@pytest.mark.parametrize("pid", COLOUR_PROFILES)
def test_white_balance_gains_in_the_range_of_real_sensors(pid):
    sp = load_profile(pid).sensor.spectral
    cd = colour_data()
    eta = gauss_eta(sp, cd["wl"])
    g65, gA = grey_gains(cd["D65"], eta, cd["wl"]), grey_gains(cd["A"], eta, cd["wl"])
    assert D65_R[0] <= g65[0] <= D65_R[1] and D65_B[0] <= g65[2] <= D65_B[1], g65
    assert A_B[0] <= gA[2] <= A_B[1] and gA[2] > g65[2] and gA[0] < g65[0], gA
    # the A / D65 ratio of the measured Nikon D5100 (its relative curves suffice: the ratio does
    # not depend on each channel's scale)
    nik = cd["nikon"]
    ref = grey_gains(cd["A"], nik, cd["wl"]) / grey_gains(cd["D65"], nik, cd["wl"])
    np.testing.assert_allclose(gA / g65, ref, rtol=0.10)
    # simgen's own 5 nm integration agrees with this 1 nm one
    p = load_profile(pid)
    np.testing.assert_allclose(white_balance_gains(p.sensor, "A"), gA, rtol=3e-3)


def lab_of_rec709(rgb):
    import colour

    wp = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    xyz = colour.RGB_to_XYZ(rgb, colour.RGB_COLOURSPACES["sRGB"], apply_cctf_decoding=False)
    return colour.XYZ_to_Lab(xyz, wp)


def checker_delta_e(pid):
    """Mean CIEDE2000 of the ColorChecker under D65 (true spectra, 1 nm) after white balance
    alone and after white balance + the profile's CCM, all computed here."""
    import colour

    p = load_profile(pid)
    cd = colour_data()
    wl = cd["wl"]
    eta = gauss_eta(p.sensor.spectral, wl)
    lit = cd["checker"] * cd["D65"][None, :]
    cam = (lit * wl) @ eta
    white = (cd["D65"] * wl) @ eta
    wb = cam / white[None, :]  # white-balanced, white -> (1, 1, 1)
    cmf = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    cmf = np.stack([np.interp(wl, cmf.wavelengths, cmf.values[:, i]) for i in range(3)], 1)
    xyz = lit @ cmf / (cd["D65"] @ cmf[:, 1])
    target = colour.XYZ_to_RGB(xyz, colour.RGB_COLOURSPACES["sRGB"], apply_cctf_encoding=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = lab_of_rec709(target)
        before = colour.delta_E(lab_of_rec709(wb), ref, method="CIE 2000")
        after = colour.delta_E(lab_of_rec709(wb @ np.asarray(p.ccm).T), ref, method="CIE 2000")
    return before, after


@pytest.mark.parametrize("pid", ["canon_eos2000d", "ids_ui3860cp"])
def test_colorchecker_delta_e_after_ccm(pid):
    before, after = checker_delta_e(pid)
    assert after.mean() <= CCM_MEAN_DE00, after.mean()  # measured 0.83
    assert before.mean() > 2 * after.mean()  # the CCM is what gets it there (measured 5.9)


def test_colorchecker_through_the_camera():
    """The rendered (Rec.709) ColorChecker through a full capture -- spectral upsampling, CFA,
    noise, Menon demosaicing, white balance, CCM -- comes back within the CCM threshold."""
    import colour

    cc = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rgb = np.array([colour.XYZ_to_RGB(
            colour.sd_to_XYZ(cc[n], illuminant=colour.SDS_ILLUMINANTS["D65"]) / 100.0,
            colour.RGB_COLOURSPACES["sRGB"], apply_cctf_encoding=False) for n in cc])
    rgb = np.clip(rgb, 0.0, None)
    prof = load_profile("canon_eos2000d")
    cam = Camera(prof, gsf=ParametricGSF.delta(), effects=[])
    P = 24
    img = np.zeros((4 * P, 6 * P, 3))
    for i in range(24):
        r, c = divmod(i, 6)
        img[r * P:(r + 1) * P, c * P:(c + 1) * P] = rgb[i]
    t = 0.6 * prof.sensor.saturation_dn / float(np.max(cam.raw_mean(img, 1.0)))
    cap = cam.capture(img, t, seed=3)
    assert cap.meta["ccm"] == [list(r) for r in prof.ccm]
    got = np.array([cap.linear[r * P + 6:(r + 1) * P - 6, c * P + 6:(c + 1) * P - 6]
                    .reshape(-1, 3).mean(0) for r in range(4) for c in range(6)])
    got *= rgb[18, 1] / got[18, 1]  # exposure: the white patch's green
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        de = colour.delta_E(lab_of_rec709(got), lab_of_rec709(rgb), method="CIE 2000")
    assert de.mean() <= CCM_MEAN_DE00, de.mean()  # measured 1.3


def test_mono_profile_keeps_one_channel():
    prof = load_profile("ids_ui3140cp")
    assert prof.sensor.mono and prof.sensor.spectral.channels == 1 and prof.ccm is None
    cam = Camera(prof, gsf=ParametricGSF.delta(), effects=[])
    img = np.zeros((16, 16, 3))
    img[:, :8] = (1.0, 0.2, 0.1)
    img[:, 8:] = (0.1, 0.2, 1.0)
    cap = cam.capture(img, 50.0, seed=1)
    assert np.all(cap.linear[..., 0] == cap.linear[..., 1])
    m = cam.raw_response(50.0)
    assert m.shape == (1, 3) and np.all(m > 0)
    assert cap.meta["ccm"] is None and cap.meta["white_balance_gains"] == [1.0, 1.0, 1.0]


def test_narrow_band_profile_without_spectral_table_is_diagonal():
    prof = load_profile("ids_ui3860cp")
    legacy = dataclasses.replace(prof, sensor=dataclasses.replace(prof.sensor, spectral=None),
                                 ccm=None)
    m = Camera(legacy, effects=[]).raw_response(10.0)
    assert np.count_nonzero(m - np.diag(np.diag(m))) == 0
    np.testing.assert_allclose(np.diag(m), Camera(legacy, effects=[]).dn_per_unit_radiance(10.0))


@pytest.mark.parametrize("field,value", [
    ("model", "spline"), ("peak_nm", [600.0, 530.0]), ("sigma_nm", [0.0, 40.0, 30.0]),
    ("peak_qe", [0.5, 1.5, 0.4])])
def test_bad_spectral_table_is_a_clear_error(field, value):
    import tomllib

    from simgen.camera.profile import profile_from_dict
    from simgen.errors import ProfileError
    from simgen.paths import CAMERAS_DIR

    d = tomllib.loads((CAMERAS_DIR / "ids_ui3860cp.toml").read_text())
    d["sensor"]["spectral"][field] = value
    with pytest.raises(ProfileError, match=field):
        profile_from_dict(d, "x.toml")
