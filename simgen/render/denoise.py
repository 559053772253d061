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
internally, so it takes absolute cd/m^2 values. It is not an unbiased estimator: the tests
(``tests/test_render_noise.py``) check that it keeps the mean of flat regions within 1 % of a
high-spp reference.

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
