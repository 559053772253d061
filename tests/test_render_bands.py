"""Camera RGB from the true scene spectra in the spectral variant: the band film
(:mod:`simgen.render.bands`), the camera's band projection (camera-native radiance,
:meth:`simgen.camera.model.Camera.native_from_bands`), and a narrow-band source rendered
spectrally, checked against the direct integral of its spectrum over the profile's curves
computed here."""

from __future__ import annotations

import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.render import bands as BD

PROFILE = "ids_ui3860cp"


def _eta_direct(prof, wl):
    """The profile's Gaussian curves evaluated here from its parameters (independent of
    :mod:`simgen.camera.spectral`)."""
    sp = prof.sensor.spectral
    assert sp.model == "gaussian"
    return np.stack([q * np.exp(-0.5 * ((wl - m) / s) ** 2)
                     for q, m, s in zip(sp.peak_qe, sp.peak_nm, sp.sigma_nm)], 1)


def _chroma(v):
    v = np.asarray(v, float)
    return v / v.sum()


def test_hats_are_a_partition_of_unity_and_reconstruct_linear_spectra():
    wl = np.arange(380.0, 780.01, 0.25)
    h = BD.hat_basis(wl)
    np.testing.assert_allclose(h.sum(1), 1.0, atol=1e-12)
    assert h.shape[1] == 41 and BD.BAND_CENTRES_NM[1] - BD.BAND_CENTRES_NM[0] == 10.0
    names = BD.band_names()
    assert names == sorted(names)  # specfilm and EXR order channels by name
    np.testing.assert_array_equal(BD.centres_from_names(names), BD.BAND_CENTRES_NM)
    # b_j / int w_j of a spectrum linear over [c_{j-1}, c_{j+1}] is its value at c_j (the
    # interior hats; the half hats at 380 and 780 nm average one side)
    s = 2.0 + 0.01 * (wl - 380.0)
    b = BD.bands_of_spectrum(wl, s)
    area = np.trapezoid(h, wl, axis=0)
    np.testing.assert_allclose((b / area)[1:-1],
                               2.0 + 0.01 * (BD.BAND_CENTRES_NM[1:-1] - 380.0), rtol=1e-9)
    # ... and the piecewise-linear reconstruction of a spectrum is its interpolant
    assert area[0] == pytest.approx(5.0) and area[20] == pytest.approx(10.0)


def _direct_electrons(prof, wl_nm, spectrum, exposure_s=1.0):
    """Electrons per channel of a spectral radiance in Mitsuba's units (``int S ybar / int ybar
    = Y`` cd/m^2), integrated here on a 0.1 nm grid: the camera equation ``pi / (4 N^2) A t
    int L_e eta l / (h c) dl`` with ``L_e = S / (683 x 106.857 nm)`` (CIE 1931 ``int ybar``)."""
    wl = np.arange(380.0, 780.001, 0.1)
    s = np.interp(wl, wl_nm, spectrum, left=0.0, right=0.0)
    h, c = 6.62607015e-34, 299792458.0
    sen = prof.sensor
    geo = np.pi / (4 * prof.f_number ** 2) * (sen.pixel_pitch_um * 1e-6) ** 2 * exposure_s
    integral = np.trapezoid(s[:, None] * _eta_direct(prof, wl) * wl[:, None] * 1e-9, wl, axis=0)
    return geo * integral / (h * c) / (683.0 * 106.857)


@pytest.mark.parametrize("name,tol,rgb_off", [("D65", 2e-3, None), ("A", 2e-3, 0.04),
                                              ("HPS", 2e-2, 0.08), ("LED", 1e-2, None)])
def test_band_path_integrates_the_true_spectrum(name, tol, rgb_off):
    """Lamp spectra of the scenes: the electrons from their bands (camera-native radiance x
    ``w_k``) equal the direct integral of the spectrum over the profile's curves within
    ``tol`` per channel (HPS, with lines, 2 %; smooth spectra 0.2 %), absolute level included.
    The upsampled Rec.709 colour (the RGB path) is off by more than ``rgb_off`` in some channel
    where that is given (illuminant A 4.9 / 2.1 / 6.7 %, HPS 9 / 12 / 56 % when measured)."""
    from simgen.render.scenes import spectra as SP

    prof = load_profile(PROFILE)
    cb = Camera(prof, effects=[]).for_bands()
    spd = SP.spd_luminance_scaled(name, 50.0)
    truth = _direct_electrons(prof, SP.wavelengths_nm(), spd)
    w = cb.raw_response(1000.0).diagonal() / prof.sensor.conversion_gain_dn_per_e
    bands = BD.bands_of_spectrum(SP.wavelengths_nm(), spd)
    e_band = cb.native_from_bands(bands[None, None, :], BD.BAND_CENTRES_NM)[0, 0] * w
    np.testing.assert_allclose(e_band, truth, rtol=tol)
    e_rgb = cb.native_from_rgb(np.array(SP.emitter_rgb(name, 50.0))[None, None, :])[0, 0] * w
    if rgb_off is not None:
        assert np.abs(e_rgb / truth - 1).max() > rgb_off
    else:  # D65 is the upsampling's white; the white LED is smooth enough
        np.testing.assert_allclose(e_rgb, truth, rtol=3e-2)


