"""spa on full camera-model captures (noise, CFA, white balance: :class:`simgen.camera.Camera`
with ``ideal=False``): the constrained solver's status and its constraints."""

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
    res = spa_estimate(cap.linear, gsf, saturation=np.asarray(cap.meta["linear_white_dn"]))
    chans = [c for c in res.info["channels"] if c.get("saturated_px", 0) > 0]
    assert chans
    for c in chans:
        assert c["solver"] == "optimal", c
        assert c["solver_info"]["max_violation"] <= FEAS_TOL
        assert c["constraint_violation"] <= 1e-6
        assert c["sources"] + c["surfaces"] >= 1


SOURCES = ((40, 50, 2, 3e4), (90, 120, 1, 2e5), (30, 130, 3, 8e3))  # those of blocky_night
WB = "none"  # the demosaiced camera RGB: the per-channel clip model Y = min(G * X, s) holds


@pytest.mark.slow
def test_source_radiance_on_camera_captures_within_25_percent_median():
    """Integrated radiance of each disk source, per channel, on full camera-model captures
    (spectral sensor response, noise, Bayer with Menon demosaicing, and a mono sensor) at three
    exposures, in the demosaiced camera RGB (no white balance or CCM: the CCM mixes channels
    after the clip, which the per-channel clip model does not describe; with the profiles' CCM
    the median is 0.32, not met): median absolute error at most 25 % (the acceptance rule). The truth is
    the disk's sum of the camera's noise-free raw response (:meth:`Camera.raw_mean`, no clip),
    the capture's clip level its ``linear_white_dn``."""
    H, W = 128, 160
    yy, xx = np.mgrid[:H, :W]
    errs = []
    for profile in ("gopro_hero5", "ids_ui3860cp", "canon_eos2000d", "ids_ui3140cp"):
        cam = Camera(load_profile(profile))
        gsf = cam.effective_gsf(H, W)
        X = blocky_night(0)
        optical_free = cam.optical_image(X, glare_free=True)
        for t in (3.0, 10.0, 30.0):
            cap = cam.expose(X, t, tf="linear", white_balance=WB)
            truth_map = cam.raw_mean(optical_free, t).astype(np.float64)  # camera RGB, no CCM
            if truth_map.shape[2] == 1:  # a mono sensor's sum, replicated
                truth_map = np.repeat(truth_map, 3, axis=2)
            res = spa_estimate(cap.linear, gsf, saturation=np.asarray(cap.meta["linear_white_dn"]))
            for cy, cx, r, _L in SOURCES:
                disk = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
                for c in range(3):
                    got = [s for s in res.sources if s.channel == c and not s.merged
                           and abs(s.centroid_yx[0] - cy) < 10 and abs(s.centroid_yx[1] - cx) < 10]
                    if not got:  # the source does not clip in this channel
                        continue
                    errs.append(abs(got[0].integrated / truth_map[:, :, c][disk].sum() - 1.0))
    assert len(errs) >= 90
    assert float(np.median(errs)) <= 0.25, np.percentile(errs, [25, 50, 75, 90])
