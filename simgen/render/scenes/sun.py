"""Low sun: a Lambertian disk emitter of the solar angular diameter near the horizon (glare group).

The disk is placed ``sun.distance_m`` from the camera along the sun direction (elevation above
the horizon, azimuth from the road axis +x, positive to the left), facing the camera, with the
radius that gives it the angular diameter ``sun.diameter_deg`` (0.53 deg: the mean apparent
diameter of the solar disk). It is re-placed every frame relative to the camera, so its
direction and angular size do not change as the ego moves (a source at infinity). In a scene
that is closed by an opaque backdrop nearer than ``distance_m`` (the tunnel's exit portal), the
caller passes that distance: the disk then sits just in front of the backdrop, still with the
right direction and angular size seen from the camera.

Photometry: the solar disk's luminance is ~1.6e9 cd/m^2 at sea level with the sun high (e.g.
Wyszecki & Stiles, *Color Science*, 2nd ed., table 1(4.2); the "orders of magnitude" tables of
luminance quote the same value); near the horizon the direct beam crosses ~10-40 air masses
(Kasten & Young, Appl. Opt. 28, 4735 (1989): air mass ~10 at 5 deg, ~26 at 1 deg elevation) and
a clear atmosphere transmits a few % to ~15 % of it, so the default ``luminance_cd_m2`` is
2e8 cd/m^2 (direct normal illuminance L * Omega = 2e8 * 6.8e-5 sr ~ 14 klx, the order measured at
a few degrees elevation). The disk is an ordinary area emitter: it lights the scene as well.
"""

from __future__ import annotations

import numpy as np

from simgen.render.scenes import geometry as G
from simgen.render.scenes.model import Emission, Material, Part, SceneDescription


def sun_direction(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """Unit vector towards the sun in the world frame (x forward, y left, z up)."""
    e, a = np.radians(elevation_deg), np.radians(azimuth_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def add_sun(desc: SceneDescription, recipe: dict, max_distance_m: float | None = None) -> None:
    """Append the sun disk (part ``sun``, stuff ``sun``, glare group) if ``sun.enabled``;
    ``max_distance_m``: distance from the camera along the sun direction to an opaque backdrop
    the disk must stay in front of."""
    sun = recipe.get("sun")
    if not sun or not sun["enabled"]:
        return
    d = sun_direction(sun["elevation_deg"], sun["azimuth_deg"])
    dist = float(sun["distance_m"])
    if max_distance_m is not None:
        dist = min(dist, 0.98 * float(max_distance_m))
    centre = np.asarray(desc.camera.position, float) + dist * d
    radius = dist * np.tan(np.radians(sun["diameter_deg"]) / 2.0)
    v, f = G.disk(radius, centre, -d, sections=32)  # front side faces the camera
    desc.add_part(Part("sun", v, f, Material("diffuse", (0.0, 0.0, 0.0)), stuff="sun",
                       emission=Emission("glare", sun["luminance_cd_m2"], "D65", "sun")))
