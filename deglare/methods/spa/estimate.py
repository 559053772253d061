"""The spa algorithm (Algorithm 1 of Alam, Kaleem and Kelouwani (2024)): :func:`spa`, :func:`spa_estimate`.

See :mod:`deglare.methods.spa` for the model and the steps.
"""

from __future__ import annotations

import contextlib
import functools
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from deglare.methods import noise_gain
from deglare.methods.common import (
    as_image,
    central_value,
    check_not_all_saturated,
    check_nsr,
    map_channels,
    require_gsf,
    saturated_mask,
    saturation_levels,
    wiener_deconvolve,
)
from deglare.methods.spa.colour import output_on_s
from deglare.methods.spa.dark_points import _dilate, select_dark_points
from deglare.methods.spa.glare import _image_glare_at, _point_glare_map, padded_image
from deglare.methods.spa.sources import AvoidBand, SourceEstimate, _ChannelProblem
from simgen.camera.convolve import convolve
from simgen.errors import InputError

NEAR_CLIP_PX = 2  # demosaicing reach around a clipped pixel of a colour capture (near_clip_px)
BOUND_PX = 1  # a row's bound: the largest unclipped capture in its 3 x 3 (sources._row_bounds)
FLOOR_PX = 1.5  # no row at the ISP's 0 floor or this near it (sources._off_floor)

PARAMS = {
    "nsr": "noise-to-signal ratio of the final Wiener deconvolution (default 1e-4)",
    "refine": "residual-correction steps of the final Wiener deconvolution (default 0)",
    "keep_noise": "step 5 weights the deconvolution's correction by the local signal-to-noise "
                  "ratio, so the capture's noise keeps gain 1 (deglare.methods.noise_gain; "
                  "default true)",
    "patch_px": "dark-channel patch (He et al.), the smallest cell for D (default 15)",
    "dark_points": "target number of dark pixels D (one per cell; default 800)",
    "cell_px": "cell size for D in pixels (default: from dark_points, at least patch_px)",
    "blur_sigma_px": "Gaussian blur before the dark channel (default 1.5 px)",
    "margin_px": "D keeps this far from saturated pixels (default 3 px)",
    "max_components": "saturated components with their own radiance (default 24)",
    "max_saturated_fraction": "above this clipped share of the frame, no source estimate "
                              "(Wiener on the clipped capture; default 0.18, from a measured "
                              "curve: see the package docstring)",
    "near_clip_px": "reach (px) of demosaicing around a clipped pixel: no constraint or data "
                    "row there (default: 0 when the channels are identical, a mono sensor, "
                    "else 2)",
    "bound_px": "each non-exceedance row's bound is the largest unclipped capture within this "
                "many px (Chebyshev) of it, against the demosaicing's zipper undershoot "
                "(default: 0 when the channels are identical, a mono sensor, else 1)",
    "floor_px": "near the clipped set, no data or constraint row at a censored 0 (another "
                "channel lit: the colour matrix's undershoot cut at the ISP's floor) or within "
                "this many px of one (sources._off_floor; default 1.5; negative: keep them)",
    "max_layers": "nested footprint layers per component (default 6)",
    "scene_glare": "remove the scene's own stray light at D and re-estimate (default true)",
    "scene_fraction": "pixels whose estimated source glare is below this fraction of the capture "
                      "count as scene (default 0.1)",
    "ring_points": "U pixels bordering S used as constraints (default 800)",
    "tol": "relative tolerance of the non-exceedance constraint (default 0.02)",
    "lam": "weight of the scene's own light at D (L1, relative to the data misfit): the fit is "
           "the quantile min(1, lam) / (1 + min(1, lam)) regression of Y(D); default 1/3 = "
           "quantile 0.25, a robust lower envelope; -> 0: as much stray light as the "
           "constraints allow; >= 1: the median",
    "direct_budget": "largest points x pixels for the exact direct-sum basis (default 3e7)",
}


@dataclass
class SpaResult:
    output: np.ndarray  # H x W x C float32
    sources: list = field(default_factory=list)
    filled: np.ndarray | None = None  # Y^: the capture with S substituted (float64)
    info: dict = field(default_factory=dict)
    # seconds per stage, {stage: {"wall": s, "cpu": s}} (see _Stages); kept out of ``info`` so
    # that reports built from ``info`` stay the same byte for byte on a rerun
    timing: dict = field(default_factory=dict)


