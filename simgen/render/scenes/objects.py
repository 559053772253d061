"""Procedural scene objects: vehicles (car, bus, truck), pedestrians, traffic signs with glyph
textures, traffic lights, street lamps, the colour-checker chart and the headlamp beam pattern.

Every builder takes a :class:`~simgen.render.scenes.model.SceneDescription`, a 4x4 pose (object local
frame: ``x`` forward, ``y`` left, ``z`` up, origin on the ground) and appends parts, emitters and
an instance. Dimensions are typical values (car 4.5 x 1.8 x 1.45 m; city bus 12 x 2.55 x 3.2 m, EU
Directive 96/53/EC maxima; rigid truck 9.5 x 2.5 x 3.9 m; pedestrian 1.75 m).

Photometric defaults (recipes override them):

* headlamp hot spot seen head-on: luminance 1e5-1e7 cd/m^2 (the luminous image of the source in
  the optic) over a small aperture, so that the intensity towards an oncoming driver,
  ``I = L * A``, is of the order of the UN ECE R112 glare-zone values (a few hundred to ~2000 cd);
* the headlamp *beam* that lights the road is a separate spot emitter with a passing-beam pattern
  (:func:`low_beam_pattern`, peak ~2e4 cd);
* tail (position) lamps: red LED, ~1e3 cd/m^2 over 0.03 m^2 (UN ECE R7: 4-17 cd per lamp is
  met at about 500 cd/m^2 over that area; brake lamps are brighter);
* traffic signals: 200 mm lens, ~1e4 cd/m^2 (EN 12368 class 2 on-axis intensity 200-400 cd);
* street-lamp luminaire: 1e4-1e5 cd/m^2 over the lower face of the head.
"""

from __future__ import annotations

import cv2
import numpy as np

from simgen.render.scenes import geometry as G
from simgen.render.scenes.model import Emission, Material, Part, SceneDescription, SpotLight
from simgen.render.scenes.spectra import CHECKER_NAMES, checker_reflectance_spectra, checker_rgb


def _add(desc: SceneDescription, name: str, mesh, material: Material, iid: int,
         emission: Emission | None = None, stuff: str = "") -> Part:
    v, f = mesh[0], mesh[1]
    uv = mesh[2] if len(mesh) > 2 else None
    return desc.add_part(Part(name=name, vertices=np.asarray(v, float),
                              faces=np.asarray(f, np.int64), material=material, uv=uv,
                              emission=emission, instance_id=iid, stuff=stuff))


def _tf(mesh, T):
    out = list(mesh)
    out[0] = G.transform(mesh[0], T)
    return tuple(out)


# ----------------------------------------------------------------------------------------------
# headlamp beam


def low_beam_pattern(n: int = 96, cutoff_deg: float = 35.0, traffic: str = "right") -> np.ndarray:
    """Relative luminous-intensity table (n x n, peak 1) of a passing (low) beam in the layout
    Mitsuba's ``spot`` emitter expects for its projected ``texture``: texel ``(row, col)`` covers
    the direction with ``tan(left angle) = (2 (col + 0.5) / n - 1) tan(cutoff)`` and
    ``tan(up angle) = (2 (row + 0.5) / n - 1) tan(cutoff)`` in the lamp frame (``x`` left,
    ``y`` up, ``z`` along the beam).

    Shape after UN ECE Regulation No. 112 (passing beam, Annex 3/4): a sharp horizontal cut-off
    0.57 deg below the horizon (the 1 % down-aim) on the oncoming-traffic side and a 15 deg
    "elbow" rising towards the kerb side, capped 1 deg above the horizon; the hot spot ~2 deg
    towards the kerb and ~1.5 deg down (75R/50R region), a broad foreground spread, and 2 % of the
    peak in the glare zone above the cut-off (B50L: <= 350-625 cd for a ~2e4 cd peak). The lobes
    are Gaussians (a common smooth stand-in for measured isocandela tables, cf. the cos^n falloff
    of simple spot models); this is an approximation, not type-approval photometry.
    """
    t = np.tan(np.radians(cutoff_deg))
    c = (2.0 * (np.arange(n) + 0.5) / n - 1.0) * t
    left = np.degrees(np.arctan(c))[None, :]
    up = np.degrees(np.arctan(c))[:, None]
    kerb = -left if traffic == "right" else left  # degrees towards the kerb side
    cut = np.where(kerb <= 0.0, -0.57, np.minimum(-0.57 + np.tan(np.radians(15.0)) * kerb, 1.0))
    main = np.exp(-0.5 * ((kerb - 2.0) / 9.0) ** 2 - 0.5 * ((up + 1.5) / 2.2) ** 2)
    spread = 0.12 * np.exp(-0.5 * (kerb / 28.0) ** 2 - 0.5 * ((up + 4.0) / 5.0) ** 2)
    below = np.clip(main + spread, 0.0, 1.0)
    s = np.clip((cut - up) / 0.3 + 0.5, 0.0, 1.0)  # 0.3 deg wide cut-off transition
    s = s * s * (3.0 - 2.0 * s)
    pat = below * s + 0.02 * (1.0 - s) * np.exp(-0.5 * (kerb / 20.0) ** 2)
    r = np.sqrt(left**2 + up**2) / cutoff_deg
    pat *= np.clip((1.0 - r) / 0.15, 0.0, 1.0)  # taper to zero inside the spot cone
    return (pat / pat.max()).astype(np.float32)


