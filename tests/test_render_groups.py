"""Light groups: linearity, photometric scale, uniform ground truth, determinism, stereo,
variant selection and the spectral mode."""

import numpy as np
import pytest

from simgen.errors import InputError
from simgen.render.regions import interior
from simgen.render.renderer import render_description, render_frame, select_variant
from simgen.render.scenes import build_scene, load_scene_recipe
from simgen.render.scenes.spectra import emitter_rgb

YW = np.array([0.2126, 0.7152, 0.0722])
EMPTY = {"traffic": {"cars": 0, "buses": 0, "trucks": 0, "pedestrians": 0, "signs": 0,
                     "traffic_lights": 0},
         "colour_checker": {"enabled": False}, "camera": {"headlamps": False}}


@pytest.fixture(scope="module")
def variant():
    return select_variant()


def _lamps(names):
    """Pixels of tunnel luminaire lenses (parts tunnel_lamp_<row>_<k>, not the housings)."""
    n = names.astype(str)
    return np.char.startswith(n, "tunnel_lamp_") & ~np.char.startswith(n, "tunnel_lamp_housing")


@pytest.mark.slow
def test_groups_sum_to_the_fully_lit_scene(variant):
    """glare + ambient (each rendered with the other group's emitters off) against one render
    with every emitter on. Tolerance: the median absolute difference of 4x4-block mean
    luminances must be within 1.6x the median difference between two independent full renders
    (seeds 0 and 1), i.e. the discrepancy is Monte Carlo noise; doubling the glare group (a
    negative control) must exceed that by far."""
    desc = build_scene("tunnel", 0, 0)
    fr = render_description(desc, 64, 36, 64, 0, 0, variant,
                            groups_to_render=("glare", "ambient", "all"))
    fr2 = render_description(desc, 64, 36, 64, 1, 0, variant, groups_to_render=("all",))

    def blocks(img):
        return (img @ YW).reshape(9, 4, 16, 4).mean((1, 3)).ravel()

    s = blocks(fr.groups["glare"] + fr.groups["ambient"])
    a1, a2 = blocks(fr.groups["all"]), blocks(fr2.groups["all"])
    noise = np.median(np.abs(a1 - a2))
    assert noise > 0
    assert np.median(np.abs(s - a1)) < 1.6 * noise
    wrong = blocks(2 * fr.groups["glare"] + fr.groups["ambient"])
    assert np.median(np.abs(wrong - a1)) > 3 * noise
    np.testing.assert_allclose(fr.mix({"glare": 1.0, "ambient": 1.0}), fr.glare_scene())


def test_luminance_scale_of_direct_emitters_and_uniform_truth(variant):
    """Directly seen emitters render at their luminance (Y in cd/m^2): the exit portal sky at
    tunnel.exit_luminance_cd_m2 and a luminaire at lamp_luminance_cd_m2 (within 1 %: the
    small diffuse reflection of the emitter surfaces adds < 0.5 %); the uniform ground truth on
    the road is albedo * fill exactly."""
    r = load_scene_recipe({"scene": "tunnel", **EMPTY, "tunnel": {"exit_distance_m": 60.0}})
    desc = build_scene(r, 0, 0)
    W, H = 256, 144
    fr = render_description(desc, W, H, 8, 0, 0, variant)
    names = np.array(fr.part_names + ["<none>"])[fr.part_index]
    Yg = fr.groups["glare"] @ YW
    sky = interior(names == "exit_portal_sky")
    assert sky.sum() >= 4
    np.testing.assert_allclose(Yg[sky], r["tunnel"]["exit_luminance_cd_m2"], rtol=0.01)
    lamp_px = interior(_lamps(names))
    assert lamp_px.sum() >= 2
    L = r["tunnel"]["lamp_luminance_cd_m2"]
    np.testing.assert_allclose(Yg[lamp_px], L, rtol=0.01)
    np.testing.assert_allclose(fr.groups["glare"][lamp_px].mean(0), emitter_rgb("HPS", L),
                               rtol=0.01)
    # ambient has no emitter here except none: the ego headlamps are off, no traffic
    assert np.all(fr.groups["ambient"] == 0)
    road = interior(names == "road")
    fill = r["render"]["uniform_fill_cd_m2"]
    # (a few road pixels far away also hold sub-pixel slivers of lane marking)
    u = fr.groups["uniform"][road]
    assert np.mean(np.abs(u - r["road"]["albedo"] * fill) < 1e-4 * fill) > 0.99
    assert fr.groups["uniform"].max() <= fill * 1.0001  # albedo <= 1: never above the fill
    lum = fr.meta["luminance_cd_m2"]
    assert lum["glare"]["max"] == pytest.approx(Yg.max())
    assert 5e3 <= lum["glare"]["max"] <= 1e5


def test_same_seed_same_arrays_and_different_seed_differs(variant):
    a = render_frame("night_road", 2, 5, 48, 32, 2, variant=variant)
    b = render_frame("night_road", 2, 5, 48, 32, 2, variant=variant)
    for g in ("glare", "ambient", "uniform"):
        assert a.groups[g].dtype == np.float32 and a.groups[g].shape == (32, 48, 3)
        np.testing.assert_array_equal(a.groups[g], b.groups[g])
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.instance, b.instance)
    assert a.objects == b.objects and a.lanes == b.lanes
    c = render_frame("night_road", 2, 6, 48, 32, 2, variant=variant)
    assert not np.array_equal(a.groups["glare"], c.groups["glare"])
    assert a.meta["time_s"] == pytest.approx(2 / a.meta["fps"])


