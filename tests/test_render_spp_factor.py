"""A light group's own sample budget (``group_spp_factor``: its spp as a multiple of ``spp``):
validation, the recipe key, and that the group really gets the samples (its Monte Carlo noise
falls as 1 / sqrt(spp) with the independent sampler, the other group is untouched)."""

import json

import numpy as np
import pytest

from simgen.dataset.frames import frame_tasks
from simgen.dataset.recipe import parse_recipe
from simgen.errors import InputError, ProfileError
from simgen.render.regions import interior
from simgen.render.renderer import (
    check_spp_factor,
    group_spp,
    render_description,
    render_frame,
    select_variant,
)
from simgen.render.scenes import build_scene

YW = np.array([0.2126, 0.7152, 0.0722])
RECIPE = """
seed = 1
width = 32
height = 18
spp = 1
{extra}
cameras = ["ids_ui3860cp"]
[[scenes]]
name = "tunnel"
frames = 1
"""


def test_group_spp_rounds_and_defaults():
    assert group_spp(8) == {"glare": 8, "ambient": 8, "all": 8}
    assert group_spp(8, {"glare": 3}) == {"glare": 24, "ambient": 8, "all": 24}
    assert group_spp(8, {"glare": 1.5, "ambient": 0.5}) == {"glare": 12, "ambient": 4,
                                                             "all": 12}
    assert group_spp(1, {"ambient": 0.1})["ambient"] == 1   # never fewer than one sample
    assert check_spp_factor(None) == {} and check_spp_factor({}) == {}


def test_sample_count_is_mitsubas_multijitter_rounding():
    """lights.sample_count against Mitsuba's own multi-jittered sampler (independent code: its
    sample_count() after construction) for every count up to 300; other samplers take n."""
    import mitsuba as mi

    from simgen.render import lights as LS

    mi.set_variant(select_variant())
    level = mi.log_level()
    mi.set_log_level(mi.LogLevel.Error)   # it warns about each rounding
    try:
        for n in range(1, 301):
            s = mi.load_dict({"type": "multijitter", "sample_count": n})
            assert LS.sample_count(n) == s.sample_count(), n
    finally:
        mi.set_log_level(level)
    assert LS.sample_count(32) == 35 and LS.sample_count(32, "independent") == 32


@pytest.mark.parametrize(("value", "name"), [
    ({"uniform": 2}, "group_spp_factor.uniform"), ({"sky": 2}, "group_spp_factor.sky"),
    ({"glare": 0}, "group_spp_factor.glare"), ({"glare": -1.0}, "group_spp_factor.glare"),
    ({"glare": 65}, "group_spp_factor.glare"), ({"glare": True}, "group_spp_factor.glare"),
    ({"glare": "3"}, "group_spp_factor.glare"), ({"glare": float("nan")}, "group_spp_factor"),
    (3, "group_spp_factor"), ([3], "group_spp_factor")])
def test_bad_factor_names_the_key(value, name):
    with pytest.raises(InputError, match=name.replace(".", r"\.")):
        check_spp_factor(value)


def test_recipe_key_reaches_the_task_only_when_given():
    """The recipe's ``group_spp_factor`` goes into every frame task (and so into the task key
    and, through ``render_frame``, into frame.json's ``render_meta``); a recipe without it keeps
    the tasks (and their keys: ``--resume``) it had."""
    r = parse_recipe(RECIPE.format(extra="group_spp_factor = { glare = 3 }").encode(), "r",
                     check_scenes=False)
    assert r.group_spp_factor == {"glare": 3.0}
    assert all(t["group_spp_factor"] == {"glare": 3.0} for t in frame_tasks(r))
    plain = parse_recipe(RECIPE.format(extra="").encode(), "r", check_scenes=False)
    assert plain.group_spp_factor == {}
    assert all("group_spp_factor" not in t for t in frame_tasks(plain))
    with pytest.raises(ProfileError, match="field 'group_spp_factor.ambient'"):
        parse_recipe(RECIPE.format(extra="group_spp_factor = { ambient = 100 }").encode(), "r",
                     check_scenes=False)