# ----------------------------------------------------------------------------------------------
# vehicles

VEHICLE_DIMS = {  # length, width, height, wheel radius (m)
    "car": (4.5, 1.8, 1.45, 0.32),
    "bus": (12.0, 2.55, 3.2, 0.5),
    "truck": (9.5, 2.5, 3.9, 0.5),
}

_BODY_COLOURS = [(0.6, 0.6, 0.62), (0.05, 0.05, 0.06), (0.5, 0.04, 0.03), (0.05, 0.1, 0.35),
                 (0.75, 0.75, 0.72), (0.3, 0.3, 0.3), (0.55, 0.4, 0.08), (0.1, 0.25, 0.1)]


def add_vehicle(desc: SceneDescription, kind: str, T: np.ndarray, rng: np.random.Generator,
                velocity_mps, headlamps: dict, tail: dict, beams: bool, name: str) -> int:
    """Append a vehicle of ``kind`` ('car', 'bus', 'truck') at pose ``T`` (local frame: x
    forward). ``headlamps``: {"luminance_cd_m2", "radius_m", "spd", "intensity_cd", "group"};
    ``tail``: {"luminance_cd_m2", "group"}. Returns the vehicle's instance id; each tail lamp is
    its own ``tail light`` instance whose ``parent`` is the vehicle."""
    L, W, H, rw = VEHICLE_DIMS[kind]
    iid = desc.new_instance(kind, name, velocity_mps)
    paint = Material("plastic", _BODY_COLOURS[int(rng.integers(len(_BODY_COLOURS)))], alpha=0.15)
    glass = Material("plastic", (0.015, 0.017, 0.02), alpha=0.05)
    rubber = Material("diffuse", (0.03, 0.03, 0.03))
    body, windows = [], []
    if kind == "car":
        body.append(G.box((L, W, 0.65), (0.0, 0.0, 0.3 + 0.325)))
        windows.append(G.box((2.3, W - 0.12, 0.45), (-0.25, 0.0, 0.95 + 0.225)))
        body.append(G.box((2.0, W - 0.16, 0.06), (-0.3, 0.0, H - 0.03)))
        front_z, tail_z, lamp_y = 0.72, 0.85, W / 2 - 0.3
    elif kind == "bus":
        body.append(G.box((L, W, H - 0.3), (0.0, 0.0, 0.3 + (H - 0.3) / 2)))
        windows.append(G.box((L - 1.2, W + 0.02, 1.2), (-0.3, 0.0, 1.95)))
        windows.append(G.box((0.04, W - 0.3, 1.3), (L / 2 + 0.01, 0.0, 2.0)))
        front_z, tail_z, lamp_y = 0.8, 1.0, W / 2 - 0.35
    else:  # truck: cab + cargo box
        cab_l = 2.3
        body.append(G.box((cab_l, W, 2.5), (L / 2 - cab_l / 2, 0.0, 0.5 + 1.25)))
        windows.append(G.box((0.04, W - 0.3, 0.9), (L / 2 + 0.01, 0.0, 2.4)))
        body.append(G.box((L - cab_l - 0.2, W, 2.8), (-(cab_l + 0.2) / 2, 0.0, 1.1 + 1.4)))
        front_z, tail_z, lamp_y = 0.75, 1.0, W / 2 - 0.3
    axles = [L / 2 - 0.9, -L / 2 + 1.0] if kind == "car" else [L / 2 - 1.5, -L / 2 + 2.2]
    wheels = [G.cylinder(rw, 0.25, (ax, s * (W / 2 - 0.15), rw), axis="y", sections=12)
              for ax in axles for s in (-1, 1)]
    _add(desc, f"{name}_body", _tf(G.concat(body), T), paint, iid)
    _add(desc, f"{name}_windows", _tf(G.concat(windows), T), glass, iid)
    _add(desc, f"{name}_wheels", _tf(G.concat(wheels), T), rubber, iid)
    # headlamp housings (non-emissive) and hot spots (emissive), both on the front face
    front = L / 2 + 0.006
    housings = [G.disk(0.09, (front, s * lamp_y, front_z), (1, 0, 0)) for s in (-1, 1)]
    _add(desc, f"{name}_headlamp_housing", _tf(G.concat(housings), T),
         Material("diffuse", (0.6, 0.6, 0.6)), iid)
    r = headlamps["radius_m"]
    spots = [G.disk(r, (front + 0.003, s * lamp_y, front_z), (1, 0, 0)) for s in (-1, 1)]
    em = Emission(headlamps["group"], headlamps["luminance_cd_m2"], headlamps["spd"], "headlamp")
    _add(desc, f"{name}_headlamps", _tf(G.concat(spots), T), Material("diffuse", (0.8,) * 3),
         iid, em)
    if beams and headlamps["intensity_cd"] > 0:
        R = T[:3, :3]
        pitch = np.radians(0.57)  # 1 % down-aim (UN ECE R48 6.2.6.1)
        d_local = np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
        for k, s in enumerate((-1, 1)):
            p = G.transform(np.array([[front + 0.05, s * lamp_y, front_z]]), T)[0]
            desc.spots.append(SpotLight(
                name=f"{name}_beam{k}", position=p, direction=R @ d_local, up=R @ [0, 0, 1.0],
                intensity_cd=headlamps["intensity_cd"], spd=headlamps["spd"],
                group=headlamps["group"], cutoff_deg=35.0, pattern=low_beam_pattern()))
    # tail lamps: own instances
    for k, s in enumerate((-1, 1)):
        tid = desc.new_instance("tail light", f"{name}_tail{k}", velocity_mps, parent=iid)
        y0, z0, back = s * lamp_y, tail_z, -L / 2 - 0.006
        c = [(back, y0 + 0.13, z0 - 0.06), (back, y0 - 0.13, z0 - 0.06),
             (back, y0 - 0.13, z0 + 0.06), (back, y0 + 0.13, z0 + 0.06)]
        q = G.quad(c)
        ok = G.face_normals(q[0], q[1])[0][0] < 0  # must face backwards (-x local)
        if not ok:
            q = (q[0], q[1][:, ::-1], q[2])
        em_t = Emission(tail["group"], tail["luminance_cd_m2"], "LED_red", "tail light")
        _add(desc, f"{name}_tail{k}", _tf(q, T), Material("diffuse", (0.4, 0.03, 0.03)), tid,
             em_t)
        # a thin red housing block so the lamp has a visible extent from the side as well
        hb = G.box((0.05, 0.26, 0.12), (-L / 2 + 0.02, y0, z0))
        _add(desc, f"{name}_tail{k}_housing", _tf(hb, T), Material("plastic", (0.3, 0.02, 0.02)),
             tid)
    return iid


