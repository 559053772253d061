"""Spatial emitter selection for next-event estimation (many-light sampling).

Mitsuba's ``path`` integrator picks the emitter of a next-event estimate from one global
distribution (proportional to each emitter's ``sampling_weight``), the same at every shading
point. In scenes with dozens of lamps (tunnel luminaires every few metres, street lamps, the
headlamps and beams of every vehicle) most of a surface point's direct light comes from the
few lamps near it, which a global distribution picks rarely: the estimate is a rare large
sample, heavy-tailed noise that a denoiser lets through.

``spatial`` light sampling picks emitter ``j`` at the shading point ``x`` with probability

    p_j(x) = (1 - EPS) * w_j(x) / sum_k w_k(x) + EPS * g_j,

where ``w_j(x)`` estimates the illuminance that emitter ``j`` gives at ``x`` if unoccluded
(the inverse-square law, e.g. CIE S 017:2020 17-21-035 and Pharr, Jakob & Humphreys, *PBRT*
4th ed., 12.6 "Light sampling" / 12.6.3 "BVH light sampling", whose light-importance measure
is the same quantity bounded over a cluster):

* Lambertian area emitter of luminance ``L`` and area ``A``, centre ``c``: ``w = L A /
  max(|x - c|^2, r^2)`` with ``r`` half the diagonal of the emitter's bounding box (the
  on-axis intensity ``L A`` over the squared distance, bounded near the emitter);
* spot light of peak intensity ``I`` and cut-off angle ``theta``: ``w = I / max(|x - c|^2,
  r_s^2)`` inside the cone, 0 outside (where Mitsuba's spot emits nothing);
* constant (sky) emitter of radiance ``L``: ``w = pi L``, the illuminance of a uniform sky;

and ``g_j`` is the global distribution (the emitters' ``sampling_weight``, normalised over
the emitters that are on). Any ``p_j(x) > 0`` wherever emitter ``j`` can contribute keeps
the estimator unbiased (the estimate is divided by ``p_j(x)``, and multiple importance
sampling with BSDF sampling, Veach 1997, ch. 9, power heuristic, uses the same ``p_j`` at the
previous vertex when a BSDF-sampled ray hits an emitter); the ``EPS`` share of the global
distribution guarantees that, whatever the estimate ``w`` misses (occlusion, emitter
orientation, beam patterns). The path tracer here is otherwise Mitsuba's ``path`` integrator
(same ``max_depth``, ``rr_depth``, ``hide_emitters`` semantics), written in Python on Dr.Jit so
that it is JIT-compiled like the built-in one; ``tests/test_render_noise.py`` checks its
means against the built-in ``path`` at high spp.

``light_sampling``: ``spatial``, ``global`` (Mitsuba's ``path``) or ``auto`` (``spatial`` in
the JIT variants, ``global`` in the scalar ones, where a Python integrator runs per ray).
"""

from __future__ import annotations

import numpy as np

from simgen.errors import InputError
from simgen.render.convert import part_of_key
from simgen.render.scenes.model import SceneDescription

