"""Spike shapes and the NNLS of the photo-pair starburst (:mod:`simgen.gap.streaks`, whose
module docstring states the physics: diffraction spikes of straight aperture edges, Goodman,
*Introduction to Fourier Optics*, 3rd ed., sec. 4.2-4.4; Hullin et al., ACM TOG 30(4), 2011,
sec. 5), shared with its chromatic form (:mod:`simgen.gap.streaks_chroma`)."""

from __future__ import annotations

import numpy as np

R_CORE_PX = 4.0  # the fall-off is flat inside this radius
CUT_SIGMA = 4.0  # a spike's cross-section is 0 beyond this many sigma (a tail of 3e-4)
SCALES = np.geomspace(0.5, 2.0, 7)  # the common scale of all amplitudes, last


def envelope(along, extent, s: float = 1.0):
    """The chromatic factor along a spike of channel scale ``s``: 1 (``extent`` None) or the
    length envelope ``exp(-along / (extent * s))``."""
    if extent is None:
        return 1.0
    return np.exp(-np.maximum(along, 0.0) / (extent * s))


def _geometry(ys, xs, cy, cx, theta):
    dx, dy = xs - cx, ys - cy
    return dx * np.cos(theta) + dy * np.sin(theta), -dx * np.sin(theta) + dy * np.cos(theta)


def _cross(across, s, proj=None):
    """A spike's cross-section at ``across``: a Gaussian of sigma ``s`` cut at ``CUT_SIGMA``
    (a point emitter), or, for an extended emitter, its pixels' across-coordinates ``proj``
    (the region projected along the spike) each spread by a Gaussian of sigma
    ``sqrt(s^2 + 1/12)`` (the pixel's width), peak 1."""
    if proj is None:
        # the Gaussian is evaluated only inside the cut (a spike covers a few % of the pixels)
        across = np.asarray(across, np.float64)
        out = np.zeros(across.shape)
        sel = np.abs(across) < CUT_SIGMA * s
        out[sel] = np.exp(-0.5 * (across[sel] / s) ** 2)
        return out
    se = np.sqrt(s * s + 1.0 / 12.0)
    grid = np.arange(proj.min() - CUT_SIGMA * se, proj.max() + CUT_SIGMA * se + 0.25, 0.25)
    prof = np.exp(-0.5 * ((grid[:, None] - proj[None, :]) / se) ** 2).sum(axis=1)
    return np.interp(across, grid, prof / prof.max(), left=0.0, right=0.0)


def _projection(e: dict, theta: float):
    """The across-coordinates of an extended emitter's pixels for a spike in direction
    ``theta`` (``None`` for a point emitter)."""
    if e.get("pixels") is None:
        return None
    py, px = e["pixels"]
    return _geometry(py, px, e["centre"][0], e["centre"][1], theta)[1]


def _profile(along, across, width_px, falloff, proj=None, core=R_CORE_PX):
    s = width_px / 2.3548
    cr = _cross(across, s, proj)
    # the fall-off only where the cross-section is not 0 (the same values, fewer powers)
    along = np.broadcast_to(np.asarray(along, np.float64), cr.shape)
    sel = (along > 0) & (cr != 0)
    out = np.zeros(cr.shape)
    out[sel] = cr[sel] * np.maximum(along[sel], core) ** (-falloff)
    return out


def spike_basis(shape, cy: float, cx: float, theta: float, width_px: float, falloff: float,
                proj=None, core: float = R_CORE_PX, chroma: tuple = (None, 1.0)
                ) -> np.ndarray:
    """One spike from ``(cy, cx)`` in direction ``theta`` (radians, from +x towards +y): a
    Gaussian cross-section of FWHM ``width_px`` (or, for an extended emitter, its shape
    projected across the spike, ``proj``: :func:`_cross`) and ``max(along, core)**-falloff``
    along it, zero behind the centre (see the module docstring); times the chromatic
    factor ``chroma`` = (extent, channel scale) of :func:`envelope`
    (extent None: 1)."""
    H, W = shape
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    al, ac = _geometry(yy, xx, cy, cx, theta)
    return _profile(al, ac, width_px, falloff, proj, core) * envelope(al, *chroma)


def _nnls_gram(G: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Non-negative least squares ``min ||B x - y||``, ``x >= 0``, from the Gram matrix ``G =
    B^T B`` and ``b = B^T y`` alone: with ``G = L L^T`` (Cholesky) it is ``min ||L^T x - z||``,
    ``L z = b`` (the same objective less a constant), a k x k problem."""
    from scipy.linalg import solve_triangular
    from scipy.optimize import nnls

    G = np.asarray(G, np.float64)
    L = np.linalg.cholesky(G + (1e-10 * np.trace(G) / len(G) + 1e-300) * np.eye(len(G)))
    z = solve_triangular(L, np.asarray(b, np.float64), lower=True)
    sol, _ = nnls(L.T, z, maxiter=50 * len(G) + 100)
    return sol


def _nnls_tall(B: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Non-negative least squares of a tall ``B`` (n x k, n >> k), :func:`_nnls_gram`."""
    B = np.asarray(B, np.float64)
    return _nnls_gram(B.T @ B, B.T @ y)
