"""Shared road-scene pieces: road surface, lane markings and lane lines, traffic layout and
kinematics, the ego camera, pedestrians, signs, signals and the colour checker.

Lane layout: ``road.lanes`` lanes of ``lane_width_m``; lane 0 is the rightmost (most negative
``y``). On a bidirectional road the right ``ceil(n/2)`` lanes carry the ego direction (+x) and
the others oncoming traffic (right-hand traffic). Markings are 3 mm thick quads 3 mm above the
road (so they never z-fight with it): solid edge lines, dashed lane lines (dash/gap fixed in
world coordinates so they stay put across frames), a dashed centre line.

Kinematics: the layout (lanes, start distances, speeds, colours) is drawn once from the seed;
frame ``k`` is the state at ``t = k / fps`` (constant speeds), so track ids are stable.
"""

from __future__ import annotations

import numpy as np

from simgen.render.scenes import geometry as G
from simgen.render.scenes.model import CameraPose, Material, Part, SceneDescription, SpotLight
from simgen.render.scenes.objects import (
    SIGN_TEXTS,
    VEHICLE_DIMS,
    add_colour_checker,
    add_pedestrian,
    add_traffic_light,
    add_traffic_sign,
    add_vehicle,
    low_beam_pattern,
)

MARKING_Z = 0.003  # m above the road plane


def lane_centres(recipe: dict) -> np.ndarray:
    n, w = recipe["road"]["lanes"], recipe["road"]["lane_width_m"]
    return -n * w / 2.0 + (np.arange(n) + 0.5) * w


def ego_lanes(recipe: dict) -> tuple[list, list]:
    """(lanes in the ego direction, oncoming lanes) as lane indices."""
    n = recipe["road"]["lanes"]
    if not recipe["road"]["bidirectional"] or n == 1:
        return list(range(n)), []
    k = (n + 1) // 2
    return list(range(k)), list(range(k, n))


def half_width(recipe: dict) -> float:
    return recipe["road"]["lanes"] * recipe["road"]["lane_width_m"] / 2.0


def ego_x(recipe: dict, t: float) -> float:
    return recipe["camera"]["speed_mps"] * t


def new_description(recipe: dict, scene: str, frame_index: int,
                    lateral_offset_m: float = 0.0) -> SceneDescription:
    """The :class:`SceneDescription` every builder starts from: time ``frame_index / fps``, the
    recipe's render settings, the camera pose (shifted right by ``lateral_offset_m`` for the
    stereo view) and the ego velocity."""
    fps = recipe["camera"]["fps"]
    t = frame_index / fps
    desc = SceneDescription(scene=scene, time_s=t, fps=fps,
                            uniform_fill_cd_m2=recipe["render"]["uniform_fill_cd_m2"],
                            max_depth=recipe["render"]["max_depth"],
                            spectral=recipe["render"]["spectral"],
                            denoiser=recipe["render"]["denoiser"],
                            glossy_selection=recipe["render"]["glossy_selection"])
    desc.camera = camera_pose(recipe, t, lateral_offset_m)
    desc.ego_velocity_mps = (recipe["camera"]["speed_mps"], 0.0, 0.0)
    return desc


def camera_pose(recipe: dict, t: float, lateral_offset_m: float = 0.0) -> CameraPose:
    """Ego camera at the centre of lane ``camera.lane`` (plus ``lateral_offset_m`` to the right,
    used for the right camera of a stereo pair), ``camera.height_m`` above the road, pitched
    ``camera.pitch_deg`` (positive up)."""
    cam = recipe["camera"]
    p = np.radians(cam["pitch_deg"])
    y = lane_centres(recipe)[cam["lane"]] - lateral_offset_m
    pos = np.array([ego_x(recipe, t), y, cam["height_m"]])
    fwd = np.array([np.cos(p), 0.0, np.sin(p)])
    up = np.array([-np.sin(p), 0.0, np.cos(p)])
    return CameraPose(pos, fwd, up, cam["fov_x_deg"])