def test_rgb_path_is_unchanged_by_the_camera_native_mode():
    """A camera fed ``native_from_rgb`` gives the Rec.709 mode's mean to float32 precision,
    and the Rec.709 mode is the default (the RGB path itself is untouched)."""
    prof = load_profile(PROFILE)
    cam = Camera(prof, effects=[])
    cb = cam.for_bands()
    assert cb.radiance_input == "camera" and cam.radiance_input == "rec709"
    rgb = np.random.default_rng(1).uniform(0.5, 80.0, (12, 10, 3))
    a = cam.mean_linear(cam.optical_image(rgb), 8.0)
    b = cb.mean_linear(cb.optical_image(cb.native_from_rgb(rgb)), 8.0)
    np.testing.assert_allclose(a, b, rtol=1e-6)
    np.testing.assert_allclose(cb.dn_per_unit_radiance(8.0), cam.dn_per_unit_radiance(8.0),
                               rtol=1e-12)
    with pytest.raises(Exception, match="H x W x 41"):
        cb.native_from_bands(np.ones((2, 2, 3)), BD.BAND_CENTRES_NM)


def _variant():
    mi = pytest.importorskip("mitsuba")
    for v in ("llvm_ad_spectral", "scalar_spectral"):
        if v in mi.variants():
            if v.startswith("llvm"):
                from simgen.render.renderer import _has_backend

                if not _has_backend("LLVM"):
                    continue
            return v
    pytest.skip("no spectral Mitsuba variant compiled in")


LPS_NM, LPS_HALF_NM = 589.3, 2.0  # low-pressure sodium D lines (589.0 / 589.6 nm) as one
# triangle of 2 nm FWHM (the D doublet and its pressure broadening are far below the bands)


@pytest.mark.slow
def test_sodium_patch_camera_rgb_from_bands_matches_the_direct_integral():
    """A grey diffuse patch (reflectance 0.5) lit by a uniform low-pressure-sodium sky (the
    furnace: the patch's radiance is 0.5 x the sky's spectrum), rendered spectrally at 8 x 8
    with the band film and the RGB film. Rule: the camera chromaticity ``e / sum e`` from the
    bands is within 0.02 (L1) of the direct integral ``int S eta_k l dl`` and its R/G within
    3 %; the upsampled path (the RGB film's Rec.709 -> Mallett-Yuksel spectrum) is off by more
    than 0.05 L1 and its B/G by more than 10x (it puts blue into a line at 589 nm)."""
    variant = _variant()
    from simgen.render.renderer import _activate

    mi = _activate(variant)
    from simgen.render.convert import make_sensor

    class Cam:  # the project's sensor builder, looking straight down at the patch
        position, forward, up, fov_x_deg = (0.0, 0.0, 3.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 20.0

    sky = {"type": "regular", "wavelength_min": LPS_NM - LPS_HALF_NM,
           "wavelength_max": LPS_NM + LPS_HALF_NM, "values": "0, 1, 0"}
    scene = mi.load_dict({
        "type": "scene",
        "patch": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(5.0),
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "uniform", "value": 0.5}}},
        "sky": {"type": "constant", "radiance": sky}})
    integ = mi.load_dict({"type": "path", "max_depth": 2, "hide_emitters": True})
    spp = 1024
    band_img = np.array(mi.render(scene, sensor=make_sensor(mi, Cam, 8, 8, spp, False,
                                                            film=BD.band_film(8, 8)),
                                  integrator=integ, spp=spp, seed=3), np.float64)
    rgb_img = np.array(mi.render(scene, sensor=make_sensor(mi, Cam, 8, 8, spp, False),
                                 integrator=integ, spp=spp, seed=4), np.float64)[..., :3]
    assert band_img.shape == (8, 8, 41)
    prof = load_profile(PROFILE)
    cam = Camera(prof, effects=[])
    cb = cam.for_bands()
    # the direct integral of the patch's spectrum over the curves
    wl = np.arange(570.0, 610.0, 0.01)
    spd = 0.5 * np.clip(1.0 - np.abs(wl - LPS_NM) / LPS_HALF_NM, 0.0, None)
    truth = np.trapezoid(spd[:, None] * _eta_direct(prof, wl) * wl[:, None], wl, axis=0)
    # the band path: electrons from the camera-native radiance (patch mean)
    w = cb.raw_response(1000.0).diagonal() / prof.sensor.conversion_gain_dn_per_e
    e_band = cb.native_from_bands(band_img, BD.BAND_CENTRES_NM).reshape(-1, 3).mean(0) * w
    e_rgb = cam.raw_mean(rgb_img, 1000.0).reshape(-1, 3).mean(0) / prof.sensor.conversion_gain_dn_per_e
    err_band = np.abs(_chroma(e_band) - _chroma(truth)).sum()
    err_rgb = np.abs(_chroma(e_rgb) - _chroma(truth)).sum()
    rg_band = (e_band[0] / e_band[1]) / (truth[0] / truth[1]) - 1.0
    bg_rgb = (e_rgb[2] / e_rgb[1]) / (truth[2] / truth[1])
    assert err_band < 0.02 and abs(rg_band) < 0.03, (err_band, rg_band)
    assert err_rgb > 0.05 and bg_rgb > 10.0, (err_rgb, bg_rgb)
    # and the absolute level (the camera equation's units): green within 5 %
    e_true = _direct_electrons(prof, wl, spd)
    np.testing.assert_allclose(e_band[1], e_true[1], rtol=0.05)


