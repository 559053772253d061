"""Gap diagnosis on LDR photo pairs (flare shot vs clear shot)."""

import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.transfer import encode, quantise
from simgen.gap.pairs import PairGapProblem, _generic_profile, load_pair, read_pairs
from simgen.io.png import write_png
from simgen.render.analytic import night_scene

REAL = "real/flare7kpp_fork_pairs"  # under the shared data (the shared_data fixture)


@pytest.fixture(scope="module")
def synthetic_pair(tmp_path_factory):
    """A clear and a flare shot of the analytic scene; the flare shot has 4 streaks at 30 deg."""
    d = tmp_path_factory.mktemp("pair")
    # every source equally bright (an LDR pair cannot tell clipped sources apart); the median
    # sits at ~0.1 of the clip level
    rad = night_scene(160, 100, seed=5, headlamp_cd_m2=2e5, lamp_cd_m2=2e5,
                     sign_cd_m2=2.0) * 0.2
    H, W = rad.shape[:2]
    cam = Camera(_generic_profile(W, H), effects=[("starburst", {
        "strength": 1.5e-4, "blades": 4, "rotation_deg": 30.0, "width_px": 1.5, "falloff": 1.0})])
    flare = cam.optical_image(rad)
    paths = []
    for name, img in (("flare.png", flare), ("clear.png", rad)):
        write_png(d / name, quantise(encode(np.clip(img, 0, 1), "srgb"), 8))
        paths.append(d / name)
    return paths


@pytest.mark.slow
def test_synthetic_streaks_are_found_and_explained(synthetic_pair):
    F, C, info = load_pair(*synthetic_pair, width=None)
    assert abs(info["shift_px"][0]) < 0.2 and abs(info["shift_px"][1]) < 0.2
    prob = PairGapProblem(F, C)
    sd = prob.spike_directions()
    assert sd["spikes"] == 4
    assert min(abs(sd["rotation_deg"] - 30.0), abs(sd["rotation_deg"] - 120.0)) <= 3
    rep = prob.diagnose(["starburst", "extra_glare"])
    assert rep["best"]["effect"] == "starburst"
    assert rep["best"]["explained"] > 0.5
    assert rep["candidates"][1]["explained"] < rep["best"]["explained"]


@pytest.mark.slow
def test_real_pair_streak_orientation_and_gap(shared_data):
    flare, clear = read_pairs(shared_data(REAL))[0]
    F, C, info = load_pair(flare, clear, width=120)
    assert info["registration_response"] > 0.9
    assert 0.5 < info["exposure_ratio"] < 2.0
    prob = PairGapProblem(F, C)
    sd = prob.spike_directions()
    # flare/1.jpg shows an X of streaks through the lamps at about +-50 deg
    assert sd["spikes"] == 4 and 35 <= sd["rotation_deg"] % 90 <= 65
    rep = prob.diagnose(["starburst"])
    assert rep["gap_before"] > rep["noise_floor"]
    assert rep["best"]["shrink"] > 0.01


def test_pairs_csv_errors(tmp_path):
    from simgen.errors import InputError

    with pytest.raises(InputError, match="pairs.csv"):
        read_pairs(tmp_path)
    (tmp_path / "pairs.csv").write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="columns"):
        read_pairs(tmp_path)
