"""Scenes that show the hazard: glare-energy targets (simgen.render.targets) at the recommended
exposure, for the demo's night-road frames through the demo's cameras; the staged hazard and
the low sun are in view."""

import numpy as np
import pytest

from simgen.photometry import luminance
from simgen.render.renderer import render_frame, select_variant
from simgen.render.targets import GLARE_TARGETS, recommended_glare


@pytest.mark.slow
def test_demo_night_road_reaches_high_by_glare_energy_per_camera(repo_root):
    from simgen.dataset.frames import frame_tasks, render_task
    from simgen.dataset.recipe import load_recipe

    rec = load_recipe(repo_root / "datasets" / "demo.toml")
    tasks = [t for t in frame_tasks(rec) if t["scene"] == "night_road"]
    assert tasks
    best, staged = {}, 0
    for task in tasks:
        # the glare energy is set by the sources, not by MC noise: 4 spp in every group
        task = dict({k: v for k, v in task.items() if k != "group_spp_factor"}, spp=4)
        fr = render_task(task)
        vis = {o["name"]: o["visibility"] for o in fr.objects}
        # the staged hazard (oncoming car with a sign beside its headlamps) is in full view in
        # some frames; later frames of a sequence drive past it
        staged += vis.get("hazard_car", 0.0) > 0.95 and vis.get("hazard_sign", 0.0) > 0.3
        for cam in task["cameras"]:
            e = recommended_glare(fr, cam, task["exposure"], task["mix"])["glare_energy"]
            best[cam] = max(best.get(cam, 0.0), e)
    target = GLARE_TARGETS["night_road"]["min_glare_energy"]
    assert staged >= 1
    assert all(e >= target for e in best.values()), best


def test_low_sun_disk_is_seen_at_its_luminance(repo_root):
    fr = render_frame(repo_root / "scenes" / "tunnel_exit.toml", 0, 7, 480, 270, 1,
                      variant=select_variant())
    names = np.array(fr.part_names + ["<none>"])[fr.part_index]
    sun = names == "sun"
    assert sun.sum() >= 2
    Y = luminance(fr.groups["glare"])
    assert Y[sun].max() == pytest.approx(2.0e8, rel=0.02)
    assert any(s["source"] == "sun" and s["group"] == "glare" for s in fr.meta["sources"])


@pytest.mark.slow
def test_tunnel_recommended_exposure_meters_the_lit_scene(repo_root):
    """The recommended exposure (simgen.dataset.plan, 'Exposures') clips the sources, not the
    lamp-lit walls: at most 2 % of the pixels saturate (the uniform-fill rule alone clipped
    ~77 %), the uniform truth does not saturate, and the tunnel meets its glare target."""
    from simgen.dataset.frames import frame_tasks, render_task
    from simgen.dataset.recipe import load_recipe

    rec = load_recipe(repo_root / "datasets" / "demo.toml")
    task = next(t for t in frame_tasks(rec) if t["scene"] == "tunnel")
    task = dict({k: v for k, v in task.items() if k != "group_spp_factor"}, width=200,
                height=112, spp=2, stereo_baseline_m=None)   # 2 spp in every group
    fr = render_task(task)
    uniform = luminance(fr.groups["uniform"])
    target = GLARE_TARGETS["tunnel"]["min_glare_energy"]
    for cam in task["cameras"]:
        r = recommended_glare(fr, cam, task["exposure"], task["mix"])
        assert 1e-4 <= r["saturated_fraction"] <= 0.02, (cam, r)
        assert r["glare_energy"] >= target and r["glare_level"] != "low", (cam, r)
        # the uniform-fill rule alone: t_uniform = headroom * sat / peak(uniform), ~10x longer
        assert r["uniform_peak_fraction"] <= task["exposure"]["headroom"] + 1e-6
        assert r["exposure_ms"] < 0.5 * r["uniform_exposure_ms"], (cam, r)
    assert uniform.max() > 0
