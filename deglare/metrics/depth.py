"""Stereo depth with semi-global matching, and depth error.

:func:`stereo_disparity` runs OpenCV's StereoSGBM (Hirschmueller, "Stereo processing by
semiglobal matching and mutual information", IEEE PAMI 30(2), 2008) on a rectified pair of
encoded images; :func:`depth_from_disparity` applies the pinhole stereo relation
``Z = f * B / d`` (Z in metres, f in pixels, baseline B in metres, disparity d in pixels);
:func:`depth_rmse` is the RMSE over pixels valid in both depth maps.
"""

from __future__ import annotations

import numpy as np

from deglare.metrics.image import luminance
from simgen.errors import InputError


def _gray8(encoded) -> np.ndarray:
    a = np.asarray(encoded)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(luminance(a.astype(np.float64)) * 255.0), 0, 255).astype(np.uint8)
    elif a.ndim == 3:
        a = np.clip(np.rint(luminance(a.astype(np.float64))), 0, 255).astype(np.uint8)
    return a


def stereo_disparity(left_encoded, right_encoded, num_disparities: int = 64,
                     block_size: int = 5, min_disparity: int = 0,
                     uniqueness_ratio: int = 10) -> np.ndarray:
    """Disparity of the left image in pixels (H x W float32, ``nan`` where SGBM gives none).

    ``num_disparities`` is rounded up to a multiple of 16 (OpenCV's requirement). Smoothness
    penalties ``P1 = 8 * bs^2``, ``P2 = 32 * bs^2`` (OpenCV's recommended values for one
    channel), 3-way SGBM, 4-bit sub-pixel disparities.
    """
    import cv2

    left, right = _gray8(left_encoded), _gray8(right_encoded)
    if left.shape != right.shape:
        raise InputError(f"stereo_disparity: left {left.shape} and right {right.shape} differ")
    nd = int(16 * max(1, int(np.ceil(num_disparities / 16))))
    if left.shape[1] <= nd + block_size:
        raise InputError(f"stereo_disparity: image width {left.shape[1]} too small for "
                         f"{nd} disparities")
    sgbm = cv2.StereoSGBM_create(minDisparity=min_disparity, numDisparities=nd,
                                 blockSize=block_size, P1=8 * block_size ** 2,
                                 P2=32 * block_size ** 2, disp12MaxDiff=1,
                                 uniquenessRatio=uniqueness_ratio, speckleWindowSize=50,
                                 speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disp = sgbm.compute(left, right).astype(np.float32) / 16.0
    disp[disp < min_disparity + 0.5 / 16] = np.nan
    return disp


def depth_from_disparity(disparity_px, focal_px: float, baseline_m: float) -> np.ndarray:
    """Depth ``Z = f B / d`` in metres (``nan`` where the disparity is not positive)."""
    d = np.asarray(disparity_px, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(d > 0, focal_px * baseline_m / d, np.nan)
    return z


def depth_rmse(pred_m, ref_m, mask=None, max_depth_m: float | None = None) -> dict:
    """RMSE (m) and mean absolute relative error of ``pred_m`` against ``ref_m`` over pixels
    where both are finite and positive (and ``ref <= max_depth_m``, and inside ``mask``).

    Returns ``{"rmse_m", "abs_rel", "valid_fraction"}`` (``valid_fraction`` is relative to the
    pixels with a valid reference).
    """
    p = np.asarray(pred_m, dtype=np.float64)
    r = np.asarray(ref_m, dtype=np.float64)
    if p.shape != r.shape:
        raise InputError(f"depth_rmse: shapes differ, {p.shape} vs {r.shape}")
    ref_ok = np.isfinite(r) & (r > 0)
    if max_depth_m is not None:
        ref_ok &= r <= max_depth_m
    if mask is not None:
        ref_ok &= np.asarray(mask, dtype=bool)
    ok = ref_ok & np.isfinite(p) & (p > 0)
    n_ref = int(ref_ok.sum())
    if not ok.any():
        return {"rmse_m": float("nan"), "abs_rel": float("nan"), "valid_fraction": 0.0}
    e = p[ok] - r[ok]
    return {"rmse_m": float(np.sqrt(np.mean(e * e))),
            "abs_rel": float(np.mean(np.abs(e) / r[ok])),
            "valid_fraction": float(ok.sum() / n_ref) if n_ref else 0.0}
