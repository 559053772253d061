"""Bring your own scene: a glTF (``.gltf``/``.glb``) or Wavefront OBJ file loaded with trimesh,
or a Mitsuba 3 XML scene (``.xml``, parsed by Mitsuba: :mod:`simgen.render.scenes.mitsuba_xml`).

Recipe (``scene = "file"``; example: ``scenes/byo_street.toml``)::

    scene = "file"
    file = "assets/byo_street.obj"   # relative to the recipe file
    up_axis = "z"                    # "z": file axes are x forward, y left, z up (metres);
                                     # "y": glTF convention (+y up, +z forward, +x left)
    scale = 1.0                      # file units -> metres
    [[emitters]]                     # the light-group rule, first match wins
    match = "glare_*"                # fnmatch pattern on the mesh (node / object) name
    group = "glare"                  # "glare" or "ambient"
    luminance_cd_m2 = 3.0e4          # Lambertian emission (Y, cd/m^2)
    spd = "LED"                      # one of simgen.render.scenes.spectra's SPDs
    [classes]                        # labels: mesh-name pattern -> class of CLASSES
    "car_*" = "car"

Mitsuba XML (example: ``scenes/byo_xml.toml`` + ``scenes/assets/byo_xml.xml``): the same rules
and patterns apply to the XML's ids. Only the file's own emitters emit (area emitters by their
shape's id, ``spot`` / ``point`` / ``constant`` by the emitter's id); the first rule matching
the id gives the group and, if the rule states one, the luminance (else ``Y`` of the XML's RGB
value); the SPD is the rule's (``LED`` by default); an XML emitter matching no rule is in the
``ambient`` group. Shape ids are the part names and the labels' mesh names.

Naming rule without ``[[emitters]]``: a mesh whose name starts with ``glare_`` emits in the
glare group, ``ambient_`` in the ambient group (3e4 cd/m^2, SPD ``LED``). Labels: every mesh
whose name matches a ``[classes]`` pattern is an instance of that class (meshes sharing the
name up to its first ``_<digits>`` token, e.g. ``car_01_body`` and ``car_01_roof``, are one
instance); every other mesh is stuff named
after the mesh, so ``part_names`` in the rendered frame are the file's mesh names. Reflectance:
the mesh material's diffuse colour (sRGB-decoded to linear) where trimesh reads one, else 0.5.
The camera is the recipe's ``[camera]`` on the lane layout of ``[road]`` (no road is built).
"""

from __future__ import annotations

import fnmatch
import re
from pathlib import Path

import numpy as np

from simgen.errors import ProfileError
from simgen.render.scenes import road as R
from simgen.render.scenes.model import (
    CLASS_IDS,
    Emission,
    EnvLight,
    Material,
    Part,
    SceneDescription,
    SpotLight,
)
from simgen.render.scenes.sun import add_sun

DEFAULT_EMITTERS = [
    {"match": "glare_*", "group": "glare", "luminance_cd_m2": 3.0e4, "spd": "LED"},
    {"match": "ambient_*", "group": "ambient", "luminance_cd_m2": 3.0e4, "spd": "LED"},
]


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, float), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _colour(geom) -> tuple:
    try:
        mat = geom.visual.material
        col = getattr(mat, "main_color", None)
        if col is None:
            col = getattr(mat, "diffuse", None)
        if col is not None:
            return tuple(float(v) for v in _srgb_to_linear(np.asarray(col[:3], float) / 255.0))
    except AttributeError:
        pass
    return (0.5, 0.5, 0.5)


