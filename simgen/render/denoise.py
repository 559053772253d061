"""Denoising of the Monte Carlo (reflected-light) part of a light-group render.

The renderer splits each light group into

* the **directly seen emission** (primary rays that hit an emitter: Mitsuba's ``path``
  integrator with ``max_depth = 1``), which has no Monte Carlo noise except the anti-aliasing
  of emitter edges, and is never filtered: sources keep their luminance exactly;
* the **reflected light** (``path`` with ``hide_emitters = true``; light transport is linear,
  so emission + reflection is the full image of the group), which carries all of the noise.

Only the reflected part goes through the denoiser. ``"oidn"`` is Intel Open Image Denoise
(Áfra, *Intel Open Image Denoise*, 2019-2024, https://www.openimagedenoise.org; the ``RT``
filter, a U-Net trained on path-traced images) through the ``pyoidn`` binding, in HDR mode,
guided by the albedo and shading-normal AOVs, which are noise-free here (primary rays only,
box-filtered over >= 16 samples: ``cleanAux``). OIDN's HDR mode works in a log-like transfer
internally, so it takes absolute cd/m^2 values. It is not an unbiased estimator: on dim
surfaces beside bright ones it moved the mean by up to -11 % / +7 % (demo scenes, 8 spp), so
the denoised reflected light is rescaled per scene part to the noisy render's luminance sum
over that part, an unbiased estimate (:func:`match_part_means`). ``tests/test_render_noise.py``
checks the means of flat regions against a high-spp reference.

``"none"`` renders each group in one path-traced pass (as before the split). ``"auto"`` is
``"oidn"`` when ``pyoidn`` imports and ``"none"`` otherwise (with a warning).
"""

from __future__ import annotations

import warnings

import numpy as np

from simgen.errors import InputError

DENOISERS = ("oidn", "none", "auto")


def available() -> bool:
    """Whether the OIDN binding (``pyoidn``) imports on this machine."""
    try:
        import pyoidn  # noqa: F401
    except Exception:  # noqa: BLE001 - a missing or broken native library alike
        return False
    return True


def resolve(name: str) -> str:
    """The concrete denoiser of ``name`` (``auto`` -> ``oidn`` or ``none``)."""
    if name not in DENOISERS:
        raise InputError(f"denoiser: must be one of {', '.join(DENOISERS)}, got {name!r}")
    if name == "auto":
        if available():
            return "oidn"
        warnings.warn("render.denoiser = 'auto': pyoidn is not importable, rendering without "
                      "a denoiser (noisier images; pip install pyoidn)", RuntimeWarning,
                      stacklevel=3)
        return "none"
    if name == "oidn" and not available():
        raise InputError("denoiser: 'oidn' needs the pyoidn package (pip install pyoidn), "
                         "or set render.denoiser = 'none'")
    return name


def denoise(color: np.ndarray, albedo: np.ndarray | None, normal: np.ndarray | None,
            method: str = "oidn") -> np.ndarray:
    """Denoised copy of the HxWx3 linear radiance ``color`` (cd/m^2). ``albedo`` (0..1) and
    ``normal`` (unit vectors, any frame) are noise-free guides of the same size or None."""
    if method == "none":
        return color
    if method != "oidn":
        raise InputError(f"denoiser: unknown method {method!r}")
    import pyoidn

    c = np.ascontiguousarray(np.maximum(np.nan_to_num(color, nan=0.0, posinf=0.0), 0.0),
                             np.float32)
    if not np.any(c > 0):
        return c
    a = None if albedo is None else np.ascontiguousarray(np.clip(albedo, 0.0, 1.0), np.float32)
    n = None
    if normal is not None and a is not None:
        n = np.nan_to_num(np.asarray(normal, np.float32))
        n = np.ascontiguousarray(np.clip(n, -1.0, 1.0), np.float32)
    out = pyoidn.denoise(c, a, n, hdr=True, clean_aux=a is not None, quality="high")
    return np.maximum(np.asarray(out, np.float32), 0.0)


#: parts with fewer pixel centres than this keep the denoiser's output as it is
MIN_PART_PIXELS = 256
#: the per-part factor is clipped to this range (module docstring of :func:`match_part_means`)
MAX_PART_SCALE = 1.1


def match_part_means(noisy: np.ndarray, denoised: np.ndarray, part_index: np.ndarray | None,
                     min_pixels: int = MIN_PART_PIXELS) -> np.ndarray:
    """``denoised`` rescaled so that over each scene part (the pixels whose centre ray hits
    that part, ``part_index``) its summed luminance equals the noisy render's.

    The noisy Monte Carlo estimate is unbiased, so its sum over a part is an unbiased estimate
    of the part's reflected light (relative standard error about ``sigma_pixel / sqrt(N)`` over
    N pixels: random, it averages out over frames and seeds); the denoiser is not unbiased (it
    dims or brightens dim surfaces beside bright ones by a few %, the same way every frame).
    One factor per part, applied to all three channels, keeps the denoised chromaticity and adds
    no pixel noise. Parts with fewer than ``min_pixels`` pixels, or a non-positive sum, are left
    unchanged; the factor is clipped to ``[1 / MAX_PART_SCALE, MAX_PART_SCALE]``: the
    denoiser's bias measured on the demo scenes is within about +-10 %, and a larger ratio is
    a Monte Carlo outlier of the noisy sum (a firefly on a dim part: +17 % on a treeline at
    400x225, 8 spp), which the clip keeps from brightening the whole part."""
    if part_index is None:
        return denoised
    w = np.asarray([0.2126, 0.7152, 0.0722], np.float64)
    yn = noisy.astype(np.float64) @ w
    yd = denoised.astype(np.float64) @ w
    idx = np.asarray(part_index).ravel() + 1  # -1 (nothing hit) -> 0
    n = np.bincount(idx, minlength=1)
    sn = np.bincount(idx, weights=yn.ravel(), minlength=len(n))
    sd = np.bincount(idx, weights=yd.ravel(), minlength=len(n))
    ok = (n >= min_pixels) & (sd > 0) & (sn > 0)
    ok[0] = False
    scale = np.where(ok, sn / np.where(ok, sd, 1.0), 1.0)
    scale = np.clip(scale, 1.0 / MAX_PART_SCALE, MAX_PART_SCALE).astype(np.float32)
    return (denoised * scale[idx].reshape(part_index.shape)[..., None]).astype(np.float32)
