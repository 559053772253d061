"""Conversion of a :class:`~simgen.render.scenes.model.SceneDescription` into a Mitsuba 3 scene
(meshes, BSDFs, emitters with their light groups and sampling weights, sensors), and the
handling of emitter parameters when light groups are switched on and off
(:mod:`simgen.render.renderer`)."""

from __future__ import annotations

import dataclasses

import numpy as np

from simgen.render.scenes import labels as LB
from simgen.render.scenes import spectra as SP
from simgen.render.scenes.model import SceneDescription


def _spectrum_dict(values: np.ndarray) -> dict:
    wl = SP.wavelengths_nm()
    return {"type": "regular", "wavelength_min": float(wl[0]), "wavelength_max": float(wl[-1]),
            "values": ", ".join(f"{v:.6g}" for v in values)}


def _emission_value(mi, spd: str, value: float, spectral: bool) -> dict:
    if spectral:
        return _spectrum_dict(SP.spd_luminance_scaled(spd, value))
    return {"type": "rgb", "value": list(SP.emitter_rgb(spd, value))}


def _reflectance(mi, m, spectral: bool) -> dict:
    if m.texture is not None:
        return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(m.texture,
                                                                            np.float32)),
                "raw": False, "filter_type": "nearest" if m.nearest else "bilinear",
                "wrap_mode": "clamp"}
    if spectral and m.spectrum is not None:
        return _spectrum_dict(np.clip(m.spectrum, 0.0, 1.0))
    return {"type": "rgb", "value": [float(v) for v in m.rgb]}


#: byte alignment of the host buffers handed to Dr.Jit (:func:`jit_array`)
JIT_ALIGN = 64


def jit_array(cls, values, dtype):
    """``cls`` (a flat Dr.Jit array type, e.g. ``mi.Float``) holding ``values`` as ``dtype``,
    from a host buffer aligned to ``JIT_ALIGN`` bytes. Dr.Jit's LLVM backend maps a NumPy
    buffer without copying it and compiles the loads from it by the buffer's address: packet
    (vector) gathers and aligned loads when it is aligned to the vector width (32 bytes with
    AVX2, 64 with AVX-512), scalar gathers and ``align 1`` loads otherwise. NumPy aligns its
    buffers to 16 bytes only, so the same scene gave either kernel at random and frames of a
    sequence recompiled them (seen with ``dr.kernel_history()``: the recompiled kernels
    differed only there); aligned buffers give one kernel."""
    a = np.ascontiguousarray(values, dtype).ravel()
    if a.size == 0:
        return cls(a)
    buf = np.empty(a.nbytes + JIT_ALIGN, np.uint8)
    off = (-buf.ctypes.data) % JIT_ALIGN
    out = buf[off:off + a.nbytes].view(a.dtype)
    out[:] = a
    return cls(out)


_BSDF_CACHE: dict = {}


def _bsdf(mi, m, spectral: bool):
    """Mitsuba BSDF of a material (two-sided). Untextured BSDFs are cached per variant:
    ``roughplastic`` precomputes its coat tables at construction (~0.1 s each)."""
    key = None
    if m.texture is None:
        spec = None if (m.spectrum is None or not spectral) else hash(m.spectrum.tobytes())
        key = (mi.variant(), m.kind, tuple(round(float(c), 6) for c in m.rgb),
               round(float(m.alpha), 6), spec)
        if key in _BSDF_CACHE:
            return _BSDF_CACHE[key]
        if len(_BSDF_CACHE) > 512:
            _BSDF_CACHE.clear()
    refl = _reflectance(mi, m, spectral)
    if m.kind == "plastic":
        inner = {"type": "roughplastic", "distribution": "ggx", "alpha": float(m.alpha),
                 "int_ior": 1.5, "diffuse_reflectance": refl}
    else:
        inner = {"type": "diffuse", "reflectance": refl}
    bsdf = mi.load_dict({"type": "twosided", "material": inner})
    if key is not None:
        _BSDF_CACHE[key] = bsdf
    return bsdf


def _triangle_area_m2(part) -> float:
    v = np.asarray(part.vertices, float)
    tri = v[np.asarray(part.faces)]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                      axis=1).sum())


def _sampling_weight(flux_lm: float, position, camera_position) -> float:
    """Emitter-selection weight for next-event estimation: luminous flux over (distance to the
    camera^2 + 25 m^2), a proxy for the emitter's share of the visible illumination. Any
    positive weights keep the estimator unbiased (Mitsuba samples emitters proportionally to
    ``sampling_weight`` and divides by the selection probability); these only cut variance
    where dozens of lamps along a tunnel would otherwise be picked uniformly. Measured against
    the alternatives at 160x90, 16 spp (relative per-pixel std on the tunnel road / walls /
    night-road road): this 0.35 / 0.40 / 0.25; flux alone 0.86 / 0.87 / 0.86; ``d^2 + 400``
    0.40 / 0.42 / 0.34; ``d^2 + 2500`` 0.56 / 0.57 / 0.51."""
    d2 = float(np.sum((np.asarray(position, float) - np.asarray(camera_position, float)) ** 2))
    return float(max(flux_lm, 1e-6) / (d2 + 25.0))


