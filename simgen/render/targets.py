"""Glare-energy targets per scene, and the glare energy of a rendered frame at the recommended
exposure, computed exactly as the dataset generator does (:mod:`simgen.dataset.generate`:
``plan_exposures`` -> recommended exposure from the uniform-light truth, ``glare_statistics``
on the noise-free expected DN of the glare and glare-free captures, ``glare_level``).

Targets (checked by ``tests/test_render_hazard.py`` at the demo's settings):

* ``night_road`` (``scenes/night_road.toml``, hazard staged): "high" by glare energy,
  ``E >= 0.25``, in at least one demo frame per demo camera: oncoming low-beam headlamps in
  clear view dominate the stray light over the dark road;
* ``tunnel`` (``scenes/tunnel.toml``): "moderate" or more (``E >= 0.05``) in every frame: the
  luminaires and the exit portal are in view;
* ``tunnel_exit`` (``scenes/tunnel_exit.toml``: bright portal and low sun): ``E >= 0.1`` in
  every frame (measured 0.12-0.14 with the IDS profile, 1.4 with the Canon).
"""

from __future__ import annotations

import numpy as np

#: scene recipe name -> {"min_glare_energy", "frames": "any" | "all"}
GLARE_TARGETS = {
    "night_road": {"min_glare_energy": 0.25, "frames": "any"},
    "tunnel": {"min_glare_energy": 0.05, "frames": "all"},
    "tunnel_exit": {"min_glare_energy": 0.1, "frames": "all"},
}


def recommended_glare(fr, camera: str, exposure: dict | None = None,
                      mix: dict | None = None) -> dict:
    """``{"glare_energy", "saturated_fraction", "glare_level", "exposure_ms"}`` of rendered frame
    ``fr`` through camera profile ``camera`` at the recommended exposure (generator's rule)."""
    from simgen.dataset.frames import camera_for
    from simgen.dataset.plan import glare_level, glare_statistics, peak_dn_per_ms, plan_exposures
    from simgen.dataset.recipe import DEFAULT_EXPOSURE

    exposure = dict(DEFAULT_EXPOSURE, **(exposure or {}))
    mix = mix or {"glare": {"glare": 1.0, "ambient": 1.0}, "uniform": {"uniform": 1.0}}
    cam = camera_for(camera, None)
    sat = float(cam.profile.sensor.saturation_dn)
    scene, uniform = fr.mix(mix["glare"]), fr.mix(mix["uniform"])
    og = cam.optical_image(scene)
    of = cam.optical_image(scene, glare_free=True)
    ou = cam.optical_image(uniform)
    _, t = plan_exposures(exposure, peak_dn_per_ms(cam, ou), peak_dn_per_ms(cam, og), sat)
    g = cam.mean_linear(og, t)
    f = cam.mean_linear(of, t, glare_free=True)
    sat_mask = (g >= sat) if g.ndim == 2 else (g >= sat).any(axis=2)
    st = glare_statistics(g, f, sat, sat_mask)
    return {"glare_energy": float(st["glare_energy"]),
            "saturated_fraction": float(np.mean(sat_mask)),
            "glare_level": glare_level(st["saturated_fraction"], st["glare_energy"]),
            "exposure_ms": float(t)}
