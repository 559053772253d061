"""Bayer colour-filter array: mosaic, demosaicing, white balance.

* Mosaic: a Bayer pattern (``RGGB``, ``BGGR``, ``GRBG``, ``GBRG``; Bayer, US patent 3,971,065,
  1976) samples one channel per pixel.
* Demosaicing: ``bilinear`` and ``menon2007`` (DDFAPD: Menon, Andriani and Calvagno, "Demosaicing
  With Directional Filtering and a posteriori Decision", IEEE TIP 16(1):132-141, 2007,
  doi:10.1109/TIP.2006.884928 -- the method Alam, Kaleem and Kelouwani 2024 use).
  :func:`demosaic_menon2007` is a float32 OpenCV re-implementation of colour-demosaicing's
  ``demosaicing_CFA_Bayer_Menon2007`` (BSD-3-Clause, Colour Developers) with the
  same steps and border handling, ~10x faster; ``tests/test_cfa_menon.py`` checks it against
  colour-demosaicing.
* White balance: per-channel gains; :func:`white_balance_gains_from_patch` computes them from a
  neutral (white/grey) patch so that its mean becomes neutral (green gain 1), as the paper does
  with a colour-checker patch.
"""

from __future__ import annotations

import numpy as np

from simgen.errors import InputError

PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
DEMOSAIC = ("bilinear", "menon2007")
_IDX = {"R": 0, "G": 1, "B": 2}


def channel_map(shape: tuple[int, int], pattern: str = "RGGB") -> np.ndarray:
    """``H x W`` int array: the channel (0 R, 1 G, 2 B) each Bayer site samples."""
    if pattern not in PATTERNS:
        raise InputError(f"cfa pattern {pattern!r} unknown (one of {', '.join(PATTERNS)})")
    h, w = shape
    cell = np.array([[_IDX[pattern[0]], _IDX[pattern[1]]], [_IDX[pattern[2]], _IDX[pattern[3]]]])
    return np.tile(cell, ((h + 1) // 2, (w + 1) // 2))[:h, :w]


def mosaic(rgb: np.ndarray, pattern: str = "RGGB", gains=None, dtype=None, matrix=None
           ) -> np.ndarray:
    """Sample an ``H x W x 3`` image on the Bayer pattern -> ``H x W`` (in ``dtype``): four
    strided copies, one per site of the 2x2 cell. ``gains``: times a per-channel gain;
    ``matrix`` (3 x 3): a site of channel ``k`` takes ``sum_c matrix[k, c] rgb_c`` (the
    channel's response to every input channel, :mod:`simgen.camera.spectral`)."""
    if pattern not in PATTERNS:
        raise InputError(f"cfa pattern {pattern!r} unknown (one of {', '.join(PATTERNS)})")
    out = np.empty(rgb.shape[:2], dtype=dtype or rgb.dtype)
    for i, ch in enumerate(pattern):
        dy, dx, c = i // 2, i % 2, _IDX[ch]
        dst = out[dy::2, dx::2]
        if matrix is not None:
            row = np.asarray(matrix)[c]
            terms = [j for j in range(3) if row[j] != 0]
            if terms == [c]:  # diagonal: one product, as ``gains``
                np.multiply(rgb[dy::2, dx::2, c], row[c], out=dst, casting="unsafe")
                continue
            acc = rgb[dy::2, dx::2, 0] * row[0]
            for j in (1, 2):
                acc += rgb[dy::2, dx::2, j] * row[j]
            dst[...] = acc
        elif gains is None:
            dst[...] = rgb[dy::2, dx::2, c]
        else:
            np.multiply(rgb[dy::2, dx::2, c], gains[c], out=dst, casting="unsafe")
    return out


def demosaic(raw: np.ndarray, pattern: str = "RGGB", method: str = "menon2007") -> np.ndarray:
    """Demosaic an ``H x W`` Bayer image -> ``H x W x 3`` float32 (``menon2007`` is
    :func:`demosaic_menon2007`, ``bilinear`` :func:`demosaic_bilinear`)."""
    if method not in DEMOSAIC:
        raise InputError(f"demosaic method {method!r} unknown (one of {', '.join(DEMOSAIC)})")
    if method == "bilinear":
        return demosaic_bilinear(raw, pattern)
    return demosaic_menon2007(raw, pattern)


_K_RB = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32) / 4
_K_G = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], np.float32) / 4


