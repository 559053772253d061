"""Scene recipes (``scenes/*.toml``): loading and strict validation.

A recipe names the scene builder (``scene = "tunnel"`` or ``"night_road"``) and overrides any of
the fields in :data:`SCHEMA`; every other field takes its default. Unknown sections or fields,
wrong types and out-of-range values raise :class:`~simgen.errors.ProfileError` with a one-line
message ``<file>: <section>.<field>: <reason>``. The validated recipe is a plain dict with every
section filled in (plus ``_source``: where it came from).
"""

from __future__ import annotations

import copy
from pathlib import Path

from simgen.errors import ProfileError
from simgen.paths import SCENES_DIR
from simgen.schema import boolean, check_number, choice, read_toml

_F, _I, _B, _S = "float", "int", "bool", "str"

# field: (type, default, lo, hi) for numbers; (str, default, choices); (bool, default)
_COMMON = {
    "camera": {
        "fov_x_deg": (_F, 60.0, 10.0, 120.0),
        "height_m": (_F, 1.3, 0.3, 5.0),
        "lane": (_I, 0, 0, 7),
        "pitch_deg": (_F, 0.0, -15.0, 15.0),
        "speed_mps": (_F, 20.0, 0.0, 60.0),
        "fps": (_F, 10.0, 0.1, 240.0),
        "headlamps": (_B, True),
    },
    "render": {
        "max_depth": (_I, 3, 1, 32),
        "spectral": (_B, False),
        "uniform_fill_cd_m2": (_F, 30.0, 1e-3, 1e5),
        # reflected light through Intel Open Image Denoise (simgen/render/denoise.py)
        "denoiser": (_S, "auto", ("auto", "oidn", "none")),
        # BSDF-weighted emitter choice at glossy vertices (simgen/render/glossy.py)
        "glossy_selection": (_B, False),
    },
    "road": {
        "lanes": (_I, 2, 1, 8),
        "lane_width_m": (_F, 3.5, 2.0, 6.0),
        "albedo": (_F, 0.12, 0.01, 0.8),
        "wet": (_B, False),
        "length_m": (_F, 400.0, 30.0, 5000.0),
        "bidirectional": (_B, True),
        "marking_width_m": (_F, 0.15, 0.05, 0.6),
        "marking_albedo": (_F, 0.7, 0.05, 0.95),
        "dash_m": (_F, 3.0, 0.5, 30.0),
        "gap_m": (_F, 6.0, 0.5, 60.0),
        "shoulder_m": (_F, 1.0, 0.0, 10.0),
    },
    "traffic": {
        "cars": (_I, 4, 0, 200),
        "buses": (_I, 1, 0, 50),
        "trucks": (_I, 1, 0, 50),
        "oncoming_fraction": (_F, 0.4, 0.0, 1.0),
        "pedestrians": (_I, 1, 0, 100),
        "signs": (_I, 2, 0, 100),
        "traffic_lights": (_I, 1, 0, 50),
        "min_distance_m": (_F, 10.0, 1.0, 1000.0),
        "max_distance_m": (_F, 140.0, 5.0, 5000.0),
        "speed_mps": (_F, 18.0, 0.0, 60.0),
        "speed_jitter_mps": (_F, 3.0, 0.0, 30.0),
    },
    "lights": {
        "headlamp_luminance_cd_m2": (_F, 1.0e6, 1.0e3, 1.0e8),
        "headlamp_radius_m": (_F, 0.02, 0.003, 0.12),
        "headlamp_intensity_cd": (_F, 2.0e4, 0.0, 2.0e5),
        "headlamp_spd": (_S, "A", ("A", "LED")),
        "beams": (_B, True),
        "tail_luminance_cd_m2": (_F, 1.0e3, 0.0, 1.0e6),
        "traffic_light_luminance_cd_m2": (_F, 1.0e4, 0.0, 1.0e6),
        "sign_luminance_cd_m2": (_F, 0.0, 0.0, 1.0e5),
    },
    # low sun: a disk of the solar angular diameter near the horizon, glare group (sun.py)
    "sun": {
        "enabled": (_B, False),
        "elevation_deg": (_F, 1.5, -1.0, 30.0),
        "azimuth_deg": (_F, 1.0, -60.0, 60.0),  # from the road axis (+x), positive to the left
        "luminance_cd_m2": (_F, 2.0e8, 1.0e5, 2.0e9),
        "diameter_deg": (_F, 0.53, 0.1, 5.0),
        "distance_m": (_F, 2000.0, 50.0, 20000.0),
    },
    "colour_checker": {
        "enabled": (_B, True),
        "distance_m": (_F, 12.0, 2.0, 200.0),
        "width_m": (_F, 1.2, 0.1, 5.0),
        "height_m": (_F, 1.3, 0.3, 6.0),
        "side": (_S, "right", ("left", "right")),
    },
}

