"""Dark-channel-prior dehazing (He, Sun & Tang), applied to glare as to haze (encoded stage).

He, Sun & Tang, "Single image haze removal using dark channel prior", CVPR 2009 and IEEE TPAMI
33(12):2341-2353, 2011, with the guided-filter refinement of the transmission from He, Sun & Tang,
"Guided image filtering", ECCV 2010 (TPAMI 35(6), 2013, Algorithm 1). Haze model (TPAMI 2011
eq. 1): ``I = J t + A (1 - t)``.

* dark channel ``J^dark(x) = min_{y in Omega(x)} min_c J^c(y)`` over a 15 x 15 patch (eq. 5);
* atmospheric light ``A``: among the 0.1 % brightest pixels of the dark channel, the input pixel of
  highest intensity (sec. 4.3);
* transmission ``t~ = 1 - omega * min_Omega min_c (I^c / A^c)`` with ``omega = 0.95`` (eq. 12),
  refined by the guided filter with the grey input as guide (radius ``radius_px``, ``eps``);
* recovery ``J = (I - A) / max(t, t0) + A`` with ``t0 = 0.1`` (eq. 22).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from deglare.methods.common import as_image
from simgen.errors import InputError

PARAMS = {"patch_px": "dark-channel patch size (default 15)",
          "omega": "haze kept for depth perception (default 0.95)",
          "t0": "lower bound of the transmission (default 0.1)",
          "radius_px": "guided-filter radius (default 60 px, at most a quarter of the image)",
          "eps": "guided-filter regulariser (default 1e-3)",
          "refine": "refine t with the guided filter (default true)"}


@dataclass
class DehazeResult:
    output: np.ndarray  # H x W x C float32 (J, clipped to [0, 1])
    transmission: np.ndarray  # H x W float64 (refined when refine=True)
    raw_transmission: np.ndarray  # H x W float64 (t~ before refinement)
    atmospheric_light: np.ndarray  # (C,)


def dark_channel(image: np.ndarray, patch_px: int = 15) -> np.ndarray:
    """``min over the patch of min over channels`` (He et al. 2011, eq. 5); H x W float64."""
    m = np.asarray(image, dtype=np.float32).min(axis=2)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (patch_px, patch_px))
    return cv2.erode(m, k, borderType=cv2.BORDER_REFLECT).astype(np.float64)


def estimate_atmospheric_light(image: np.ndarray, dark: np.ndarray, top: float = 0.001) -> np.ndarray:
    """He et al. 2011 sec. 4.3: brightest input pixel among the top 0.1 % of the dark channel."""
    n = max(1, int(round(top * dark.size)))
    idx = np.argpartition(dark.ravel(), dark.size - n)[dark.size - n:]
    flat = image.reshape(-1, image.shape[2])
    best = idx[np.argmax(flat[idx].sum(axis=1))]
    return flat[best].astype(np.float64)


def guided_filter(guide: np.ndarray, src: np.ndarray, radius_px: int, eps: float) -> np.ndarray:
    """Grey-guide guided filter (He et al. 2010/2013, Algorithm 1) with box means; float64."""
    r = int(radius_px)
    ksize = (2 * r + 1, 2 * r + 1)

    def box(a):
        return cv2.boxFilter(a, cv2.CV_64F, ksize, normalize=True, borderType=cv2.BORDER_REFLECT)

    I = guide.astype(np.float64)
    p = src.astype(np.float64)
    mean_I, mean_p = box(I), box(p)
    cov_Ip = box(I * p) - mean_I * mean_p
    var_I = box(I * I) - mean_I * mean_I
    a = cov_Ip / (var_I + eps)
    b = mean_p - a * mean_I
    return box(a) * I + box(b)


def dehaze_estimate(image, *, patch_px: int = 15, omega: float = 0.95, t0: float = 0.1,
                    radius_px: int = 60, eps: float = 1e-3, refine: bool = True,
                    atmospheric_light=None) -> DehazeResult:
    """Dehaze ``image`` (H x W x C in [0, 1]); ``atmospheric_light`` (C,) if known, else estimated.
    """
    img = as_image(image, "dehaze")
    H, W, C = img.shape
    patch_px = int(patch_px)
    if patch_px < 1 or patch_px % 2 == 0:
        raise InputError(f"dehaze: patch_px = {patch_px} must be odd and >= 1")
    if H < patch_px or W < patch_px:
        raise InputError(f"dehaze: image {H}x{W} is smaller than the {patch_px}x{patch_px} "
                         "dark-channel patch")
    if not (0 < omega <= 1) or not (0 < t0 <= 1):
        raise InputError(f"dehaze: omega = {omega} and t0 = {t0} must be in (0, 1]")
    if atmospheric_light is None:
        A = estimate_atmospheric_light(img, dark_channel(img, patch_px))
    else:
        A = np.broadcast_to(np.asarray(atmospheric_light, dtype=np.float64), (C,)).copy()
    A = np.maximum(A, 1e-6)
    t_raw = 1.0 - omega * dark_channel(img / A[None, None, :], patch_px)
    t = t_raw
    if refine:
        r = max(1, min(int(radius_px), min(H, W) // 4))
        guide = img.mean(axis=2)
        t = guided_filter(guide, t_raw, r, eps)
    J = (img - A[None, None, :]) / np.maximum(t, t0)[:, :, None] + A[None, None, :]
    return DehazeResult(np.clip(J, 0.0, 1.0).astype(np.float32), t, t_raw, A)


def dehaze(image, gsf=None, *, saturation=None, **params) -> np.ndarray:
    """Encoded stage: dark-channel-prior dehazing of ``image`` in [0, 1]; float32 out."""
    return dehaze_estimate(image, **params).output