class _Stages:
    """Wall and CPU seconds per named stage of one spa call (``timing`` of :class:`SpaResult`;
    ``benchmarks/deglare.py`` prints the split). CPU: the process's (all threads), or with
    ``thread=True`` the calling thread's, for the stages that run per channel in threads
    (``problems``, ``solve``, ``scene_glare``: summed over the channels, so their wall times
    may add up to more than the elapsed ``sources`` that holds them)."""

    def __init__(self):
        self.timing: dict = {}
        self._lock = threading.Lock()

    @contextlib.contextmanager
    def __call__(self, name, thread=False):
        cpu = time.thread_time if thread else time.process_time
        w0, c0 = time.perf_counter(), cpu()
        try:
            yield
        finally:
            w, c = time.perf_counter() - w0, cpu() - c0
            with self._lock:
                t = self.timing.setdefault(name, {"wall": 0.0, "cpu": 0.0})
                t["wall"] += w
                t["cpu"] += c


def spa(image, gsf, *, saturation=None, **params) -> np.ndarray:
    """Linear stage: saturated-pixel-aware deconvolution; returns ``H x W x C`` float32."""
    return spa_estimate(image, gsf, saturation=saturation, **params).output


def spa_estimate(image, gsf, *, saturation=None, nsr: float = 1e-4, refine: int = 0,
                 patch_px: int = 15,
                 dark_points: int = 800, cell_px: int | None = None,
                 blur_sigma_px: float = 1.5, margin_px: int = 3, max_components: int = 24,
                 ring_points: int = 800, tol: float = 0.02, lam: float | None = None,
                 direct_budget: float = 3e7, max_layers: int = 6, scene_glare: bool = True,
                 scene_fraction: float = 0.1, max_saturated_fraction: float = 0.18,
                 near_clip_px: int | None = None, keep_noise: bool = True,
                 bound_px: int | None = None, floor_px: float = FLOOR_PX) -> SpaResult:
    """Algorithm 1 with its intermediate estimates (see :mod:`deglare.methods.spa`)."""
    stage = _Stages()
    with stage("input"):
        img = as_image(image, "spa")
        H, W, C = img.shape
        require_gsf(gsf, "spa", C)
        nsr = check_nsr(nsr, "spa")
        patch_px = int(patch_px)
        if patch_px < 1:
            raise InputError(f"spa: patch_px = {patch_px} must be >= 1")
        if H < patch_px or W < patch_px:
            raise InputError(f"spa: image {H}x{W} is smaller than the {patch_px}x{patch_px} "
                             "dark-channel patch")
        if max_components < 1:
            raise InputError(f"spa: max_components = {max_components} must be >= 1")
        if not (0 <= tol < 1):
            raise InputError(f"spa: tol = {tol} must be in [0, 1)")
        levels = saturation_levels(saturation, C, "spa")
        mask = saturated_mask(img, levels)
        check_not_all_saturated(mask, "spa")
        any_sat = mask.any(axis=2)

    def deconvolve(y):  # step 5 (and the paths without a source estimate)
        with stage("wiener"):
            x = wiener_deconvolve(y, gsf, nsr, refine)
        if keep_noise:
            with stage("keep_noise"):
                x = noise_gain.keep_noise(y, x)
        return x

    def result(out, *rest):
        with stage("output_float32"):
            out = out.astype(np.float32)
        return SpaResult(out, *rest, timing=stage.timing)

    if not mask.any():
        return result(deconvolve(img), [], img,
                      {"saturated_px": 0, "note": "no saturated pixel: Wiener"})

    frac = float(any_sat.mean())
    if frac > max_saturated_fraction:
        # most of the scene itself clipped: the saturated set is no longer a few light sources
        # and the dark-channel stray-light estimate has nothing to stand on; keep S at the clip
        # level (the least that was there) and deconvolve, i.e. Wiener on the clipped capture
        return result(deconvolve(img), [], img,
                      {"saturated_px": int(any_sat.sum()),
                       "note": f"{100 * frac:.1f} % of the pixels clipped (> "
                               f"{100 * max_saturated_fraction:.0f} %): no source estimate, "
                               "Wiener on the clipped capture"})
    # 1. dark points D (dark_points.select_dark_points)
    with stage("dark_points"):
        dy, dx, cell = select_dark_points(
            img, levels, any_sat, blur_sigma_px=blur_sigma_px, margin_px=margin_px,
            patch_px=patch_px, dark_points=dark_points, cell_px=cell_px)

    info: dict = {"saturated_px": int(any_sat.sum()), "dark_points": int(dy.size),
                  "cell_px": cell, "channels": []}
    with stage("avoid_band"):
        # within the demosaicing reach of a clipped pixel no channel is a datum (package
        # docstring)
        mono = C == 1 or all(np.array_equal(img[:, :, 0], img[:, :, c]) for c in range(1, C))
        if near_clip_px is None:  # a mono sensor's replicated channels were never demosaiced
            near_clip_px = 0 if mono else NEAR_CLIP_PX
        if bound_px is None:
            bound_px = 0 if mono else BOUND_PX
        floor = None if floor_px is None or float(floor_px) < 0 else float(floor_px)
        info.update(near_clip_px=int(near_clip_px), bound_px=int(bound_px), floor_px=floor)
        avoid = (AvoidBand(_dilate(any_sat, int(near_clip_px))) if near_clip_px > 0
                 else None)
        clip = np.where(np.isfinite(levels) & (levels > 0), levels, np.inf)

    def others(c):  # the largest other channel relative to its clip level (the floor rule),
        # at given pixels (qy, qx): only the rows near the avoided band ask
        if floor is None or C == 1:
            return None
        ks = [k for k in range(C) if k != c]

        def at(qy, qx):
            return functools.reduce(np.maximum, (img[qy, qx, k] / clip[k] for k in ks))
        return at

    def channel(c):  # steps 2-3 of one channel (independent of the others: in threads)
        with stage("problems", thread=True):
            p = _ChannelProblem(
                img[:, :, c], mask[:, :, c], float(levels[c]), gsf, c, W, (dy, dx),
                blur_sigma_px, max_components, ring_points, tol, lam, direct_budget,
                max(int(max_layers), 1), central_value(gsf, H, W, c), avoid, int(bound_px),
                floor, others(c))
        with stage("solve", thread=True):
            r = p.solve(final=not scene_glare)
        if not scene_glare:
            return p, r
        # 3b. the scene's own stray light: the scene is the unsaturated pixels where the first
        #     estimate's source glare (point sources at the cores, on a 4-px grid) is below
        #     scene_fraction of the capture, with radiance Y / g(0); its glare at the points
        #     (minus each pixel's own term) is removed from the data, sources re-estimated
        with stage("scene_glare", thread=True):
            pts = [(src.core_yx if src.core_yx is not None else
                    tuple(int(round(v)) for v in src.centroid_yx), src.integrated)
                   for src in r[0] if src.integrated > 0]
            glare_s = _point_glare_map(pts, p.kern, H, W, step=4)
            y = img[:, :, c]
            g0 = central_value(gsf, H, W, c)
            pad, scene = padded_image(H, W)  # the scene written into the summation's frame
            np.divide(np.maximum(y, 0.0), g0, out=scene,
                      where=~mask[:, :, c] & (glare_s < scene_fraction * y))
            off = np.zeros(p.py.size)  # at D only: next to S the sources' glare dominates
            off[:p.nd] = _image_glare_at(scene, p.py[:p.nd], p.px[:p.nd], p.kern, padded=pad)
        with stage("solve", thread=True):
            return p, p.solve(offset=off)

    with stage("sources"):
        chans = [c for c in range(C) if mask[:, :, c].any()]
        done = map_channels(channel, chans)
        probs = {c: d[0] for c, d in zip(chans, done)}
        results = {c: d[1] for c, d in zip(chans, done)}
    with stage("fill"):
        sources: list[SourceEstimate] = []
        for c in range(C):
            if c in results:
                sources.extend(results[c][0])
                info["channels"].append(results[c][1])
            else:
                info["channels"].append({"channel": c, "saturated_px": 0})

        # 4. substitute the capture G*X_s (at least the clip level) into S
        filled = img.copy()
        if any(r[3] is None for r in results.values()):
            # the X_s planes of the channels summed directly stay 0: the convolution is per
            # channel and only the others' glare is read
            xs_stack = np.zeros_like(img)
            for c, r in results.items():
                if r[2] is not None:
                    xs_stack[:, :, c] = r[2]
            glare_s = convolve(xs_stack, gsf)
        for c, r in results.items():
            sc = mask[:, :, c]
            g = r[3] if r[3] is not None else glare_s[:, :, c][sc]
            filled[:, :, c][sc] = np.maximum(g, levels[c])
    out = deconvolve(filled)
    # 6. the output on S: the clip level per channel, a coloured source's fringe colour
    with stage("output_on_s"):
        source_px = np.zeros((H, W), bool)
        for c, p in probs.items():
            ids = [i for src in results[c][0] if src.is_source for i in src.label_ids]
            if ids:
                source_px |= np.isin(p.labels, ids)
        out, info["output_on_s"] = output_on_s(out, img, mask, levels, source_px)
    return result(out, sources, filled, info)
