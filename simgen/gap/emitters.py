"""The emitters of a real photo pair's streaks and their candidate spike directions
(:func:`find_emitters`), from the *thin part* of the flare shot's excess (:func:`thin_part`,
:func:`ridge`); the fit of the spikes through them is :mod:`simgen.gap.streaks`, whose module
docstring states the physics (Fraunhofer diffraction at aperture edges; Goodman, *Introduction
to Fourier Optics*, 3rd ed., sec. 4.2-4.4) and the whole procedure.

* **Where each emitter is**: a lamp is much smaller than its clipped blob, and blobs of nearby
  lamps merge. For every clipped region the centre is the whole pixel within
  ``EMITTER_REACH_PX`` of it whose **angular profile** of the thin part is sharpest
  (:func:`angular_profiles`, :func:`_sharpness`): a line seen from a point off it spreads over
  angles. ``CENTRES_PER_SOURCE`` centres per region and the ``MAX_SOURCES`` sharpest overall are
  refined to a quarter pixel.
* **Candidate directions**: the peaks of each centre's profile (*free*), the peaks of the summed
  profiles of the largest regions' centres (*shared*: one aperture serves every source), and
  the profiles of the ``MAX_REGIONS`` largest clipped regions (*region*: extended emitters,
  :func:`extended_regions`, whose spikes are as wide as they are; the thin part's median window
  grows with them, :func:`ridge_window`; Goodman sec. 6.1).
"""

from __future__ import annotations

import numpy as np

MAX_SOURCES = 12  # candidate emitters (the sharpest over all sources) ...
CENTRES_PER_SOURCE = 3  # ... at most this many per clipped region ...
CENTRE_SEP_PX = 2.0  # ... at least this far apart
EMITTER_REACH_PX = 4  # an emitter lies within this many pixels of its clipped region
RIDGE_PX = 5  # the ridge image: the excess less its median over this square
PROFILE_BINS = 360  # angular profile: 1 degree bins
PROFILE_R0_PX = 3.0  # ... over radii from this ...
PROFILE_REACH = 0.6  # ... up to this share of the image's larger side
PROFILE_MEDIAN_DEG = 31  # running mean (the profile's background) over this many degrees
BRIGHT_QUANTILE = 0.9  # the profile sums the ridge of the pixels above this quantile
SPIKE_SEP_DEG = 4  # candidate directions: peaks at least this far from a higher one ...
MAX_CANDIDATES = 8  # ... at most this many per emitter
MAX_SHARED_SOURCES = 40  # shared directions: through the sharpest centre of this many sources
MAX_SHARED_DIRS = 6  # ... at most this many directions
SHARP_PEAKS = 4  # centre sharpness: the sum of this many highest peaks
REGION_MIN_DIAM_PX = 3.0  # a clipped region this wide (equivalent diameter) or more is also ...
MAX_REGIONS = 4  # ... an extended emitter (the largest this many): its spikes are its shape's
RIDGE_MAX_PX = 21  # the thin part's median window grows to twice the widest such region, to this


def _sharpness(q: np.ndarray) -> np.ndarray:
    """Per row of ``q`` (profiles less their running median): the sum of the ``SHARP_PEAKS``
    highest local maxima."""
    peak = (q >= np.roll(q, 1, axis=1)) & (q > np.roll(q, -1, axis=1)) & (q > 0)
    v = np.sort(np.where(peak, q, 0.0), axis=1)[:, ::-1]
    return v[:, :SHARP_PEAKS].sum(axis=1)


def angular_profiles(ys, xs, vals, cy: np.ndarray, cx: np.ndarray, r1: float) -> np.ndarray:
    """Angular profiles (``len(cy)`` x ``PROFILE_BINS``) of the excess samples ``vals`` at
    ``(ys, xs)`` around each centre: the sum of ``vals * r`` per 1-degree bin of direction, at
    radii ``PROFILE_R0_PX .. r1``, less its running mean over ``PROFILE_MEDIAN_DEG``."""
    from scipy.ndimage import uniform_filter1d

    dy = ys[None, :] - cy[:, None]
    dx = xs[None, :] - cx[:, None]
    r = np.hypot(dy, dx)
    ok = (r >= PROFILE_R0_PX) & (r <= r1)
    b = ((np.degrees(np.arctan2(dy, dx)) % 360.0) * (PROFILE_BINS / 360.0)).astype(int)
    b = np.minimum(b, PROFILE_BINS - 1) + PROFILE_BINS * np.arange(len(cy))[:, None]
    p = np.bincount(b[ok], weights=np.broadcast_to(vals[None, :], r.shape)[ok],
                    minlength=PROFILE_BINS * len(cy)).reshape(len(cy), PROFILE_BINS)
    return p - uniform_filter1d(p, PROFILE_MEDIAN_DEG, axis=1, mode="wrap")


