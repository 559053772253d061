"""Bring your own Mitsuba 3 XML scene (``scene = "file"`` with ``file = "....xml"``).

The file is parsed by Mitsuba itself (``mitsuba.load_file`` in the ``scalar_rgb`` variant, so
includes, ``<default>`` parameters, references and transforms are Mitsuba's), then converted
into the variant-independent :class:`~simgen.render.scenes.model.SceneDescription` the other
scenes use, so light groups, labels, the denoiser and the uniform-light truth work as for them:

* **shapes** become triangle meshes in world coordinates, named by their XML ``id`` (a shape
  without one is ``shape_NNN``, its position in the file's shape list): meshes (``obj``,
  ``ply``, ``cube``, ``rectangle``, ...) with their own vertices and faces; ``sphere``, ``disk``
  and ``cylinder`` tessellated (icosphere of 320 faces, 48-segment disk and tube) through their
  ``to_world``; other shape types are refused with their id;
* **materials**: a ``diffuse`` BSDF's ``reflectance`` (linear RGB as the XML states it; a
  texture gives its mean) is a Lambertian surface; a ``plastic`` / ``roughplastic`` BSDF's
  ``diffuse_reflectance`` and ``alpha`` the project's ``plastic`` (``twosided`` wrappers are
  looked through); anything else reflects 0.5 grey;
* **emitters**: an ``area`` emitter on a shape, ``spot``, ``point`` (two back-to-back
  hemispherical spots of the same intensity: an isotropic point source) and ``constant``. The
  luminance (cd/m^2) or intensity (cd) is ``Y`` of the XML's RGB value (Rec.709 weights, the
  project's unit convention); the chromaticity is that of the emitter rule's SPD
  (:mod:`simgen.render.scenes.custom`). ``envmap``, ``directional`` and other emitters are
  refused with their id.

The recipe's ``up_axis`` and ``scale`` apply as for glTF/OBJ files; the XML's sensors, film,
integrator and media are ignored (the camera is the recipe's ``[camera]``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simgen.errors import ProfileError
from simgen.photometry import REC709_Y

_YW = np.asarray(REC709_Y, float)


@dataclass
class XmlShape:
    name: str
    vertices: np.ndarray  # (N, 3) world metres (project axes)
    faces: np.ndarray  # (M, 3)
    rgb: tuple
    kind: str = "diffuse"
    alpha: float = 0.1
    luminance_cd_m2: float | None = None  # area emitter: Y of its radiance


@dataclass
class XmlLight:
    name: str
    kind: str  # "spot" | "constant"
    value: float  # spot: peak intensity (cd); constant: luminance (cd/m^2)
    position: np.ndarray | None = None
    direction: np.ndarray | None = None
    up: np.ndarray | None = None
    cutoff_deg: float = 90.0
    beam_width_deg: float | None = None


@dataclass
class XmlScene:
    shapes: list = field(default_factory=list)
    lights: list = field(default_factory=list)


def _type_name(obj) -> str:
    return str(obj).split("[", 1)[0].strip()


def _matrix(t) -> np.ndarray:
    return np.asarray(t.matrix, float).reshape(4, 4)


def _apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return v @ m[:3, :3].T + m[:3, 3]


def _canonical(kind: str):
    """Vertices and faces of Mitsuba's canonical ``sphere`` (unit, at the origin), ``disk``
    (unit, z = 0, facing +z) and ``cylinder`` (radius 1, z from 0 to 1)."""
    if kind == "Sphere":
        import trimesh

        s = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        return np.asarray(s.vertices, float), np.asarray(s.faces, np.int64)
    n = 48
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros(n)], 1)
    j = np.arange(n)
    if kind == "Disk":
        v = np.vstack([[0.0, 0.0, 0.0], ring])
        return v, np.stack([np.zeros(n, np.int64), 1 + j, 1 + (j + 1) % n], 1)
    top = ring + [0.0, 0.0, 1.0]
    v = np.vstack([ring, top])
    f = np.vstack([np.stack([j, (j + 1) % n, n + j], 1),
                   np.stack([(j + 1) % n, n + (j + 1) % n, n + j], 1)])
    return v, f.astype(np.int64)


def _value(params, key) -> np.ndarray:
    return np.asarray(params[key], float).ravel()


def _material(mi, shape) -> tuple:
    """``(rgb, kind, alpha)`` of a shape's BSDF (module docstring)."""
    b = shape.bsdf()
    if b is None:
        return (0.5, 0.5, 0.5), "diffuse", 0.1
    p = mi.traverse(b)
    keys = list(p.keys())
    for suffix, kind in (("diffuse_reflectance", "plastic"), ("reflectance", "diffuse")):
        for k in keys:
            head = k.rsplit(".", 1)[0]
            if head == suffix or head.endswith("." + suffix):
                v = _value(p, k)
                if k.endswith(".data"):  # bitmap: its mean
                    rgb = v.reshape(-1, 3).mean(0) if v.size % 3 == 0 else np.repeat(v.mean(), 3)
                else:
                    rgb = v[:3] if v.size >= 3 else np.repeat(v[:1], 3)
                alpha = next((float(_value(p, a)[0]) for a in keys
                              if a.rsplit(".", 1)[-1] == "alpha"), 0.1)
                return (tuple(float(c) for c in np.clip(rgb, 0.0, 1.0)), kind,
                        float(np.clip(alpha, 1e-3, 1.0)))
    return (0.5, 0.5, 0.5), "diffuse", 0.1


