"""spa on full camera-model captures (noise, CFA, white balance: :class:`simgen.camera.Camera`
with ``ideal=False``): the constrained solver's status and its constraints (issue 9)."""

import numpy as np
import pytest

from deglare.methods.spa import spa_estimate
from deglare.methods.spa.solver import FEAS_TOL
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile


def blocky_night(seed, H=128, W=160):
    """Blocky scene radiance 0-4 with three disk sources (3e4, 2e5, 8e3)."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 1, (H // 8, W // 8, 3))
    base[base < 0.35] = 0.0
    X = np.kron(base, np.ones((8, 8, 1))) * 4.0
    yy, xx = np.mgrid[:H, :W]
    for cy, cx, r, L in ((40, 50, 2, 3e4), (90, 120, 1, 2e5), (30, 130, 3, 8e3)):
        X[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = L
    return X


@pytest.mark.parametrize("profile", ["ids_ui3860cp", "canon_eos2000d"])
def test_solver_converges_and_constraints_hold_on_camera_captures(profile):
    cam = Camera(load_profile(profile))
    X = blocky_night(0)
    H, W = X.shape[:2]
    gsf = cam.effective_gsf(H, W)
    cap = cam.expose(X, 10.0, tf="linear")
    sat = np.full(3, float(cap.meta["saturation_dn"]))
    res = spa_estimate(cap.linear, gsf, saturation=sat)
    chans = [c for c in res.info["channels"] if c.get("saturated_px", 0) > 0]
    assert chans
    for c in chans:
        assert c["solver"] == "optimal", c
        assert c["solver_info"]["max_violation"] <= FEAS_TOL
        assert c["constraint_violation"] <= 1e-6
        assert c["sources"] + c["surfaces"] >= 1


SOURCES = ((40, 50, 2, 3e4), (90, 120, 1, 2e5), (30, 130, 3, 8e3))  # those of blocky_night


@pytest.mark.slow
def test_source_radiance_on_camera_captures_within_25_percent_median():
    """Integrated radiance of each disk source, per channel, on full camera-model captures
    (Bayer with Menon demosaicing and white balance, and a mono sensor) at three exposures:
    median absolute error at most 25 % (issue 9). The truth is written here: the disk's
    radiance times its pixel count in capture units, ``k_c * wb_c`` per channel (a mono sensor
    sums the channels' ``k``)."""
    H, W = 128, 160
    yy, xx = np.mgrid[:H, :W]
    errs = []
    for profile in ("gopro_hero5", "ids_ui3860cp", "canon_eos2000d", "ids_ui3140cp"):
        cam = Camera(load_profile(profile))
        gsf = cam.effective_gsf(H, W)
        X = blocky_night(0)
        for t in (3.0, 10.0, 30.0):
            cap = cam.expose(X, t, tf="linear")
            gains = np.asarray(cap.meta["white_balance_gains"])
            k = np.asarray(cap.meta["dn_per_unit_radiance"]) * gains
            res = spa_estimate(cap.linear, gsf, saturation=cap.meta["saturation_dn"] * gains)
            for cy, cx, r, L in SOURCES:
                n = int(((yy - cy) ** 2 + (xx - cx) ** 2 <= r * r).sum())
                for c in range(3):
                    got = [s for s in res.sources if s.channel == c and not s.merged
                           and abs(s.centroid_yx[0] - cy) < 10 and abs(s.centroid_yx[1] - cx) < 10]
                    if not got:  # the source does not clip in this channel
                        continue
                    truth = L * n * (k.sum() if cam.profile.sensor.mono else k[c])
                    errs.append(abs(got[0].integrated / truth - 1.0))
    assert len(errs) >= 90
    assert float(np.median(errs)) <= 0.25, np.percentile(errs, [25, 50, 75, 90])