def add_road(desc: SceneDescription, recipe: dict, x0: float, x1: float, road_material: Material,
             lanes_from_x: float) -> None:
    """Road surface (stuff ``road``), markings (stuff ``lane marking``) and the lane lines used
    for the lane labels (boundary centre lines sampled every 0.5 m from ``lanes_from_x``)."""
    rd = recipe["road"]
    hw = half_width(recipe)
    q = G.quad([(x0, -hw, 0.0), (x1, -hw, 0.0), (x1, hw, 0.0), (x0, hw, 0.0)])
    desc.add_part(Part("road", q[0], q[1], road_material, stuff="road"))
    n, w, mw = rd["lanes"], rd["lane_width_m"], rd["marking_width_m"]
    same, opp = ego_lanes(recipe)
    period = rd["dash_m"] + rd["gap_m"]
    quads, lane_id = [], 0
    for k in range(n + 1):
        yb = -hw + k * w
        if k == 0:
            yb += mw / 2 + 0.1
        elif k == n:
            yb -= mw / 2 + 0.1
        solid = k in (0, n)
        kind = "solid" if solid else ("centre" if (opp and k == len(same)) else "dashed")
        if solid:
            segs = [(x0, x1)]
        else:
            k0 = int(np.floor(x0 / period))
            segs = [(j * period, j * period + rd["dash_m"]) for j in range(k0, int(x1 / period) + 1)]
            segs = [(max(a, x0), min(b, x1)) for a, b in segs if b > x0 and a < x1]
        for a, b in segs:
            c = np.array([(a, yb - mw / 2, MARKING_Z), (b, yb - mw / 2, MARKING_Z),
                          (b, yb + mw / 2, MARKING_Z), (a, yb + mw / 2, MARKING_Z)])
            quads.append((lane_id, c))
        xs = np.arange(lanes_from_x, x1, 0.5)
        pts = np.stack([xs, np.full_like(xs, yb), np.full_like(xs, MARKING_Z)], 1)
        desc.lanes.append({"id": lane_id, "type": kind, "points": pts})
        lane_id += 1
    vs, fs = [], []
    for i, (_, c) in enumerate(quads):
        vs.append(c)
        fs.append(np.array([[0, 1, 2], [0, 2, 3]]) + 4 * i)
    mat = Material("diffuse", (rd["marking_albedo"],) * 3)
    desc.add_part(Part("lane_markings", np.vstack(vs), np.vstack(fs), mat, stuff="lane marking"))
    desc.lane_marking_quads = [{"lane": lid, "corners": c} for lid, c in quads]


def _draw_layout(recipe: dict, rng: np.random.Generator) -> list:
    """The seed-determined traffic layout: [{kind, lane, d0, speed, oncoming}]."""
    tr = recipe["traffic"]
    same, opp = ego_lanes(recipe)
    kinds = ["truck"] * tr["trucks"] + ["bus"] * tr["buses"] + ["car"] * tr["cars"]
    placed = {ln: [] for ln in range(recipe["road"]["lanes"])}
    out = []
    ego_lane = recipe["camera"]["lane"]
    for kind in kinds:
        L = VEHICLE_DIMS[kind][0]
        oncoming = bool(opp) and rng.random() < tr["oncoming_fraction"]
        lanes = opp if oncoming else same
        for _ in range(60):
            lane = int(lanes[rng.integers(len(lanes))])
            lo = tr["min_distance_m"] + (L / 2 if lane == ego_lane else 0.0)
            d0 = float(rng.uniform(lo, max(tr["max_distance_m"], lo + 1.0)))
            if all(abs(d0 - d) > (L + l2) / 2 + 4.0 for d, l2 in placed[lane]):
                break
        else:
            continue
        placed[lane].append((d0, L))
        v = max(0.0, tr["speed_mps"] + float(rng.uniform(-1, 1)) * tr["speed_jitter_mps"])
        out.append({"kind": kind, "lane": lane, "d0": d0, "speed": v, "oncoming": oncoming})
    return out


def add_traffic(desc: SceneDescription, recipe: dict, rng: np.random.Generator, t: float,
                beams: bool) -> None:
    """Vehicles at time ``t`` (layout from ``rng``); oncoming headlamps face the camera."""
    lt = recipe["lights"]
    head = {"luminance_cd_m2": lt["headlamp_luminance_cd_m2"], "radius_m": lt["headlamp_radius_m"],
            "spd": lt["headlamp_spd"], "intensity_cd": lt["headlamp_intensity_cd"],
            "group": "glare"}
    tail = {"luminance_cd_m2": lt["tail_luminance_cd_m2"], "group": "ambient"}
    yc = lane_centres(recipe)
    layout = _draw_layout(recipe, rng)
    for i, v in enumerate(layout):
        sub = np.random.default_rng(rng.integers(2**32))
        sgn = -1.0 if v["oncoming"] else 1.0
        x = v["d0"] + sgn * v["speed"] * t
        yaw = np.pi if v["oncoming"] else 0.0
        T = G.pose(yaw, (x, yc[v["lane"]] + float(sub.uniform(-0.2, 0.2)), 0.0))
        add_vehicle(desc, v["kind"], T, sub, (sgn * v["speed"], 0.0, 0.0), head, tail, beams,
                    f"{v['kind']}{i:02d}")