def _candidate_angles(q: np.ndarray) -> list[float]:
    """Up to ``MAX_CANDIDATES`` peak directions of one profile (radians, sub-bin)."""
    loc = np.flatnonzero((q >= np.roll(q, 1)) & (q > np.roll(q, -1)) & (q > 0))
    kept = []
    for i in loc[np.argsort(q[loc])[::-1]]:
        if all(min(abs(i - j), PROFILE_BINS - abs(i - j)) >= SPIKE_SEP_DEG for j in kept):
            kept.append(int(i))
        if len(kept) >= MAX_CANDIDATES:
            break
    out = []
    for i in kept:
        a, b, c = q[(i - 1) % PROFILE_BINS], q[i], q[(i + 1) % PROFILE_BINS]
        den = a - 2 * b + c
        off = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0
        out.append(float(np.deg2rad((i + 0.5 + off) * 360.0 / PROFILE_BINS)))
    return out


def thin_part(excess: np.ndarray, use: np.ndarray, ridge_px: int = RIDGE_PX) -> np.ndarray:
    """The thin structure of ``excess`` (H x W or H x W x C) seen from the pixels ``use``:
    the excess less its median over ``RIDGE_PX`` x ``RIDGE_PX`` (a smooth veil, the sky's tone
    residual and wide glare go; a streak under ``RIDGE_PX / 2`` pixels wide stays whole), with
    the pixels off ``use`` filled from their neighbours on it first (normalised Gaussian
    convolution of sigma ``RIDGE_PX``), so nothing off ``use`` is read; 0 off ``use``."""
    import cv2

    m = use.astype(np.float32)
    gm = cv2.GaussianBlur(m, (0, 0), ridge_px)
    e3 = excess if excess.ndim == 3 else excess[:, :, None]
    out = np.empty(e3.shape)
    for c in range(e3.shape[2]):
        e = np.where(use, e3[:, :, c], 0.0).astype(np.float32)
        fill = cv2.GaussianBlur(e, (0, 0), ridge_px) / np.maximum(gm, 1e-6)
        e = np.where(use, e, fill)
        out[:, :, c] = np.where(use, e - _median(e, ridge_px), 0.0)
    return out if excess.ndim == 3 else out[:, :, 0]


