"""Adaptive sampling of a light-group pass (``render_description(..., adaptive_spp=)``).

Within the group's sample budget (``spp`` samples per pixel, ``spp * W * H`` in all):

1. **first pass**: two independent half-passes of ``h = max(1, round(spp * (1 - f) / 2))``
   spp each (two sampler seeds), ``f`` = ``adaptive_spp``, the fraction of the budget spent
   adaptively;
2. **tile noise estimate** (the two-buffer variance of Rousselle, Knaus & Zwicker, *Adaptive
   sampling and reconstruction using greedy error minimization*, SIGGRAPH Asia 2011: the
   squared difference of two independent half-buffers estimates the variance of their mean,
   ``(a - b)^2 / 4``): per tile of ``TILE`` x ``TILE`` px, on the luminance,
   ``v_t = mean((Y_a - Y_b)^2 / 4) / (mean((Y_a + Y_b) / 2) + floor)^2``, the relative variance
   of the first pass; ``floor`` = ``REL_FLOOR`` x the image's mean luminance keeps an
   almost black tile (sky) from taking the budget for a noise nobody sees;
3. **allocation** (a minimax form of the error-driven sample distribution surveyed by
   Zwicker et al., *Recent advances in adaptive sampling and reconstruction for Monte Carlo
   rendering*, Eurographics STAR 2015): extra spp ``x_t`` so that the tiles' relative
   variances after the extra pass, ``v_t * n1 / (n1 + x_t)`` (``n1 = 2 h``), are equal to a
   common level ``lambda`` on every tile that gets samples (water filling:
   ``x_t = max(0, n1 * (v_t / lambda - 1))``, ``lambda`` by bisection so that
   ``sum x_t * tile pixels`` is at most the rest of the budget), each ``x_t`` rounded *down*
   to an integer and at most ``MAX_EXTRA`` x ``spp``, so the total never exceeds the budget;
4. **extra pass**: the chosen tiles' samples as one list (:func:`render_samples`: the
   sensor's own ray generation and the group's integrator over a list of samples, box filter,
   independent sampler; the pixel list is a JIT array, not a literal, and the wavefronts have
   power-of-two sizes, so one kernel serves any set of tiles; Mitsuba's film crop windows,
   ``crop_offset_x/y``, bake the crop offset into the kernel as a literal: a new compile,
   0.5-0.6 s on Mitsuba's Cornell box, for every offset);
5. **merge**: per pixel, weighted by sample count, ``(n1 * first + x * extra) / (n1 + x)``.

Each pass alone is an unbiased estimate. The merge is not exactly unbiased: the choice of the
tiles depends on the first pass (Kirk & Arvo, *Unbiased sampling techniques for image
synthesis*, SIGGRAPH 1991): a tile whose first pass holds a bright outlier (high measured
variance, high mean) gets more samples and so a lower weight on that outlier.
``tests/test_render_adaptive.py`` checks the region means of the merged render (no denoiser)
against the spatial reference (within 3 combined standard errors and 1.5 %). The albedo /
normal AOVs are a separate primary-ray pass (:mod:`simgen.render.renderer`), not part of the
group's samples.
"""

from __future__ import annotations

import numpy as np

from simgen.errors import InputError
from simgen.photometry import REC709_Y
from simgen.render.convert import jit_array

#: tile side in pixels of the noise estimate
TILE = 16
#: the luminance floor of the relative noise, as a fraction of the image's mean luminance
REL_FLOOR = 0.01
#: the largest extra sample count of a tile, in units of the group's spp
MAX_EXTRA = 8
_YW = np.asarray(REC709_Y, np.float64)


def check_fraction(f) -> float:
    """``adaptive_spp`` as a float in [0, 1) (0: no adaptive sampling)."""
    try:
        v = float(f)
    except (TypeError, ValueError):
        raise InputError(f"adaptive_spp: must be a number in [0, 1), got {f!r}") from None
    if not 0.0 <= v < 1.0:
        raise InputError(f"adaptive_spp: must be in [0, 1), got {f!r}")
    return v


def first_pass_spp(spp: int, f: float) -> int:
    """spp of each of the two first half-passes (step 1 of the module docstring)."""
    return max(1, int(round(int(spp) * (1.0 - f) / 2.0)))


