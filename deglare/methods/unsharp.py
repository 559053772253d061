"""Unsharp masking (encoded stage): ``E' = clip(E + amount * (E - Gaussian_sigma(E)), 0, 1)``.

The classical darkroom/digital sharpening operator (e.g. Gonzalez & Woods, *Digital Image
Processing*, sec. 3.6.3, eq. 3-64/3-65). With a large radius it acts as local contrast
enhancement and lifts detail out of a veil of glare. Its frequency response is
``1 + amount * (1 - exp(-2 pi^2 sigma^2 f^2))`` for spatial frequency ``f`` (cycles/pixel), which the
tests check. ``sigma_px`` defaults to 1 % of the image diagonal (at least 1 px).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from deglare.methods.common import as_image
from simgen.errors import InputError

PARAMS = {"amount": "gain of the high-pass detail (default 0.8)",
          "sigma_px": "Gaussian radius in pixels (default 1 % of the image diagonal)",
          "clip": "clip the result to [0, 1] (default true)"}


def unsharp(image, gsf=None, *, saturation=None, amount: float = 0.8,
            sigma_px: float | None = None, clip: bool = True) -> np.ndarray:
    """Encoded stage: unsharp masking of each channel; float32 out."""
    img = as_image(image, "unsharp")
    H, W, C = img.shape
    if sigma_px is None:
        sigma_px = max(1.0, 0.01 * math.hypot(H, W))
    if not sigma_px > 0 or not math.isfinite(float(amount)):
        raise InputError(f"unsharp: sigma_px = {sigma_px} must be > 0 and amount finite")
    blur = ndimage.gaussian_filter(img, sigma=(sigma_px, sigma_px, 0), mode="reflect")
    out = img + float(amount) * (img - blur)
    if clip:
        out = np.clip(out, 0.0, 1.0)
    return out.astype(np.float32)
