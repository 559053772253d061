"""Scene recipes, spectra, beam pattern and the label rasteriser (no rendering)."""

from pathlib import Path

import colour
import numpy as np
import pytest

from simgen.errors import ProfileError
from simgen.render.scenes import SCENES, build_scene, load_scene_recipe, validate_scene_recipe
from simgen.render.scenes import labels as LB
from simgen.render.scenes import spectra as SP
from simgen.render.scenes.objects import low_beam_pattern

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["tunnel", "night_road"])
def test_repository_recipes_load(name):
    r = load_scene_recipe(ROOT / "scenes" / f"{name}.toml")
    assert r["scene"] == name and name in SCENES
    assert load_scene_recipe(name)["road"] == r["road"]


@pytest.mark.parametrize(
    "data, field",
    [
        ({"scene": "tunnel", "traffic": {"cars": -1}}, "traffic.cars"),
        ({"scene": "tunnel", "traffic": {"cars": 1.5}}, "traffic.cars"),
        ({"scene": "tunnel", "traffic": {"kars": 1}}, "traffic.kars"),
        ({"scene": "tunnel", "tunnel": {"lamp_spd": "XENON"}}, "tunnel.lamp_spd"),
        ({"scene": "tunnel", "road": {"wet": "yes"}}, "road.wet"),
        ({"scene": "tunnel", "camera": {"lane": 5}}, "camera.lane"),
        ({"scene": "tunnel", "night_road": {"lamp_height_m": 8.0}}, "night_road"),
        ({"scene": "desert"}, "scene"),
        ({}, "scene"),
        ({"scene": "night_road", "lights": {"headlamp_luminance_cd_m2": 0.0}},
         "lights.headlamp_luminance_cd_m2"),
    ],
)
def test_bad_recipe_fields_name_the_field(data, field):
    with pytest.raises(ProfileError) as exc:
        validate_scene_recipe(data, "r.toml")
    msg = str(exc.value)
    assert msg.startswith("r.toml: ") and field in msg and "\n" not in msg


def test_malformed_toml_and_missing_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("scene = \"tunnel\"\n[traffic\ncars = 2\n")
    with pytest.raises(ProfileError, match="bad.toml: malformed TOML"):
        load_scene_recipe(p)
    with pytest.raises(ProfileError, match="not found"):
        load_scene_recipe(tmp_path / "nope.toml")


def test_emitter_rgb_has_the_requested_luminance_and_colour():
    for name in SP.SPD_NAMES:
        rgb = np.array(SP.emitter_rgb(name, 1234.0))
        assert rgb.min() >= 0.0
        assert float(rgb @ [0.2126, 0.7152, 0.0722]) == pytest.approx(1234.0, rel=1e-9)
    r, g, b = SP.spd_rgb("HPS")  # sodium: orange
    assert r > g > b
    r, g, b = SP.spd_rgb("D65")  # the Rec.709 white point
    assert r == pytest.approx(1.0, abs=0.01) and b == pytest.approx(1.0, abs=0.01)
    r, g, b = SP.spd_rgb("A")  # 2856 K: reddish
    assert r > g > b


def test_spectral_scaling_matches_cie_luminance():
    # independent reference: colour-science's photometric integral of the scaled SPD
    wl = SP.wavelengths_nm()
    s = SP.spd_luminance_scaled("HPS", 5000.0)
    sd = colour.SpectralDistribution(dict(zip(wl, s)))
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(
        colour.SpectralShape(360, 830, 5))
    ybar = cmfs.values[:, 1]
    y = np.trapezoid(sd.values * ybar, wl) / np.trapezoid(ybar, wl)
    assert y == pytest.approx(5000.0, rel=5e-3)


@pytest.mark.filterwarnings("ignore::colour.utilities.ColourRuntimeWarning")
def test_checker_rgb_matches_colour_science_conversion():
    cc = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    d65 = colour.SDS_ILLUMINANTS["D65"]
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    ours = SP.checker_rgb()
    for i in (0, 6, 13, SP.CHECKER_WHITE_INDEX, 21):
        xyz = colour.sd_to_XYZ(cc[SP.CHECKER_NAMES[i]], cmfs, d65) / 100.0
        ref = colour.XYZ_to_RGB(xyz, "sRGB", apply_cctf_encoding=False)
        np.testing.assert_allclose(ours[i], np.clip(ref, 0, 1), atol=0.01)
    # white 9.5 reflects ~90 %, black 2 ~3 %
    assert 0.8 < ours[SP.CHECKER_WHITE_INDEX].mean() < 0.95
    assert ours[23].mean() < 0.05