def test_stereo_pair_disparity_matches_baseline(variant):
    r = load_scene_recipe({"scene": "tunnel", "traffic": {"cars": 1, "buses": 0, "trucks": 0,
                                                          "oncoming_fraction": 0.0,
                                                          "pedestrians": 0, "signs": 0,
                                                          "traffic_lights": 0,
                                                          "min_distance_m": 12.0,
                                                          "max_distance_m": 13.0},
                           "colour_checker": {"enabled": False}})
    b = 0.5
    fr = render_frame(r, 0, 0, 160, 90, 1, variant=variant, stereo_baseline_m=b)
    st = fr.stereo
    assert st is not None and st.meta["stereo_baseline_m"] == b
    # right camera centre = left centre + b along the camera x axis
    cl = -fr.extrinsics[:3, :3].T @ fr.extrinsics[:3, 3]
    cr = -st.extrinsics[:3, :3].T @ st.extrinsics[:3, 3]
    np.testing.assert_allclose(cr - cl, b * fr.extrinsics[0, :3], atol=1e-9)
    car = next(o for o in fr.objects if o["class"] == "car")
    car_r = next(o for o in st.objects if o["id"] == car["id"])
    # the rear face of the car is a fronto-parallel plane at depth z: disparity f b / z
    z = np.median(fr.depth[fr.instance == car["id"]])
    disp = car["bbox"][0] - car_r["bbox"][0] + (car["bbox"][2] - car_r["bbox"][2]) / 2
    assert disp == pytest.approx(fr.intrinsics[0, 0] * b / z, abs=1.5)


def test_variant_selection(variant):
    assert variant in ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")
    assert select_variant(spectral=True).endswith("_spectral")
    assert select_variant("scalar_rgb") == "scalar_rgb"
    with pytest.raises(InputError, match="variant"):
        select_variant("warp_drive_rgb")
    if variant != "cuda_ad_rgb":  # no usable GPU here: asking for one is an input error
        with pytest.raises(InputError, match="cuda_ad_rgb"):
            select_variant("cuda_ad_rgb")
    with pytest.raises(InputError, match="spp"):
        render_frame("tunnel", 0, 0, 32, 32, 0, variant=variant)
    with pytest.raises(InputError, match="mix"):
        render_frame("tunnel", 0, 0, 16, 16, 1, variant=variant).mix({"sun": 1.0})


@pytest.mark.slow
def test_spectral_mode_keeps_the_cd_m2_scale():
    """In llvm_ad_spectral the emitters use colour-science SPDs (HPS luminaires, D65 exit)
    scaled to the same luminance: directly seen emitters keep their cd/m^2: the D65 exit within
    3 %, the HPS luminaires within 10 % (Mitsuba samples wavelengths from the CIE response, so
    the spiky sodium spectrum has a per-pixel standard deviation of ~8 % at 64 spp; measured)."""
    v = select_variant(spectral=True)
    r = load_scene_recipe({"scene": "tunnel", **EMPTY, "tunnel": {"exit_distance_m": 60.0},
                           "render": {"spectral": True}})
    fr = render_frame(r, 0, 0, 256, 144, 32, variant=v)
    assert fr.meta["variant"] == v
    names = np.array(fr.part_names + ["<none>"])[fr.part_index]
    Yg = fr.groups["glare"] @ YW
    sky = interior(names == "exit_portal_sky")
    assert np.mean(Yg[sky]) == pytest.approx(r["tunnel"]["exit_luminance_cd_m2"], rel=0.03)
    lamp_px = interior(_lamps(names))
    assert np.mean(Yg[lamp_px]) == pytest.approx(r["tunnel"]["lamp_luminance_cd_m2"], rel=0.10)
    rgb = fr.groups["glare"][lamp_px].mean(0)
    assert rgb[0] > rgb[1] > rgb[2]  # sodium orange
    # the multispectral bands of each group: a camera's channels from them match those of the
    # true SPDs at the stated luminance, within 2 % + 4 standard errors of the pixel mean (the
    # emitters' bands are their own emission pass: ~8-20 % per-pixel noise per channel on the
    # 6 interior lamp pixels, measured), while the Rec.709 film through the upsampling puts
    # ~50 % too much blue into the sodium lamps (measured 1.10 / 1.12 / 1.53 x)
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile
    from simgen.render import bands as BD
    from simgen.render.scenes import spectra as SP

    assert sorted(fr.bands) == ["ambient", "glare"] and fr.meta["bands"]["groups"] == ["ambient",
                                                                                      "glare"]
    assert fr.bands["glare"].shape == (144, 256, 41)
    cb = Camera(load_profile("ids_ui3860cp"), effects=[]).for_bands()
    nat = cb.native_from_bands(fr.mix_bands({"glare": 1.0}), fr.band_centres_nm)
    for mask, spd, lum in ((sky, "D65", r["tunnel"]["exit_luminance_cd_m2"]),
                           (lamp_px, "HPS", r["tunnel"]["lamp_luminance_cd_m2"])):
        true_b = BD.bands_of_spectrum(SP.wavelengths_nm(), SP.spd_luminance_scaled(spd, lum))
        want = cb.native_from_bands(true_b[None, None, :], BD.BAND_CENTRES_NM)[0, 0]
        px = nat[mask].astype(np.float64)
        se = px.std(0, ddof=1) / np.sqrt(len(px))
        assert len(px) >= 4 and np.all(np.abs(px.mean(0) - want) <= 0.02 * want + 4 * se)
    up = cb.native_from_rgb(fr.groups["glare"])[lamp_px].mean(0)
    assert up[2] / want[2] > 1.3  # the upsampling's blue in a sodium lamp
    assert fr.mix_bands({"uniform": 1.0}) is None  # the uniform truth has no bands