def demosaic_bilinear(raw: np.ndarray, pattern: str = "RGGB") -> np.ndarray:
    """Bilinear demosaicing (e.g. Losson, Macaire and Yang, "Comparison of color demosaicing
    methods", Adv. Imaging Electron Phys. 162, 2010): each channel's samples, zero elsewhere,
    convolved with the 3x3 kernels ``[1 2 1; 2 4 2; 1 2 1]/4`` (R, B) and ``[0 1 0; 1 4 1;
    0 1 0]/4`` (G); the kernels colour-demosaicing uses, here with OpenCV's SIMD filter
    (mirrored borders). Returns float32 H x W x 3."""
    import cv2

    raw = np.asarray(raw, dtype=np.float32)
    cmap = channel_map(raw.shape, pattern)
    out = np.empty(raw.shape + (3,), dtype=np.float32)
    for c, k in ((0, _K_RB), (1, _K_G), (2, _K_RB)):
        plane = np.where(cmap == c, raw, np.float32(0))
        out[:, :, c] = cv2.filter2D(plane, -1, k, borderType=cv2.BORDER_REFLECT)
    return out


def white_balance_gains_from_patch(linear: np.ndarray, patch) -> np.ndarray:
    """Gains ``(g_R, g_G, g_B)`` that make the mean of ``patch`` = (x, y, w, h) neutral (g_G = 1)."""
    x, y, w, h = (int(v) for v in patch)
    H, W = linear.shape[:2]
    if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > W or y + h > H:
        raise InputError(f"white-balance patch {patch} outside the {W}x{H} image")
    mean = np.asarray(linear[y:y + h, x:x + w].reshape(-1, linear.shape[2]).mean(axis=0),
                      dtype=np.float64)
    if np.any(mean <= 0):
        raise InputError(f"white-balance patch {patch} has a non-positive channel mean {mean}")
    return mean[1] / mean


# --- Menon 2007 (DDFAPD) -------------------------------------------------------------------------
# Float32 re-implementation of colour-demosaicing's ``demosaicing_CFA_Bayer_Menon2007`` (same
# algorithm, same border handling) with OpenCV's SIMD filters.  Border modes of the reference:
# the 1-D directional filters use scipy ``mode="mirror"`` (d c b | a b c d, edge not repeated) =
# ``cv2.BORDER_REFLECT_101``; the ``D -> d`` classifier convolution uses ``mode="constant"``
# (zeros) = ``cv2.BORDER_CONSTANT``; the two-sample shift of ``D_H``/``D_V`` uses ``np.pad``
# ``mode="reflect"`` (also edge not repeated).  scipy ``convolve`` flips its kernel, OpenCV
# ``filter2D`` correlates: the asymmetric classifier kernel is flipped here.

_M_H5 = np.array([[-0.25, 0.5, 0.5, 0.5, -0.25]], np.float64)  # Menon eq. (3): h_0 + h_1
_M_H2 = np.array([[0.5, 0.0, 0.5]], np.float32)  # bilinear colour-difference interpolation
_M_H3 = np.full((1, 3), 1.0 / 3.0, np.float32)  # refining-step FIR (Menon sec. IV)
_M_K = np.array([[0, 0, 1, 0, 1],
                 [0, 0, 0, 1, 0],
                 [0, 0, 3, 0, 3],
                 [0, 0, 0, 1, 0],
                 [0, 0, 1, 0, 1]], np.float64)  # classifier neighbourhood (Menon eq. (6))
_M_KH = np.ascontiguousarray(_M_K[::-1, ::-1])  # flipped: convolution as OpenCV correlation
_M_KV = np.ascontiguousarray(_M_K.T[::-1, ::-1])