# ----------------------------------------------------------------------------------------------
# pedestrians


def add_pedestrian(desc: SceneDescription, T: np.ndarray, rng: np.random.Generator,
                   velocity_mps, phase_rad: float, name: str) -> int:
    """A 1.75 m pedestrian (legs, torso, arms, head) walking along local +x; ``phase_rad`` is
    the gait phase (legs and arms swing +-25 deg sinusoidally)."""
    iid = desc.new_instance("person", name, velocity_mps)
    cloth = Material("diffuse", tuple(float(v) for v in rng.uniform(0.05, 0.5, 3)))
    skin = Material("diffuse", (0.45, 0.3, 0.22))
    legs, upper = [], []
    swing = np.radians(25.0) * np.sin(phase_rad)
    for s, sgn in ((-1, 1), (1, -1)):
        v, f = G.box((0.13, 0.13, 0.85), (0.0, 0.0, -0.425))
        Tl = G.pose(0.0, (0.0, s * 0.1, 0.88), pitch_rad=sgn * swing)
        legs.append((G.transform(v, Tl), f))
        v, f = G.box((0.09, 0.09, 0.6), (0.0, 0.0, -0.3))
        Ta = G.pose(0.0, (0.0, s * 0.27, 1.45), pitch_rad=-sgn * swing)
        upper.append((G.transform(v, Ta), f))
    upper.append(G.box((0.24, 0.42, 0.6), (0.0, 0.0, 1.18)))
    _add(desc, f"{name}_legs", _tf(G.concat(legs), T), Material("diffuse", (0.08, 0.08, 0.12)),
         iid)
    _add(desc, f"{name}_torso", _tf(G.concat(upper), T), cloth, iid)
    _add(desc, f"{name}_head", _tf(G.sphere(0.11, (0.0, 0.0, 1.62)), T), skin, iid)
    return iid