def test_group_file_keeps_rgb_and_adds_the_bands_layer(tmp_path):
    """``render/<group>.exr`` of a spectral frame: R, G, B read as before, the ``bands`` layer
    read back exactly with its centres; a group without bands has none."""
    from simgen.dataset import layout, writer
    from simgen.dataset.reader import View
    from simgen.io.exr import exr_channel_names, read_exr

    rng = np.random.default_rng(2)
    rgb = {"glare": rng.random((5, 7, 3), np.float32), "uniform": rng.random((5, 7, 3),
                                                                            np.float32)}
    bands = {"glare": rng.random((5, 7, 41), np.float32) * 1e4}
    (tmp_path / "render").mkdir()
    writer.write_groups(tmp_path, rgb, bands, BD.BAND_CENTRES_NM)
    path = tmp_path / layout.group_file("glare")
    names = exr_channel_names(path)
    assert {"R", "G", "B"} <= set(names) and "bands.0590" in names and len(names) == 44
    np.testing.assert_array_equal(read_exr(path), rgb["glare"])  # RGB readers unchanged
    view = View(tmp_path, tmp_path, ["glare", "uniform"])
    b, c = view.bands("glare")
    np.testing.assert_array_equal(b, bands["glare"])
    np.testing.assert_array_equal(c, BD.BAND_CENTRES_NM)
    assert view.bands("uniform") is None
    mixed, c2 = view.mix_bands({"glare": 2.0})
    np.testing.assert_allclose(mixed, 2.0 * bands["glare"], rtol=1e-6)
    assert view.mix_bands({"glare": 1.0, "uniform": 1.0}) is None


def test_expose_cli_uses_the_bands_layer_when_present(tmp_path, capsys):
    """``simgen expose`` of a spectral group file (R, G, B + bands): the ideal capture is the
    camera's curves over the bands (``radiance_input: camera``): here a sodium-like line whose
    RGB layer is deliberately a neutral grey, so the two paths differ."""
    import json

    from simgen import cli
    from simgen.io.exr import read_exr, write_exr

    wl = np.arange(380.0, 780.01, 0.5)
    spd = 30.0 * np.clip(1.0 - np.abs(wl - LPS_NM) / LPS_HALF_NM, 0.0, None)
    b = BD.bands_of_spectrum(wl, spd)
    img = np.concatenate([np.full((6, 8, 3), 1.0, np.float32),
                          np.broadcast_to(b, (6, 8, b.size)).astype(np.float32)], axis=2)
    src = tmp_path / "glare.exr"
    write_exr(src, img, channels=["R", "G", "B", *BD.band_names()])
    out = tmp_path / "cap.exr"
    argv = ["expose", src, "--camera", PROFILE, "--exposure-ms", 5, "--ideal", "--tf",
            "linear", "--out", out]
    assert cli.main([str(a) for a in argv]) == 0
    meta = json.loads((tmp_path / "cap.exr.json").read_text())
    assert meta["radiance_input"] == "camera"
    prof = load_profile(PROFILE)
    got = read_exr(out)[3, 4].astype(np.float64)
    truth = _direct_electrons(prof, wl, spd, 5e-3) * prof.sensor.conversion_gain_dn_per_e
    ratio = got / truth
    # every channel scaled alike by the GSF's share reaching the centre pixel: the colour
    # is the line's (R/G within 3 %), not the RGB layer's grey
    assert abs(ratio[0] / ratio[1] - 1) < 0.03, ratio
    # the plain RGB file goes the Rec.709 way
    write_exr(tmp_path / "rgb.exr", img[:, :, :3])
    assert cli.main([str(a) for a in ["expose", tmp_path / "rgb.exr", "--camera", PROFILE,
                                       "--exposure-ms", 5, "--ideal", "--tf", "linear",
                                       "--out", tmp_path / "rgb_cap.exr"]]) == 0
    assert json.loads((tmp_path / "rgb_cap.exr.json").read_text())["radiance_input"] == "rec709"
    capsys.readouterr()


