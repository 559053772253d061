"""Dataset recipes: validation (errors name the field, nothing partial left behind), the stated
glare-level rule, the glare statistics and the exposure plan, on hand-computed cases."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from simgen.cli import main
from simgen.dataset.plan import derive_seed, glare_level, glare_statistics, plan_exposures
from simgen.dataset.recipe import load_recipe, parse_recipe
from simgen.errors import ProfileError

REPO = Path(__file__).resolve().parent.parent
CI = REPO / "datasets" / "ci.toml"

GOOD = """
seed = 1
width = 32
height = 24
spp = 2
cameras = ["ids_ui3860cp"]
tfs = ["gamma"]
[[scenes]]
name = "tunnel"
frames = 2
"""


def _recipe(tmp_path, text, name="r.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _run_cli(capsys, *argv):
    rc = main(list(argv))
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize("edit, field", [
    (lambda t: t.replace('name = "tunnel"', 'name = "moon_base"'), "scenes[0].name"),
    (lambda t: t.replace('["ids_ui3860cp"]', '["ids_ui3860cp", "no_such_cam"]'), "cameras[1]"),
    (lambda t: t.replace("frames = 2", "frames = -3"), "scenes[0].frames"),
    (lambda t: t.replace("frames = 2", "frames = 2\nsequences = 0"), "scenes[0].sequences"),
    (lambda t: t.replace("spp = 2", "spp = -1"), "spp"),
    (lambda t: t.replace("width = 32", "width = 32.5"), "width"),
    (lambda t: t.replace('["gamma"]', '["gamma", "sepia"]'), "tfs"),
    (lambda t: t + "bits = 9\n", "bits"),
    (lambda t: t + "[exposure]\nmode = \"ms\"\nvalues = [1.0, -2.0]\n", "exposure.values[1]"),
    (lambda t: t + "[exposure]\ncount = 1\n", "exposure.count"),
    (lambda t: t + "[mix]\nglare = { glare = -1.0 }\n", "mix.glare.glare"),
    (lambda t: "colour = 3\n" + t, "colour"),
    (lambda t: t.replace("spp = 2", "spp = 2\ngroup_spp_factor = { uniform = 2.0 }"),
     "group_spp_factor.uniform"),
    (lambda t: t.replace("spp = 2", "spp = 2\ngroup_spp_factor = { glare = 0 }"),
     "group_spp_factor.glare"),
    (lambda t: t.replace("spp = 2", "spp = 2\ngroup_spp_factor = { glare = \"3\" }"),
     "group_spp_factor.glare"),
    (lambda t: t.replace("spp = 2", "spp = 2\ngroup_spp_factor = 3"), "group_spp_factor"),
])
def test_bad_recipe_names_the_field(tmp_path, capsys, edit, field):
    bad = _recipe(tmp_path, edit(GOOD))
    out = tmp_path / "out"
    rc, err = _run_cli(capsys, "generate", str(bad), "--out", str(out))
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert field in lines[0], lines[0]
    assert not out.exists()  # nothing partial left behind


def test_malformed_toml(tmp_path, capsys):
    bad = _recipe(tmp_path, GOOD.replace('tfs = ["gamma"]', 'tfs = ["gamma"'))
    out = tmp_path / "out"
    rc, err = _run_cli(capsys, "generate", str(bad), "--out", str(out))
    assert rc == 2 and "malformed TOML" in err and str(bad) in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_unwritable_output_directory(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    out = blocker / "dataset"  # parent is a regular file: cannot be created, even as root
    rc, err = _run_cli(capsys, "generate", str(_recipe(tmp_path, GOOD)), "--out", str(out))
    assert rc == 2 and "--out" in err and "not writable" in err
    assert len(err.strip().splitlines()) == 1
    assert blocker.read_text() == "not a directory" and sorted(tmp_path.iterdir()) == sorted(
        [blocker, tmp_path / "r.toml"])


def test_non_empty_output_needs_resume_or_overwrite(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("user data")
    rc, err = _run_cli(capsys, "generate", str(_recipe(tmp_path, GOOD)), "--out", str(out))
    assert rc == 2 and "not empty" in err
    rc, err = _run_cli(capsys, "generate", str(_recipe(tmp_path, GOOD)), "--out", str(out),
                       "--overwrite")
    assert rc == 2 and "not a simgen dataset" in err
    assert (out / "keep.txt").read_text() == "user data"


def test_missing_recipe_file(tmp_path, capsys):
    rc, err = _run_cli(capsys, "generate", str(tmp_path / "nope.toml"), "--out",
                       str(tmp_path / "o"))
    assert rc == 2 and "nope.toml" in err


def test_shipped_recipes_validate():
    for name in ("ci", "demo"):
        r = load_recipe(REPO / "datasets" / f"{name}.toml")
        assert r.n_frames() >= 2 and len(r.cameras) >= 1
        assert {s.name for s in r.scenes} == {"tunnel", "night_road"}
    demo = load_recipe(REPO / "datasets" / "demo.toml")
    assert len(demo.cameras) == 2


def test_parser_defaults_and_sequences():
    r = parse_recipe(GOOD.encode(), "r.toml", check_scenes=False)
    assert (r.width, r.height, r.spp, r.bits, r.fps, r.effects) == (32, 24, 2, 8, None, None)
    assert r.exposure == {"mode": "auto", "headroom": 0.5, "count": 6, "over_stops": 2.0}
    assert r.mix == {"glare": {"glare": 1.0, "ambient": 1.0}, "uniform": {"uniform": 1.0}}
    assert r.sequences()[0][2] == "tunnel_000" and r.n_frames() == 2
    with pytest.raises(ProfileError, match="duplicate sequence id"):
        parse_recipe((GOOD + '[[scenes]]\nname = "tunnel"\nframes = 1\n').encode(), "r",
                     check_scenes=False)


def test_derive_seed_is_a_fixed_function():
    # sha256 of the key tuple's repr: fixed across platforms and runs (hand-computed once from
    # hashlib: int.from_bytes(sha256(b"(7, 'render', 'tunnel_000')")[:4], 'little') & 0x7fffffff)
    import hashlib

    want = int.from_bytes(hashlib.sha256(b"(7, 'render', 'tunnel_000')").digest()[:4],
                          "little") & 0x7FFFFFFF
    assert derive_seed(7, "render", "tunnel_000") == want
    assert derive_seed(7, "render", "tunnel_001") != want
    assert 0 <= derive_seed(123, "noise", "x", 0, "cam") < 2**31


@pytest.mark.parametrize("s, e, level", [
    (0.0, 0.0, "low"), (9.9e-5, 0.049, "low"), (1e-4, 0.0, "moderate"),
    (0.0, 0.05, "moderate"), (4.9e-3, 0.249, "moderate"), (5e-3, 0.0, "high"),
    (0.0, 0.25, "high"), (0.5, 10.0, "high"),
])
def test_glare_level_rule(s, e, level):
    assert glare_level(s, e) == level


def test_glare_level_custom_thresholds():
    t = {"moderate_saturated_fraction": 0.1, "moderate_glare_energy": 1.0,
         "high_saturated_fraction": 0.2, "high_glare_energy": 2.0}
    assert glare_level(0.05, 0.5, t) == "low"
    assert glare_level(0.15, 0.5, t) == "moderate"
    assert glare_level(0.05, 2.5, t) == "high"


def test_glare_statistics_hand_computed():
    sat = 100.0
    f = np.zeros((2, 3, 1))
    g = np.zeros((2, 3, 1))
    f[0, 0] = 100.0; g[0, 0] = 100.0   # saturated in both: excluded from U        # noqa: E702
    f[0, 1] = 10.0;  g[0, 1] = 14.0    # +4 of veil                                 # noqa: E702
    f[0, 2] = 50.0;  g[0, 2] = 40.0    # source pixel losing flux: does not count   # noqa: E702
    f[1, 0] = 20.0;  g[1, 0] = 26.0    # +6                                         # noqa: E702
    f[1, 1] = 20.0;  g[1, 1] = 100.0   # glare capture saturated: excluded           # noqa: E702
    f[1, 2] = 0.0;   g[1, 2] = 0.0                                                  # noqa: E702
    mask = np.zeros((2, 3), bool)
    mask[0, 0] = mask[1, 1] = True
    st = glare_statistics(g, f, sat, mask)
    assert st["glare_energy"] == pytest.approx((4 + 6) / (10 + 50 + 20 + 0))
    assert st["saturated_fraction"] == pytest.approx(2 / 6)
    assert st["unsaturated_fraction"] == pytest.approx(4 / 6)
    # RGB: a pixel is in U only when every channel is below saturation in both
    g3 = np.repeat(g, 3, axis=2)
    f3 = np.repeat(f, 3, axis=2)
    f3[0, 1, 2] = 100.0
    st3 = glare_statistics(g3, f3, sat, mask)
    assert st3["glare_energy"] == pytest.approx(3 * 6 / (3 * (50 + 20)))


def test_plan_exposures_auto_hand_computed():
    spec = {"mode": "auto", "count": 5, "over_stops": 2.0, "headroom": 0.5}
    # uniform peak 10 DN/ms, glare peak 1e4 DN/ms, saturation 1000 DN
    exps, t_rec = plan_exposures(spec, 10.0, 1.0e4, 1000.0)
    assert t_rec == pytest.approx(50.0)           # 0.5 * 1000 / 10
    assert exps[0] == pytest.approx(0.05)         # 0.5 * 1000 / 1e4: no saturated pixel
    assert exps[-1] == pytest.approx(200.0)       # 2 stops above t_rec
    assert t_rec in exps and len(exps) == 6
    ratios = np.diff(np.log(exps[:2]))
    assert ratios[0] == pytest.approx(math.log(200.0 / 0.05) / 4, rel=1e-3)
    assert exps[0] * 1.0e4 <= 0.5 * 1000 + 1e-9 and t_rec * 10.0 <= 0.5 * 1000 + 1e-9


def test_plan_exposures_relative_and_ms():
    exps, t_rec = plan_exposures({"mode": "relative", "headroom": 0.25,
                                  "values": [0.5, 1.0, 8.0]}, 2.0, 50.0, 4000.0)
    assert t_rec == pytest.approx(500.0) and exps == pytest.approx([250.0, 500.0, 4000.0])
    exps, t_rec = plan_exposures({"mode": "ms", "headroom": 0.5, "values": [1.0, 3.0]},
                                 2.0, 50.0, 4000.0)
    assert exps == [1.0, 3.0] and t_rec == pytest.approx(1000.0)


def test_plan_exposures_meters_the_scene_off_the_sources():
    spec = {"mode": "auto", "count": 4, "over_stops": 2.0, "headroom": 0.5}
    # the glare-free scene's 99th percentile off the sources (40 DN/ms) is brighter than the
    # uniform truth's peak (10 DN/ms): t_rec = 0.5 * 1000 / 40, not 0.5 * 1000 / 10
    exps, t_rec = plan_exposures(spec, 10.0, 1.0e4, 1000.0, scene_level=40.0)
    assert t_rec == pytest.approx(12.5) and t_rec in exps
    # a dim scene: the uniform truth must not saturate, so t_rec stays t_uniform
    _, t_rec = plan_exposures(spec, 10.0, 1.0e4, 1000.0, scene_level=2.0)
    assert t_rec == pytest.approx(50.0)
    _, t_rec = plan_exposures(spec, 10.0, 1.0e4, 1000.0, scene_level=None)
    assert t_rec == pytest.approx(50.0)


def test_scene_exposure_levels_exclude_sources_and_sky():
    from types import SimpleNamespace

    from simgen.dataset.plan import exposure_levels, scene_exposure_mask

    H, W = 40, 50
    part = np.zeros((H, W), np.int32)          # part 0: a wall
    part[5:8, 10:14] = 1                       # part 1: a lamp (source)
    part[:, 45:] = -1                          # nothing hit: sky
    mask = scene_exposure_mask(part, ["wall", "lamp"], ["lamp", "spot_beam"], margin_px=2)
    assert not mask[3:10, 8:16].any() and mask[12, 12] and mask[10, 16]
    assert not mask[:, 43:].any() and mask[:, 42].all()
    # wall radiance: a ramp 0..1 over the rows (red channel twice the green); lamp 1e6
    # a narrow-band sensor: a diagonal raw response (DN per unit radiance per ms)
    k = np.array([1.0, 2.0, 0.5])
    cam = SimpleNamespace(raw_mean=lambda optical, t: optical * (k * t)[None, None, :],
                          profile=SimpleNamespace(sensor=SimpleNamespace(mono=False)))
    ramp = np.repeat(np.linspace(0.0, 1.0, H)[:, None], W, 1)
    img = np.stack([2 * ramp, ramp, ramp], -1)
    img[part == 1] = 1.0e6
    uniform = np.full((H, W, 3), 0.25)
    pu, pg, lvl = exposure_levels(cam, img, img, uniform, mask)
    assert pu == pytest.approx(0.5) and pg == pytest.approx(2.0e6)
    # brightest channel: red 2 * ramp and green 2 * ramp (k = 2) tie; the 99th percentile of
    # the unmasked pixels, computed independently
    expect = np.percentile(2 * ramp[mask], 99)
    assert lvl == pytest.approx(expect)
    assert exposure_levels(cam, img, img, uniform, None)[2] is None