def load_meshes(path: Path, up_axis: str = "z", scale: float = 1.0) -> list:
    """[(name, vertices (N,3) world metres, faces (M,3), rgb)] of the file's meshes, with the
    scene-graph transforms applied."""
    import trimesh

    try:
        kw = {"split_object": True, "group_material": False} if path.suffix.lower() == ".obj" else {}
        sc = trimesh.load(str(path), force="scene", **kw)
    except Exception as exc:  # noqa: BLE001 - any reader failure is an input problem
        raise ProfileError(f"{path}: cannot load with trimesh: {exc}") from None
    out = []
    for node in sc.graph.nodes_geometry:
        T, gname = sc.graph[node]
        geom = sc.geometry[gname]
        if not hasattr(geom, "faces") or len(geom.faces) == 0:
            continue
        v = np.asarray(geom.vertices, float) @ T[:3, :3].T + T[:3, 3]
        if up_axis == "y":  # glTF: +y up, +z forward, +x left -> x forward, y left, z up
            v = v[:, [2, 0, 1]]
        out.append((str(node), v * float(scale), np.asarray(geom.faces, np.int64), _colour(geom)))
    if not out:
        raise ProfileError(f"{path}: no triangle meshes")
    return sorted(out, key=lambda m: m[0])


def _instance_key(name: str) -> str:
    """``car_01_body`` and ``car_01_roof`` -> ``car_01``: the name up to its first
    ``_<digits>`` (or ``.<digits>``) token, else the whole name."""
    m = re.match(r"^(.*?[._]\d+)(?:[._]|$)", name)
    return m.group(1) if m else name


def _rule(rules, name):
    return next((r for r in rules if fnmatch.fnmatchcase(name, r["match"])), None)


def build(recipe: dict, frame_index: int = 0, seed: int = 0,
          lateral_offset_m: float = 0.0) -> SceneDescription:
    """The file scene at frame ``frame_index`` (a static scene; the camera moves)."""
    desc = R.new_description(recipe, "file", frame_index, lateral_offset_m)
    path = Path(recipe["file"])
    xml = path.suffix.lower() == ".xml"
    # the default naming rule; a Mitsuba XML emitter keeps its own luminance under it
    rules = recipe.get("emitters") or [dict(r, luminance_cd_m2=None if xml else
                                            r["luminance_cd_m2"]) for r in DEFAULT_EMITTERS]
    classes = recipe.get("classes") or {}
    inst_of = {}
    emitters = []
    if xml:
        from simgen.render.scenes.mitsuba_xml import load_xml

        scene = load_xml(path, recipe.get("up_axis", "z"), recipe.get("scale", 1.0))
        meshes = [(s.name, s.vertices, s.faces, Material(s.kind, s.rgb, s.alpha), s.luminance_cd_m2)
                  for s in scene.shapes]
    else:
        meshes = [(name, v, f, Material("diffuse", rgb), None)
                  for name, v, f, rgb in load_meshes(path, recipe.get("up_axis", "z"),
                                                     recipe.get("scale", 1.0))]
    for name, v, f, material, xml_lum in meshes:
        em = None
        rule = _rule(rules, name)
        if xml and xml_lum is not None:  # the XML's own area emitter
            rule = rule or {"match": "*", "group": "ambient", "spd": "LED"}
            lum = rule.get("luminance_cd_m2") or xml_lum
            em = Emission(rule["group"], float(lum), rule.get("spd", "LED"),
                          f"file emitter {rule['match']}")
        elif not xml and rule is not None:
            em = Emission(rule["group"], float(rule.get("luminance_cd_m2") or 3.0e4),
                          rule["spd"], f"file emitter {rule['match']}")
        if em is not None:
            emitters.append({"mesh": name, "group": em.group})
        cls = next((c for pat, c in classes.items() if fnmatch.fnmatchcase(name, pat)), None)
        iid = 0
        if cls is not None:
            key = _instance_key(name)
            if key not in inst_of:
                inst_of[key] = desc.new_instance(cls, key)
            iid = inst_of[key]
        desc.add_part(Part(name, v, f, material, emission=em, instance_id=iid,
                           stuff="" if iid else name))
    if xml:
        for li in scene.lights:
            rule = _rule(rules, li.name) or {"match": "*", "group": "ambient", "spd": "LED"}
            value = float(rule.get("luminance_cd_m2") or li.value)
            if li.kind == "spot":
                desc.spots.append(SpotLight(li.name, li.position, li.direction, li.up, value,
                                            rule.get("spd", "LED"), rule["group"], li.cutoff_deg,
                                            source=f"file emitter {rule['match']}",
                                            beam_width_deg=li.beam_width_deg))
            else:
                desc.envs.append(EnvLight(li.name, value, rule.get("spd", "LED"), rule["group"],
                                          source=f"file emitter {rule['match']}"))
            emitters.append({"mesh": li.name, "group": rule["group"]})
    add_sun(desc, recipe)
    desc.meta = {"file": recipe["file"], "emitters": emitters,
                 "instances": {k: int(i) for k, i in inst_of.items()}}
    return desc