def _mesh(mi, key: str, part, spectral: bool, camera_position=(0.0, 0.0, 0.0)):
    props = mi.Properties()
    props["bsdf"] = _bsdf(mi, part.material, spectral)
    if part.emission is not None:
        e = part.emission
        if e.texture is not None and spectral:
            # Mitsuba upsamples non-raw RGB bitmaps as reflectances (clamped to [0, 1]), so a
            # textured emitter gets its SPD at the texture's mean luminance in spectral mode
            rad = _emission_value(mi, e.spd, e.luminance_cd_m2 * float(np.mean(e.texture)),
                                  spectral)
        elif e.texture is not None:
            rgb = np.array(SP.emitter_rgb(e.spd, e.luminance_cd_m2), np.float32)
            img = np.ascontiguousarray(e.texture[..., None] * rgb, np.float32)
            rad = {"type": "bitmap", "bitmap": mi.Bitmap(img), "raw": True,
                   "filter_type": "bilinear", "wrap_mode": "clamp"}
        else:
            rad = _emission_value(mi, e.spd, e.luminance_cd_m2, spectral)
        mean_rel = float(np.mean(e.texture)) if e.texture is not None else 1.0
        flux = np.pi * e.luminance_cd_m2 * mean_rel * _triangle_area_m2(part)  # Lambertian
        w = _sampling_weight(flux, np.mean(part.vertices, 0), camera_position)
        props["emitter"] = mi.load_dict({"type": "area", "radiance": rad, "sampling_weight": w})
    has_uv = part.uv is not None
    mesh = mi.Mesh(key, len(part.vertices), len(part.faces), has_vertex_normals=False,
                   has_vertex_texcoords=has_uv, props=props)
    p = mi.traverse(mesh)
    # flat (interleaved) buffers; the buffer types differ between JIT and scalar variants
    # (aligned host copies, :func:`jit_array`: the kernels then do not depend on addresses)
    p["vertex_positions"] = jit_array(type(p["vertex_positions"]), part.vertices, np.float32)
    p["faces"] = jit_array(type(p["faces"]), part.faces, np.uint32)
    if has_uv:
        p["vertex_texcoords"] = jit_array(type(p["vertex_texcoords"]), part.uv, np.float32)
    p.update()
    return mesh


def make_sensor(mi, cam, width, height, spp, centre_sampling: bool, sampler: str = "independent",
                film: dict | None = None):
    """The perspective sensor of ``cam``; ``film`` replaces the RGB ``hdrfilm`` (e.g. the band
    film of :func:`simgen.render.bands.band_film`)."""
    pos = [float(x) for x in cam.position]
    tgt = [float(x) for x in np.asarray(cam.position) + np.asarray(cam.forward)]
    sampler = ({"type": "stratified", "sample_count": 1, "jitter": False} if centre_sampling
               else {"type": sampler, "sample_count": int(spp)})
    return mi.load_dict({
        "type": "perspective", "fov": float(cam.fov_x_deg), "fov_axis": "x",
        "near_clip": LB.NEAR_M, "far_clip": 1.0e5,
        "to_world": mi.ScalarTransform4f().look_at(origin=pos, target=tgt,
                                                   up=[float(x) for x in cam.up]),
        "film": film or {"type": "hdrfilm", "width": int(width), "height": int(height),
                         "rfilter": {"type": "box"}, "pixel_format": "rgb",
                         "component_format": "float32"},
        "sampler": sampler,
    })


