"""Local misregistration nuisance of a photo pair (:mod:`simgen.gap.photo`, step 6).

Two hand-held exposures differ by more than one translation: lens distortion, rolling shutter
and parallax leave a small, smooth displacement field ``d(x) = (dx, dy)`` between them, and at
the clear shot's edges that field leaves a residual that is not glare. It is modelled to first
order (Lucas & Kanade, "An iterative image registration technique", IJCAI 1981; the
displacement per window from the linearised brightness constancy ``I(x + d) ~ I + d . grad I``):
the log residual ``r_c = log F_c - log T_c(C)`` of every channel is ``d(x) . grad log T_c(C)``
plus glare plus noise. ``d`` is one vector per coarse tile (``tiles`` x ``tiles``), fitted by
the Tukey biweight (IRLS, ``c = 4.685`` robust sigmas: streaks are outliers) on all unclipped
non-source pixels of both shots and all channels, with a ridge prior ``d ~ N(0, PRIOR_PX^2)``
(a flat tile, where ``d`` is not determined, stays at 0) and bounded to ``+-BOUND_PX``. The
tile vectors are bilinearly interpolated to every pixel and the toned clear shot is resampled
at ``x + d(x)`` (so the refinement is part of the baseline, the same for every candidate).
"""

from __future__ import annotations

import numpy as np

BOUND_PX = 1.5  # |dx|, |dy| at most this many analysis pixels
PRIOR_PX = 0.2  # ridge prior: d ~ N(0, PRIOR_PX^2) per component
TUKEY_C = 4.685  # Tukey biweight constant, robust sigmas


def _grad(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gy, gx = np.gradient(img, axis=(0, 1))
    return gx, gy


def fit_displacement(flare: np.ndarray, toned: np.ndarray, use: np.ndarray, tiles: int = 8,
                     iters: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Tile displacements ``(tiles_y, tiles_x, 2)`` (dx, dy in pixels) of ``toned`` onto
    ``flare`` (H x W x 3, linear) fitted on the pixels ``use`` (H x W), and the per-pixel field
    (H x W x 2, bilinear in the tile centres). See the module docstring."""
    H, W = use.shape
    lt = np.log(np.clip(toned, 1e-6, None))
    r = np.log(np.clip(flare, 1e-6, None)) - lt
    gx, gy = _grad(lt)
    ty, tx = min(tiles, max(1, H // 8)), min(tiles, max(1, W // 8))
    iy = np.minimum((np.arange(H) * ty) // H, ty - 1)
    ix = np.minimum((np.arange(W) * tx) // W, tx - 1)
    lab = (iy[:, None] * tx + ix[None, :])
    sel = np.repeat(use[:, :, None], 3, axis=2)
    L = np.repeat(lab[:, :, None], 3, axis=2)[sel]
    R, X, Y = r[sel], gx[sel], gy[sel]
    n = ty * tx
    d = np.zeros((n, 2))
    w = np.ones(R.size)
    for _ in range(iters):
        pred = d[L, 0] * X + d[L, 1] * Y
        res = R - pred
        s = max(1.4826 * float(np.median(np.abs(res - np.median(res)))), 1e-4)
        u = res / (TUKEY_C * s)
        w = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        ridge = (s / PRIOR_PX) ** 2
        axx = np.bincount(L, w * X * X, n) + ridge
        ayy = np.bincount(L, w * Y * Y, n) + ridge
        axy = np.bincount(L, w * X * Y, n)
        bx = np.bincount(L, w * X * R, n)
        by = np.bincount(L, w * Y * R, n)
        det = axx * ayy - axy * axy
        d = np.stack([(ayy * bx - axy * by) / det, (axx * by - axy * bx) / det], axis=1)
        d = np.clip(d, -BOUND_PX, BOUND_PX)
    grid = d.reshape(ty, tx, 2)
    return grid, _interp_field(grid, H, W)


def _interp_field(grid: np.ndarray, H: int, W: int) -> np.ndarray:
    """Bilinear interpolation of the tile vectors (at the tile centres) to every pixel."""
    import cv2

    ty, tx = grid.shape[:2]
    # tile centres at ((k + 0.5) * H / ty); cv2.resize with INTER_LINEAR uses exactly those
    return np.stack([cv2.resize(grid[:, :, k].astype(np.float32), (W, H),
                                interpolation=cv2.INTER_LINEAR) for k in range(2)], axis=-1)


def apply_displacement(img: np.ndarray, field: np.ndarray) -> np.ndarray:
    """``img`` resampled at ``x + d(x)`` (bilinear, borders reflected)."""
    import cv2

    H, W = img.shape[:2]
    yy, xx = np.mgrid[:H, :W].astype(np.float32)
    mx = xx + field[:, :, 0].astype(np.float32)
    my = yy + field[:, :, 1].astype(np.float32)
    return cv2.remap(img.astype(np.float32), mx, my, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REFLECT).astype(np.float64)


def refine(flare: np.ndarray, toned: np.ndarray, use: np.ndarray, tiles: int = 8
           ) -> tuple[np.ndarray, dict]:
    """The toned clear shot with the local misregistration removed, and its record
    (tile vectors, their largest size). Two Gauss-Newton rounds: the second fit is on the
    once-resampled image (the first-order model's error at 1 px is then second order)."""
    out, total = toned, None
    for _ in range(2):
        grid, field = fit_displacement(flare, out, use, tiles)
        total = field if total is None else np.clip(total + field, -BOUND_PX, BOUND_PX)
        out = apply_displacement(toned, total)
    H, W = use.shape
    ty, tx = grid.shape[:2]
    import cv2

    tile_vec = np.stack([cv2.resize(total[:, :, k], (tx, ty), interpolation=cv2.INTER_AREA)
                         for k in range(2)], axis=-1)
    return out, {"tiles": [int(tx), int(ty)], "bound_px": BOUND_PX,
                 "max_px": float(np.abs(total).max()), "tile_px": tile_vec.round(3).tolist(),
                 "model": "first-order displacement per tile, Tukey IRLS, bilinear"}