# ----------------------------------------------------------------------------------------------
# traffic signs


def glyph_texture(kind: str, text: str, size: int = 128) -> np.ndarray:
    """Linear reflectance image (size x size x 3, row 0 at v = 0 = the top of the plate) of a
    sign face drawn with OpenCV: ``speed`` (white disc, red ring, black number: Vienna
    Convention C14), ``warning`` (white triangle, red border, black glyph: A-series), ``info``
    (blue panel, white text: E/G-series)."""
    # drawn in 8 bit (OpenCV text needs CV_8U) with colours = 255 * linear reflectance
    white, red, black, blue = (204, 204, 199), (115, 5, 5), (8, 8, 8), (5, 18, 77)
    img = np.zeros((size, size, 3), np.uint8)
    c = size // 2
    font = cv2.FONT_HERSHEY_SIMPLEX
    if kind == "speed":
        img[:] = white
        cv2.circle(img, (c, c), int(size * 0.48), red, thickness=int(size * 0.1))
        scale = size / 64.0 * (1.0 if len(text) <= 2 else 0.75)
        (tw, th), _ = cv2.getTextSize(text, font, scale, max(1, size // 24))
        cv2.putText(img, text, (c - tw // 2, c + th // 2), font, scale, black, max(1, size // 24),
                    cv2.LINE_AA)
    elif kind == "warning":
        img[:] = white
        pts = np.array([[c, int(size * 0.06)], [int(size * 0.96), int(size * 0.9)],
                        [int(size * 0.04), int(size * 0.9)]], np.int32)
        cv2.polylines(img, [pts], True, red, thickness=int(size * 0.08))
        scale = size / 60.0
        (tw, th), _ = cv2.getTextSize(text, font, scale, max(1, size // 20))
        cv2.putText(img, text, (c - tw // 2, int(size * 0.78)), font, scale, black,
                    max(1, size // 20), cv2.LINE_AA)
    else:
        img[:] = blue
        cv2.rectangle(img, (4, 4), (size - 5, size - 5), white, max(1, size // 32))
        scale = size / 48.0 / max(1, len(text) / 2.5)
        (tw, th), _ = cv2.getTextSize(text, font, scale, max(1, size // 24))
        cv2.putText(img, text, (c - tw // 2, c + th // 2), font, scale, white, max(1, size // 24),
                    cv2.LINE_AA)
    return (img.astype(np.float32) / 255.0).astype(np.float32)


SIGN_TEXTS = {"speed": ["60", "80", "100"], "warning": ["!"], "info": ["SOS", "EXIT", "P"]}


def _plate(kind: str, size: float):
    """Sign plate in the local y-z plane facing +x; returns (v, f, uv) with uv (0, 0) at the
    top-left of the face seen from the front."""
    h = size / 2.0
    if kind == "speed":
        n = 24
        t = np.linspace(0, 2 * np.pi, n, endpoint=False)
        ring = np.stack([np.zeros(n), h * np.cos(t), h * np.sin(t)], 1)
        v = np.vstack([[0.0, 0.0, 0.0], ring])
        f = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)], np.int64)
    elif kind == "warning":
        v = np.array([[0, 0, h], [0, h, -0.8 * h], [0, -h, -0.8 * h]], float)
        f = np.array([[0, 1, 2]], np.int64)
    else:
        v = np.array([[0, h, h], [0, h, -h], [0, -h, -h], [0, -h, h]], float)
        f = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    # seen from +x (looking along -x, z up) the viewer's right is local +y, up is +z
    uv = np.stack([0.5 + v[:, 1] / size, 0.5 - v[:, 2] / size], 1)
    n_ = G.face_normals(v, f)[0]
    if n_[0] < 0:
        f = f[:, ::-1]
    return v, f, uv


def add_traffic_sign(desc: SceneDescription, T: np.ndarray, kind: str, text: str,
                     size_m: float, mount_height_m: float, pole: bool, name: str,
                     illuminated_cd_m2: float = 0.0) -> int:
    """A traffic sign whose textured face points along local +x (towards oncoming viewers: pass
    a pose whose +x faces the camera). ``illuminated_cd_m2`` > 0 makes the face an emitter
    (internally lit tunnel signs, luminance of the white parts; EN 12899-1 class L2 signs are
    ~100-300 cd/m^2)."""
    iid = desc.new_instance("traffic sign", name)
    tex = glyph_texture(kind, text)
    v, f, uv = _plate(kind, size_m)
    v = v + [0.0, 0.0, mount_height_m]
    em = None
    if illuminated_cd_m2 > 0:
        rel = tex.mean(2) / tex.mean(2).max()
        em = Emission("ambient", illuminated_cd_m2, "LED", "sign", texture=rel)
    _add(desc, f"{name}_face", _tf((v, f, uv), T), Material("diffuse", texture=tex), iid, em)
    bv, bf, _ = _plate(kind, size_m * 1.02)
    bv = bv + [-0.02, 0.0, mount_height_m]
    _add(desc, f"{name}_back", _tf((bv, bf[:, ::-1]), T), Material("diffuse", (0.35,) * 3), iid)
    if pole:
        _add(desc, f"{name}_pole", _tf(G.cylinder(0.04, mount_height_m, (-0.05, 0,
                                                                        mount_height_m / 2)), T),
             Material("diffuse", (0.4, 0.4, 0.4)), iid)
    return iid


# ----------------------------------------------------------------------------------------------
# traffic lights and street lamps

_SIGNAL = {"red": ("LED_red", (0.35, 0.02, 0.02)), "amber": ("LED_amber", (0.35, 0.2, 0.02)),
           "green": ("LED_green", (0.02, 0.3, 0.1))}


def add_traffic_light(desc: SceneDescription, T: np.ndarray, state: str, luminance_cd_m2: float,
                      mount_height_m: float, pole: bool, name: str,
                      hanger_m: float = 0.0) -> int:
    """Three-aspect signal head (200 mm lenses, EN 12368) facing local +x; the ``state`` aspect
    emits ``luminance_cd_m2`` (ambient group)."""
    iid = desc.new_instance("traffic light", name)
    z0 = mount_height_m
    _add(desc, f"{name}_housing", _tf(G.box((0.25, 0.32, 0.9), (-0.125, 0.0, z0)), T),
         Material("diffuse", (0.03, 0.03, 0.03)), iid)
    for k, colour_name in enumerate(("red", "amber", "green")):
        spd, dark = _SIGNAL[colour_name]
        z = z0 + 0.28 - 0.28 * k
        lens = G.disk(0.1, (0.004, 0.0, z), (1, 0, 0), sections=16)
        if colour_name == state:
            em = Emission("ambient", luminance_cd_m2, spd, "traffic light")
            _add(desc, f"{name}_{colour_name}", _tf(lens, T), Material("diffuse", dark), iid, em)
        else:
            _add(desc, f"{name}_{colour_name}", _tf(lens, T),
                 Material("plastic", tuple(0.3 * c for c in dark), alpha=0.05), iid)
    if pole:
        _add(desc, f"{name}_pole", _tf(G.cylinder(0.06, z0 - 0.45, (-0.125, 0, (z0 - 0.45) / 2)),
                                       T), Material("diffuse", (0.3, 0.3, 0.3)), iid)
    elif hanger_m > 0:  # hung from a ceiling / gantry above
        _add(desc, f"{name}_hanger", _tf(G.cylinder(0.03, hanger_m, (-0.125, 0, z0 + 0.45 +
                                                                    hanger_m / 2)), T),
             Material("diffuse", (0.3, 0.3, 0.3)), iid)
    return iid


def add_street_lamp(desc: SceneDescription, T: np.ndarray, height_m: float, arm_m: float,
                    luminance_cd_m2: float, spd: str, name: str) -> int:
    """Pole of ``height_m`` with an arm of ``arm_m`` along local +y and a luminaire head whose
    lower face (0.6 x 0.25 m) emits ``luminance_cd_m2`` downwards (glare group)."""
    iid = desc.new_instance("street lamp", name)
    grey = Material("diffuse", (0.35, 0.35, 0.35))
    pole = G.cylinder(0.08, height_m, (0.0, 0.0, height_m / 2))
    arm = G.box((0.08, arm_m, 0.08), (0.0, arm_m / 2, height_m - 0.04))
    head = G.box((0.6, 0.3, 0.15), (0.0, arm_m, height_m - 0.04))
    _add(desc, f"{name}_pole", _tf(G.concat([pole, arm, head]), T), grey, iid)
    zl = height_m - 0.04 - 0.075 - 0.004
    c = [(0.28, arm_m - 0.12, zl), (-0.28, arm_m - 0.12, zl), (-0.28, arm_m + 0.12, zl),
         (0.28, arm_m + 0.12, zl)]
    q = G.quad(c)
    if G.face_normals(q[0], q[1])[0][2] > 0:
        q = (q[0], q[1][:, ::-1], q[2])
    em = Emission("glare", luminance_cd_m2, spd, "street lamp")
    _add(desc, f"{name}_luminaire", _tf(q, T), Material("diffuse", (0.8, 0.8, 0.8)), iid, em)
    return iid


# ----------------------------------------------------------------------------------------------
# colour checker


def add_colour_checker(desc: SceneDescription, T: np.ndarray, width_m: float, name: str,
                       stand_height_m: float) -> None:
    """A 4 x 6 ColorChecker chart (patch reflectances from colour-science, see
    :mod:`simgen.render.scenes.spectra`) facing local +x, its centre ``stand_height_m`` above ground.
    Each patch is its own part (``checker_patch_NN``); the corners go to ``desc.checker``."""
    height = width_m * 4.0 / 6.0
    pitch = width_m / 6.0
    gap = 0.12 * pitch
    board = [(0.0, width_m / 2 + gap, stand_height_m - height / 2 - gap),
             (0.0, -width_m / 2 - gap, stand_height_m - height / 2 - gap),
             (0.0, -width_m / 2 - gap, stand_height_m + height / 2 + gap),
             (0.0, width_m / 2 + gap, stand_height_m + height / 2 + gap)]
    q = G.quad([(-0.01, y, z) for _, y, z in board])
    if G.face_normals(q[0], q[1])[0][0] < 0:
        q = (q[0], q[1][:, ::-1], q[2])
    _add(desc, f"{name}_board", _tf(q, T), Material("diffuse", (0.02, 0.02, 0.02)), 0,
         stuff="colour checker")
    legs = G.cylinder(0.03, stand_height_m - height / 2, (-0.03, 0.0,
                                                          (stand_height_m - height / 2) / 2))
    _add(desc, f"{name}_stand", _tf(legs, T), Material("diffuse", (0.2, 0.2, 0.2)), 0,
         stuff="colour checker")
    rgb = checker_rgb()
    spectra = checker_reflectance_spectra()
    corners = []
    for i in range(24):
        r, c = divmod(i, 6)
        # seen from the front (local +x) the viewer's right is local +y: columns run along +y
        y0 = -width_m / 2 + c * pitch + gap / 2
        z0 = stand_height_m + height / 2 - r * pitch - gap / 2
        y1, z1 = y0 + (pitch - gap), z0 - (pitch - gap)
        cs = [(0.0, y0, z1), (0.0, y1, z1), (0.0, y1, z0), (0.0, y0, z0)]
        qq = G.quad(cs)
        if G.face_normals(qq[0], qq[1])[0][0] < 0:
            qq = (qq[0], qq[1][:, ::-1], qq[2])
        qq = _tf(qq, T)
        corners.append(qq[0])
        m = Material("diffuse", tuple(float(x) for x in rgb[i]))
        m.spectrum = spectra[i]
        _add(desc, f"checker_patch_{i:02d}", qq, m, 0, stuff="colour checker")
    desc.checker = {"corners": np.array(corners), "rgb": rgb, "names": list(CHECKER_NAMES)}
