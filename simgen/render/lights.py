"""Spatial emitter selection for next-event estimation (many-light sampling).

Mitsuba's ``path`` integrator picks the emitter of a next-event estimate from one global
distribution (proportional to each emitter's ``sampling_weight``), the same at every shading
point. In scenes with dozens of lamps (tunnel luminaires every few metres, street lamps, the
headlamps and beams of every vehicle) most of a surface point's direct light comes from the
few lamps near it, which a global distribution picks rarely: the estimate is a rare large
sample, heavy-tailed noise that a denoiser lets through.

``spatial`` light sampling picks emitter ``j`` at the shading point ``x`` with probability

    p_j(x) = (1 - EPS) * w_j(c) / sum_k w_k(c) + EPS * g_j,

where ``c`` is the cell of a uniform grid over the scene's bounding box that ``x`` falls in
(:func:`build_grid`, ``MAX_CELLS`` cubic cells) and ``w_j(c)`` estimates the illuminance that
emitter ``j`` gives in that cell if unoccluded (the inverse-square law, e.g. CIE S 017:2020
17-21-035, bounded over the cell as in the light-importance measure of Pharr, Jakob &
Humphreys, *PBRT* 4th ed., 12.6 "Light sampling" / 12.6.3 "BVH light sampling";
:func:`cell_weights`):

* Lambertian area emitter of luminance ``L``, area ``A``, centre ``e``: ``w = L A f /
  max(|c - e|^2, r^2, s^2 / 4)`` with ``r`` half the diagonal of the emitter's bounding box,
  ``s`` the cell edge, and ``f`` the emitter's cosine towards the cell widened by the cell's
  angular radius (0 behind a planar emitter; 1 for a non-planar one);
* spot light: its intensity towards the cell (peak x beam pattern x fall-off,
  :func:`spot_intensity`, the largest over the cell and its neighbours) over the same
  bounded squared distance (``r = SPOT_RADIUS_M``);
* constant (sky) emitter of radiance ``L``: ``w = pi L``, the illuminance of a uniform sky;

and ``g_j`` is the global distribution (the emitters' ``sampling_weight``, normalised over
the emitters that are on). Emitters are the connected components of the emissive parts
(:func:`simgen.render.convert.emitter_components`: a vehicle's two lenses are two emitters).
Any ``p_j(x) > 0`` wherever emitter ``j`` can contribute keeps the estimator unbiased (the
estimate is divided by ``p_j(x)``, and multiple importance sampling with BSDF sampling, Veach
1997, ch. 9, power heuristic, uses the same ``p_j`` of the previous vertex's cell when a
BSDF-sampled ray hits an emitter); the ``EPS`` share of the global distribution guarantees
that, whatever ``w`` misses (occlusion, receiver orientation). The path tracer here is
otherwise Mitsuba's ``path`` integrator (same ``max_depth``, ``rr_depth``, ``hide_emitters``
semantics, area emitters skipped by camera rays when hidden), written in Python on Dr.Jit so
that it is JIT-compiled like the built-in one. Its light-group passes use Mitsuba's
multi-jittered sampler (``PATH_SAMPLER``, Kensler 2013, "Correlated multi-jittered
sampling"): stratified pixel and light samples, which cut the anti-aliasing noise at light-pool
and shadow edges. ``tests/test_render_noise.py`` checks the means against the built-in ``path``
(independent sampler, global emitter choice) at high spp.

Light samples: each path vertex takes ``n`` next-event estimates (``LIGHT_SAMPLES``: 4 in each
group), each with its own emitter choice and point on the emitter,
averaged. Multiple importance sampling counts them as ``n`` samples of the light strategy
against the one BSDF sample (Veach 1997, 9.2.2, the power heuristic with ``n_i p_i``): the
light estimate's weight is ``(n p_j p_e)^2 / ((n p_j p_e)^2 + p_bsdf^2)`` and a BSDF-sampled
ray that hits an emitter is weighted by ``p_bsdf^2 / ((n p_j p_e)^2 + p_bsdf^2)`` (the
weights of a path still sum to 1: unbiased). A shadow ray is cheaper than a path sample (no
camera ray, no BSDF sampling, no further bounces), and the direct light from many small lamps
is where the noise is: at 400x225, 8 spp, the glare group's four estimates cut the noise left
by the denoiser on the night road's flat road from 2.1 to 1.5 % (16 spp: 1.4 %) and on the
tunnel's ceiling from 3.2 to 2.4 % (16 spp: 2.8 %), for 17-19 % more CPU time per frame
(16 spp: 1.85 times, without the denoiser). The ``ambient`` group took one while it held
the sky, moon and fill only (its noise then at most 0.45 % of the luminance on the flat roads,
verges, lane markings, treelines, walls and ceiling). It also holds the ego car's two low
beams (spots whose patterns give each point its own ratio of the two: with one estimate per
vertex each sample is a coin toss between them), the tail lamps and the signals: on the night
road's oncoming car, lit by the ego beams, the ambient group's noise after the denoiser was
3.39 % of the luminance (the glare group's 1.37 %), in the beam-lit band. With 4 estimates
(400x225, 8 spp, glare x4, four pairs of renders): that car's body 3.36 -> 2.41 %, the
tunnel's car05 windows 1.49 -> 1.21 %, no other region worse than its interval, every judged
mean within 1 %, for +6 / +8 % CPU per frame (night road / tunnel; README "Render noise").

Glossy vertices: where the BSDF has a glossy lobe, ``p_j`` (in the estimate and in both MIS
weights) is replaced by a defensive mixture of it and a BSDF-weighted choice
(:mod:`simgen.render.glossy`; in the light groups of ``GLOSSY_SELECTION`` of the scenes that
turn it on): a glossy coat mirrors a small far lamp that the illuminance-based ``p_j`` picks
rarely.

Measured (``benchmarks/render_noise.py``, README "Render noise"): per-pixel noise without
the denoiser at 160x90 and 16 spp, tunnel road / lower wall 0.45 / 0.50 (global) -> 0.15 /
0.12 (this, with the independent sampler); the grid costs about 0.1 s per frame to build.

``light_sampling``: ``spatial``, ``global`` (Mitsuba's ``path``, independent sampler) or
``auto`` (``spatial`` in the JIT variants, ``global`` in the scalar ones, where a Python
integrator runs per ray).
"""

