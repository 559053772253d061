"""Bayer colour-filter array: mosaic, demosaicing, white balance.

* Mosaic: a Bayer pattern (``RGGB``, ``BGGR``, ``GRBG``, ``GBRG``; Bayer, US patent 3,971,065,
  1976) samples one channel per pixel.
* Demosaicing: ``bilinear`` and ``menon2007`` (DDFAPD: Menon, Andriani and Calvagno, "Demosaicing
  With Directional Filtering and a posteriori Decision", IEEE TIP 16(1):132-141, 2007,
  doi:10.1109/TIP.2006.884928 -- the method Alam, Kaleem and Kelouwani 2024 use).
  :func:`demosaic_menon2007` is a float32 re-implementation of colour-demosaicing's
  ``demosaicing_CFA_Bayer_Menon2007`` (BSD-3-Clause, Colour Developers) with the same steps and
  border handling, on the four quarter-resolution Bayer sub-lattices, with the decision in
  float32 where that is exact (integer DN) and in row bands (:func:`demosaic_rows`, as the
  camera calls it): 46-48 ms of CPU for 1936 x 1096 on this project's machine at load 9,
  2026-12-21, against 147-200 ms for the previous whole-frame float64-decision version in the
  same runs; ``tests/test_cfa_menon.py`` checks it against colour-demosaicing.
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
    if matrix is not None and np.asarray(rgb).dtype == np.float64:
        # every channel's response in one pass over the image: OpenCV's transform forms the
        # same float64 sums m0 a + m1 b + m2 c as the per-site loop below (bit-equal,
        # tests/test_cfa.py), reading the image once instead of once per site and channel;
        # in bands of rows, so the float64 work array stays small and is reused
        import cv2

        m = np.asarray(matrix, np.float64)
        band = 64  # even: each band starts on a row of the pattern's first row
        buf = np.empty((band,) + rgb.shape[1:], np.float64)
        for y0 in range(0, rgb.shape[0], band):
            n = min(band, rgb.shape[0] - y0)
            full = cv2.transform(np.ascontiguousarray(rgb[y0:y0 + n]), m, dst=buf[:n])
            for i, ch in enumerate(pattern):
                dy, dx = i // 2, i % 2
                out[y0 + dy:y0 + n:2, dx::2] = full[dy::2, dx::2, _IDX[ch]]
        return out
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


# How far an output row of :func:`demosaic` reaches into the mosaic: Menon 2007 reads up to 8
# rows away (the 5-tap green filter, the two-sample gradients, the 5 x 5 classifier, then the
# colour-difference and refining averages; measured by perturbing one row), bilinear 1.  A slab
# with this many more rows on each side (even, so the Bayer phase is kept) gives the interior
# rows bit-equal to the whole frame's (``tests/test_cfa_menon.py``).
ROW_HALO = 16


def demosaic_rows(raw: np.ndarray, y0: int, y1: int, pattern: str = "RGGB",
                  method: str = "menon2007") -> np.ndarray:
    """Rows ``y0:y1`` of ``demosaic(raw, pattern, method)`` (float32 ``(y1 - y0) x W x 3``),
    from the slab of ``raw`` that reaches :data:`ROW_HALO` rows beyond them (the frame's own
    borders where the slab meets them): the same values, with the work and temporaries of the
    slab only, so that a frame can be demosaiced (and processed) band by band in cache."""
    H = np.shape(raw)[0]
    if y0 % 2:
        raise InputError(f"demosaic_rows: y0 = {y0} must be even (the Bayer phase)")
    a, b = max(0, y0 - ROW_HALO), min(H, y1 + ROW_HALO)
    return demosaic(raw[a:b], pattern, method)[y0 - a:y1 - a]


_K_RB = np.array([[1, 2, 1], [2, 4, 2], [1, 2, 1]], np.float32) / 4
_K_G = np.array([[0, 1, 0], [1, 4, 1], [0, 1, 0]], np.float32) / 4


def demosaic_bilinear(raw: np.ndarray, pattern: str = "RGGB") -> np.ndarray:
    """Bilinear demosaicing (e.g. Losson, Macaire and Yang, "Comparison of color demosaicing
    methods", Adv. Imaging Electron Phys. 162, 2010): each channel's samples, zero elsewhere,
    convolved with the 3x3 kernels ``[1 2 1; 2 4 2; 1 2 1]/4`` (R, B) and ``[0 1 0; 1 4 1;
    0 1 0]/4`` (G); the kernels colour-demosaicing uses, here with OpenCV's SIMD filter
    (mirrored borders). Returns float32 H x W x 3."""
    import cv2

    if pattern not in PATTERNS:
        raise InputError(f"cfa pattern {pattern!r} unknown (one of {', '.join(PATTERNS)})")
    raw = np.asarray(raw, dtype=np.float32)
    planes = [np.zeros(raw.shape, dtype=np.float32) for _ in range(3)]
    for i, ch in enumerate(pattern):  # each channel's samples (strided copies), zero elsewhere
        s = np.s_[i // 2::2, i % 2::2]
        planes[_IDX[ch]][s] = raw[s]
    for c, k in ((0, _K_RB), (1, _K_G), (2, _K_RB)):
        cv2.filter2D(planes[c], -1, k, dst=planes[c], borderType=cv2.BORDER_REFLECT)
    return cv2.merge(planes)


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
# Re-implementation of colour-demosaicing's ``demosaicing_CFA_Bayer_Menon2007`` (same algorithm,
# same border handling) on the four quarter-resolution sub-lattices of the mosaic: every
# quantity is computed only at the sites where the reference reads it (e.g. the directional
# green estimates and the classifier at red and blue sites only), every filter is a sum of
# shifted slices.  Border modes of the reference, and what they become on a sub-lattice:
#
# * the 1-D directional filters use scipy ``mode="mirror"`` (d c b | a b c d, edge not
#   repeated, = ``cv2.BORDER_REFLECT_101``): the frame is padded by 2 that way and the
#   sub-lattices are cut from the padded frame, so each comes with its mirrored neighbours;
#   a neighbour of the *other* lattice across the edge is then the edge sample itself
#   (``x[-1] = x[1]``), i.e. an edge-replicated sub-lattice;
# * the ``D -> d`` classifier convolution uses ``mode="constant"``: zero-padded sub-lattices;
# * the two-sample shift of ``D_H``/``D_V`` uses ``np.pad`` ``mode="reflect"``: only the last
#   sample along the axis needs it (:func:`_mirror`).

def _mirror(i: int, n: int) -> int:
    """Index ``i`` of a length-``n`` axis extended by mirroring about the end samples (numpy
    ``reflect`` = scipy ``mirror`` = ``cv2.BORDER_REFLECT_101``, repeated as needed)."""
    if n == 1:
        return 0
    period = 2 * (n - 1)
    i %= period
    return i if i < n else period - i


def _line(x: np.ndarray, axis: int, start: int, n: int) -> np.ndarray:
    return x[start:start + n] if axis == 0 else x[:, start:start + n]


def _pair_sum(src: np.ndarray, axis: int, parity: int, n: int) -> np.ndarray:
    """``src[j + parity - 1] + src[j + parity]`` along ``axis`` for ``j < n``, indices clipped
    to ``src``'s ends (the edge-replicated sub-lattice that the frame's mirrored border gives):
    the two neighbours (full-resolution offsets -1 and +1) of the sites with coordinate parity
    ``parity``, read from the other-parity sub-lattice ``src``.  Interior lines are one sum of
    two shifted views; only the border lines read clipped indices (no padded copy)."""
    m = src.shape[axis]
    shape = list(src.shape)
    shape[axis] = n
    out = np.empty(shape, src.dtype)
    j0, j1 = 1 - parity, min(n, m - parity)  # j0 <= j < j1: both neighbours inside ``src``
    if j1 > j0:
        np.add(_line(src, axis, j0 + parity - 1, j1 - j0), _line(src, axis, j0 + parity, j1 - j0),
               out=_line(out, axis, j0, j1 - j0))
    for j in (*range(min(j0, n)), *range(max(j1, j0), n)):
        lo, hi = (min(max(i, 0), m - 1) for i in (j + parity - 1, j + parity))
        np.add(_line(src, axis, lo, 1), _line(src, axis, hi, 1), out=_line(out, axis, j, 1))
    return out


def _avg2(src: np.ndarray, axis: int, parity: int, n: int) -> np.ndarray:
    """Mean of the two neighbours along ``axis`` (full-resolution offsets -1 and +1) of the
    sites of the sub-lattice with coordinate parity ``parity`` along that axis (``n`` of them),
    read from the other-parity sub-lattice ``src``; the frame's mirrored border makes ``src``
    edge-replicated.  (``(a + b) / 2`` equals the reference's ``a / 2 + b / 2`` exactly.)"""
    out = _pair_sum(src, axis, parity, n)
    out *= out.dtype.type(0.5)
    return out


def _avg3(centre: np.ndarray, src: np.ndarray, axis: int, parity: int) -> np.ndarray:
    """3-tap mean ``[1, 1, 1] / 3`` along ``axis`` at the sites of ``centre`` (Menon sec. IV
    refining FIR): the site itself and its two neighbours from the other sub-lattice ``src``."""
    out = _pair_sum(src, axis, parity, centre.shape[axis])
    out += centre
    out *= np.float32(1.0 / 3.0)
    return out


def _colour_diff_estimates(Qp, p: int, q: int, n: tuple[int, int], shape, dtype=np.float64):
    """Green estimates and their colour-difference gradients at the red or blue sites of
    parity ``(p, q)`` (computed in ``dtype``, see :func:`_decision_dtype`; ``Qp[a][b]``: the
    float32 ``(a, b)`` sub-lattice of the frame mirror-padded by 2, so with one mirrored sample
    on each side).

    Returns ``(G_H, G_V, Z_H, Z_V)``: the horizontal and vertical green (Menon eq. 3,
    ``h_0 + h_1``) and ``D = |C - C shifted by two samples|`` with ``C = CFA - G``, zero-padded
    by one sample (``Z[1:-1, 1:-1] = D``)."""
    H, W = shape
    nI, nJ = n
    own = Qp[p][q]
    c = own[1:1 + nI, 1:1 + nJ]
    out = []
    for axis in (1, 0):
        if axis == 1:
            far = own[1:1 + nI, 0:nJ], own[1:1 + nI, 2:2 + nJ]
            cross = Qp[p][1 - q][1:1 + nI]
            near = cross[:, q:q + nJ], cross[:, q + 1:q + 1 + nJ]
        else:
            far = own[0:nI, 1:1 + nJ], own[2:2 + nI, 1:1 + nJ]
            cross = Qp[1 - p][q][:, 1:1 + nJ]
            near = cross[p:p + nI], cross[p + 1:p + 1 + nI]
        # C = c - G with G = h_0 + h_1 = (n0 + n1) / 2 + (c / 2 - (f0 + f1) / 4), in place
        # (each step exact, so the order is free)
        C = np.add(*far, dtype=dtype)
        C *= 0.25
        g = np.add(*near, dtype=dtype)
        g *= 0.5
        C -= g
        C *= 2.0
        C += c
        C *= 0.5
        g = np.subtract(c, C, out=g).astype(np.float32, copy=False)  # G: selected, stored
        Z = np.zeros((C.shape[0] + 2, C.shape[1] + 2), dtype)  # zero-padded for the classifier
        D = Z[1:-1, 1:-1]
        # D[k] = |C[k] - C[k + 1]| along the axis; the last one reads the mirrored C
        m = W if axis == 1 else H
        pos = (q if axis == 1 else p) + 2 * (C.shape[axis] - 1)
        k = (_mirror(pos + 2, m) - (q if axis == 1 else p)) // 2
        if axis == 1:
            np.subtract(C[:, :-1], C[:, 1:], out=D[:, :-1])
            np.subtract(C[:, -1], C[:, k], out=D[:, -1])
        else:
            np.subtract(C[:-1], C[1:], out=D[:-1])
            np.subtract(C[-1], C[k], out=D[-1])
        np.abs(D, out=D)
        out.append((g, Z))
    (G_H, D_H), (G_V, D_V) = out
    return G_H, G_V, D_H, D_V


def _classifier(Z: np.ndarray, Zo: np.ndarray, p: int, q: int, vertical: bool) -> np.ndarray:
    """Menon eq. (6) neighbourhood sums ``d_H`` (``d_V`` if ``vertical``) at the sites of
    parity ``(p, q)``, from the zero-padded gradient sub-lattices of these sites (``Z``) and of
    the other colour's sites (``Zo``, parity ``(1 - p, 1 - q)``): the reference's
    ``convolve(D_H, k)``, ``k = [[0,0,1,0,1],[0,0,0,1,0],[0,0,3,0,3],[0,0,0,1,0],[0,0,1,0,1]]``
    (``k^T`` for ``d_V``), i.e. ``d_H(y, x) = sum_{dy=-2,0,2} w_dy (D(y+dy, x) + D(y+dy, x-2))
    + D(y-1, x-1) + D(y+1, x-1)`` with ``w = 1, 3, 1``; in the dtype of ``Z`` (exact, see
    :func:`_decision_dtype`)."""
    nI, nJ = Z.shape[0] - 2, Z.shape[1] - 2
    if not vertical:
        pair = Z[:, 1:1 + nJ] + Z[:, 0:nJ]  # x and x - 2
        d = pair[0:nI] + pair[2:2 + nI]
        d += 3.0 * pair[1:1 + nI]
        d += Zo[p + 1:p + 1 + nI, q:q + nJ]  # (y + 1, x - 1)
        d += Zo[p:p + nI, q:q + nJ]  # (y - 1, x - 1)
    else:
        pair = Z[1:1 + nI] + Z[0:nI]  # y and y - 2
        d = pair[:, 0:nJ] + pair[:, 2:2 + nJ]
        d += 3.0 * pair[:, 1:1 + nJ]
        d += Zo[p:p + nI, q + 1:q + 1 + nJ]  # (y - 1, x + 1)
        d += Zo[p:p + nI, q:q + nJ]  # (y - 1, x - 1)
    return d


_EXACT32_MAX = 2.0**15


def _select(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.where(mask, a, b)`` for float32 2-D arrays of one shape (a copy of ``b`` with
    ``a`` copied in where ``mask``; bit-equal, ~10x faster than ``np.where`` here)."""
    import cv2

    out = np.array(b, np.float32, order="C")
    cv2.copyTo(np.ascontiguousarray(a, np.float32), mask.view(np.uint8), out)
    return out



def _decision_dtype(cfa: np.ndarray) -> np.dtype:
    """The dtype in which Menon's steps 1-2 are exact for this float32 mosaic: float32 if every
    sample is an integer of magnitude at most ``M = 2**15`` (DN of an ADC up to 15 bits after
    black-level subtraction), else float64.

    Rule: with integer samples every quantity of the decision is a multiple of 1/4 (weights
    1/4, 1/2), bounded by ``|G| <= 2M``, ``|C| <= 3M``, ``D <= 6M`` and ``d_H, d_V <= 12 x 6M
    = 72M`` (the classifier's weights sum to 12), so at most ``4 x 72M < 2**24`` quarters: all
    exactly representable in float32's 24-bit significand, whatever the order of operations,
    hence bit-equal to the float64 computation. Any other input (fractional samples, larger
    values, NaN) takes float64."""
    import cv2

    lo, hi, _, _ = cv2.minMaxLoc(cfa)
    if not (max(-lo, hi) <= _EXACT32_MAX) or not np.array_equal(cfa, np.rint(cfa)):
        return np.dtype(np.float64)
    return np.dtype(np.float32)


def demosaic_menon2007(raw: np.ndarray, pattern: str = "RGGB",
                       refining_step: bool = True, decision_dtype=None) -> np.ndarray:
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
    border handling (see the module comment above), but on the four quarter-resolution
    sub-lattices, each quantity only where the reference reads it.  The decision (steps 1-2)
    is computed exactly -- in float32 for integer samples up to ``2**15`` in magnitude (the
    camera's DN), else in float64, for float32 input of a bounded dynamic range
    (:func:`_decision_dtype`; ``decision_dtype`` overrides the choice) -- so it agrees with the
    reference's decision pixel for pixel, ties included; the rest is float32,
    so the output equals the reference's to float32 rounding (``tests/test_cfa_menon.py``:
    within 1e-5 of the signal range on random, clipped-HDR, tie and ramp mosaics, all four
    patterns, odd and even sizes).
    """
    import cv2

    if pattern not in PATTERNS:
        raise InputError(f"cfa pattern {pattern!r} unknown (one of {', '.join(PATTERNS)})")
    cfa = np.ascontiguousarray(np.squeeze(np.asarray(raw)), dtype=np.float32)
    if cfa.ndim != 2:
        raise InputError(f"Bayer image must be 2-D, got shape {np.shape(raw)}")
    H, W = cfa.shape
    if H < 2 or W < 2:
        raise InputError(f"Bayer image must be at least 2 x 2, got {H} x {W}")
    pos = {ch: divmod(i, 2) for i, ch in enumerate(pattern) if ch != "G"}
    (ry, rx), (by, bx) = pos["R"], pos["B"]
    sR, sB = np.s_[ry::2, rx::2], np.s_[by::2, bx::2]  # red, blue sites
    sGr, sGb = np.s_[ry::2, bx::2], np.s_[by::2, rx::2]  # green in red rows, in blue rows

    # 1-2. directional green estimates and the decision, at red and blue sites, exactly (in
    # float32 where that is exact, else float64; :func:`_decision_dtype`): every value up to
    # the sums d_H, d_V is then exact (dyadic weights, few terms), so exact ties d_H = d_V --
    # common at the edges of clipped plateaus -- are decided as the reference decides them,
    # not by rounding.
    dtype = _decision_dtype(cfa) if decision_dtype is None else np.dtype(decision_dtype)
    if min(H, W) >= 3:
        P = cv2.copyMakeBorder(cfa, 2, 2, 2, 2, cv2.BORDER_REFLECT_101)
    else:
        P = np.pad(cfa, 2, mode="reflect")
    # the sub-lattices of the padded frame; the frame's own sites are their interiors
    Qp = [[np.ascontiguousarray(P[a::2, b::2]) for b in (0, 1)] for a in (0, 1)]
    del P

    def sites(a, b):
        return Qp[a][b][1:1 + (H - a + 1) // 2, 1:1 + (W - b + 1) // 2]

    cR, cB, cGr, cGb = sites(ry, rx), sites(by, bx), sites(ry, bx), sites(by, rx)
    est = {}
    for name, (p, q), c in (("R", (ry, rx), cR), ("B", (by, bx), cB)):
        est[name] = _colour_diff_estimates(Qp, p, q, c.shape, (H, W), dtype)
    mask = {}  # True where the horizontal estimate is chosen
    G = {}
    for name, (p, q), other in (("R", (ry, rx), "B"), ("B", (by, bx), "R")):
        G_H, G_V, D_H, D_V = est[name]
        d_H = _classifier(D_H, est[other][2], p, q, vertical=False)
        d_V = _classifier(D_V, est[other][3], p, q, vertical=True)
        mask[name] = d_V >= d_H
        G[name] = _select(mask[name], G_H, G_V)  # float32: exact conversions, then chosen
    del est
    mR, mB, GR, GB = mask["R"], mask["B"], G["R"], G["B"]

    # 3. red and blue at green sites from the colour differences at their R/B neighbours:
    # Gr sites have R neighbours along the row and B neighbours along the column, Gb sites
    # the other way round
    nGr, nGb = cGr.shape, cGb.shape
    DR, DB = cR - GR, cB - GB  # R - G at R sites, B - G at B sites
    R_Gr = cGr + _avg2(DR, 1, bx, nGr[1])
    B_Gr = cGr + _avg2(DB, 0, ry, nGr[0])
    R_Gb = cGb + _avg2(DR, 0, by, nGb[0])
    B_Gb = cGb + _avg2(DB, 1, rx, nGb[1])
    # red at blue sites and blue at red sites from R - B at the (green) neighbours, along the
    # chosen direction
    Y_Gr, Y_Gb = R_Gr - B_Gr, R_Gb - B_Gb
    R_B = cB + _select(mB, _avg2(Y_Gb, 1, bx, cB.shape[1]), _avg2(Y_Gr, 0, by, cB.shape[0]))
    B_R = cR - _select(mR, _avg2(Y_Gr, 1, rx, cR.shape[1]), _avg2(Y_Gb, 0, ry, cR.shape[0]))
    del DR, DB, Y_Gr, Y_Gb

    if refining_step:  # Menon sec. IV, as colour-demosaicing's ``refining_step_Menon2007``
        # green at R (B) sites from the 3-tap mean of R - G (B - G) along the chosen direction
        S = _select(mR, _avg3(cR - GR, R_Gr - cGr, 1, rx), _avg3(cR - GR, R_Gb - cGb, 0, ry))
        GR = cR - S
        S = _select(mB, _avg3(cB - GB, B_Gb - cGb, 1, bx), _avg3(cB - GB, B_Gr - cGr, 0, by))
        GB = cB - S
        # red and blue at G sites from R - G (B - G) at the R (B) neighbours
        QR, QB = cR - GR, cB - GB
        R_Gr = cGr + _avg2(QR, 1, bx, nGr[1])
        B_Gr = cGr + _avg2(QB, 0, ry, nGr[0])
        R_Gb = cGb + _avg2(QR, 0, by, nGb[0])
        B_Gb = cGb + _avg2(QB, 1, rx, nGb[1])
        # red at B sites and blue at R sites from the 3-tap mean of R - B
        RB_R, RB_B, RB_Gr, RB_Gb = cR - B_R, R_B - cB, R_Gr - B_Gr, R_Gb - B_Gb
        R_B = cB + _select(mB, _avg3(RB_B, RB_Gb, 1, bx), _avg3(RB_B, RB_Gr, 0, by))
        B_R = cR - _select(mR, _avg3(RB_R, RB_Gr, 1, rx), _avg3(RB_R, RB_Gb, 0, ry))
        del S, QR, QB, RB_R, RB_B, RB_Gr, RB_Gb

    out = np.empty((H, W, 3), np.float32)
    for s, rgb in ((sR, (cR, GR, B_R)), (sB, (R_B, GB, cB)), (sGr, (R_Gr, cGr, B_Gr)),
                   (sGb, (R_Gb, cGb, B_Gb))):
        for ch in range(3):
            out[s + (ch,)] = rgb[ch]
    return out
