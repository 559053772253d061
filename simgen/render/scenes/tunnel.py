"""Road-tunnel scene: road with lane markings, raised walkways, walls (bright coated lower band,
darker upper band), ceiling with rows of luminaires, an exit portal showing daylight, traffic,
pedestrians on the walkway, internally lit signs on the walls, overhead lane-control signals and
a colour checker on the walkway.

Photometry (CIE 88:2004 "Guide for the lighting of road tunnels and underpasses"): interior-zone
road luminance of a few to ~15 cd/m^2 (here from luminaires of ``tunnel.lamp_luminance_cd_m2``,
default 3e4 cd/m^2 over 1.5 x 0.35 m lenses every 8 m: ~10-25 cd/m^2 on the road, brighter on the
walls); the access-zone luminance seen through the exit, L20, of 3e3-1e4 cd/m^2 in daylight
(``tunnel.exit_luminance_cd_m2`` for the sky part of the portal, 60 % of it for the lower part).
Daytime exit (``scenes/tunnel_exit.toml``): the camera ~45 m before a bright portal of
1.2e4 cd/m^2 (the upper end of the CIE 88 access-zone L20 range for a sunny, south-facing exit)
with a low sun seen through it (``[sun]``, :mod:`simgen.render.scenes.sun`).
Glare group: luminaires, the exit portal, the sun, headlamps. Ambient group: tail lights, signals, signs,
ego headlamp beams.
"""

from __future__ import annotations

import numpy as np

from simgen.render.scenes import geometry as G
from simgen.render.scenes import road as R
from simgen.render.scenes.model import Emission, Material, Part, SceneDescription
from simgen.render.scenes.sun import add_sun, sun_direction

WALKWAY_H = 0.15  # m, raised walkway (kerb) height
ENTRANCE_BACK = 40.0  # m behind the ego start where the (dark) tunnel section is closed