def _y(rgb) -> float:
    v = np.asarray(rgb, float).ravel()
    return float(v[:3] @ _YW) if v.size >= 3 else float(v[0])


@functools.lru_cache(maxsize=8)
def _load(path: str, mtime_ns: int, up_axis: str, scale: float) -> XmlScene:
    import mitsuba as mi

    previous = mi.variant()
    try:
        mi.set_variant("scalar_rgb")
        try:
            # optimize=False: no merging of meshes that share a BSDF (their ids are labels)
            sc = mi.load_file(path, parallel=False, optimize=False)
        except Exception as exc:  # noqa: BLE001 - any parser failure is an input problem
            raise ProfileError(f"{path}: Mitsuba cannot load it: {exc}") from None
        return _convert(mi, sc, path, up_axis, scale)
    finally:
        if previous and previous != "scalar_rgb":
            mi.set_variant(previous)


def _axes(v: np.ndarray, up_axis: str, scale: float) -> np.ndarray:
    if up_axis == "y":  # +y up, +z forward, +x left -> x forward, y left, z up
        v = v[..., [2, 0, 1]]
    return v * scale


def _convert(mi, sc, path: str, up_axis: str, scale: float) -> XmlScene:
    out = XmlScene()
    seen = set()
    for i, s in enumerate(sc.shapes()):
        name = s.id() or f"shape_{i:03d}"
        kind = _type_name(s)
        if name in seen:
            raise ProfileError(f"{path}: shape id {name!r} is used twice (labels need unique "
                               "shape ids)")
        seen.add(name)
        if s.is_mesh():
            v = np.asarray(s.vertex_positions_buffer(), float).reshape(-1, 3)
            f = np.asarray(s.faces_buffer(), np.int64).reshape(-1, 3)
        elif kind in ("Sphere", "Disk", "Cylinder"):
            v0, f = _canonical(kind)
            v = _apply(_matrix(mi.traverse(s)["to_world"]), v0)
        else:
            raise ProfileError(f"{path}: shape {name!r}: type {kind} is not supported "
                               "(meshes, sphere, disk, cylinder)")
        rgb, mkind, alpha = _material(mi, s)
        lum = None
        if s.emitter() is not None:
            ep = mi.traverse(s.emitter())
            key = next((k for k in ep.keys() if k.startswith("radiance.")), None)
            if key is None or not key.endswith("value"):
                raise ProfileError(f"{path}: shape {name!r}: only a constant RGB area-emitter "
                                   "radiance is supported")
            lum = _y(_value(ep, key))
        out.shapes.append(XmlShape(name, _axes(v, up_axis, scale), f, rgb, mkind, alpha, lum))
    for i, e in enumerate(sc.emitters()):
        kind = _type_name(e)
        if kind == "AreaLight":
            continue  # with its shape above
        name = e.id() or f"emitter_{i:03d}"
        p = mi.traverse(e)
        if kind == "SpotLight":
            m = _matrix(p["to_world"])
            pos = _axes(m[:3, 3], up_axis, scale)
            d = _axes(m[:3, 2], up_axis, 1.0)
            up = _axes(m[:3, 1], up_axis, 1.0)
            out.lights.append(XmlLight(name, "spot", _y(_value(p, "intensity.value")), pos, d, up,
                                       float(_value(p, "cutoff_angle")[0]),
                                       float(_value(p, "beam_width")[0])))
        elif kind == "PointLight":
            pos = _axes(np.asarray(p["position"], float).ravel(), up_axis, scale)
            cd = _y(_value(p, "intensity.value"))
            zup = np.array([0.0, 0.0, 1.0])
            for half, d in (("up", zup), ("down", -zup)):
                out.lights.append(XmlLight(f"{name}_{half}", "spot", cd, pos, d,
                                           np.array([1.0, 0.0, 0.0]), 90.0, 90.0 - 1e-3))
        elif kind == "ConstantBackgroundEmitter":
            out.lights.append(XmlLight(name, "constant", _y(_value(p, "radiance.value"))))
        else:
            raise ProfileError(f"{path}: emitter {name!r}: type {kind} is not supported "
                               "(area, spot, point, constant)")
    if not out.shapes:
        raise ProfileError(f"{path}: no shapes")
    return out


def load_xml(path: Path, up_axis: str = "z", scale: float = 1.0) -> XmlScene:
    """The converted scene of the Mitsuba XML file ``path`` (cached per file version)."""
    p = Path(path)
    return _load(str(p), p.stat().st_mtime_ns, up_axis, float(scale))
