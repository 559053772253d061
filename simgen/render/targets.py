"""Glare-energy targets per scene, and the glare energy of a rendered frame at the recommended
exposure, computed exactly as the dataset generator does (:mod:`simgen.dataset.generate`:
``plan_exposures`` -> recommended exposure from the uniform-light truth, ``glare_statistics``
on the noise-free expected DN of the glare and glare-free captures, ``glare_level``).

Targets (checked by ``tests/test_render_hazard.py`` at the demo's settings):

* ``night_road`` (``scenes/night_road.toml``, hazard staged): "high" by glare energy,
  ``E >= 0.25``, in at least one demo frame per demo camera: oncoming low-beam headlamps in
  clear view dominate the stray light over the dark road;
* ``tunnel`` (``scenes/tunnel.toml``): "moderate" or more in every frame with ``E >= 0.015``:
  the luminaires and the exit portal are in view. At the recommended exposure, which meters
  the lamp-lit walls (:mod:`simgen.dataset.plan`, 'Exposures'), the frame is "high" by its
  clipped sources (``s`` = 0.6-0.9 %) and ``E`` = 0.026-0.048 (the 8 demo frames, both demo
  cameras, 400x225; 0.022 at 200x112). Under the former uniform-fill rule 77-80 % of the pixels
  clipped and ``E`` (0.22-0.67) was measured on the few dark pixels left;
* ``tunnel_exit`` (``scenes/tunnel_exit.toml``: bright portal and low sun): ``E >= 0.1`` in
  every frame (measured 0.14-0.17 with the IDS profile, 0.76-1.84 with the Canon, frames 0
  and 4 at 400x225).
"""

from __future__ import annotations

import numpy as np

#: scene recipe name -> {"min_glare_energy", "frames": "any" | "all"}
GLARE_TARGETS = {
    "night_road": {"min_glare_energy": 0.25, "frames": "any"},
    "tunnel": {"min_glare_energy": 0.015, "frames": "all"},
    "tunnel_exit": {"min_glare_energy": 0.1, "frames": "all"},
}


def recommended_glare(fr, camera: str, exposure: dict | None = None,
                      mix: dict | None = None) -> dict:
    """``{"glare_energy", "saturated_fraction", "glare_level", "exposure_ms", ...}`` of rendered frame
    ``fr`` through camera profile ``camera`` at the recommended exposure (generator's rule)."""
    from simgen.dataset.frames import camera_views
    from simgen.dataset.plan import frame_exposure_levels, glare_level, glare_statistics, plan_exposures
    from simgen.dataset.recipe import DEFAULT_EXPOSURE

    exposure = dict(DEFAULT_EXPOSURE, **(exposure or {}))
    mix = mix or {"glare": {"glare": 1.0, "ambient": 1.0}, "uniform": {"uniform": 1.0}}
    bands = {"": fr.mix_bands(mix["glare"])} if getattr(fr, "bands", None) else {}
    cam, views = camera_views(camera, None, {"": (fr.mix(mix["glare"]), fr.mix(mix["uniform"]))},
                              bands, getattr(fr, "band_centres_nm", None))
    scene, uniform = views[""]
    sat = float(cam.white_level_dn)
    og = cam.optical_image(scene)
    of = cam.optical_image(scene, glare_free=True)
    ou = cam.optical_image(uniform)
    pu, pg, level = frame_exposure_levels(cam, fr, og, of, ou)
    _, t = plan_exposures(exposure, pu, pg, sat, scene_level=level)
    g = cam.mean_linear(og, t)
    f = cam.mean_linear(of, t, glare_free=True)
    sat_mask = (g >= sat) if g.ndim == 2 else (g >= sat).any(axis=2)
    st = glare_statistics(g, f, sat, sat_mask)
    return {"glare_energy": float(st["glare_energy"]),
            "saturated_fraction": float(np.mean(sat_mask)),
            "glare_level": glare_level(st["saturated_fraction"], st["glare_energy"]),
            "exposure_ms": float(t),
            # the uniform truth's brightest sample / saturation, and the exposure of the
            # uniform-fill rule alone (t_uniform)
            "uniform_peak_fraction": float(pu * t / sat),
            "uniform_exposure_ms": float(exposure["headroom"] * sat / pu)}
