"""Classical lane detection and its lane-point metrics.

Detector (:func:`detect_lane_points`): the textbook pipeline -- Gaussian smoothing, Canny edges
(Canny, IEEE PAMI 8(6), 1986) inside a region of interest (the lower part of the image, where the
road is), the probabilistic Hough transform (Matas, Galambos, Kittler, "Robust detection of lines
using the progressive probabilistic Hough transform", CVIU 78(1), 2000; ``cv2.HoughLinesP``),
near-horizontal segments discarded. Each kept segment is sampled at every ``row_step``-th image
row, giving lane points ``(x, y)``.

Metric (:func:`lane_point_rmse`): as in the real-data table of Alam, Kaleem and Kelouwani (2024),
"the paper" (RMSE of lane points and the number of detected points). A detected point is matched
to the reference point on the same row (within ``row_tol``) nearest in ``x``; pairs farther apart
than ``max_dist_px`` are not matched (counted, not scored). The RMSE is over matched points, in
pixels. The reference is either the exact lane polylines of the labels
(:func:`lane_points_from_polylines`, one point per row) or the points the same detector finds on
the uniform-light ground truth (the paper's protocol).
"""

from __future__ import annotations

import numpy as np

from deglare.metrics.image import luminance


def detect_lane_segments(encoded, roi_top: float = 0.5, low: float = 0.1, high: float = 0.3,
                         hough_threshold: int = 20, min_length_frac: float = 0.04,
                         max_gap_frac: float = 0.02, min_abs_slope: float = 0.3) -> np.ndarray:
    """Line segments ``(N, 4)`` as ``[x0, y0, x1, y1]`` found by Canny + probabilistic Hough in
    the rows below ``roi_top * H``. Canny thresholds are fractions of the encoded range; the
    minimum segment length and maximum gap are fractions of the image width; segments with
    ``|dy/dx| < min_abs_slope`` (horizontal structure: bumpers, tunnel ribs) are dropped."""
    import cv2

    y = luminance(np.asarray(encoded, dtype=np.float64))
    h, w = y.shape
    y8 = np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)
    y8 = cv2.GaussianBlur(y8, (5, 5), 0)
    edges = cv2.Canny(y8, int(low * 255), int(high * 255), L2gradient=True)
    edges[: int(round(roi_top * h))] = 0
    lines = cv2.HoughLinesP(edges, 1, np.pi / 180, hough_threshold,
                            minLineLength=max(5, int(min_length_frac * w)),
                            maxLineGap=max(2, int(max_gap_frac * w)))
    if lines is None:
        return np.zeros((0, 4))
    segs = lines.reshape(-1, 4).astype(np.float64)
    dx = segs[:, 2] - segs[:, 0]
    dy = segs[:, 3] - segs[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.abs(dy / dx)
    return segs[slope >= min_abs_slope]


def segments_to_points(segments, row_step: int = 2) -> np.ndarray:
    """Sample each ``[x0, y0, x1, y1]`` segment at the integer rows that are multiples of
    ``row_step`` within its extent; ``(N, 2)`` array of ``(x, y)``."""
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    swap = seg[:, 3] < seg[:, 1]
    seg[swap] = seg[swap][:, [2, 3, 0, 1]]
    seg = seg[seg[:, 3] > seg[:, 1]]
    if len(seg) == 0:
        return np.zeros((0, 2))
    first = np.ceil(seg[:, 1] / row_step) * row_step
    counts = np.maximum(0, np.floor((seg[:, 3] + 1e-9 - first) / row_step).astype(int) + 1)
    idx = np.repeat(np.arange(len(seg)), counts)
    start = np.cumsum(counts) - counts
    k = np.arange(counts.sum()) - np.repeat(start, counts)
    rows = first[idx] + k * row_step
    x0, y0, x1, y1 = seg[idx].T
    xs = x0 + (rows - y0) * (x1 - x0) / (y1 - y0)
    return np.stack([xs, rows], axis=1)


def refine_to_ridge(luma, points, half_width: int = 6) -> np.ndarray:
    """Move each ``(x, y)`` point to the luminance centroid of the bright marking on its row.

    Hough segments follow the *edges* of a painted marking (both sides of it); the marking's
    centre line is the intensity-weighted centroid of ``Y - min(Y)`` over the window
    ``x +- half_width`` on the same row. Points whose window is flat keep their position.
    """
    y = np.asarray(luma, dtype=np.float64)
    h, w = y.shape
    out = np.asarray(points, dtype=np.float64).reshape(-1, 2).copy()
    if len(out) == 0:
        return out
    rows = np.rint(out[:, 1]).astype(int)
    ok = (rows >= 0) & (rows < h)
    offs = np.arange(-half_width, half_width + 1)
    cols = np.rint(out[:, 0]).astype(int)[:, None] + offs[None, :]
    inside = (cols >= 0) & (cols < w) & ok[:, None]
    win = np.where(inside, y[np.clip(rows, 0, h - 1)[:, None], np.clip(cols, 0, w - 1)], np.inf)
    lo = win.min(axis=1, keepdims=True)
    wt = np.where(inside, win - lo, 0.0)
    s = wt.sum(axis=1)
    good = ok & (s > 0) & (inside.sum(axis=1) >= 3)
    cent = (wt * cols).sum(axis=1) / np.where(s > 0, s, 1.0)
    out[good, 0] = cent[good]
    return out


def detect_lane_points(encoded, row_step: int = 2, refine: bool = True,
                       half_width: int = 6, **kw) -> np.ndarray:
    """Lane points ``(N, 2)`` of ``(x, y)`` pixels (see :func:`detect_lane_segments`), moved to
    the centre of the marking (:func:`refine_to_ridge`) when ``refine``; duplicates (the two
    edges of one marking converge) are merged to one point per row and 1-px column."""
    pts = segments_to_points(detect_lane_segments(encoded, **kw), row_step=row_step)
    if refine and len(pts):
        pts = refine_to_ridge(luminance(np.asarray(encoded, dtype=np.float64)), pts, half_width)
        key = np.stack([np.round(pts[:, 1]), np.round(pts[:, 0])], axis=1)
        _, idx = np.unique(key, axis=0, return_index=True)
        pts = pts[np.sort(idx)]
    return pts


def lane_points_from_polylines(polylines, row_step: int = 1) -> np.ndarray:
    """Densify lane polylines (each a sequence of ``(x, y)`` points, or a label dict with a
    ``"points"`` key) into points at every ``row_step``-th integer row they span."""
    segs = []
    for pl in polylines:
        p = np.asarray(pl["points"] if isinstance(pl, dict) else pl, dtype=np.float64)
        if p.ndim != 2 or len(p) < 2:
            continue
        segs.append(np.concatenate([p[:-1], p[1:]], axis=1))
    if not segs:
        return np.zeros((0, 2))
    allp = segments_to_points(np.concatenate(segs), row_step)
    return np.unique(np.round(allp, 6), axis=0)


def lane_point_rmse(detected, reference, max_dist_px: float = 20.0,
                    row_tol: float = 0.5) -> dict:
    """RMSE (px) of detected lane points against reference points on the same rows.

    Returns ``{"rmse_px", "n_detected", "n_matched", "n_reference"}``; ``rmse_px`` is ``nan``
    when nothing matched.
    """
    d = np.asarray(detected, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(reference, dtype=np.float64).reshape(-1, 2)
    out = {"n_detected": int(len(d)), "n_reference": int(len(r))}
    if len(d) == 0 or len(r) == 0:
        out.update(rmse_px=float("nan"), n_matched=0)
        return out
    order = np.argsort(r[:, 1], kind="stable")
    ry, rx = r[order, 1], r[order, 0]
    lo = np.searchsorted(ry, d[:, 1] - row_tol, side="left")
    hi = np.searchsorted(ry, d[:, 1] + row_tol, side="right")
    errs = []
    for (x, _y), a, b in zip(d, lo, hi):
        if b > a:
            e = float(np.min(np.abs(rx[a:b] - x)))
            if e <= max_dist_px:
                errs.append(e)
    errs = np.asarray(errs)
    out["n_matched"] = int(len(errs))
    out["rmse_px"] = float(np.sqrt(np.mean(errs ** 2))) if len(errs) else float("nan")
    return out