_SCENE_SECTIONS = {
    "tunnel": {
        "tunnel": {
            "height_m": (_F, 5.5, 3.5, 12.0),
            "wall_albedo": (_F, 0.5, 0.02, 0.95),
            "ceiling_albedo": (_F, 0.12, 0.01, 0.95),
            "lamp_spacing_m": (_F, 8.0, 1.5, 100.0),
            "lamp_rows": (_I, 2, 1, 4),
            "lamp_luminance_cd_m2": (_F, 3.0e4, 1.0e2, 1.0e6),
            "lamp_spd": (_S, "HPS", ("HPS", "LED")),
            "exit_distance_m": (_F, 180.0, 20.0, 5000.0),
            "exit_luminance_cd_m2": (_F, 8.0e3, 1.0e2, 1.0e5),
        },
    },
    "night_road": {
        "night_road": {
            "lamp_spacing_m": (_F, 30.0, 8.0, 200.0),
            "lamp_height_m": (_F, 8.0, 3.0, 20.0),
            "lamp_arm_m": (_F, 1.5, 0.0, 5.0),
            "lamp_luminance_cd_m2": (_F, 3.0e4, 1.0e2, 1.0e6),
            "lamp_spd": (_S, "LED", ("HPS", "LED")),
            "lamps_both_sides": (_B, False),
            "sky_luminance_cd_m2": (_F, 0.02, 0.0, 10.0),
            "verge_albedo": (_F, 0.06, 0.01, 0.8),
        },
        # staged hazard: an oncoming vehicle in clear view with a pedestrian and a sign beside
        # its headlamps (night_road.py)
        "hazard": {
            "enabled": (_B, False),
            "oncoming_kind": (_S, "car", ("car", "bus", "truck")),
            "oncoming_distance_m": (_F, 40.0, 5.0, 500.0),
            "oncoming_speed_mps": (_F, 12.0, 0.0, 60.0),
            "pedestrian": (_B, True),
            "pedestrian_gap_m": (_F, 4.0, -30.0, 30.0),
            "sign": (_B, True),
            "sign_gap_m": (_F, 8.0, -30.0, 60.0),
        },
    },
}

_SCENE_SECTIONS["file"] = {}  # bring your own scene: top-level fields, see custom.py
_FILE_FIELDS = ("file", "up_axis", "scale", "emitters", "classes")

SCENE_NAMES = tuple(_SCENE_SECTIONS)
_SCENE_DEFAULTS = {
    "tunnel": {"render": {"uniform_fill_cd_m2": 40.0}, "lights": {"sign_luminance_cd_m2": 150.0},
               "colour_checker": {"width_m": 0.9}},
    "night_road": {"render": {"uniform_fill_cd_m2": 10.0}},
}


def schema(scene: str) -> dict:
    """The field schema of ``scene``: {section: {field: (type, default, ...)}}."""
    out = copy.deepcopy(_COMMON)
    out.update(copy.deepcopy(_SCENE_SECTIONS[scene]))
    for sec, fields in _SCENE_DEFAULTS.get(scene, {}).items():
        for k, v in fields.items():
            spec = list(out[sec][k])
            spec[1] = v
            out[sec][k] = tuple(spec)
    return out


