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
