"""Fast local Laplacian filtering (encoded stage): edge-aware detail/contrast manipulation.

Paris, Hasinoff & Kautz, "Local Laplacian filters: edge-aware image processing with a Laplacian
pyramid", ACM TOG 30(4) (SIGGRAPH 2011): each output Laplacian coefficient ``L_l[O](p)`` is the
coefficient of the input remapped around ``g = G_l[I](p)`` by the point-wise function (sec. 5)

    r(i) = g + sign(i - g) sigma_r f_d(|i - g| / sigma_r)         if |i - g| <= sigma_r
    r(i) = g + sign(i - g) (beta (|i - g| - sigma_r) + sigma_r)   otherwise

with ``f_d(d) = d^alpha`` (``alpha < 1`` enhances detail, blended with ``d`` below 1 % of
``sigma_r`` to avoid amplifying noise, sec. 5.1). The fast variant of Aubry, Paris, Hasinoff,
Kautz & Durand, "Fast local Laplacian filters: theory and applications", ACM TOG 33(5), 2014,
sec. 3: remap the whole image at ``levels`` reference intensities ``gamma_j``, build each one's
Laplacian pyramid once, and interpolate linearly between the two pyramids whose ``gamma_j``
bracket ``G_l[I](p)``. The coarsest level is the Gaussian residual of the input.

The filter runs on the Rec.709 luma ``Y'`` of the encoded image; colours are scaled by
``Y'_out / Y'`` (clipped to [0, 1]). For glare, ``alpha < 1`` restores local contrast that the veil
flattened while ``beta = 1`` keeps large-scale edges (no halos).
"""

from __future__ import annotations

import cv2
import numpy as np

from deglare.methods.common import as_image
from simgen.errors import InputError
from simgen.photometry import REC709_Y

PARAMS = {"sigma_r": "detail/edge threshold in encoded units (default 0.2)",
          "alpha": "detail exponent, < 1 enhances detail (default 0.5)",
          "beta": "edge (large-scale) contrast factor (default 1.0)",
          "levels": "number of reference intensities of the fast variant (default 10)"}



def remap(i: np.ndarray, g, sigma_r: float, alpha: float, beta: float) -> np.ndarray:
    """Paris et al. 2011 sec. 5 point-wise remapping of intensities ``i`` around ``g``."""
    d = i - g
    a = np.abs(d)
    s = np.sign(d)
    u = np.minimum(a / sigma_r, 1.0)
    if alpha == 1.0:
        fd = u
    else:
        # smooth blend with the identity below 1 % of sigma_r (noise, sec. 5.1)
        tau = np.clip((u - 0.01) / 0.01, 0.0, 1.0)
        tau = tau * tau * (3 - 2 * tau)
        fd = tau * np.power(u, alpha) + (1 - tau) * u
    detail = g + s * sigma_r * fd
    edge = g + s * (beta * (a - sigma_r) + sigma_r)
    return np.where(a <= sigma_r, detail, edge)


def n_pyramid_levels(H: int, W: int) -> int:
    return int(max(1, min(8, np.floor(np.log2(max(1, min(H, W)))) - 2)))


def gaussian_pyramid(img: np.ndarray, n: int) -> list:
    pyr = [img]
    for _ in range(n - 1):
        pyr.append(cv2.pyrDown(pyr[-1], borderType=cv2.BORDER_REFLECT101))
    return pyr


def laplacian_pyramid(img: np.ndarray, n: int) -> list:
    g = gaussian_pyramid(img, n)
    lap = []
    for k in range(n - 1):
        h, w = g[k].shape[:2]
        lap.append(g[k] - cv2.pyrUp(g[k + 1], dstsize=(w, h), borderType=cv2.BORDER_REFLECT101))
    lap.append(g[-1])
    return lap


def collapse(lap: list) -> np.ndarray:
    out = lap[-1]
    for k in range(len(lap) - 2, -1, -1):
        h, w = lap[k].shape[:2]
        out = lap[k] + cv2.pyrUp(out, dstsize=(w, h), borderType=cv2.BORDER_REFLECT101)
    return out


def fast_local_laplacian(gray: np.ndarray, sigma_r: float = 0.2, alpha: float = 0.5,
                         beta: float = 1.0, levels: int = 10, n_levels: int | None = None
                         ) -> np.ndarray:
    """Aubry et al. 2014 fast local Laplacian filter of a single-channel image (float64)."""
    I = np.asarray(gray, dtype=np.float64)
    H, W = I.shape
    n = n_pyramid_levels(H, W) if n_levels is None else int(n_levels)
    gI = gaussian_pyramid(I, n)
    lo, hi = float(I.min()), float(I.max())
    if hi - lo < 1e-12:
        return I.copy()
    gammas = np.linspace(lo, hi, int(levels))
    step = gammas[1] - gammas[0]
    out = [np.zeros_like(x) for x in gI]
    out[-1] = gI[-1].copy()
    for gam in gammas:
        lap = laplacian_pyramid(remap(I, gam, sigma_r, alpha, beta), n)
        for k in range(n - 1):
            # hat weight of reference j at the Gaussian-pyramid value (linear interpolation)
            w = np.maximum(0.0, 1.0 - np.abs(gI[k] - gam) / step)
            out[k] += w * lap[k]
    return collapse(out)


def local_laplacian(image, gsf=None, *, saturation=None, sigma_r: float = 0.2,
                    alpha: float = 0.5, beta: float = 1.0, levels: int = 10) -> np.ndarray:
    """Encoded stage: fast local Laplacian filter on the luma, colours scaled; float32 out."""
    img = as_image(image, "local_laplacian")
    if not sigma_r > 0 or not alpha > 0 or not beta >= 0 or int(levels) < 2:
        raise InputError(f"local_laplacian: need sigma_r > 0, alpha > 0, beta >= 0, levels >= 2 "
                         f"(got {sigma_r}, {alpha}, {beta}, {levels})")
    C = img.shape[2]
    if C == 3:
        y = img @ np.asarray(REC709_Y)
    else:
        y = img.mean(axis=2)
    yo = fast_local_laplacian(y, sigma_r, alpha, beta, int(levels))
    if C == 1:
        return np.clip(yo, 0.0, 1.0)[:, :, None].astype(np.float32)
    gain = np.where(y > 1e-4, yo / np.maximum(y, 1e-4), 1.0)
    out = np.where((y > 1e-4)[:, :, None], img * gain[:, :, None], img + (yo - y)[:, :, None])
    return np.clip(out, 0.0, 1.0).astype(np.float32)