def validate_extra(data: dict, source: str, base: Path) -> dict:
    """The top-level fields of a file scene (``file``, ``up_axis``, ``scale``, ``emitters``,
    ``classes``), checked; ``file`` is resolved against ``base`` (the recipe's folder)."""
    from simgen.render.scenes.spectra import emitter_rgb

    out = {}
    f = data.get("file")
    if not isinstance(f, str) or not f:
        raise ProfileError(f"{source}: file: missing (a .gltf, .glb, .obj or .xml path)")
    p = Path(f) if Path(f).is_absolute() else (base / f)
    if p.suffix.lower() not in (".gltf", ".glb", ".obj", ".xml"):
        raise ProfileError(f"{source}: file: must be a .gltf, .glb, .obj or .xml (Mitsuba) "
                           f"file, got {f!r}")
    if not p.is_file():
        raise ProfileError(f"{source}: file: {p} not found")
    out["file"] = str(p)
    up = data.get("up_axis", "z")
    if up not in ("y", "z"):
        raise ProfileError(f"{source}: up_axis: must be one of y, z, got {up!r}")
    out["up_axis"] = up
    sc = data.get("scale", 1.0)
    if isinstance(sc, bool) or not isinstance(sc, (int, float)) or not (0 < sc <= 1e3):
        raise ProfileError(f"{source}: scale: must be a number in (0, 1000], got {sc!r}")
    out["scale"] = float(sc)
    rules = []
    for i, r in enumerate(data.get("emitters", [])):
        where = f"{source}: emitters[{i}]"
        if not isinstance(r, dict) or not isinstance(r.get("match"), str):
            raise ProfileError(f"{where}: must be a table with a 'match' pattern")
        unknown = set(r) - {"match", "group", "luminance_cd_m2", "spd"}
        if unknown:
            raise ProfileError(f"{where}.{sorted(unknown)[0]}: unknown field")
        g = r.get("group", "glare")
        if g not in ("glare", "ambient"):
            raise ProfileError(f"{where}.group: must be one of glare, ambient, got {g!r}")
        # a Mitsuba XML emitter keeps its own value unless the rule states one
        lum = r.get("luminance_cd_m2", None if p.suffix.lower() == ".xml" else 3.0e4)
        if lum is not None and (isinstance(lum, bool) or not isinstance(lum, (int, float))
                                or not (0 < lum <= 1e10)):
            raise ProfileError(f"{where}.luminance_cd_m2: must be in (0, 1e10], got {lum!r}")
        spd = r.get("spd", "LED")
        try:
            emitter_rgb(spd, 1.0)
        except Exception:  # noqa: BLE001
            raise ProfileError(f"{where}.spd: unknown SPD {spd!r}") from None
        rules.append({"match": r["match"], "group": g,
                      "luminance_cd_m2": None if lum is None else float(lum), "spd": spd})
    out["emitters"] = rules
    cl = data.get("classes", {})
    if not isinstance(cl, dict):
        raise ProfileError(f"{source}: classes: must be a table of pattern = class")
    for pat, c in cl.items():
        if c not in CLASS_IDS:
            raise ProfileError(f"{source}: classes.{pat}: unknown class {c!r} "
                               f"(known: {', '.join(CLASS_IDS)})")
    out["classes"] = dict(cl)
    return out
