"""Camera.sweep: one optics pass, then captures in threads; the captures equal serial ones bit
for bit (each is seeded by (seed, exposure), so the thread count cannot change them)."""

import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.profile import load_profile


def radiance(H=48, W=80, seed=3):
    """A dim textured scene (0.5-3) with two bright disks (2e4), made here, not by simgen."""
    rng = np.random.default_rng(seed)
    img = 0.5 + 2.5 * rng.random((H, W, 3))
    yy, xx = np.mgrid[:H, :W]
    for cy, cx in ((12, 20), (30, 60)):
        img[(yy - cy) ** 2 + (xx - cx) ** 2 <= 9] = 2e4
    return img.astype(np.float32)


@pytest.mark.parametrize("camera", ["ids_ui3860cp", "canon_eos2000d"])
def test_threaded_sweep_equals_serial_captures(camera):
    cam = Camera(load_profile(camera), effects=[])
    rad = radiance()
    times = [0.5, 2.0, 8.0, 32.0, 128.0]
    par = cam.sweep(rad, times, tf="gamma", seed=5, threads=3)
    ser = cam.sweep(rad, times, tf="gamma", seed=5, threads=1)
    fresh = Camera(load_profile(camera), effects=[])  # captures one by one, no shared state
    one = [fresh.expose(rad, t, tf="gamma", seed=5) for t in times]
    assert len(par) == len(times)
    for a, b, c in zip(par, ser, one):
        for field in ("linear", "encoded", "code", "raw", "saturated"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
            np.testing.assert_array_equal(getattr(a, field), getattr(c, field))
        assert a.meta["exposure_ms"] == c.meta["exposure_ms"]
    # the sweep spans the exposures it was given: more light, more clipped pixels
    sat = [float(c.saturated.mean()) for c in par]
    assert sat == sorted(sat) and sat[-1] > sat[0]