def build(recipe: dict, frame_index: int = 0, seed: int = 0,
          lateral_offset_m: float = 0.0) -> SceneDescription:
    """Tunnel scene at frame ``frame_index`` (time ``frame_index / camera.fps``) of the layout
    drawn from ``seed``. ``lateral_offset_m`` shifts the camera to the right (stereo)."""
    tu, rd = recipe["tunnel"], recipe["road"]
    rng = R.seed_rng(seed, "tunnel")
    desc = R.new_description(recipe, "tunnel", frame_index, lateral_offset_m)
    t = desc.time_s
    x0, x1 = -ENTRANCE_BACK, tu["exit_distance_m"]
    hw = R.half_width(recipe)
    yw = hw + rd["shoulder_m"]  # wall position
    H = tu["height_m"]
    cam_x = desc.camera.position[0]

    road_mat = (Material("plastic", (rd["albedo"] * 0.5,) * 3, alpha=0.03) if rd["wet"]
                else Material("diffuse", (rd["albedo"],) * 3))
    R.add_road(desc, recipe, x0, x1, road_mat, lanes_from_x=cam_x + 1.0)

    wall_lo = Material("diffuse", (tu["wall_albedo"], tu["wall_albedo"], tu["wall_albedo"] * 0.95))
    wall_hi = Material("diffuse", (tu["ceiling_albedo"] * 1.5,) * 3)
    ceiling = Material("diffuse", (tu["ceiling_albedo"],) * 3)
    walk = Material("diffuse", (0.25, 0.25, 0.24))
    # walkways (raised kerbs), walls, ceiling, the closed entrance section behind the ego
    for s in (-1, 1):
        yi, yo = s * hw, s * yw
        top = G.quad([(x0, yi, WALKWAY_H), (x1, yi, WALKWAY_H), (x1, yo, WALKWAY_H),
                      (x0, yo, WALKWAY_H)])
        kerb = G.quad([(x0, yi, 0.0), (x1, yi, 0.0), (x1, yi, WALKWAY_H), (x0, yi, WALKWAY_H)])
        desc.add_part(Part(f"walkway_{'l' if s > 0 else 'r'}",
                           *G.concat([top, kerb])[:2], walk, stuff="walkway"))
        lo = G.quad([(x0, yo, 0.0), (x1, yo, 0.0), (x1, yo, 3.0), (x0, yo, 3.0)])
        hi = G.quad([(x0, yo, 3.0), (x1, yo, 3.0), (x1, yo, H), (x0, yo, H)])
        desc.add_part(Part(f"wall_{'l' if s > 0 else 'r'}_lower", lo[0], lo[1], wall_lo,
                           stuff="wall"))
        desc.add_part(Part(f"wall_{'l' if s > 0 else 'r'}_upper", hi[0], hi[1], wall_hi,
                           stuff="wall"))
    c = G.quad([(x0, -yw, H), (x1, -yw, H), (x1, yw, H), (x0, yw, H)])
    desc.add_part(Part("ceiling", c[0], c[1], ceiling, stuff="ceiling"))
    back = G.quad([(x0, -yw, 0.0), (x0, yw, 0.0), (x0, yw, H), (x0, -yw, H)])
    desc.add_part(Part("entrance_closure", back[0], back[1], Material("diffuse", (0.05,) * 3),
                       stuff="wall"))

    # exit portal: daylight seen through the opening: sky (upper part, exit luminance) over
    # bright sunlit surroundings (lower part, 60 % of it)
    z_split = 0.45 * H
    for nm, za, zb, rel in (("sky", z_split, H + 0.5, 1.0), ("ground", -0.2, z_split, 0.6)):
        pq = G.quad([(x1 + 0.5, yw + 0.5, zb), (x1 + 0.5, -yw - 0.5, zb),
                     (x1 + 0.5, -yw - 0.5, za), (x1 + 0.5, yw + 0.5, za)])
        if G.face_normals(pq[0], pq[1])[0][0] > 0:
            pq = (pq[0], pq[1][:, ::-1], pq[2])
        # an opening, not a surface: it reflects nothing (albedo 0, also in the uniform truth)
        desc.add_part(Part(f"exit_portal_{nm}", pq[0], pq[1],
                           Material("diffuse", (0.0, 0.0, 0.0)), stuff="exit portal",
                           emission=Emission("glare", rel * tu["exit_luminance_cd_m2"], "D65",
                                             "exit portal")))

    # luminaires: housings + downward lenses, one emitter per row
    n_rows = tu["lamp_rows"]
    ys = [0.0] if n_rows == 1 else list(np.linspace(-hw / 2, hw / 2, n_rows))
    xs = np.arange(x0 + 2.0, x1 - 3.0, tu["lamp_spacing_m"])
    xs = xs[xs > -15.0]  # from the ego start (not the current position): stable part count
    zl = H - 0.125  # 5 mm below the housing's lower face (no coplanar surfaces)
    housings = []
    for k, y in enumerate(ys):
        for j, x in enumerate(xs):
            # one emitter per luminaire, so that emitter sampling can favour the near ones
            q = G.quad([(x - 0.75, y - 0.175, zl), (x - 0.75, y + 0.175, zl),
                        (x + 0.75, y + 0.175, zl), (x + 0.75, y - 0.175, zl)])
            if G.face_normals(q[0], q[1])[0][2] > 0:
                q = (q[0], q[1][:, ::-1], q[2])
            desc.add_part(Part(f"tunnel_lamp_{k}_{j:03d}", q[0], q[1],
                               Material("diffuse", (0.8, 0.8, 0.8)), stuff="tunnel lamp",
                               emission=Emission("glare", tu["lamp_luminance_cd_m2"],
                                                 tu["lamp_spd"], "tunnel lamp")))
            housings.append(G.box((1.6, 0.45, 0.12), (x, y, H - 0.06 + 0.001)))
    if housings:
        desc.add_part(Part("tunnel_lamp_housings", *G.concat(housings)[:2],
                           Material("diffuse", (0.3, 0.3, 0.3)), stuff="tunnel lamp"))

    R.add_traffic(desc, recipe, rng, t, recipe["lights"]["beams"])
    R.add_ego_headlamps(desc, recipe, t)
    R.add_pedestrians(desc, recipe, rng, t, hw + rd["shoulder_m"] / 2, WALKWAY_H)
    R.add_signs(desc, recipe, rng, yw - 0.6, 3.4, False, recipe["lights"]["sign_luminance_cd_m2"])
    R.add_signals(desc, recipe, rng, list(R.lane_centres(recipe)), H - 0.9, False,
                  hanger_m=0.44)
    R.add_checker(desc, recipe, hw + rd["shoulder_m"] * 0.5, WALKWAY_H)
    if recipe["sun"]["enabled"]:  # seen through the exit: in front of the portal backdrop
        d = sun_direction(recipe["sun"]["elevation_deg"], recipe["sun"]["azimuth_deg"])
        add_sun(desc, recipe, (x1 + 0.5 - cam_x) / max(d[0], 1e-3))
    desc.meta = {"exit_x_m": x1, "tunnel_height_m": H, "wall_y_m": yw}
    return desc