def tile_noise(a: np.ndarray, b: np.ndarray, tile: int = TILE) -> np.ndarray:
    """Relative variance ``v_t`` of the mean of the two half-passes ``a``, ``b`` (HxWx3) per
    tile (step 2 of the module docstring): a (ceil(H/tile), ceil(W/tile)) array."""
    ya, yb = a.astype(np.float64) @ _YW, b.astype(np.float64) @ _YW
    H, W = ya.shape
    ty, tx = -(-H // tile), -(-W // tile)
    lab = (np.arange(H)[:, None] // tile) * tx + np.arange(W)[None, :] // tile
    n = np.bincount(lab.ravel(), minlength=ty * tx)
    d2 = np.bincount(lab.ravel(), weights=((ya - yb) ** 2 / 4).ravel(), minlength=ty * tx)
    m = np.bincount(lab.ravel(), weights=(0.5 * (ya + yb)).ravel(), minlength=ty * tx)
    floor = REL_FLOOR * max(float(0.5 * (ya + yb).mean()), 1e-30)
    return ((d2 / n) / (m / n + floor) ** 2).reshape(ty, tx)


def allocate(v: np.ndarray, n1: int, budget: float, tile_pixels: np.ndarray,
             max_extra: int) -> np.ndarray:
    """Extra spp per tile (step 3 of the module docstring): water filling of the relative
    variances ``v`` (first pass of ``n1`` spp) with at most ``budget`` samples in all, each
    tile's count rounded down to an integer <= ``max_extra``. ``tile_pixels``: pixels per
    tile."""
    v = np.asarray(v, np.float64).ravel()
    px = np.asarray(tile_pixels, np.float64).ravel()
    if budget <= 0 or not np.any(v > 0):
        return np.zeros(v.shape, np.int64)

    def extra(lam):
        return np.floor(np.minimum(np.maximum(0.0, n1 * (v / lam - 1.0)), max_extra))

    lo, hi = 1e-30, float(v.max())        # extra(hi) = 0; extra(lo) = the cap everywhere
    if float((extra(lo) * px).sum()) <= budget:
        return extra(lo).astype(np.int64)
    for _ in range(200):
        mid = np.sqrt(lo * hi)
        if float((extra(mid) * px).sum()) > budget:
            lo = mid
        else:
            hi = mid
    return extra(hi).astype(np.int64)


#: the smallest wavefront of :func:`render_samples`, in samples
MIN_WAVEFRONT = 1 << 14


def wavefront_size(total: int) -> int:
    """Samples per wavefront of :func:`render_samples`: a power of two of about a quarter of
    the pass (at least ``MIN_WAVEFRONT``), so that a few sizes serve every tile selection."""
    return 1 << int(np.ceil(np.log2(max(int(total) // 4, MIN_WAVEFRONT))))


def render_samples(mi, scene, sensor, integrator, pixel_of_sample: np.ndarray, seed_of,
                   width: int, height: int) -> tuple:
    """(radiance sum per pixel, HxWx3 float64; samples traced including the padding) of one
    sample for each entry of ``pixel_of_sample`` (flat pixel indices ``y * width + x``): the
    ray generation of Mitsuba's ``SamplingIntegrator.render`` (a uniform position in the pixel,
    the box filter; the sensor's ``sample_ray_differential`` and ray weight) with the
    integrator's ``sample``, over a list of samples instead of the film. Independent sampler
    (no per-pixel sample count in the kernel, so one kernel serves every allocation), in
    wavefronts of :func:`wavefront_size` samples, the last one padded with samples whose
    results are dropped; ``seed_of(j)``: the sampler seed of wavefront j."""
    import drjit as dr

    ps = np.asarray(pixel_of_sample, np.int64)
    n = len(ps)
    C = wavefront_size(n)
    sampler = mi.load_dict({"type": "independent", "sample_count": 1})
    acc = np.zeros((height * width, 3), np.float64)
    for j, start in enumerate(range(0, n, C)):
        chunk = ps[start:start + C]
        m = len(chunk)
        chunk = np.concatenate([chunk, np.zeros(C - m, np.int64)])
        sampler.seed(seed_of(j), C)
        p = jit_array(mi.UInt32, chunk, np.uint32)
        w_ = dr.opaque(mi.UInt32, int(width))
        py = p // w_
        px = p - py * w_
        pos = mi.Vector2f(mi.Float(px), mi.Float(py)) + sampler.next_2d()
        scale = mi.Vector2f(dr.opaque(mi.Float, 1.0 / width),
                            dr.opaque(mi.Float, 1.0 / height))
        ray, weight = sensor.sample_ray_differential(0.0, 0.0, pos * scale, mi.Point2f(0.5))
        spec, _valid, _aovs = integrator.sample(scene, sampler, ray, None, True)
        L = spec * weight
        dr.eval(L)
        for c in range(3):
            acc[:, c] += np.bincount(chunk[:m], weights=np.asarray(L[c], np.float64)[:m],
                                     minlength=height * width)
    return acc.reshape(height, width, 3), -(-n // C) * C


def refine(mi, scene, sensor, integrator, a: np.ndarray, b: np.ndarray, spp: int, f: float,
           seed_of) -> tuple:
    """Steps 2-5 of the module docstring on the two first half-passes ``a``, ``b`` (HxWx3,
    ``first_pass_spp(spp, f)`` spp each). ``seed_of(j)``: the sampler seed of extra wavefront
    j. Returns (merged HxWx3 float32, per-pixel extra spp HxW, extra samples merged, samples
    traced in the extra wavefronts including their padding)."""
    H, W = a.shape[:2]
    n1 = 2 * first_pass_spp(spp, f)
    first = 0.5 * (a.astype(np.float64) + b.astype(np.float64))
    budget = float(int(spp) - n1) * W * H
    v = tile_noise(a, b)
    ty, tx = v.shape
    ys = np.minimum(TILE, H - TILE * np.arange(ty))
    xs = np.minimum(TILE, W - TILE * np.arange(tx))
    x = allocate(v, n1, budget, ys[:, None] * xs[None, :], MAX_EXTRA * int(spp))
    xp = np.repeat(np.repeat(x.reshape(ty, tx), TILE, 0), TILE, 1)[:H, :W]
    used = int(xp.sum())
    if used == 0:
        return first.astype(np.float32), xp, 0, 0
    pix = np.repeat(np.arange(H * W), xp.ravel())
    s, traced = render_samples(mi, scene, sensor, integrator, pix, seed_of, W, H)
    merged = (n1 * first + s) / (n1 + xp)[..., None]
    return merged.astype(np.float32), xp, used, traced
