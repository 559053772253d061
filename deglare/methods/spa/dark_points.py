"""Step 1 of spa (Algorithm 1 of Alam, Kaleem and Kelouwani (2024)): the dark pixels ``D``.

Dark channel prior (He et al. 2009/2011) on a Gaussian-blurred image; the darkest pixel of each
cell, away from the saturated pixels. See :mod:`deglare.methods.spa`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from simgen.errors import InputError


def select_dark_points(img, levels, any_sat, *, blur_sigma_px, margin_px, patch_px, dark_points,
                       cell_px):
    """``(dy, dx, cell)``: rows / columns of the dark pixels ``D`` and the cell size used."""
    H, W, C = img.shape
    unsat = ~any_sat
    # blurred unsaturated image (normalised convolution, float32 on values normalised by the
    # clip level: ``norm`` per channel, or the channel's maximum where it never clipped) and
    # its dark channel; the normalised capture is divided in float64 and rounded to float32
    # once, and the channels are blurred and reduced in place (no float64 temporaries)
    norm = np.where(np.isfinite(levels), levels, np.maximum(img.reshape(-1, C).max(axis=0), 1e-30))
    den = _gauss(unsat.astype(np.float32), blur_sigma_px)
    num = np.zeros((H, W, C), np.float32)
    np.divide(img, norm[None, None, :], out=num, where=unsat[:, :, None], casting="same_kind")
    num = _gauss(num, blur_sigma_px)
    den = np.maximum(den, 1e-12)
    dark = num[:, :, 0] / den
    for c in range(1, C):
        np.minimum(dark, num[:, :, c] / den, out=dark)
    near = _dilate(any_sat, max(int(margin_px), 1))
    cand = unsat & ~near & (den > 0.5)
    if cell_px is None:
        cell = max(patch_px, int(math.ceil(math.sqrt(H * W / max(int(dark_points), 1)))))
    else:
        cell = max(int(cell_px), 1)
    dark[~cand] = np.inf
    dy, dx = _cell_argmin(dark, cell)
    if dy.size < 3:
        raise InputError(f"spa: only {dy.size} unsaturated pixel(s) at least {margin_px} px away "
                         "from saturated ones; cannot estimate stray light")
    return dy, dx, cell


def _gauss(a: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur (OpenCV, +-4 sigma, replicated border), float32, same shape as ``a``
    (OpenCV drops a trailing axis of length 1)."""
    out = cv2.GaussianBlur(a, (0, 0), sigmaX=float(sigma), sigmaY=float(sigma),
                           borderType=cv2.BORDER_REPLICATE)
    return out.reshape(a.shape)


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Dilation by a (2r+1) x (2r+1) square (= r iterations of the 3 x 3 square)."""
    k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT,
                      borderValue=0).astype(bool)


def _cell_argmin(values: np.ndarray, cell: int):
    """Row/col of the minimum of ``values`` in each ``cell x cell`` tile (finite minima only)."""
    H, W = values.shape
    nby, nbx = -(-H // cell), -(-W // cell)
    pad = np.full((nby * cell, nbx * cell), np.inf, values.dtype)
    pad[:H, :W] = values
    blocks = pad.reshape(nby, cell, nbx, cell).transpose(0, 2, 1, 3).reshape(nby, nbx, -1)
    arg = blocks.argmin(axis=2)
    best = np.take_along_axis(blocks, arg[:, :, None], axis=2)[:, :, 0]
    ok = np.isfinite(best)
    by, bx = np.nonzero(ok)
    a = arg[ok]
    return by * cell + a // cell, bx * cell + a % cell