def _fh(x: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Horizontal 1-D convolution (symmetric kernel ``k``), mirrored border (scipy 'mirror')."""
    import cv2

    return cv2.filter2D(x, -1, k, borderType=cv2.BORDER_REFLECT_101)


def _fv(x: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Vertical 1-D convolution (symmetric kernel ``k``), mirrored border (scipy 'mirror')."""
    import cv2

    return cv2.filter2D(x, -1, k.T, borderType=cv2.BORDER_REFLECT_101)


def _shift_diff(c: np.ndarray, axis: int) -> np.ndarray:
    """``|c[j] - c[j + 2]|`` along ``axis``, ``c`` reflected (edge not repeated, ``np.pad``
    ``mode="reflect"``) past the end."""
    import cv2

    n = c.shape[axis]
    if n < 3:  # tiny image: numpy's own repeated reflection
        pad = ((0, 0), (0, 2)) if axis == 1 else ((0, 2), (0, 0))
        p = np.pad(c, pad, mode="reflect")
        return np.abs(c - (p[:, 2:] if axis == 1 else p[2:]))
    d = np.empty_like(c)
    if axis == 1:
        cv2.absdiff(c[:, :-2], c[:, 2:], d[:, :-2])
        d[:, -2] = 0.0  # c[n-2] - c[n-2]
        np.abs(c[:, -1] - c[:, -3], out=d[:, -1])
    else:
        cv2.absdiff(c[:-2], c[2:], d[:-2])
        d[-2] = 0.0
        np.abs(c[-1] - c[-3], out=d[-1])
    return d


def demosaic_menon2007(raw: np.ndarray, pattern: str = "RGGB",
                       refining_step: bool = True) -> np.ndarray:
    """DDFAPD demosaicing of an ``H x W`` Bayer image -> float32 ``H x W x 3`` (same units as
    ``raw``, e.g. DN; not clipped, so interpolation over-/undershoots remain).

    Menon, Andriani and Calvagno, "Demosaicing With Directional Filtering and a posteriori
    Decision", IEEE TIP 16(1):132-141, 2007 (doi:10.1109/TIP.2006.884928):

    1. green at red/blue sites interpolated horizontally and vertically with the 5-tap filter
       ``[-1/4, 1/2, 1/2, 1/2, -1/4]`` (eq. 3; ``h_0 + h_1``);
    2. a posteriori decision (eqs. 5-7): the gradients of the colour differences ``C_H``,
       ``C_V`` two samples apart, summed over the classifier neighbourhood; the direction with
       the smaller sum wins (ties: horizontal);
    3. red/blue at green sites, and blue (red) at red (blue) sites, by bilinear interpolation of
       the colour differences (along the chosen direction at red/blue sites) (sec. III-C);
    4. optional refining step (sec. IV): green, then red/blue at green sites, then red/blue at
       blue/red sites, re-estimated from 3-tap-averaged colour differences.

    Follows colour-demosaicing's ``demosaicing_CFA_Bayer_Menon2007`` step by step, including its
    border handling (see the module comment above), with OpenCV's SIMD filters and sub-lattice
    (strided) updates.  The decision (steps 1-2) is computed in float64, exactly for float32
    input, so it agrees with the reference's decision pixel for pixel, ties included; the rest
    is float32, so the output equals the reference's to float32 rounding (~1e-7 of the signal
    range).  ~0.35 s for 1936 x 1096 on 2 cores vs ~2.4 s for colour-demosaicing.
    """
    import cv2

    if pattern not in PATTERNS:
        raise InputError(f"cfa pattern {pattern!r} unknown (one of {', '.join(PATTERNS)})")
    cfa = np.ascontiguousarray(np.squeeze(np.asarray(raw)), dtype=np.float32)
    if cfa.ndim != 2:
        raise InputError(f"Bayer image must be 2-D, got shape {np.shape(raw)}")
    pos = {ch: divmod(i, 2) for i, ch in enumerate(pattern) if ch != "G"}
    (ry, rx), (by, bx) = pos["R"], pos["B"]
    sR = np.s_[ry::2, rx::2]  # red sites
    sB = np.s_[by::2, bx::2]  # blue sites
    sGr = np.s_[ry::2, bx::2]  # green sites in red rows (blue columns)
    sGb = np.s_[by::2, rx::2]  # green sites in blue rows (red columns)
    sG = (sGr, sGb)

    # 1. directional green estimates (eq. 3).  Steps 1-2 run in float64: for float32 samples
    # every value up to the directional sums d_H, d_V is then exact (dyadic weights, few
    # terms), so exact ties d_H = d_V -- common at the edges of clipped plateaus -- are decided
    # as the reference decides them, not by float32 rounding.
    cfa64 = cfa.astype(np.float64)
    one = np.ones((1, 1))
    F_H = cv2.sepFilter2D(cfa64, -1, _M_H5, one, borderType=cv2.BORDER_REFLECT_101)
    F_V = cv2.sepFilter2D(cfa64, -1, one, _M_H5, borderType=cv2.BORDER_REFLECT_101)
    # 2. decision.  The reference zeroes the colour differences at G sites; the classifier
    # taps of an R/B site and the two-sample shift only ever read R/B sites, and the decision
    # is used at R/B sites only, so the G sites are left as they come.
    D_H = _shift_diff(cv2.subtract(cfa64, F_H), axis=1)
    D_V = _shift_diff(cv2.subtract(cfa64, F_V), axis=0)
    del cfa64
    d_H = cv2.filter2D(D_H, -1, _M_KH, borderType=cv2.BORDER_CONSTANT)
    d_V = cv2.filter2D(D_V, -1, _M_KV, borderType=cv2.BORDER_CONSTANT)
    del D_H, D_V
    M = cv2.compare(d_V, d_H, cv2.CMP_GE)  # 255: horizontal (uint8 mask for cv2.copyTo)
    del d_H, d_V
    G = cv2.copyTo(F_H, M, F_V).astype(np.float32)
    del F_H, F_V
    for s in sG:  # G sites keep the sample
        G[s] = cfa[s]

    # 3. red and blue.  At G sites the neighbours along a row/column are R or B sites only, so
    # one plane cfa - G carries R - G and B - G where each filter reads it.
    R = np.empty_like(cfa)
    B = np.empty_like(cfa)
    D = cfa - G
    hD, vD = _fh(D, _M_H2), _fv(D, _M_H2)
    R[sR], B[sB] = cfa[sR], cfa[sB]
    np.add(G[sGr], hD[sGr], out=R[sGr])
    np.add(G[sGr], vD[sGr], out=B[sGr])
    np.add(G[sGb], vD[sGb], out=R[sGb])
    np.add(G[sGb], hD[sGb], out=B[sGb])
    # red at blue sites and blue at red sites from R - B at the (green) neighbours
    Y = D  # reuse: only G sites are read
    for s in sG:
        np.subtract(R[s], B[s], out=Y[s])
    S = cv2.copyTo(_fh(Y, _M_H2), M, _fv(Y, _M_H2))  # along the chosen direction
    np.add(cfa[sB], S[sB], out=R[sB])
    np.subtract(cfa[sR], S[sR], out=B[sR])
    del D, Y, hD, vD, S

    if refining_step:
        _menon2007_refine(cfa, R, G, B, M, sR, sB, sGr, sGb)
    return cv2.merge((R, G, B))


def _menon2007_refine(cfa, R, G, B, M, sR, sB, sGr, sGb) -> None:
    """Menon et al. 2007 sec. IV refining step, in place on the float32 planes R, G, B (as
    colour-demosaicing's ``refining_step_Menon2007``); ``M`` uint8, 255 where horizontal."""
    import cv2

    # green at R (B) sites from the 3-tap average of R - G (B - G) along the chosen direction.
    # Horizontal filter: R - G on red rows, B - G on blue rows; vertical: R - G on red
    # columns, B - G on blue columns.
    Ph = np.empty_like(cfa)
    Pv = np.empty_like(cfa)
    np.subtract(R[sR], G[sR], out=Ph[sR])
    Pv[sR] = Ph[sR]
    np.subtract(B[sB], G[sB], out=Ph[sB])
    Pv[sB] = Ph[sB]
    np.subtract(R[sGr], G[sGr], out=Ph[sGr])
    np.subtract(B[sGr], G[sGr], out=Pv[sGr])
    np.subtract(B[sGb], G[sGb], out=Ph[sGb])
    np.subtract(R[sGb], G[sGb], out=Pv[sGb])
    S = cv2.copyTo(_fh(Ph, _M_H3), M, _fv(Pv, _M_H3))  # along the chosen direction
    np.subtract(R[sR], S[sR], out=G[sR])
    np.subtract(B[sB], S[sB], out=G[sB])

    # red and blue at G sites from R - G (B - G) at the R (B) neighbours
    Q = Ph  # reuse: only R and B sites are read
    np.subtract(R[sR], G[sR], out=Q[sR])
    np.subtract(B[sB], G[sB], out=Q[sB])
    hQ, vQ = _fh(Q, _M_H2), _fv(Q, _M_H2)
    np.add(G[sGr], hQ[sGr], out=R[sGr])
    np.add(G[sGr], vQ[sGr], out=B[sGr])
    np.add(G[sGb], vQ[sGb], out=R[sGb])
    np.add(G[sGb], hQ[sGb], out=B[sGb])

    # red at B sites and blue at R sites from the 3-tap average of R - B
    RB = Pv
    np.subtract(R, B, out=RB)
    S = cv2.copyTo(_fh(RB, _M_H3), M, _fv(RB, _M_H3))
    np.add(B[sB], S[sB], out=R[sB])
    np.subtract(R[sR], S[sR], out=B[sR])