def test_guided_bands_keep_each_cells_sums_and_take_the_guides_detail():
    """Independent data (no renderer): two parts with different spectra (a sodium-like peak and
    a flat one), a smooth luminance field with a light-pool step as the guide (the denoised
    RGB's luminance, 1 % noise), the bands = the true spectrum x the luminance with 30 %
    per-pixel noise (the band film's). Guided (rule of ``guide_bands``): every cell's (part x
    16 px tile) band sums are the noisy input's to 1e-5; the per-pixel error against the truth
    falls at least 5x; the spectral shape of each part stays its own (each band within 5 %);
    unlabelled pixels keep their bands."""
    from simgen.render import denoise as DN

    rng = np.random.default_rng(5)
    H, W, N = 48, 64, 41
    yy, xx = np.mgrid[0:H, 0:W]
    part = np.where(xx < 30, 0, 1).astype(np.int32)
    part[:3, :] = -1
    c = BD.BAND_CENTRES_NM
    spec = np.stack([np.exp(-0.5 * ((c - 589.0) / 15.0) ** 2) + 0.02, np.ones(N)], 0)
    spec /= spec.sum(1, keepdims=True)
    lum = (5.0 + 0.05 * xx + 0.03 * yy) * np.where((xx > 40) & (yy > 20), 3.0, 1.0)
    truth = lum[..., None] * spec[np.clip(part, 0, 1)]
    noisy = (truth * (1 + 0.3 * rng.standard_normal((H, W, N)))).astype(np.float32)
    guide = lum * (1 + 0.01 * rng.standard_normal((H, W)))
    out = DN.guide_bands(noisy, guide, part)
    lab = part >= 0
    for p in (0, 1):
        for ty in range(0, H, 16):
            for tx in range(0, W, 16):
                m = (part == p) & (yy // 16 == ty // 16) & (xx // 16 == tx // 16)
                if m.any():
                    np.testing.assert_allclose(out[m].sum(0), noisy[m].sum(0), rtol=1e-5)
    err_in = np.sqrt(np.mean((noisy[lab] / truth[lab] - 1) ** 2))
    err_out = np.sqrt(np.mean((out[lab] / truth[lab] - 1) ** 2))
    assert err_out < err_in / 5, (err_in, err_out)
    for p in (0, 1):
        got = out[part == p].sum(0)
        np.testing.assert_allclose(got / got.sum(), spec[p], rtol=0.05)  # noise ~0.8 % a band
    np.testing.assert_array_equal(out[~lab], noisy[~lab])


def test_camera_views_take_the_bands_when_the_frame_and_the_profile_have_them():
    """The one chooser of a frame's camera inputs (captures and glare-energy targets): with
    bands and spectral curves, camera-native radiance (the scene from its bands, the uniform
    truth through the upsampling); without bands, or with a view's bands missing, the Rec.709
    views as they are and the Rec.709 camera."""
    from simgen.dataset.frames import camera_views

    rng = np.random.default_rng(2)
    scene = rng.uniform(0.1, 2.0, (4, 5, 3)).astype(np.float32)
    uni = rng.uniform(0.1, 2.0, (4, 5, 3)).astype(np.float32)
    b = rng.uniform(0.0, 0.1, (4, 5, len(BD.BAND_CENTRES_NM))).astype(np.float32)
    views = {"": (scene, uni)}
    cam, v = camera_views(PROFILE, None, views, {"": b}, BD.BAND_CENTRES_NM)
    assert cam.radiance_input == "camera"
    np.testing.assert_array_equal(v[""][0], cam.native_from_bands(b, BD.BAND_CENTRES_NM))
    np.testing.assert_array_equal(v[""][1], cam.native_from_rgb(uni))
    for band_views in ({}, {"": None}):
        cam, v = camera_views(PROFILE, None, views, band_views, BD.BAND_CENTRES_NM)
        assert cam.radiance_input == "rec709" and v is views
