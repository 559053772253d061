"""Bring-your-own scene (scenes/byo_street.toml + scenes/assets/byo_street.glb): light groups
by the mesh-name rule, labels from the mesh names."""

import numpy as np
import pytest

from simgen.errors import ProfileError
from simgen.render.regions import interior
from simgen.render.renderer import render_frame, select_variant
from simgen.render.scenes import build_scene, load_scene_recipe

YW = np.array([0.2126, 0.7152, 0.0722])


def test_byo_scene_renders_with_light_groups_and_labels(repo_root):
    fr = render_frame(repo_root / "scenes" / "byo_street.toml", 0, 0, 160, 90, 4,
                      variant=select_variant())
    assert "glare_lamp_01" in fr.part_names and "wall_left" in fr.part_names
    em = {e["mesh"]: e["group"] for e in fr.meta["scene_meta"]["emitters"]}
    assert em == {"glare_lamp_01": "glare", "glare_lamp_02": "glare",
                  "ambient_window_01": "ambient"}
    names = np.array(fr.part_names + ["<none>"])[fr.part_index]
    lamp = names == "glare_lamp_01"
    assert lamp.sum() >= 2
    # directly seen luminaire at its luminance, in the glare group only
    assert np.max((fr.groups["glare"] @ YW)[lamp]) == pytest.approx(3.0e4, rel=0.02)
    win = names == "ambient_window_01"
    assert win.sum() >= 4
    assert np.max((fr.groups["ambient"] @ YW)[win]) == pytest.approx(200.0, rel=0.05)
    assert np.all((fr.groups["ambient"] @ YW)[lamp] < 1e3)
    objs = {o["name"]: o for o in fr.objects}
    assert {o: objs[o]["class"] for o in objs} == {"car_01": "car", "person_01": "person",
                                                   "sign_01": "traffic sign"}
    car = objs["car_01"]["id"]
    assert set(names[fr.instance == car]) <= {"car_01_body", "car_01_roof"}


def test_byo_recipe_errors(tmp_path):
    with pytest.raises(ProfileError, match="file"):
        load_scene_recipe({"scene": "file"})
    with pytest.raises(ProfileError, match="not found"):
        load_scene_recipe({"scene": "file", "file": str(tmp_path / "x.glb")})


def test_byo_mitsuba_xml_scene_renders_with_light_groups_and_labels(repo_root):
    """scenes/byo_xml.toml + scenes/assets/byo_xml.xml: the XML's emitters go to light groups
    by their ids (a rule's luminance replaces the XML's), labels come from the shape ids, and
    the XML's reflectances reach the uniform-light truth (values typed from the XML here)."""
    fr = render_frame(repo_root / "scenes" / "byo_xml.toml", 0, 0, 200, 112, 4,
                      variant=select_variant())
    assert set(fr.part_names) == {"road", "wall_left", "wall_right", "car_01_body",
                                  "car_01_roof", "car_02_body", "person_01_body",
                                  "person_01_head", "sign_01", "glare_lamp_01", "glare_lamp_02"}
    em = {e["mesh"]: e["group"] for e in fr.meta["scene_meta"]["emitters"]}
    assert em == {"glare_lamp_01": "glare", "glare_lamp_02": "glare", "glare_beam_02": "glare",
                  "ambient_shop_light_up": "ambient", "ambient_shop_light_down": "ambient",
                  "ambient_sky": "ambient"}
    names = np.array(fr.part_names + ["<none>"])[fr.part_index]
    Yg, Ya, Yu = (fr.groups[g] @ YW for g in ("glare", "ambient", "uniform"))
    lamp1, lamp2 = names == "glare_lamp_01", names == "glare_lamp_02"
    assert lamp1.sum() >= 4 and lamp2.sum() >= 4
    # a fully covered pixel: exactly the luminance (the emission pass is never filtered)
    assert Yg[lamp1].max() == pytest.approx(2.0e4, rel=0.01)   # the XML's $lamp
    assert Yg[lamp2].max() == pytest.approx(5.0e4, rel=0.01)   # the rule's value
    assert np.all(Ya[lamp1 | lamp2] < 1.0)                           # not in the ambient group
    sky = interior(names == "<none>")
    assert np.median(Ya[sky]) == pytest.approx(0.02, rel=0.01) and np.median(Yg[sky]) < 1e-6
    # the oncoming car's low beam (glare) lights the road ahead of it; the shop light (ambient,
    # a point source at 300 cd, 3 m up) lights the left wall near it
    road = interior(names == "road")
    assert Yg[road].max() > 10 * np.median(Ya[road])
    # uniform truth = albedo * fill (10 cd/m^2): asphalt 0.12, plaster (0.6, 0.55, 0.5)
    # (Rec.709 Y of the XML's values)
    assert np.median(Yu[road]) == pytest.approx(1.2, rel=0.01)
    plaster = 0.2126 * 0.6 + 0.7152 * 0.55 + 0.0722 * 0.5
    assert np.median(Yu[interior(names == "wall_left")]) == pytest.approx(10 * plaster, rel=0.01)
    objs = {o["name"]: o for o in fr.objects}
    assert {o: objs[o]["class"] for o in objs} == {"car_01": "car", "car_02": "car",
                                                   "person_01": "person",
                                                   "sign_01": "traffic sign"}
    assert set(names[fr.instance == objs["car_01"]["id"]]) <= {"car_01_body", "car_01_roof"}
    assert set(names[fr.instance == objs["person_01"]["id"]]) == {"person_01_body",
                                                                  "person_01_head"}


def test_byo_mitsuba_xml_errors(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text('<scene version="3.0.0"><shape type="sphere" id="s"/>'
                   '<emitter type="directional" id="sun_dir"><vector name="direction" '
                   'x="0" y="0" z="-1"/></emitter></scene>')
    fr_recipe = {"scene": "file", "file": str(bad)}
    with pytest.raises(ProfileError, match="sun_dir.*Directional"):
        build_scene(fr_recipe)
    broken = tmp_path / "broken.xml"
    broken.write_text('<scene version="3.0.0"><shape type="nonsense" id="x"/></scene>')
    with pytest.raises(ProfileError, match="broken.xml"):
        build_scene({"scene": "file", "file": str(broken)})
