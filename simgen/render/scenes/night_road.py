"""Night-road scene: an unlit-sky rural/suburban road with street lamps, oncoming traffic with
low-beam headlamps, preceding traffic with tail lights, pedestrians on the verge, pole-mounted
signs and signals, an optional wet (specular) road surface and a colour checker on the verge.

Photometry: road-surface luminance ~0.5-2 cd/m^2 under street lighting (EN 13201-2 classes
M1-M5: 0.5-2 cd/m^2 average), luminaires of ``night_road.lamp_luminance_cd_m2`` (1e4-1e5 cd/m^2),
oncoming headlamps seen head-on 1e5-1e7 cd/m^2, night sky glow ``sky_luminance_cd_m2``
(~1e-3 rural to ~0.1 urban). A wet road is modelled as a dark diffuse base (the water film
roughly halves the diffuse reflectance) under a smooth dielectric coat (GGX alpha 0.03, n = 1.5
as a stand-in for the water/asphalt interface), which produces the elongated headlamp and
street-lamp reflections.

Hazard staging (``[hazard]``, on in ``scenes/night_road.toml``): the scenario of veiling glare
from oncoming headlamps hiding what is near them (e.g. CIE 31-1976 "Glare and uniformity in road
lighting installations"; the disability-glare / veiling-luminance model of Stiles & Holladay,
CIE 146:2002). One oncoming vehicle is placed ``oncoming_distance_m`` ahead of the ego start in
the nearest oncoming lane, closing at ``oncoming_speed_mps``; the random traffic keeps to
``traffic.min_distance_m`` and beyond, so with that set larger the staged headlamps are in clear
view. A pedestrian walks on the oncoming-side verge ``pedestrian_gap_m`` nearer than the
vehicle's front, and a sign stands ``sign_gap_m`` beyond it on the same side: both sit in the
headlamps' veil.
"""

from __future__ import annotations

import numpy as np

from simgen.render.scenes import geometry as G
from simgen.render.scenes import road as R
from simgen.render.scenes.model import EnvLight, Material, Part, SceneDescription
from simgen.render.scenes.objects import (
    VEHICLE_DIMS,
    add_pedestrian,
    add_street_lamp,
    add_traffic_sign,
    add_vehicle,
)
from simgen.render.scenes.sun import add_sun


def build(recipe: dict, frame_index: int = 0, seed: int = 0,
          lateral_offset_m: float = 0.0) -> SceneDescription:
    """Night-road scene at frame ``frame_index`` of the layout drawn from ``seed``."""
    nr, rd = recipe["night_road"], recipe["road"]
    rng = R.seed_rng(seed, "night_road")
    desc = R.new_description(recipe, "night_road", frame_index, lateral_offset_m)
    t = desc.time_s
    cam_x = desc.camera.position[0]
    x0, x1 = -50.0, rd["length_m"]
    hw = R.half_width(recipe)
    road_mat = (Material("plastic", (rd["albedo"] * 0.5,) * 3, alpha=0.03) if rd["wet"]
                else Material("diffuse", (rd["albedo"],) * 3))
    R.add_road(desc, recipe, x0, x1, road_mat, lanes_from_x=cam_x + 1.0)
    verge = Material("diffuse", (nr["verge_albedo"] * 0.8, nr["verge_albedo"],
                                 nr["verge_albedo"] * 0.6))
    vw = max(rd["shoulder_m"], 0.5) + 25.0
    for s in (-1, 1):
        yi, yo = s * hw, s * (hw + vw)
        q = G.quad([(x0, yi, 0.0), (x1, yi, 0.0), (x1, yo, 0.0), (x0, yo, 0.0)])
        if G.face_normals(q[0], q[1])[0][2] < 0:
            q = (q[0], q[1][:, ::-1], q[2])
        desc.add_part(Part(f"verge_{'l' if s > 0 else 'r'}", q[0], q[1], verge, stuff="verge"))
    # a dark tree line / embankment far on both sides closes the view
    for s in (-1, 1):
        yb = s * (hw + vw)
        q = G.quad([(x0, yb, 0.0), (x1, yb, 0.0), (x1, yb, 8.0), (x0, yb, 8.0)])
        desc.add_part(Part(f"treeline_{'l' if s > 0 else 'r'}", q[0], q[1],
                           Material("diffuse", (0.03, 0.04, 0.03)), stuff="vegetation"))
    # street lamps (glare group); the arm reaches over the road
    sides = (-1, 1) if nr["lamps_both_sides"] else (-1,)
    y_pole = hw + max(rd["shoulder_m"], 0.5)
    k = 0
    for s in sides:
        x = x0 + (0.0 if s < 0 else nr["lamp_spacing_m"] / 2)
        while x < x1 - 1.0:
            if x > -30.0:  # from the ego start: the same parts in every frame
                T = G.pose(0.0 if s < 0 else 3.141592653589793, (x, s * y_pole, 0.0))
                add_street_lamp(desc, T, nr["lamp_height_m"], nr["lamp_arm_m"],
                                nr["lamp_luminance_cd_m2"], nr["lamp_spd"], f"street_lamp{k:02d}")
                k += 1
            x += nr["lamp_spacing_m"]
    if nr["sky_luminance_cd_m2"] > 0:
        desc.envs.append(EnvLight("sky", nr["sky_luminance_cd_m2"], "D65"))
    R.add_traffic(desc, recipe, rng, t, recipe["lights"]["beams"])
    R.add_ego_headlamps(desc, recipe, t)
    R.add_pedestrians(desc, recipe, rng, t, hw + max(rd["shoulder_m"], 0.5) / 2 + 0.6, 0.0)
    R.add_signs(desc, recipe, rng, hw + max(rd["shoulder_m"], 0.5) + 0.2, 2.2, True,
                recipe["lights"]["sign_luminance_cd_m2"])
    R.add_signals(desc, recipe, rng, [-(hw + 0.6), hw + 0.6], 3.6, True)
    R.add_checker(desc, recipe, hw + max(rd["shoulder_m"], 0.5) + 0.9, 0.0)
    hz = _add_hazard(desc, recipe, seed, t, hw)
    add_sun(desc, recipe)
    desc.meta = {"street_lamps": k, "hazard": hz}
    return desc


