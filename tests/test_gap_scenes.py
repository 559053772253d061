"""``simgen gap validate`` beyond the analytic scene: rendered frames (built-in Mitsuba renders
or a generated dataset), per-scene measures, and the no-gap test on scene content with sharp
edges and clipped sources (written here, not by the renderer)."""

import json

import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.cli import main
from simgen.errors import InputError
from simgen.gap.diagnose import GapProblem
from simgen.gap.scenes import RENDERED_EXPOSURE_FACTORS, SceneFrame, dataset_frames, draw_scene

CAM = "ids_ui3860cp"


@pytest.fixture(scope="module")
def prof():
    return load_profile(CAM)


def _blocky(W, H, seed):
    """Independent scene content like a rendered tunnel: flat blocks with sharp edges over
    two decades of luminance on a dark ceiling whose blue samples lie near the validity limit
    (3 x their noise), and small clipped luminaires (1e5 cd/m^2) with anti-aliased edges."""
    rng = np.random.default_rng(seed)
    img = np.full((H, W, 3), 0.3)  # a dark ceiling: ~10-15 DN in blue, near the validity limit
    for _ in range(15):
        x0, y0 = rng.integers(0, W - 8), rng.integers(0, H - 8)
        w, h = rng.integers(4, W // 3), rng.integers(3, H // 3)
        img[y0:y0 + h, x0:x0 + w] = rng.uniform(0.3, 40.0) * rng.uniform(0.8, 1.2, 3)
    lamp = 1e5 * np.array([1.0, 0.95, 0.8])
    for x in range(8, W - 8, 16):
        img[4:7, x:x + 4] = lamp
        for y in (3, 7):  # edge rows: coverage 0..1
            img[y, x:x + 4] = rng.uniform(0.0, 1.0, (4, 1)) * lamp + 0.5
    return img


def test_draw_scene_crops_mirrors_and_scales_the_exposure():
    """A trial's radiance is a crop of the frame (or its mirror image), of the trial size, and
    its exposure the frame's recommended one times a stated factor; a smaller frame is taken
    whole."""
    H, W = 60, 90
    yy, xx = np.mgrid[:H, :W]
    rad = np.stack([xx + 1000.0 * yy, xx * 0.0 + 1, xx * 0.0 + 2], axis=2).astype(np.float32)
    fr = SceneFrame("tunnel", rad, 7.0, "test frame")
    seen_flip = set()
    for s in range(12):
        out, T, src = draw_scene([fr], (40, 30), np.random.default_rng(s))
        assert out.shape == (30, 40, 3)
        assert T / 7.0 in RENDERED_EXPOSURE_FACTORS
        code = out[:, :, 0]
        y0, x0 = int(code.min() // 1000), int(code.min() % 1000)
        flipped = code[0, 0] > code[0, -1]
        seen_flip.add(bool(flipped))
        ref = rad[y0:y0 + 30, x0:x0 + 40, 0]
        np.testing.assert_array_equal(code, ref[:, ::-1] if flipped else ref)
        assert ("mirrored" in src) == bool(flipped)
    assert seen_flip == {True, False}
    out, _, _ = draw_scene([fr], (144, 88), np.random.default_rng(0))
    assert out.shape == (60, 90, 3)


@pytest.fixture(scope="module")
def blocky_problems(prof):
    """Null captures of the blocky scene: the simulator is the camera that made them."""
    out = []
    for s in range(8):
        rad = _blocky(144, 88, s)
        cam = Camera(prof, effects=[])
        T = 10.0
        real = cam.capture(cam.optical_image(rad), T, seed=100 + s, white_balance="none").linear
        out.append((rad, real, GapProblem(rad, real, Camera(prof, effects=[]), T)))
    return out


def test_no_gap_test_holds_on_sharp_edges_and_clipped_sources(blocky_problems):
    """The stated no-gap test (real capture against null captures made the same way) is not
    significant on any of 8 null captures of sharp-edged content with clipped sources, and
    its z sits near 0."""
    zs, offs = [], []
    for _, _, p in blocky_problems:
        t = p.excess_test(p.base_sim)
        assert not t["significant"], t
        assert t["null_draws"] == p.null_draw_count and t["dof"] > 5
        zs.append(t["z"])
        offs.append(t["null_offset"])
    assert abs(np.mean(zs)) < 1.5
    assert np.max(np.abs(offs)) < 0.2  # the draws' own excess: small against the floor


@pytest.mark.slow
def test_no_gap_test_on_a_rendered_tunnel_frame(prof):
    """On the built-in tunnel render the squared gap of a null capture is biased upward
    against the floor (``null_offset``, the null draws' own excess: dark blue samples near the
    validity limit count in a capture when just above it, and the floor falls back to the
    EMVA 1288 prediction where both floor draws are below it); the test takes it off and stays
    not significant, where against the floor alone (the earlier test) z averaged ~3.6."""
    from simgen.gap.scenes import builtin_frames

    fr = builtin_frames(prof, "tunnel")[0]
    rad = fr.radiance[:88, :144].astype(np.float64)
    cam = Camera(prof, effects=[])
    opt = cam.optical_image(rad)
    offs, zs = [], []
    for s in range(6):
        real = cam.capture(opt, fr.t_rec_ms, seed=40 + s, white_balance="none").linear
        p = GapProblem(rad, real, Camera(prof, effects=[]), fr.t_rec_ms)
        t = p.excess_test(p.base_sim)
        assert not t["significant"], t
        offs.append(t["null_offset"])
        zs.append(t["z"])
    # the bias being taken off is there (0.014 on every seed with the spatial light sampling's
    # cleaner render, above 0.02 before it)
    assert min(offs) > 0.01
    assert abs(np.mean(zs)) < 1.5


def test_no_gap_test_sees_a_withheld_falloff(prof, blocky_problems):
    """The same captures with a radial falloff written here (cos^4-like, 15 % at the corners)
    that the simulator lacks: significant in every case."""
    for rad, _, _ in blocky_problems[:4]:
        H, W = rad.shape[:2]
        yy, xx = np.mgrid[:H, :W]
        r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
        cam = Camera(prof, effects=[])
        opt = cam.optical_image(rad) * (1.0 - 0.15 * r2)[:, :, None]
        real = cam.capture(opt, 10.0, seed=7, white_balance="none").linear
        q = GapProblem(rad, real, Camera(prof, effects=[]), 10.0)
        t = q.excess_test(q.base_sim)
        assert t["significant"], t


def test_bad_scene_options(tmp_path, capsys, prof):
    with pytest.raises(InputError, match="--dataset .*not a generated dataset"):
        dataset_frames(tmp_path, prof)
    rc = main(["gap", "validate", "--scenes", "moon", "--trials", "1"])
    assert rc == 2 and "moon" in capsys.readouterr().err
    rc = main(["gap", "validate", "--dataset", str(tmp_path), "--trials", "1"])
    assert rc == 2 and "not a generated dataset" in capsys.readouterr().err


@pytest.mark.slow
def test_validation_on_the_builtin_renders(capsys):
    """``gap validate`` on the built-in tunnel and night-road renders (Mitsuba, made at the
    start): per-scene measures in ``--json``; the null case is ``no gap`` and a withheld
    vignetting is named, on both scenes."""
    rc = main(["gap", "validate", "--trials", "2", "--cases", "null,vignetting",
               "--scenes", "tunnel,night_road", "--json"])
    res = json.loads(capsys.readouterr().out)
    assert set(res["per_scene"]) == {"tunnel", "night_road"}
    for sc, m in res["per_scene"].items():
        assert m["n_cases"] == 2
        assert m["null_correct"] == 1.0, (sc, m["confusion"])
        assert m["top1_accuracy"] == 1.0, (sc, m["confusion"])
        assert m["pair_recall"] is None  # no pair ran: n/a, never 1.0
        assert all("render" in s for s in res["scenes"][sc])
    assert {r["scene"] for r in res["rows"]} == {"tunnel", "night_road"}
    assert res["null_correct"] == 1.0 and rc == 0


@pytest.mark.slow
def test_validation_on_dataset_frames(ci, prof):
    """``--dataset``: the frames of a generated dataset (the CI recipe, 96x54: taken whole)
    are the rendered scenes, exposed around their recorded recommended exposure."""
    from simgen.gap.validation import validate_trials

    fr = dataset_frames(ci, prof)
    assert set(fr) == {"tunnel", "night_road"}
    assert all(f.t_rec_ms > 0 and f.radiance.shape == (54, 96, 3) for v in fr.values() for f in v)
    res = validate_trials(prof, 2, cases=["null", "vignetting"], scenes=["tunnel", "night_road"],
                          dataset=ci)
    for sc, m in res["per_scene"].items():
        assert m["null_correct"] == 1.0, (sc, m["confusion"])
        assert m["top1_accuracy"] == 1.0, (sc, m["confusion"])
    assert all("dataset" in s for v in res["scenes"].values() for s in v)


def test_measures_leave_out_untestable_trials_and_say_na():
    """A trial whose effect stayed invisible is in the confusion matrix and counted, not in
    the measures; a measure over no trials is n/a (None), never 1.0."""
    from simgen.gap.validation import _measures

    def row(case, verdict, effects=(), correct=True, testable=True, top1=None):
        r = {"case": case, "verdict": verdict, "verdict_effects": list(effects),
             "correct": correct, "testable": testable}
        if top1 is not None:
            r.update(top1_correct=top1, explained_test=0.9 if top1 else 0.0)
        return r

    rows = [row("ghosts", "explained", ["ghosts"], True, True, True),
            row("ghosts", "no gap", correct=False, testable=False, top1=False),
            row("ghosts", "partly explained", ["starburst"], False, True, False),
            row("null", "no gap")]
    m = _measures(rows)
    assert m["n_cases"] == 4 and m["untestable"] == 1
    assert m["top1_accuracy"] == 0.5 and m["null_correct"] == 1.0
    assert m["pair_recall"] is None and m["unexplained_correct"] is None
    assert m["confusion"]["ghosts"] == {"explained: ghosts": 1, "untestable: no gap": 1,
                                        "partly: starburst": 1}


def test_amplitude_bounds_escalate_within_the_registry():
    """After every 5 invisible draws the log-uniform (amplitude) bounds double; never beyond
    the registry's upper bound; the other parameters keep their trial bounds."""
    from simgen.camera.effects import EFFECTS
    from simgen.gap.validation import TRIAL_BOUNDS, amplitude_scale, draw_params

    assert [amplitude_scale(k) for k in (0, 4, 5, 10, 15, 20)] == [1, 1, 2, 4, 8, 16]
    rng = np.random.default_rng(0)
    lo, hi = TRIAL_BOUNDS["ghosts"]["reflectance"][1:]
    cap = EFFECTS["ghosts"].params["reflectance"].hi
    r4 = [draw_params("ghosts", rng, 4.0)["reflectance"] for _ in range(50)]
    assert min(r4) >= 4 * lo and max(r4) <= 4 * hi and max(r4) > 2 * hi
    r64 = [draw_params("ghosts", rng, 64.0) for _ in range(20)]
    assert all(p["reflectance"] <= cap for p in r64)
    b = TRIAL_BOUNDS["ghosts"]["blur_px"][1:]
    assert all(b[0] <= p["blur_px"] <= b[1] for p in r64)