def _check(source, sec, key, spec, value):
    where = f"{source}: {sec}.{key}:"
    kind = spec[0]
    if kind == _B:
        return boolean(value, where)
    if kind == _S:
        return choice(value, where, spec[2])
    return check_number(value, where, spec[2], spec[3], integer=kind == _I)


def validate_scene_recipe(data: dict, source: str = "<recipe>") -> dict:
    """Validate a recipe dict (parsed TOML) and fill defaults. Raises ProfileError."""
    if not isinstance(data, dict):
        raise ProfileError(f"{source}: recipe must be a table")
    scene = data.get("scene")
    if scene is None:
        raise ProfileError(f"{source}: scene: missing (one of {', '.join(SCENE_NAMES)})")
    if scene not in SCENE_NAMES:
        raise ProfileError(f"{source}: scene: unknown scene {scene!r} "
                           f"(known: {', '.join(SCENE_NAMES)})")
    sch = schema(scene)
    out = {"scene": scene, "name": str(data.get("name", scene)), "_source": str(source)}
    if scene == "file":
        from simgen.render.scenes.custom import validate_extra

        src = Path(str(source))
        extra = validate_extra(data, source, src.parent if src.suffix == ".toml" else Path.cwd())
        out.update({k: extra[k] for k in _FILE_FIELDS})
    for key, value in data.items():
        if key in ("scene", "name", "_source") or (
                scene == "file" and key in _FILE_FIELDS):
            continue
        if key not in sch:
            raise ProfileError(f"{source}: {key}: unknown section (known: {', '.join(sch)})")
        if not isinstance(value, dict):
            raise ProfileError(f"{source}: {key}: must be a table")
        for f in value:
            if f not in sch[key]:
                raise ProfileError(f"{source}: {key}.{f}: unknown field")
    for sec, fields in sch.items():
        given = data.get(sec, {})
        out[sec] = {k: _check(source, sec, k, spec, given[k]) if k in given else spec[1]
                    for k, spec in fields.items()}
    t = out["traffic"]
    if t["max_distance_m"] <= t["min_distance_m"]:
        raise ProfileError(f"{source}: traffic.max_distance_m: must exceed min_distance_m "
                           f"({t['min_distance_m']}), got {t['max_distance_m']}")
    if out["camera"]["lane"] >= out["road"]["lanes"]:
        raise ProfileError(f"{source}: camera.lane: must be < road.lanes "
                           f"({out['road']['lanes']}), got {out['camera']['lane']}")
    if scene == "tunnel" and out["tunnel"]["exit_distance_m"] >= out["road"]["length_m"]:
        raise ProfileError(f"{source}: tunnel.exit_distance_m: must be < road.length_m "
                           f"({out['road']['length_m']}), got {out['tunnel']['exit_distance_m']}")
    return out


def load_scene_recipe(path_or_name) -> dict:
    """Load and validate a scene recipe from a TOML path, a bare scene name ("tunnel" ->
    ``scenes/tunnel.toml`` of the repository, else the builder defaults) or a dict."""
    if isinstance(path_or_name, dict):
        if "_source" in path_or_name and "render" in path_or_name:
            return validate_scene_recipe({k: v for k, v in path_or_name.items()},
                                         path_or_name["_source"])
        return validate_scene_recipe(path_or_name)
    p = Path(path_or_name)
    if not p.suffix and str(path_or_name) in SCENE_NAMES:
        cand = SCENES_DIR / f"{path_or_name}.toml"
        if cand.is_file():
            p = cand
        else:
            return validate_scene_recipe({"scene": str(path_or_name)}, str(path_or_name))
    if not p.is_file():
        raise ProfileError(f"{p}: scene recipe not found")
    return validate_scene_recipe(read_toml(p), str(p))