from __future__ import annotations

import numpy as np

from simgen.errors import InputError
from simgen.render import glossy as GL
from simgen.render.convert import emitter_components, jit_array, part_of_key
from simgen.render.scenes.model import SceneDescription

LIGHT_SAMPLING = ("spatial", "global", "auto")
#: Mitsuba sampler of the light-group passes with spatial light sampling (module docstring)
PATH_SAMPLER = "multijitter"
#: share of the global distribution in the spatial one (module docstring)
EPS = 0.1
#: distance bound of spot lights (m): the beam is not followed closer than this
SPOT_RADIUS_M = 0.5
#: selection grid (:func:`build_grid`): number of cells, smallest cell edge (m)
MAX_CELLS = 8192
MIN_CELL_M = 0.5
KIND_AREA, KIND_SPOT, KIND_ENV = 0, 1, 2
#: fewest columns of the per-cell selection tables (:func:`padded_count`)
MIN_TABLE_COLUMNS = 8
#: next-event estimates per path vertex, per light group (module docstring, "Light samples")
LIGHT_SAMPLES = {"glare": 4, "ambient": 4, "all": 4}
#: the BSDF-weighted emitter choice at glossy vertices (:mod:`simgen.render.glossy`): the light
#: groups that take it in a scene that turns it on (``SceneDescription.glossy_selection``)
GLOSSY_SELECTION = {"glare": True, "ambient": False, "all": True}


