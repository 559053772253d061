"""The regions the render-noise rule is measured on (README, "Render noise"): a part's 3x3
interior, and its flat pixels. Shared by the tests and ``benchmarks/render_noise.py``."""

from __future__ import annotations

import numpy as np


def interior(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood is inside ``mask`` (fully covered by one surface)."""
    m = mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            m &= np.roll(np.roll(mask, dy, 0), dx, 1)
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = False
    return m


def flat(mask: np.ndarray, yref: np.ndarray, sigma: float = 2.0,
         max_grad: float = 0.05) -> np.ndarray:
    """The flat pixels of a part: its 3x3 interior where the reference's luminance, smoothed
    inside the part (Gaussian, ``sigma`` px), changes by at most ``max_grad`` of itself per
    pixel: light-pool boundaries and shadow edges are not flat."""
    from scipy.ndimage import gaussian_filter

    num = gaussian_filter(np.where(mask, yref, 0.0), sigma)
    den = gaussian_filter(mask.astype(float), sigma)
    sm = num / np.maximum(den, 1e-9)
    gy, gx = np.gradient(sm)
    return interior(mask) & (np.hypot(gx, gy) <= max_grad * np.maximum(sm, 1e-12))