def test_low_beam_pattern_has_a_cutoff():
    n, cut = 192, 35.0
    pat = low_beam_pattern(n, cut)
    t = np.tan(np.radians(cut))

    def at(left_deg, up_deg):
        col = int((np.tan(np.radians(left_deg)) / t + 1) / 2 * n)
        row = int((np.tan(np.radians(up_deg)) / t + 1) / 2 * n)
        return pat[row, col]

    assert pat.max() == pytest.approx(1.0)
    assert at(-2.0, -1.5) > 0.8  # hot spot towards the kerb (right), below the horizon
    assert at(3.4, 0.6) < 0.04  # B50L-like point above the cut-off, oncoming side
    assert at(-8.0, 0.5) > 5 * at(8.0, 0.5)  # 15 deg elbow raises the kerb side
    assert pat[0, 0] == 0.0 and pat[-1, -1] == 0.0


def test_rasterizer_counts_pixel_centres_of_a_projected_square():
    # fronto-parallel square 2 x 1 m at 10 m: its projection is an axis-aligned rectangle; the
    # pixel centres inside are the integer points of that rectangle (independent count)
    W, H, f = 64, 48, 40.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    x0, x1, y0, y1, z = -1.03, 0.97, -0.61, 0.39, 10.0
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])
    mask = LB.rasterize(v, np.array([[0, 1, 2], [0, 2, 3]]), K, W, H)
    u0, u1 = f * x0 / z + K[0, 2], f * x1 / z + K[0, 2]
    v0, v1 = f * y0 / z + K[1, 2], f * y1 / z + K[1, 2]
    n_cols = np.floor(u1) - np.ceil(u0) + 1
    n_rows = np.floor(v1) - np.ceil(v0) + 1
    assert mask.sum() == n_cols * n_rows
    rows, cols = np.nonzero(mask)
    assert cols.min() == np.ceil(u0) and rows.max() == np.floor(v1)


def test_boxes_from_instances_are_mask_extents():
    inst = np.zeros((20, 30), np.uint16)
    inst[3:7, 5:12] = 4
    inst[10, 29] = 2
    b = LB.boxes_from_instances(inst)
    assert b[4] == ([5, 3, 7, 4], 28)
    assert b[2] == ([29, 10, 1, 1], 1)
    assert set(b) == {2, 4}


def test_builders_are_deterministic_and_move_with_time():
    r = load_scene_recipe("night_road")
    a, b = build_scene(r, 3, 11), build_scene(r, 3, 11)
    assert [p.name for p in a.parts] == [p.name for p in b.parts]
    for pa, pb in zip(a.parts, b.parts):
        np.testing.assert_array_equal(pa.vertices, pb.vertices)
    c = build_scene(r, 4, 11)  # one frame later: same tracks, moved by v / fps
    for iid, inst in a.instances.items():
        assert c.instances[iid].name == inst.name
    car = next(i for i, inst in a.instances.items() if inst.cls == "car")
    body = f"{a.instances[car].name}_body"
    pa = next(p for p in a.parts if p.name == body).vertices.mean(0)
    pc = next(p for p in c.parts if p.name == body).vertices.mean(0)
    vx = a.instances[car].velocity_mps[0]
    assert pc[0] - pa[0] == pytest.approx(vx / r["camera"]["fps"], abs=1e-9)
    assert c.camera.position[0] - a.camera.position[0] == pytest.approx(
        r["camera"]["speed_mps"] / r["camera"]["fps"])


@pytest.mark.filterwarnings("ignore::colour.utilities.ColourRuntimeWarning")
def test_vendored_spectral_tables_match_colour_science():
    from simgen.render.scenes.spectral_tables import TABLES

    fresh = SP.build_tables()
    np.testing.assert_allclose(TABLES["cmfs_xyz"], fresh["cmfs_xyz"], atol=2e-9)
    np.testing.assert_allclose(TABLES["checker"], fresh["checker"], atol=2e-9)
    for k, v in fresh["spds"].items():
        np.testing.assert_allclose(TABLES["spds"][k], v, atol=2e-9, rtol=1e-9)
    assert TABLES["wavelengths_nm"] == list(SP.wavelengths_nm())