def emitter_components(part) -> list:
    """The connected components of an emissive part's mesh (faces sharing a vertex), each a
    copy of the part with its own vertices, faces and uv; a part of one component as it is.
    Each becomes an emitter of its own (:func:`build_mitsuba`): a part such as a vehicle's
    two headlamp lenses 1.2 m apart is then two emitters, which next-event estimation picks
    separately (the nearer one more often, :mod:`simgen.render.lights`) instead of a point
    uniformly by area over both, whose 1/d^2 differ by a large factor on the road close to
    the lamps."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(part.faces, np.int64)
    nv = len(part.vertices)
    rows = np.repeat(f[:, 0], 2)
    cols = f[:, 1:].ravel()
    adj = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(nv, nv))
    n, lab = connected_components(adj, directed=False)
    face_lab = lab[f[:, 0]]
    if len(np.unique(face_lab)) <= 1:
        return [part]
    out = []
    for c in np.unique(face_lab):
        ff = f[face_lab == c]
        used = np.unique(ff)
        remap = np.full(nv, -1, np.int64)
        remap[used] = np.arange(len(used))
        out.append(dataclasses.replace(
            part, vertices=np.asarray(part.vertices)[used], faces=remap[ff],
            uv=None if part.uv is None else np.asarray(part.uv)[used]))
    return out


def part_of_key(key: str) -> int:
    """Part index of a mesh key of :func:`build_mitsuba` (``s0012`` or ``s0012_1``)."""
    return int(key[1:].split("_")[0])


def build_mitsuba(mi, desc: SceneDescription, spectral: bool):
    """Mitsuba scene + {emitter key: group} + [part key per part index]. An emissive part
    with several connected components is one mesh per component (keys ``s0012``,
    ``s0012_1``, ...; :func:`emitter_components`, :func:`part_of_key`)."""
    d = {"type": "scene"}
    groups, keys = {}, []
    for i, part in enumerate(desc.parts):
        key = f"s{i:04d}"
        keys.append(key)
        comps = [part] if part.emission is None else emitter_components(part)
        for k, comp in enumerate(comps):
            ck = key if k == 0 else f"{key}_{k}"
            d[ck] = _mesh(mi, ck, comp, spectral, desc.camera.position)
            if part.emission is not None:
                groups[ck] = part.emission.group
    for s in desc.spots:
        key = f"spot_{s.name}"
        pos = [float(x) for x in s.position]
        tgt = [float(x) for x in np.asarray(s.position) + np.asarray(s.direction)]
        e = {"type": "spot", "cutoff_angle": float(s.cutoff_deg),
             "beam_width": (float(s.cutoff_deg) - 1e-3 if s.beam_width_deg is None
                            else min(float(s.beam_width_deg), float(s.cutoff_deg) - 1e-3)),
             "to_world": mi.ScalarTransform4f().look_at(origin=pos, target=tgt,
                                                        up=[float(x) for x in s.up]),
             "intensity": _emission_value(mi, s.spd, s.intensity_cd, spectral),
             # beam flux ~ peak intensity x ~0.3 sr effective solid angle of a low beam
             "sampling_weight": _sampling_weight(0.3 * s.intensity_cd, s.position,
                                                 desc.camera.position)}
        if s.pattern is not None:
            e["texture"] = {"type": "bitmap", "raw": True, "filter_type": "bilinear",
                            "wrap_mode": "clamp",
                            "bitmap": mi.Bitmap(np.ascontiguousarray(s.pattern[..., None],
                                                                     np.float32))}
        d[key] = e
        groups[key] = s.group
    for e in desc.envs:
        key = f"env_{e.name}"
        d[key] = {"type": "constant",
                  "radiance": _emission_value(mi, e.spd, e.luminance_cd_m2, spectral),
                  # irradiance pi*L onto ~1000 m^2 of nearby visible surface
                  "sampling_weight": _sampling_weight(np.pi * e.luminance_cd_m2 * 1000.0,
                                                      desc.camera.position,
                                                      desc.camera.position)}
        groups[key] = e.group
    return mi.load_dict(d), groups, keys


def make_opaque(obj) -> None:
    """Turn every traversable parameter of a Mitsuba object into an opaque JIT variable, so that
    the compiled kernels depend on the scene's structure only, not on its values (camera pose,
    object positions, colours): frames of a sequence then reuse the cached kernels instead of
    paying an LLVM compile (~2 s) each."""
    import drjit as dr
    import mitsuba as mi

    params = mi.traverse(obj)
    for k in params.keys():
        v = params[k]
        if isinstance(v, dr.ArrayBase) and dr.is_jit_v(v):
            dr.make_opaque(v)


def collect_unreachable() -> None:
    """Free the unreachable Python objects now (``gc.collect()``), before a frame is built.

    Dr.Jit traces a virtual call (``BSDF.eval``, ``Emitter.sample_direction``, ...) over every
    live instance of the call's domain in the process, not only the scene's, in the order of
    their registry ids, and the compiled kernel depends on that set and order (deduplicated
    bodies, register order; seen with ``dr.kernel_history()``: a BSDF alive during frame 0 and
    freed before frame 1 changed frame 1's path-tracing kernels, by register order alone where
    its body was the scene's own). Mitsuba objects that an earlier scene or test left in a
    reference cycle are freed by the cyclic collector at a moment that depends on the whole
    process's allocations, e.g. between two frames or between two groups of one frame, and the
    next frame then recompiles. Collected here, they are gone before frame 0 is built, so two
    frames of the same scene see the same instances (``tests/test_render_jit.py``; called by
    :func:`simgen.render.renderer.render_description`). Cost: one full collection per frame
    (about 50 ms of CPU in a process with 10^5 tracked objects)."""
    import gc

    gc.collect()


def emitter_params(params, groups: dict) -> dict:
    """{emitter key: [(param key, original value), ...]} of the emission and sampling-weight
    parameters to zero when the emitter's group is off."""
    out = {k: [] for k in groups}
    for pk in params.keys():
        head = pk.split(".")[0]
        if head not in out:
            continue
        leaf = pk.split(".")
        emission = (len(leaf) >= 2 and leaf[-2] in ("radiance", "intensity")
                    and leaf[-1] in ("value", "values", "data"))
        if emission or leaf[-1] == "sampling_weight":
            v = params[pk]
            out[head].append((pk, type(v)(v)))  # a copy: SceneParameters assigns in place
    return out