LIGHT_SAMPLING = ("spatial", "global", "auto")
#: share of the global distribution in the spatial one (module docstring)
EPS = 0.1
#: distance bound of spot lights (m): the beam is not followed closer than this
SPOT_RADIUS_M = 0.5
KIND_AREA, KIND_SPOT, KIND_ENV = 0, 1, 2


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
    ``scene.emitters_dr()``): the key of its part / spot / env in ``desc`` (the key used by
    :func:`simgen.render.convert.build_mitsuba`), kind, centre, bound radius^2, intensity
    measure, spot axis and cut-off cosine, and its ``sampling_weight``."""
    spots = {f"spot_{s.name}": s for s in desc.spots}
    envs = {f"env_{e.name}": e for e in desc.envs}
    rows = []
    for e in scene.emitters():
        shape = e.get_shape()
        key = shape.id() if shape is not None else e.id()
        if shape is not None:
            part = desc.parts[part_of_key(key)]
            em = part.emission
            v = np.asarray(shape.bbox().min), np.asarray(shape.bbox().max)
            lo, hi = (np.asarray(x, float).ravel() for x in v)
            mean_rel = float(np.mean(em.texture)) if em.texture is not None else 1.0
            row = (KIND_AREA, 0.5 * (lo + hi), max(float(np.sum((0.5 * (hi - lo)) ** 2)),
                                                   1e-6),
                   em.luminance_cd_m2 * mean_rel * float(shape.surface_area()[0]),
                   (0.0, 0.0, 1.0), -1.0)
            sw_key = f"{key}.emitter.sampling_weight"
        elif key in spots:
            s = spots[key]
            d = np.asarray(s.direction, float)
            row = (KIND_SPOT, np.asarray(s.position, float), SPOT_RADIUS_M ** 2,
                   float(s.intensity_cd), d / np.linalg.norm(d),
                   float(np.cos(np.radians(s.cutoff_deg))))
            sw_key = f"{key}.sampling_weight"
        elif key in envs:
            row = (KIND_ENV, np.zeros(3), 1.0, float(np.pi * envs[key].luminance_cd_m2),
                   (0.0, 0.0, 1.0), -1.0)
            sw_key = f"{key}.sampling_weight"
        else:
            raise InputError(f"light sampling: emitter {key!r} is not in the scene description")
        sw = float(np.ravel(params[sw_key])[0]) if sw_key in params else 1.0
        rows.append((key,) + row + (sw,))
    return {
        "keys": [r[0] for r in rows],
        "kind": np.array([r[1] for r in rows], np.uint32),
        "centre": np.array([r[2] for r in rows], np.float64).reshape(-1, 3),
        "r2": np.array([r[3] for r in rows], np.float64),
        "intensity": np.array([r[4] for r in rows], np.float64),
        "axis": np.array([r[5] for r in rows], np.float64).reshape(-1, 3),
        "cos_cutoff": np.array([r[6] for r in rows], np.float64),
        "sampling_weight": np.array([r[7] for r in rows], np.float64),
    }


def integrator(mi, max_depth: int, hide_emitters: bool):
    """A new spatial-light-sampling path integrator of the active variant."""
    props = mi.Properties()
    props["max_depth"] = int(max_depth)
    props["hide_emitters"] = bool(hide_emitters)
    return _integrator_class(mi)(props)


def set_lights(integ, mi, scene, table: dict, on) -> None:
    """Load the emitter table into ``integ`` with only the emitters ``on`` (a bool per table
    row) selectable: the others get probability 0 (their emission is 0 in this pass)."""
    import drjit as dr

    on = np.asarray(on, bool)
    sw = np.where(on, table["sampling_weight"], 0.0)
    inten = np.where(on, table["intensity"], 0.0)
    g = sw / sw.sum() if sw.sum() > 0 else np.where(on, 1.0 / max(on.sum(), 1), 0.0)
    rid = np.asarray(dr.reinterpret_array(mi.UInt32, scene.emitters_dr()), np.int64)
    lut = np.zeros(int(rid.max()) + 2 if rid.size else 2, np.uint32)
    lut[rid] = np.arange(rid.size, dtype=np.uint32)

    def f(a):
        x = mi.Float(np.ascontiguousarray(a, np.float32).ravel())
        dr.make_opaque(x)
        return x

    def u(a):
        x = mi.UInt32(np.ascontiguousarray(a, np.uint32).ravel())
        dr.make_opaque(x)
        return x

    c = table["centre"]
    ax = table["axis"]
    integ.lights = {
        "n": u([rid.size]), "kind": u(table["kind"]), "cx": f(c[:, 0]), "cy": f(c[:, 1]),
        "cz": f(c[:, 2]), "r2": f(table["r2"]), "I": f(inten), "ax": f(ax[:, 0]),
        "ay": f(ax[:, 1]), "az": f(ax[:, 2]), "cc": f(table["cos_cutoff"]), "g": f(g),
        "lut": u(lut), "any": bool(on.any()),
    }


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
            self.lights = None

        def _w(self, p, j, active):
            lt = self.lights
            kind = dr.gather(mi.UInt32, lt["kind"], j, active)
            c = mi.Point3f(dr.gather(mi.Float, lt["cx"], j, active),
                           dr.gather(mi.Float, lt["cy"], j, active),
                           dr.gather(mi.Float, lt["cz"], j, active))
            a = mi.Vector3f(dr.gather(mi.Float, lt["ax"], j, active),
                            dr.gather(mi.Float, lt["ay"], j, active),
                            dr.gather(mi.Float, lt["az"], j, active))
            d = p - c
            d2 = dr.squared_norm(d)
            inten = dr.gather(mi.Float, lt["I"], j, active)
            w = inten / dr.maximum(d2, dr.gather(mi.Float, lt["r2"], j, active))
            out_cone = (kind == KIND_SPOT) & (
                dr.dot(d, a) < dr.gather(mi.Float, lt["cc"], j, active) * dr.sqrt(d2))
            w = dr.select(out_cone, 0.0, w)
            return dr.select(kind == KIND_ENV, inten, w)

        def _prob(self, p, j, wsum, active):
            g = dr.gather(mi.Float, self.lights["g"], j, active)
            spatial = (1.0 - EPS) * self._w(p, j, active) / wsum + EPS * g
            return dr.select(wsum > 0, spatial, g)

        @dr.syntax
        def _wsum(self, p, active):
            import drjit as dr
            import mitsuba as mi

            n = dr.gather(mi.UInt32, self.lights["n"], mi.UInt32(0))
            j = mi.UInt32(0)
            wsum = mi.Float(0.0)
            while active & (j < n):
                wsum += self._w(p, j, active)
                j += 1
            return wsum

        @dr.syntax
        def _select(self, p, wsum, u, active):
            import drjit as dr
            import mitsuba as mi

            n = dr.gather(mi.UInt32, self.lights["n"], mi.UInt32(0))
            j = mi.UInt32(0)
            acc = mi.Float(0.0)
            sel = mi.UInt32(0)
            psel = mi.Float(0.0)
            found = mi.Bool(False)
            while active & (j < n) & ~found:
                pj = self._prob(p, j, wsum, active)
                acc += pj
                # the first j with u < acc; the last j with p_j > 0 if rounding leaves u above
                upd = pj > 0
                sel = dr.select(upd, j, sel)
                psel = dr.select(upd, pj, psel)
                found |= upd & (u < acc)
                j += 1
            return sel, psel

        @dr.syntax
        def sample(self, scene, sampler, ray, medium=None, active=True):
            import drjit as dr
            import mitsuba as mi

            lt = self.lights
            ctx = mi.BSDFContext()
            ray = mi.Ray3f(ray)
            active = mi.Bool(active)
            L = mi.Spectrum(0.0)
            beta = mi.Spectrum(1.0)
            depth = mi.UInt32(0)
            eta = mi.Float(1.0)
            prev_si = dr.zeros(mi.SurfaceInteraction3f)
            prev_pdf = mi.Float(1.0)
            prev_delta = mi.Bool(True)
            prev_wsum = mi.Float(0.0)
            valid = mi.Bool(False)
            emitters = scene.emitters_dr()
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
                hit = active & (ds.emitter != None)  # noqa: E711
                if self.hide:
                    hit &= depth > 0
                idx = dr.gather(mi.UInt32, lt["lut"],
                                dr.reinterpret_array(mi.UInt32, ds.emitter), hit)
                nd = hit & ~prev_delta
                em_pdf = ds.emitter.pdf_direction(prev_si, ds, nd) * \
                    self._prob(prev_si.p, idx, prev_wsum, nd)
                Le = ds.emitter.eval(si, hit & (prev_pdf > 0))
                L += dr.select(hit, beta * _mis_weight(prev_pdf, dr.select(nd, em_pdf, 0.0))
                               * Le, 0.0)

                active_next = active & si.is_valid() & (depth + 1 < self.max_depth)
                bsdf = si.bsdf(ray)
                # next-event estimation with the spatial emitter choice
                wsum = self._wsum(si.p, active_next)
                active_em = active_next & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
                u = sampler.next_1d(active_em)
                u2 = sampler.next_2d(active_em)
                if lt["any"]:
                    j, pj = self._select(si.p, wsum, u, active_em)
                    active_em &= pj > 0
                    em = dr.gather(mi.EmitterPtr, emitters, j, active_em)
                    ds_em, spec = em.sample_direction(si, u2, active_em)
                    active_em &= ds_em.pdf != 0
                    occluded = scene.ray_test(si.spawn_ray_to(ds_em.p), active_em)
                    active_em &= ~occluded
                    wo = si.to_local(ds_em.d)
                    f_em, pdf_em = bsdf.eval_pdf(ctx, si, wo, active_em)
                    mis = dr.select(ds_em.delta, 1.0, _mis_weight(ds_em.pdf * pj, pdf_em))
                    L += dr.select(active_em, beta * mis * f_em * spec / pj, 0.0)
                # BSDF sampling
                bs, bw = bsdf.sample(ctx, si, sampler.next_1d(active_next),
                                     sampler.next_2d(active_next), active_next)
                ray = si.spawn_ray(si.to_world(bs.wo))
                eta *= bs.eta
                beta *= bw
                prev_si = dr.detach(si, True)
                prev_pdf = bs.pdf
                prev_delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
                prev_wsum = wsum
                bmax = dr.max(mi.unpolarized_spectrum(beta))
                active_next &= bmax != 0
                rr = depth + 1 >= self.rr_depth
                rr_prob = dr.minimum(bmax * dr.square(eta), 0.95)
                beta[rr & active_next] *= dr.rcp(rr_prob)
                active_next &= ~rr | (sampler.next_1d(active_next) < rr_prob)
                depth[active] += 1
                active = active_next
            return L, valid, []

        def aov_names(self):
            return []

        def to_string(self):
            return f"SpatialPath[max_depth={self.max_depth}, hide_emitters={self.hide}]"

    _CLASSES[variant] = SpatialPath
    return SpatialPath