def sample_count(n: int, sampler: str = PATH_SAMPLER) -> int:
    """The samples per pixel ``sampler`` takes when asked for ``n``: Mitsuba's ``multijitter``
    uses a ``ceil(n / r) x r`` grid with ``r = isqrt(n)`` (its ``set_sample_count``; e.g.
    32 -> 35), any other sampler ``n``. The renderer asks for this count, so that Mitsuba
    does not warn about its rounding on every render (checked against Mitsuba's own sampler in
    ``tests/test_render_spp_factor.py``)."""
    import math

    n = int(n)
    if sampler != "multijitter":
        return n
    r = math.isqrt(n)
    return -(-n // r) * r


def resolve(name: str, variant: str) -> str:
    """The concrete light sampling of ``name`` for Mitsuba variant ``variant``."""
    if name not in LIGHT_SAMPLING:
        raise InputError(f"light_sampling: must be one of {', '.join(LIGHT_SAMPLING)}, "
                         f"got {name!r}")
    if name == "auto":
        return "global" if variant.startswith("scalar") else "spatial"
    if name == "spatial" and variant.startswith("scalar"):
        raise InputError("light_sampling: 'spatial' needs a JIT variant (llvm_* or cuda_*), "
                         f"not {variant!r}")
    return name


def emitter_table(scene, desc: SceneDescription, params) -> dict:
    """Per emitter of ``scene`` (in ``scene.emitters()`` order, the order of
    ``scene.emitters_dr()``): the key of its mesh / spot / env in
    :func:`simgen.render.convert.build_mitsuba`, kind, centre, bound radius^2, intensity
    measure (module docstring), axis (area emitters: the area-weighted mean face normal, of
    length < 1 when the emitter is not planar; spots: the beam axis), spot cut-off angle, and
    its ``sampling_weight``."""
    spots = {f"spot_{s.name}": s for s in desc.spots}
    envs = {f"env_{e.name}": e for e in desc.envs}
    rows = []
    for e in scene.emitters():
        shape = e.get_shape()
        key = shape.id() if shape is not None else e.id()
        if shape is not None:
            part = desc.parts[part_of_key(key)]
            k = int(key.split("_")[1]) if "_" in key else 0
            comp = emitter_components(part)[k]
            em = part.emission
            v = np.asarray(comp.vertices, float)
            tri = v[np.asarray(comp.faces)]
            cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            area = 0.5 * float(np.linalg.norm(cr, axis=1).sum())
            normal = 0.5 * cr.sum(0) / max(area, 1e-12)
            lo, hi = v.min(0), v.max(0)
            mean_rel = float(np.mean(em.texture)) if em.texture is not None else 1.0
            row = (KIND_AREA, 0.5 * (lo + hi), max(float(np.sum((0.5 * (hi - lo)) ** 2)),
                                                   1e-6),
                   em.luminance_cd_m2 * mean_rel * area, normal, np.pi, 0.5 * (hi - lo))
            sw_key = f"{key}.emitter.sampling_weight"
        elif key in spots:
            s = spots[key]
            d = np.asarray(s.direction, float)
            row = (KIND_SPOT, np.asarray(s.position, float), SPOT_RADIUS_M ** 2,
                   float(s.intensity_cd), d / np.linalg.norm(d), float(np.radians(s.cutoff_deg)),
                   np.zeros(3))
            sw_key = f"{key}.sampling_weight"
        elif key in envs:
            row = (KIND_ENV, np.zeros(3), 1.0, float(np.pi * envs[key].luminance_cd_m2),
                   np.zeros(3), np.pi, np.zeros(3))
            sw_key = f"{key}.sampling_weight"
        else:
            raise InputError(f"light sampling: emitter {key!r} is not in the scene description")
        sw = float(np.ravel(params[sw_key])[0]) if sw_key in params else 1.0
        rows.append((key,) + row + (sw,))
    bb = scene.bbox()
    return {
        "keys": [r[0] for r in rows],
        "kind": np.array([r[1] for r in rows], np.int64),
        "centre": np.array([r[2] for r in rows], np.float64).reshape(-1, 3),
        "r2": np.array([r[3] for r in rows], np.float64),
        "intensity": np.array([r[4] for r in rows], np.float64),
        "axis": np.array([r[5] for r in rows], np.float64).reshape(-1, 3),
        "cutoff": np.array([r[6] for r in rows], np.float64),
        "sampling_weight": np.array([r[8] for r in rows], np.float64),
        # an area emitter's axis-aligned half extents (m; 0 for the others): the glossy
        # choice's box (simgen.render.glossy.weight)
        "half": np.array([r[7] for r in rows], np.float64).reshape(-1, 3),
        "bounds": (np.asarray(bb.min, float).ravel(), np.asarray(bb.max, float).ravel()),
    }


def spot_intensity(spot, points: np.ndarray) -> np.ndarray:
    """Luminous intensity (cd) of the spot light ``spot`` (a
    :class:`~simgen.render.scenes.model.SpotLight`) towards ``points`` (..., 3), as Mitsuba's
    ``spot`` emitter gives it: the peak ``intensity_cd`` times the ``pattern`` texel
    (nearest; layout of :func:`simgen.render.scenes.objects.low_beam_pattern`: lamp frame
    ``x = up x beam`` (left), ``y = beam x x``, texel ``(row, col)`` at ``tan = (2 (i + 0.5) /
    n - 1) tan(cutoff)`` of the up / left angle), times the linear fall-off from
    ``beam_width_deg`` to ``cutoff_deg``, 0 outside the cut-off cone."""
    z = np.asarray(spot.direction, float)
    z = z / np.linalg.norm(z)
    x = np.cross(np.asarray(spot.up, float), z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    d = np.asarray(points, float) - np.asarray(spot.position, float)
    dn = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    cz, cx, cy = dn @ z, dn @ x, dn @ y
    cut = np.radians(spot.cutoff_deg)
    bw = np.radians(spot.cutoff_deg - 1e-3 if spot.beam_width_deg is None
                    else min(spot.beam_width_deg, spot.cutoff_deg - 1e-3))
    theta = np.arccos(np.clip(cz, -1.0, 1.0))
    out = np.where(theta <= bw, 1.0, np.clip((cut - theta) / (cut - bw), 0.0, 1.0))
    out = np.where(cz > np.cos(cut), out, 0.0) * float(spot.intensity_cd)
    if spot.pattern is not None:
        pat = np.asarray(spot.pattern)
        t = np.tan(cut) * np.maximum(cz, 1e-6)
        col = np.clip(((cx / t + 1.0) * 0.5 * pat.shape[1]).astype(np.int64), 0,
                      pat.shape[1] - 1)
        row = np.clip(((cy / t + 1.0) * 0.5 * pat.shape[0]).astype(np.int64), 0,
                      pat.shape[0] - 1)
        out = out * pat[row, col]
    return out


def _spot_intensity(desc, table: dict, centres: np.ndarray, dims) -> np.ndarray:
    """Intensity (cd) of each spot light towards each grid cell: the largest of
    :func:`spot_intensity` at the centres of the cell and its 26 neighbours (a bound over the
    cell that is cheap to compute)."""
    from scipy.ndimage import maximum_filter

    spots = {f"spot_{s.name}": s for s in desc.spots}
    out = np.zeros((len(centres), len(table["keys"])), np.float32)
    for j, key in enumerate(table["keys"]):
        if table["kind"][j] == KIND_SPOT:
            v = spot_intensity(spots[key], centres).reshape(tuple(dims))
            out[:, j] = maximum_filter(v, size=3, mode="nearest").ravel()
    return out


def cell_weights(table: dict, centres: np.ndarray, half_diag: float,
                 spot_intensity: np.ndarray | None = None) -> np.ndarray:
    """Illuminance estimate ``w_j`` (module docstring) of every emitter (columns) over the grid
    cells of centres ``centres`` (rows, m) and half-diagonal ``half_diag`` (m), bounded over
    the cell: the distance is at least the cell's half size, a planar area emitter's front
    half-space (and a spot's cone where ``spot_intensity`` is not given) is widened by the
    cell's angular radius; ``spot_intensity`` (cells x emitters, cd) is a spot's intensity
    towards the cell (:func:`_spot_intensity`)."""
    f32 = np.float32
    c = table["centre"].astype(f32)
    ax = table["axis"].astype(f32)
    axn = np.linalg.norm(ax, axis=1)
    kind = table["kind"]
    d2 = np.zeros((len(centres), len(c)), f32)
    dot = np.zeros_like(d2)
    for k in range(3):
        dk = centres[:, k:k + 1].astype(f32) - c[None, :, k]
        d2 += dk * dk
        dot += dk * ax[None, :, k]
    dist = np.sqrt(d2)
    inv = 1.0 / np.maximum(dist, f32(1e-6))
    cosang = dot * inv / np.maximum(axn, f32(1e-6))[None]
    sin_slack = np.minimum(f32(half_diag) * inv, f32(1.0))
    d2b = np.maximum(np.maximum(d2, table["r2"].astype(f32)[None]), f32(half_diag ** 2 / 3.0))
    w = table["intensity"].astype(f32)[None] / d2b
    area = (kind == KIND_AREA) & (axn > 0.9)
    w[:, area] *= np.clip(cosang[:, area] + sin_slack[:, area], 0.0, 1.0)
    sp = kind == KIND_SPOT
    if spot_intensity is not None:
        w[:, sp] = spot_intensity[:, sp] / d2b[:, sp]
    else:
        slack = np.arcsin(sin_slack[:, sp])
        ok = np.arccos(np.clip(cosang[:, sp], -1, 1)) <= table["cutoff"][None, sp] + slack
        w[:, sp] = np.where(ok, w[:, sp], 0.0)
    env = kind == KIND_ENV
    w[:, env] = table["intensity"][env].astype(f32)[None]
    return w


def build_grid(desc: SceneDescription, table: dict) -> None:
    """Add the selection grid to ``table``: the scene's bounding box cut into cubic cells of edge
    ``max(MIN_CELL_M, (volume / MAX_CELLS)^(1/3))`` and :func:`cell_weights` at each."""
    lo, hi = table["bounds"]
    ext = np.maximum(hi - lo, 1e-3)
    size = max(MIN_CELL_M, float(np.prod(ext) / MAX_CELLS) ** (1.0 / 3.0))
    dims = np.maximum(np.ceil(ext / size).astype(np.int64), 1)
    ii = np.stack(np.meshgrid(*[np.arange(k) for k in dims], indexing="ij"), -1).reshape(-1, 3)
    centres = (lo + (ii + 0.5) * size).astype(np.float32)
    half = 0.5 * np.sqrt(3.0) * size
    spot = _spot_intensity(desc, table, centres, dims)
    table["grid"] = {"w": cell_weights(table, centres, half, spot), "lo": lo, "size": size,
                     "dims": dims}


def integrator(mi, max_depth: int, hide_emitters: bool, light_samples: int = 1,
               glossy_selection: bool = False, direct_aov: bool = False):
    """A new spatial-light-sampling path integrator of the active variant, taking
    ``light_samples`` next-event estimates at each path vertex (module docstring), with the
    BSDF-weighted emitter choice at glossy vertices if ``glossy_selection``. ``direct_aov``
    (RGB variants): the film gets three more channels, ``direct.R/G/B``, the part of the
    estimate that a ``max_depth = 2`` render with the same samples would give (the next-event
    estimates at the first vertex and the emission that its BSDF-sampled ray hits): the
    direct light, which :func:`simgen.render.denoise.denoise_split` denoises apart from the
    rest (the indirect light)."""
    if int(light_samples) < 1:
        raise InputError(f"light_samples: must be an integer >= 1, got {light_samples!r}")
    if direct_aov and "spectral" in mi.variant():
        raise InputError("direct_aov: the direct-light channels need an RGB variant")
    props = mi.Properties()
    props["max_depth"] = int(max_depth)
    props["hide_emitters"] = bool(hide_emitters)
    props["light_samples"] = int(light_samples)
    props["glossy_selection"] = bool(glossy_selection)
    props["direct_aov"] = bool(direct_aov)
    return _integrator_class(mi)(props)


def global_share(table: dict, on) -> np.ndarray:
    """``g_j``: the emitters' ``sampling_weight`` normalised over those ``on`` (uniform over
    them where every weight is 0)."""
    on = np.asarray(on, bool)
    sw = np.where(on, table["sampling_weight"], 0.0)
    return sw / sw.sum() if sw.sum() > 0 else np.where(on, 1.0 / max(on.sum(), 1), 0.0)


def grid_pmf(table: dict, on) -> tuple:
    """(pmf, cdf), cells x emitters: the selection probabilities ``p_j`` (module docstring) of
    each grid cell of ``table`` (:func:`build_grid`) with only the emitters ``on`` (a bool per
    table row) selectable; each row sums to 1 (a cell where no emitter that is on has any
    weight takes the global distribution)."""
    on = np.asarray(on, bool)
    g = global_share(table, on)
    w = np.where(on[None], table["grid"]["w"], np.float32(0.0))
    ws = w.sum(1, keepdims=True, dtype=np.float64)
    pmf = np.where(ws > 0, (1.0 - EPS) * w / np.where(ws > 0, ws, 1.0) + EPS * g[None],
                   g[None])
    cdf = np.cumsum(pmf, 1)
    tot = cdf[:, -1:]
    cdf = cdf / np.where(tot > 0, tot, 1.0)
    return np.diff(cdf, axis=1, prepend=0.0), cdf


def padded_count(n: int) -> int:
    """Columns of the selection tables of ``n`` emitters: the next power of two, at least
    ``MIN_TABLE_COLUMNS``. The integrator's kernel depends on this count only (the binary
    search's steps), so frames whose emitter count stays in the same power of two reuse it."""
    return max(MIN_TABLE_COLUMNS, 1 << max(int(n) - 1, 0).bit_length())


def set_lights(integ, mi, scene, table: dict, on) -> None:
    """Load the selection grid of ``table`` into ``integ`` with only the emitters ``on``
    selectable (:func:`grid_pmf`; the others have emission 0 in this pass). A shading point
    uses the cell it falls in (clamped to the grid).

    Every per-frame value reaches the kernel as an opaque JIT variable, never as a literal
    baked into it, from aligned buffers (:func:`simgen.render.convert.jit_array`): the
    tables (``pmf``, ``cdf``, padded to :func:`padded_count` columns with
    ``pmf = 0``, ``cdf = 1``: never selected, so the choice is the unpadded one), the
    emitter-id lookup, the environment emitter's pointer, and the grid's origin, inverse cell
    size, dimensions and row stride as opaque scalars (``dr.opaque``; a literal, or a
    one-element array read at a constant index, is compiled into the kernel, and frames then
    recompile it)."""
    import drjit as dr

    on = np.asarray(on, bool)
    n = len(table["keys"])
    npad = padded_count(n)
    pmf, cdf = grid_pmf(table, on)
    pmf = np.pad(pmf, ((0, 0), (0, npad - n)), constant_values=0.0)
    cdf = np.pad(cdf, ((0, 0), (0, npad - n)), constant_values=1.0)
    grid = table["grid"]
    size, dims, lo = grid["size"], grid["dims"], grid["lo"]
    rid = np.asarray(dr.reinterpret_array(mi.UInt32, scene.emitters_dr()), np.int64)
    lut = np.zeros(int(rid.max()) + 2 if rid.size else 2, np.uint32)
    lut[rid] = np.arange(rid.size, dtype=np.uint32)

    def f(a):
        x = jit_array(mi.Float, a, np.float32)
        dr.make_opaque(x)
        return x

    def u(a):
        x = jit_array(mi.UInt32, a, np.uint32)
        dr.make_opaque(x)
        return x

    emitters = scene.emitters_dr()
    dr.make_opaque(emitters)
    # the environment emitter (what an escaping ray hits); Mitsuba's DirectionSample3f(scene,
    # ...) puts its pointer into the kernel as a literal, whose registry id differs per frame
    env = scene.environment()
    env = mi.EmitterPtr(env) if env is not None else dr.zeros(mi.EmitterPtr, 1)
    dr.make_opaque(env)
    integ.lights = {
        "n": n, "npad": npad, "pmf": f(pmf), "cdf": f(cdf), "lut": u(lut),
        "emitters": emitters, "env": env,
        "lo": [dr.opaque(mi.Float, float(np.float32(v))) for v in lo],
        "inv": dr.opaque(mi.Float, float(np.float32(1.0 / size))),
        "dims": [dr.opaque(mi.UInt32, int(k)) for k in dims],
        "stride": dr.opaque(mi.UInt32, npad),
        "any": bool(on.any() and n), "cell_m": size, "cells": int(np.prod(dims)),
    }
    integ.lights.update(GL.buffers(mi, table, on, npad, f, u, EPS * global_share(table, on),
                                   (KIND_AREA, KIND_SPOT, KIND_ENV)))


_CLASSES: dict = {}


def _mis_weight(a, b):
    """Power heuristic (Veach 1997, eq. 9.13)."""
    import drjit as dr

    a2, b2 = dr.square(a), dr.square(b)
    w = a2 / (a2 + b2)
    return dr.select(dr.isfinite(w), w, 0.0)


def _integrator_class(mi):
    variant = mi.variant()
    if variant in _CLASSES:
        return _CLASSES[variant]
    import drjit as dr

    class SpatialPath(mi.SamplingIntegrator):
        def __init__(self, props):
            super().__init__(props)
            self.max_depth = int(props.get("max_depth", 3))
            self.rr_depth = int(props.get("rr_depth", 5))
            self.hide = bool(props.get("hide_emitters", False))
            self.nl = int(props.get("light_samples", 1))
            self.glossy = bool(props.get("glossy_selection", False))
            self.direct = bool(props.get("direct_aov", False))
            self.lights = None

        def _row(self, p, active):
            import drjit as dr
            import mitsuba as mi

            lt = self.lights
            q = (p - mi.Point3f(*lt["lo"])) * lt["inv"]
            idx = [mi.UInt32(dr.clip(mi.Int32(dr.floor(q[k])), 0, mi.Int32(lt["dims"][k]) - 1))
                   for k in range(3)]
            return ((idx[0] * lt["dims"][1] + idx[1]) * lt["dims"][2] + idx[2]) * lt["stride"]

        def _select(self, row, u, active):
            import drjit as dr
            import mitsuba as mi

            lt = self.lights
            j = dr.binary_search(0, lt["npad"] - 1, lambda k: dr.gather(
                mi.Float, lt["cdf"], row + k, active) <= u)
            return j, dr.gather(mi.Float, lt["pmf"], row + j, active)

        @dr.syntax
        def sample(self, scene, sampler, ray, medium=None, active=True):
            import drjit as dr
            import mitsuba as mi

            lt = self.lights
            ctx = mi.BSDFContext()
            ray = mi.Ray3f(ray)
            active = mi.Bool(active)
            L = mi.Spectrum(0.0)
            Ld = mi.Spectrum(0.0)   # the direct light (integrator(): direct_aov)
            beta = mi.Spectrum(1.0)
            depth = mi.UInt32(0)
            eta = mi.Float(1.0)
            prev_si = dr.zeros(mi.SurfaceInteraction3f)
            prev_pdf = mi.Float(1.0)
            prev_delta = mi.Bool(True)
            prev_row = mi.UInt32(0)
            prev_W = mi.Float(0.0)
            valid = mi.Bool(False)
            emitters = lt["emitters"]
            while active:
                si = scene.ray_intersect(ray, mi.RayFlags.All, depth == 0, active)
                if self.hide:
                    skip = active & (depth == 0) & si.is_valid() & (si.shape.emitter() != None)  # noqa: E711
                    ray_skip = si.spawn_ray(ray.d)
                    pi = self.skip_area_emitters(scene, ray_skip, True, skip)
                    si[skip] = pi.compute_surface_interaction(ray_skip, mi.RayFlags.All, skip)
                valid |= active & si.is_valid()
                # emission reached by the BSDF-sampled ray, MIS against the spatial choice
                ds = mi.DirectionSample3f(scene, si, prev_si)
                ds.emitter = dr.select(si.is_valid(), si.shape.emitter(), lt["env"])
                hit = active & (ds.emitter != None)  # noqa: E711
                if self.hide:
                    hit &= depth > 0
                idx = dr.gather(mi.UInt32, lt["lut"],
                                dr.reinterpret_array(mi.UInt32, ds.emitter), hit)
                nd = hit & ~prev_delta
                pj_hit = dr.gather(mi.Float, lt["pmf"], prev_row + idx, nd)
                if self.glossy:  # the glossy choice's probability at the previous vertex
                    gh = nd & (prev_W > 0)
                    q_hit = GL.weight(self, prev_si, prev_si.bsdf(), ctx, prev_row, idx, gh)
                    pj_hit = dr.select(gh, GL.DEFENSIVE * pj_hit + (1.0 - GL.DEFENSIVE) * q_hit
                                       / prev_W, pj_hit)
                em_pdf = self.nl * ds.emitter.pdf_direction(prev_si, ds, nd) * pj_hit
                Le = ds.emitter.eval(si, hit & (prev_pdf > 0))
                Lh = dr.select(hit, beta * _mis_weight(prev_pdf, dr.select(nd, em_pdf, 0.0))
                               * Le, 0.0)
                L += Lh
                if self.direct:
                    Ld += dr.select(depth <= 1, Lh, 0.0)

                active_next = active & si.is_valid() & (depth + 1 < self.max_depth)
                bsdf = si.bsdf(ray)
                # next-event estimation with the spatial emitter choice
                row = self._row(si.p, active_next)
                active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
                W = mi.Float(0.0)  # the glossy choice's B (0: the spatial choice)
                if lt["any"]:
                    us, u2s = [], []
                    for _k in range(self.nl):  # the draw order of one choice per sample
                        us.append(sampler.next_1d(active_em))
                        u2s.append(sampler.next_2d(active_em))
                    if self.glossy:
                        glossy = active_em & mi.has_flag(bsdf.flags(),
                                                         mi.BSDFFlags.GlossyReflection)
                        picks, W = GL.select(self, si, bsdf, ctx, row, us, glossy, active_em)
                    else:
                        picks = [self._select(row, u, active_em) for u in us]
                    for _k in range(self.nl):
                        u2 = u2s[_k]
                        j, pj = picks[_k]
                        a_em = active_em & (pj > 0)
                        em = dr.gather(mi.EmitterPtr, emitters, j, a_em)
                        ds_em, spec = em.sample_direction(si, u2, a_em)
                        a_em &= ds_em.pdf != 0
                        occluded = scene.ray_test(si.spawn_ray_to(ds_em.p), a_em)
                        a_em &= ~occluded
                        wo = si.to_local(ds_em.d)
                        f_em, pdf_em = bsdf.eval_pdf(ctx, si, wo, a_em)
                        mis = dr.select(ds_em.delta, 1.0,
                                        _mis_weight(self.nl * ds_em.pdf * pj, pdf_em))
                        Le_em = dr.select(a_em, beta * mis * f_em * spec / (self.nl * pj), 0.0)
                        L += Le_em
                        if self.direct:
                            Ld += dr.select(depth == 0, Le_em, 0.0)
                # BSDF sampling
                bs, bw = bsdf.sample(ctx, si, sampler.next_1d(active_next),
                                     sampler.next_2d(active_next), active_next)
                ray = si.spawn_ray(si.to_world(bs.wo))
                eta *= bs.eta
                beta *= bw
                prev_si = dr.detach(si, True)
                prev_pdf = bs.pdf
                prev_delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
                prev_row = row
                prev_W = W
                bmax = dr.max(mi.unpolarized_spectrum(beta))
                active_next &= bmax != 0
                rr = depth + 1 >= self.rr_depth
                rr_prob = dr.minimum(bmax * dr.square(eta), 0.95)
                beta[rr & active_next] *= dr.rcp(rr_prob)
                active_next &= ~rr | (sampler.next_1d(active_next) < rr_prob)
                depth[active] += 1
                active = active_next
            return L, valid, [Ld[0], Ld[1], Ld[2]] if self.direct else []

        def aov_names(self):
            return ["direct.R", "direct.G", "direct.B"] if self.direct else []

        def to_string(self):
            return f"SpatialPath[max_depth={self.max_depth}, hide_emitters={self.hide}]"

    _CLASSES[variant] = SpatialPath
    return SpatialPath
