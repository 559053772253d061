"""Bring-your-own scene (scenes/byo_street.toml + scenes/assets/byo_street.glb): light groups
by the mesh-name rule, labels from the mesh names."""

import numpy as np
import pytest

from simgen.errors import ProfileError
from simgen.render.renderer import render_frame, select_variant
from simgen.render.scenes import load_scene_recipe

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