def _add_hazard(desc: SceneDescription, recipe: dict, seed: int, t: float, hw: float):
    """The staged oncoming vehicle, pedestrian and sign (module docstring); their names."""
    hz = recipe["hazard"]
    if not hz["enabled"]:
        return None
    same, opp = R.ego_lanes(recipe)
    lanes = opp or same
    lane = min(lanes, key=lambda ln: abs(ln - recipe["camera"]["lane"]))
    y = float(R.lane_centres(recipe)[lane])
    oncoming = bool(opp)
    sgn = -1.0 if oncoming else 1.0
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 4242])
    kind, v = hz["oncoming_kind"], hz["oncoming_speed_mps"]
    x = hz["oncoming_distance_m"] + sgn * v * t
    lt = recipe["lights"]
    head = {"luminance_cd_m2": lt["headlamp_luminance_cd_m2"], "radius_m": lt["headlamp_radius_m"],
            "spd": lt["headlamp_spd"], "intensity_cd": lt["headlamp_intensity_cd"],
            "group": "glare"}
    tail = {"luminance_cd_m2": lt["tail_luminance_cd_m2"], "group": "ambient"}
    T = G.pose(np.pi if oncoming else 0.0, (x, y, 0.0))
    add_vehicle(desc, kind, T, rng, (sgn * v, 0.0, 0.0), head, tail, lt["beams"],
                f"hazard_{kind}")
    out = {"vehicle": f"hazard_{kind}", "lane": lane}
    front0 = hz["oncoming_distance_m"] - sgn * VEHICLE_DIMS[kind][0] / 2
    side = 1.0 if (oncoming or y > 0) else -1.0
    y_verge = side * (hw + max(recipe["road"]["shoulder_m"], 0.5) / 2 + 0.6)
    if hz["pedestrian"]:
        vp = -1.3  # walking towards the ego along the verge
        xp = front0 - hz["pedestrian_gap_m"] + vp * t
        Tp = G.pose(np.pi, (xp, y_verge, 0.0))
        add_pedestrian(desc, Tp, np.random.default_rng(rng.integers(2**32)), (vp, 0.0, 0.0),
                       2 * np.pi * abs(vp) * t / 1.5, "hazard_person")
        out["pedestrian"] = "hazard_person"
    if hz["sign"]:
        ys = side * (hw + max(recipe["road"]["shoulder_m"], 0.5) + 0.2)
        Ts = G.pose(np.pi, (front0 + hz["sign_gap_m"], ys, 0.0))
        add_traffic_sign(desc, Ts, "warning", "!", 0.9, 2.2, True, "hazard_sign",
                         recipe["lights"]["sign_luminance_cd_m2"])
        out["sign"] = "hazard_sign"
    return out