def _median(e: np.ndarray, size: int) -> np.ndarray:
    """The running median over ``size`` x ``size``; above ``RIDGE_PX`` (a background for wide
    bars, smooth on that scale) taken on the image binned 2 x 2 over ``size // 2`` (odd) and
    interpolated back (bilinear), ~8x cheaper."""
    import cv2
    from scipy.ndimage import median_filter

    if size <= RIDGE_PX:
        if size in (3, 5) and e.dtype == np.float32:
            # OpenCV's median (replicated border, the same values as scipy's "nearest"), ~50x
            # faster; it takes float32 only for these sizes
            return cv2.medianBlur(np.ascontiguousarray(e), size)
        return median_filter(e, size=size, mode="nearest")
    H, W = e.shape
    h2, w2 = (H + 1) // 2, (W + 1) // 2
    small = cv2.resize(e.astype(np.float32), (w2, h2), interpolation=cv2.INTER_AREA)
    med = median_filter(small, size=(size // 2) | 1, mode="nearest")
    return cv2.resize(med, (W, H), interpolation=cv2.INTER_LINEAR)


def ridge(excess: np.ndarray, use: np.ndarray, ridge_px: int = RIDGE_PX) -> np.ndarray:
    """:func:`thin_part` of ``excess`` clipped at 0 (streaks only add light)."""
    return np.clip(thin_part(excess, use, ridge_px), 0.0, None)


def extended_regions(sources: np.ndarray) -> list[tuple]:
    """The ``MAX_REGIONS`` largest clipped regions of equivalent diameter at least
    ``REGION_MIN_DIAM_PX``: (diameter, centroid y, centroid x, pixel ys, pixel xs)."""
    from scipy import ndimage

    lab, n = ndimage.label(sources)
    if not n:
        return []
    area = ndimage.sum(np.ones(sources.shape), lab, np.arange(1, n + 1))
    out = []
    for j in np.argsort(area)[::-1][:MAX_REGIONS]:
        d = 2.0 * np.sqrt(area[j] / np.pi)
        if d < REGION_MIN_DIAM_PX:
            break
        py, px = (a.astype(float) for a in np.nonzero(lab == j + 1))
        out.append((float(d), float(py.mean()), float(px.mean()), py, px))
    return out


def ridge_window(regs: list[tuple]) -> int:
    """The thin part's median window: ``RIDGE_PX``, or twice the widest extended emitter
    (``regs``, of :func:`extended_regions`) plus one, odd, at most ``RIDGE_MAX_PX`` (a bar as
    wide as its lamp must survive the median)."""
    if not regs:
        return RIDGE_PX
    return int(min(max(RIDGE_PX, 2 * int(np.ceil(regs[0][0])) + 1), RIDGE_MAX_PX))


def find_emitters(rdg: np.ndarray, sources: np.ndarray, regions: list | None = None
                  ) -> list[dict]:
    """Emitters and their candidate spike directions from the ridge image ``rdg``
    (:func:`ridge` of the excess on the fit pixels): for every connected region of ``sources``
    the point within ``EMITTER_REACH_PX`` of it whose angular profile is sharpest (whole
    pixels), the ``MAX_SOURCES`` sharpest of those refined to a quarter pixel; and the extended
    ``regions`` (:func:`extended_regions` of ``sources``, computed when None)."""
    from scipy import ndimage

    H, W = rdg.shape
    lab, n = ndimage.label(sources)
    pos = rdg[rdg > 0]
    if not n or pos.size < 10:
        return []
    thr = float(np.quantile(pos, BRIGHT_QUANTILE))
    ys, xs = np.nonzero(rdg > thr)
    vals = rdg[ys, xs]
    ys, xs = ys.astype(float), xs.astype(float)
    r1 = PROFILE_REACH * max(H, W)
    found, per_blob = [], []
    area = ndimage.sum(np.ones(sources.shape), lab, np.arange(1, n + 1))
    for j, sl in enumerate(ndimage.find_objects(lab)):
        y0, x0 = max(sl[0].start - EMITTER_REACH_PX, 0), max(sl[1].start - EMITTER_REACH_PX, 0)
        sub = lab[y0:sl[0].stop + EMITTER_REACH_PX, x0:sl[1].stop + EMITTER_REACH_PX] == j + 1
        reg = ndimage.binary_dilation(sub, iterations=EMITTER_REACH_PX)
        cy, cx = (a.astype(float) for a in np.nonzero(reg))
        sh = _sharpness(angular_profiles(ys, xs, vals, cy + y0, cx + x0, r1))
        kept: list = []
        for k in np.argsort(sh)[::-1]:  # the region's CENTRES_PER_SOURCE sharpest, apart
            if all(np.hypot(cy[k] - a, cx[k] - b) >= CENTRE_SEP_PX for a, b in kept):
                if not kept:
                    per_blob.append((float(area[j]), cy[k] + y0, cx[k] + x0))
                kept.append((cy[k], cx[k]))
                found.append((float(sh[k]), cy[k] + y0, cx[k] + x0))
            if len(kept) >= CENTRES_PER_SOURCE:
                break
    found.sort(key=lambda t: -t[0])
    out = []
    for _, cy0, cx0 in found:
        if any(np.hypot(cy0 - e["centre"][0], cx0 - e["centre"][1]) < CENTRE_SEP_PX
               for e in out):
            continue
        oy, ox = (a.ravel() for a in np.meshgrid(np.arange(-2, 3) * 0.25, np.arange(-2, 3) * 0.25))
        cy, cx = cy0 + oy, cx0 + ox
        q = angular_profiles(ys, xs, vals, cy, cx, r1)
        k = int(np.argmax(_sharpness(q)))
        out.append({"centre": [float(cy[k]), float(cx[k])], "angles": _candidate_angles(q[k]),
                    "kind": "free"})
        if len(out) >= MAX_SOURCES:
            break
    # one aperture for all sources: directions shared by every source's sharpest centre, from
    # the sum of their profiles (each scaled to its own peak, so that many faint lamps count)
    per_blob.sort(key=lambda t: -t[0])
    per_blob = per_blob[:MAX_SHARED_SOURCES]
    if len(per_blob) >= 2:
        cy = np.array([t[1] for t in per_blob])
        cx = np.array([t[2] for t in per_blob])
        q = angular_profiles(ys, xs, vals, cy, cx, r1)
        q = q / np.maximum(q.max(axis=1, keepdims=True), 1e-30)
        shared = _candidate_angles(q.sum(axis=0))[:MAX_SHARED_DIRS]
        out += [{"centre": [float(a), float(b)], "angles": shared, "kind": "shared"}
                for a, b in zip(cy, cx)]
    # extended emitters: the largest clipped regions as themselves, spikes as wide as they are
    for _, cy0, cx0, py, px in (extended_regions(sources) if regions is None else regions):
        q = angular_profiles(ys, xs, vals, np.array([cy0]), np.array([cx0]), r1)
        out.append({"centre": [cy0, cx0], "angles": _candidate_angles(q[0]), "kind": "region",
                    "pixels": (py, px)})
    return out