@pytest.mark.slow
def test_render_frame_records_the_group_spp_for_both_views():
    """``render_frame`` passes the factor to both stereo views, and ``meta`` records the
    factor and the count each group's sampler took: the multi-jittered sampler rounds 8 x 4 =
    32 up to 35 (5 x 7)."""
    fr = render_frame("tunnel", 0, 0, 32, 18, 8, variant=select_variant(),
                      stereo_baseline_m=0.3, group_spp_factor={"glare": 4})
    for m in (fr.meta, fr.stereo.meta):
        assert m["spp"] == 8 and m["group_spp_factor"] == {"glare": 4.0}
        assert m["group_spp"] == {"glare": 35, "ambient": 8}


@pytest.mark.slow
def test_glare_factor_gives_the_glare_group_its_samples():
    """Independent of the renderer's bookkeeping: Mitsuba's path integrator with the
    independent sampler (``light_sampling="global"``), no denoiser, tunnel at 96x54, 4 spp,
    glare factor 1 against 4. Plain Monte Carlo noise falls as 1 / sqrt(spp), so the glare
    group's relative noise between two seeds on the road, the right lower wall and the right
    walkway falls to 0.5 of itself (within 0.40-0.62: measured 0.49 / 0.52 / 0.49); its mean
    stays within 3 combined standard errors; the ambient group is bit-identical."""
    v = select_variant()
    desc = build_scene("tunnel", 0, 0)
    kw = dict(denoiser="none", groups_to_render=("glare", "ambient"), light_sampling="global")
    runs = {f: [render_description(desc, 96, 54, 4, s, 0, v, group_spp_factor={"glare": f},
                                   **kw) for s in (1, 2)] for f in (1, 4)}
    assert runs[4][0].meta["group_spp"] == {"glare": 16, "ambient": 4}
    for a, b in zip(runs[1], runs[4]):
        np.testing.assert_array_equal(a.groups["ambient"], b.groups["ambient"])
    names = np.array(runs[1][0].part_names + ["<none>"])[runs[1][0].part_index]
    for part in ("road", "wall_r_lower", "walkway_r"):
        m = interior(names == part)
        assert m.sum() >= 150, part
        g = {f: [r.groups["glare"][m] @ YW for r in runs[f]] for f in runs}
        noise = {f: np.sqrt(np.mean((ga - gb) ** 2) / 2) / np.mean((ga + gb) / 2)
                 for f, (ga, gb) in g.items()}
        assert 0.40 <= noise[4] / noise[1] <= 0.62, (part, noise)
        se = {f: np.std(ga - gb) / np.sqrt(2) / np.sqrt(2 * m.sum()) for f, (ga, gb) in g.items()}
        mean = {f: np.mean(ga + gb) / 2 for f, (ga, gb) in g.items()}
        assert abs(mean[4] - mean[1]) <= 3 * np.hypot(se[1], se[4]), (part, mean, se)


@pytest.mark.slow
def test_generated_frame_json_records_the_group_spp(tmp_path):
    """End to end: ``simgen generate`` of a one-frame recipe with ``group_spp_factor`` writes
    the factor and the samples each group took into frame.json's ``render_meta``, and the
    manifest's recipe keeps the key."""
    from simgen.cli import main

    recipe = tmp_path / "r.toml"
    recipe.write_text(RECIPE.format(extra="group_spp_factor = { glare = 3 }")
                      + "[exposure]\nmode = \"relative\"\nvalues = [1.0]\n")
    out = tmp_path / "ds"
    assert main(["generate", str(recipe), "--out", str(out), "--no-progress"]) == 0
    frames = list(out.glob("*/frames/*/frame.json"))
    assert len(frames) == 1
    meta = json.loads(frames[0].read_text())["render_meta"]
    assert meta["spp"] == 1 and meta["group_spp_factor"] == {"glare": 3.0}
    assert meta["group_spp"] == {"glare": 3, "ambient": 1}
    assert json.loads((out / "manifest.json").read_text())["recipe"]["group_spp_factor"] == {
        "glare": 3}