def add_ego_headlamps(desc: SceneDescription, recipe: dict, t: float) -> None:
    """Ego low beams (spot emitters, ambient group: they light the road, the camera never sees
    them directly) 1.8 m ahead of the camera, 0.7 m off centre, 0.65 m high."""
    lt = recipe["lights"]
    if not recipe["camera"]["headlamps"] or lt["headlamp_intensity_cd"] <= 0:
        return
    cam = camera_pose(recipe, t)
    pitch = np.radians(0.57)
    d = np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
    for k, s in enumerate((-1, 1)):
        p = np.array([cam.position[0] + 1.8, cam.position[1] + s * 0.7, 0.65])
        desc.spots.append(SpotLight(f"ego_beam{k}", p, d, np.array([0, 0, 1.0]),
                                    lt["headlamp_intensity_cd"], lt["headlamp_spd"], "ambient",
                                    35.0, low_beam_pattern(), "ego headlamp beam"))


def add_pedestrians(desc: SceneDescription, recipe: dict, rng: np.random.Generator, t: float,
                    y_walk: float, z_walk: float) -> None:
    """Pedestrians walking at 1.2-1.6 m/s along +-x on the walkway at lateral ``y_walk``."""
    tr = recipe["traffic"]
    for i in range(tr["pedestrians"]):
        lo = tr["min_distance_m"]
        d0 = float(rng.uniform(lo, max(min(tr["max_distance_m"], 80.0), lo + 1.0)))
        v = float(rng.uniform(1.2, 1.6)) * (1 if rng.random() < 0.5 else -1)
        side = 1.0 if rng.random() < 0.3 else -1.0
        x = d0 + v * t
        phase = float(rng.uniform(0, 2 * np.pi)) + 2 * np.pi * abs(v) * t / 1.5
        T = G.pose(0.0 if v > 0 else np.pi, (x, side * abs(y_walk), z_walk))
        add_pedestrian(desc, T, np.random.default_rng(rng.integers(2**32)), (v, 0.0, 0.0), phase,
                       f"person{i:02d}")


def add_signs(desc: SceneDescription, recipe: dict, rng: np.random.Generator, y_side: float,
              mount_height_m: float, pole: bool, illuminated_cd_m2: float) -> None:
    tr = recipe["traffic"]
    kinds = list(SIGN_TEXTS)
    for i in range(tr["signs"]):
        kind = kinds[int(rng.integers(len(kinds)))]
        texts = SIGN_TEXTS[kind]
        text = texts[int(rng.integers(len(texts)))]
        lo = tr["min_distance_m"] + 5.0
        d = float(rng.uniform(lo, max(tr["max_distance_m"], lo + 1.0)))
        side = -1.0 if rng.random() < 0.75 else 1.0
        T = G.pose(np.pi, (d, side * abs(y_side), 0.0))
        add_traffic_sign(desc, T, kind, text, 0.9 if kind != "info" else 1.0, mount_height_m,
                         pole, f"sign{i:02d}", illuminated_cd_m2)


def add_signals(desc: SceneDescription, recipe: dict, rng: np.random.Generator, ys: list,
                mount_height_m: float, pole: bool, hanger_m: float = 0.0) -> None:
    tr = recipe["traffic"]
    lum = recipe["lights"]["traffic_light_luminance_cd_m2"]
    for i in range(tr["traffic_lights"]):
        lo = tr["min_distance_m"] + 10.0
        d = float(rng.uniform(lo, max(tr["max_distance_m"], lo + 1.0)))
        y = ys[int(rng.integers(len(ys)))]
        state = ("red", "amber", "green")[int(rng.integers(3))]
        T = G.pose(np.pi, (d, y, 0.0))
        add_traffic_light(desc, T, state, lum, mount_height_m, pole, f"signal{i:02d}", hanger_m)


def add_checker(desc: SceneDescription, recipe: dict, y_side: float, z_base: float) -> None:
    cc = recipe["colour_checker"]
    if not cc["enabled"]:
        return
    side = -1.0 if cc["side"] == "right" else 1.0
    y = side * abs(y_side)
    cam_y = lane_centres(recipe)[recipe["camera"]["lane"]]
    yaw = float(np.arctan2(cam_y - y, -cc["distance_m"]))  # face the ego start position
    T = G.pose(yaw, (cc["distance_m"], y, z_base))
    add_colour_checker(desc, T, cc["width_m"], "checker", cc["height_m"])


def seed_rng(seed: int, scene: str) -> np.random.Generator:
    """The layout generator of a scene: depends on the seed and scene name only (not on the
    frame index), so every frame of a sequence shares one layout."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, sum(map(ord, scene))])
