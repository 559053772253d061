"""Thin-line streak detection for the photo-pair starburst (:mod:`simgen.gap.streaks`):
the directions of thin lines of excess light through (or within a few pixels of) an emitter,
by a ridge contrast per ray (:func:`ray_contrast`, :func:`line_directions`).

Physics: a diffraction spike of a straight aperture edge is a thin line through its source
(Goodman, *Introduction to Fourier Optics*, 3rd ed., sec. 4.2-4.4; Born & Wolf, *Principles of
Optics*, sec. 8.5; the module docstring of :mod:`simgen.gap.streaks`), so a spike direction is a
ray from the emitter along which the excess is brighter than beside it. In a phone pair these
rays are often 1-3 px wide at 310 px and faint against the scene's texture, which the angular
profile of :func:`simgen.gap.emitters.find_emitters` (the sum over the brightest pixels per
1-degree bin) does not separate from texture that happens to lie in one direction.

Rule. For an emitter at ``(cy, cx)`` and every ray direction ``theta`` on a ``RAY_STEP_DEG``
grid (0-360 degrees: a spike is one-sided) the pixels ahead of it (along-coordinate over
``RAY_R0_PX``) within ``SIDE_OUT_PX`` across are binned by their across-coordinate in
``BIN_PX`` bins (a discrete Radon transform restricted to rays from the emitter; Radon 1917,
Deans, *The Radon Transform and Some of Its Applications*, 1983, ch. 1), in ``SEG_PX``
segments along it. A segment's contrast at across-offset ``o`` is the mean excess of its pixels
within ``ON_HALF_PX`` of ``o`` less the *median* of its bin means between ``SIDE_IN_PX`` and
``SIDE_OUT_PX`` of ``o`` on both sides (its parallel neighbours: a median, so that a textured
side does not count); the ray's contrast at ``o`` is the mean over its segments without the
``TRIM_SEGMENTS`` largest (a bright blob the ray crosses lights one or two segments, a line
many; at least ``MIN_SEGMENTS`` segments seen; the stacked lines' offsets below ask
``MIN_SEGMENTS`` more than the trimmed: ``MIN_SEGMENTS + TRIM_SEGMENTS`` on the rays too
lowered 5 of the 52 shared pairs' held-out shares and raised 2, mean change -0.005, 95 % pair
bootstrap interval [-0.012, +0.000], ``starburst`` 28 either way, 2026-12-22, README), and the
ray's contrast the largest over
``|o| <= MAX_OFFSET_PX`` in ``OFFSET_STEP_PX`` steps (a line passing near, not through, the emitter's centre).
The null spread is that of the same statistic over all directions (most directions hold no
spike): ``z = (c - median) / (1.4826 MAD)``. A direction is kept when it is a local
maximum, ``z >= Z_MIN``, at least ``SEP_DEG`` from a kept stronger one (at most ``MAX_LINES``
per emitter); its width is the FWHM of the across-profile at the best offset (reported); its direction is
refined between grid steps by the parabola through the peak's ``z`` and its neighbours'. A
centre within ``SHARE_PX`` of one already scanned takes its lines (the fit refines a spike's
offset and direction).

**Stacked lines** (:func:`parallel_offsets`, with ``STACK_DETECT``): an extended source is its
radiance convolved with the point-spread function (Goodman sec. 6.1), so a lamp made of several
small emitters (an LED array, a filament's turns) gives *parallel* spikes, one per emitter,
offset across by the emitters' across-coordinates; its clipped blob hides where they are. Along
each kept direction the same segment contrast is taken at across-offsets up to
``STACK_REACH_PX`` in ``BIN_PX`` steps; a local maximum at least ``STACK_MIN_PX`` from the
line's own offset (further than the fit's offset refinement reaches) and ``STACK_SEP_PX`` from a
stronger one, with ``z >= Z_MIN`` against the same null as the directions, is a parallel line
(at most ``MAX_STACK`` per direction), a candidate spike of its own from the shifted centre.

**Lines of no emitter** (:func:`frame_lines`, :func:`add_frame_lines`, with ``FRAME_LINES``):
a source outside the frame still throws its spikes into it (the point-spread function reaches
far beyond the source's image; Goodman sec. 6.1), and a source that got no candidate emitter
(a lamp not among the sharpest, or not clipped) throws them too; the rays above start only at
the emitters. So the same segment contrast is taken along every straight line of the frame
(a discrete Radon transform over all directions and offsets, Deans 1983 ch. 1): per direction
of a ``FRAME_STEP_DEG`` grid over 0-180 degrees and across-offset in ``BIN_PX`` bins, with the
stacked lines' rule of ``MIN_SEGMENTS + TRIM_SEGMENTS`` segments seen, scaled by the square
root of the segments averaged (short lines spread more); ``z`` over the robust spread of all
lines, kept from ``FRAME_Z_MIN`` (a Bonferroni bound over the frame's
independent lines), local maxima ``FRAME_SEP_DEG`` / ``FRAME_SEP_PX`` from a stronger one, at
most ``MAX_FRAME_LINES``. A line that a candidate ray already runs along is left to it; one
through a clipped region gets a free emitter there (both directions), any other a free
emitter just outside the frame at its brighter end (a spike falls along its length from its
source), pointing in: 3 parameters (direction, offset, amplitude) like any free spike, and
the selection's rules are unchanged. Off by default: on the 52 shared pairs (2026-12-22,
README) no pair gained or lost ``starburst`` (30), up in 2, down in 4 (``21.jpg`` 0.37 ->
0.32, ``68.jpg`` 0.56 -> 0.51), mean change -0.002, 95 % pair bootstrap interval [-0.005,
+0.001]: where the shots' lines lie on scored pixels a candidate ray already covers them, and
the rest lie on the strongest-gradient pixels that are not scored.
"""

from __future__ import annotations

import numpy as np

RAY_STEP_DEG = 1.0  # direction grid (a kept peak is refined to sub-step by a parabola)
RAY_R0_PX = 4.0  # a ray's pixels start this far out (the clipped core and its edge excluded)
BIN_PX = 0.5  # across-coordinate bins
ON_HALF_PX = 0.75  # on the line: within this of the offset
SIDE_IN_PX = 2.5  # the parallel neighbours: from this far across ...
SIDE_OUT_PX = 7.0  # ... to this far
MAX_OFFSET_PX = 2.0  # a line passes within this of the emitter's centre ...
OFFSET_STEP_PX = 1.0  # ... searched in these steps
Z_MIN = 4.0  # kept: contrast at least this many robust sigmas over the directions' null
SEP_DEG = 4.0  # at least this far from a stronger kept direction
MAX_LINES = 8  # at most this many per emitter
SEG_PX = 8.0  # a ray in segments of this length along it ...
TRIM_SEGMENTS = 2  # ... its contrast the mean of theirs without this many largest ...
MIN_SEGMENTS = 4  # ... over at least this many seen (stacked lines: besides the trimmed)
SHARE_PX = 3.0  # a centre this close to one already scanned takes its lines
LINE_SEP_DEG = 1.0  # a line is a new candidate further than this from one the emitter has
CHUNK = 24  # directions per vectorised block (memory)
STACK_DETECT = True  # look for parallel (stacked) lines along each kept direction
STACK_REACH_PX = 12.0  # ... at across-offsets up to this ...
STACK_MIN_PX = 3.0  # ... at least this far from the line's own offset ...
STACK_SEP_PX = 2.5  # ... and this far from a stronger parallel line ...
MAX_STACK = 3  # ... at most this many per direction
SCAN_THREADS = 2  # the emitters' scans in this many threads (each scan is independent)


def _nanmedian(x: np.ndarray) -> np.ndarray:
    """:func:`numpy.nanmedian` over the last axis, the same values (the middle one of the sorted
    finite values, the mean of the two middle ones for an even count; NaN where none is
    finite), by one sort: NumPy's takes small rows through masked arrays, ~10x slower."""
    srt = np.sort(x, axis=-1)  # NaN sorts last
    n = np.isfinite(srt).sum(axis=-1)
    lo = np.take_along_axis(srt, np.maximum((n - 1) // 2, 0)[..., None], -1)[..., 0]
    hi = np.take_along_axis(srt, np.minimum(n // 2, x.shape[-1] - 1)[..., None], -1)[..., 0]
    return np.where(n > 0, 0.5 * (lo + hi), np.nan)


def _trimmed_mean(cs: np.ndarray, axis: int, min_seen: int) -> np.ndarray:
    """Over ``axis`` (the segments) of the segment contrasts ``cs`` (NaN: not seen): their mean
    without the ``TRIM_SEGMENTS`` largest, ``-inf`` where fewer than ``min_seen`` are seen.
    (:func:`ray_contrast` asks ``MIN_SEGMENTS`` seen, :func:`across_contrast`
    ``MIN_SEGMENTS + TRIM_SEGMENTS``; the module docstring says why not one rule.)"""
    fin = np.isfinite(cs)
    n_seg = fin.sum(axis=axis)
    srt = np.flip(np.sort(np.where(fin, cs, -np.inf), axis=axis), axis=axis)  # descending
    keep = (np.arange(cs.shape[axis]) >= TRIM_SEGMENTS).reshape(
        [-1 if a == axis else 1 for a in range(cs.ndim)])
    tot_c = np.where(np.isfinite(srt) & keep, srt, 0.0).sum(axis=axis)
    return np.where(n_seg >= min_seen, tot_c / np.maximum(n_seg - TRIM_SEGMENTS, 1), -np.inf)


def ray_contrast(ys: np.ndarray, xs: np.ndarray, vals: np.ndarray, cy: float, cx: float,
                 r1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per direction of the ``RAY_STEP_DEG`` grid (radians, from +x towards +y): the ridge
    contrast of the samples ``vals`` at ``(ys, xs)`` along the ray from ``(cy, cx)`` out to
    ``r1`` (module docstring: per ``SEG_PX`` segment, the on-line mean less the median of its
    parallel neighbours; over the segments, their mean without the ``TRIM_SEGMENTS`` largest),
    its best across-offset, and the across-profile's FWHM there (``nan`` where it does not fall
    to half). Returns (angles, contrast, offset, fwhm)."""
    thetas = np.deg2rad(np.arange(0.0, 360.0, RAY_STEP_DEG))
    nb = int(round(2 * SIDE_OUT_PX / BIN_PX)) + 2 * int(np.ceil(MAX_OFFSET_PX / BIN_PX))
    half = nb * BIN_PX / 2
    centres = (np.arange(nb) + 0.5) * BIN_PX - half
    dy, dx = ys - cy, xs - cx
    r = np.hypot(dy, dx)
    sel = (r >= RAY_R0_PX) & (r <= r1)
    dy, dx, v, r = dy[sel], dx[sel], vals[sel], r[sel]
    phi = np.arctan2(dy, dx)
    # a block of directions reads only the pixels within ``half`` across of one of its rays
    reach = np.arcsin(np.minimum(1.0, half / np.maximum(r, 1e-9)))
    ns = max(1, int(np.ceil((r1 - RAY_R0_PX) / SEG_PX)))
    offs = np.arange(-MAX_OFFSET_PX, MAX_OFFSET_PX + 1e-9, OFFSET_STEP_PX)
    con = np.full(len(thetas), -np.inf)
    best_o = np.zeros(len(thetas))
    fwhm = np.full(len(thetas), np.nan)
    for s in range(0, len(thetas), CHUNK):
        th = thetas[s:s + CHUNK]
        k_th = len(th)
        mid, hw = 0.5 * (th[0] + th[-1]), 0.5 * (th[-1] - th[0])
        near = np.flatnonzero(np.abs((phi - mid + np.pi) % (2 * np.pi) - np.pi) <= hw + reach)
        ddx, ddy = dx[near], dy[near]
        c, sn = np.cos(th)[:, None], np.sin(th)[:, None]
        al = ddx[None, :] * c + ddy[None, :] * sn
        ac = -ddx[None, :] * sn + ddy[None, :] * c
        ok = (al > RAY_R0_PX) & (np.abs(ac) < half)
        k = np.broadcast_to(np.arange(k_th)[:, None], ok.shape)[ok]
        seg = np.minimum(((al[ok] - RAY_R0_PX) / SEG_PX).astype(int), ns - 1)
        b = np.minimum(((ac[ok] + half) / BIN_PX).astype(int), nb - 1)
        flat = (k * ns + seg) * nb + b
        vv = np.broadcast_to(v[near][None, :], ok.shape)[ok]
        shape = (k_th, ns, nb)
        tot = np.bincount(flat, weights=vv, minlength=k_th * ns * nb).reshape(shape)
        cnt = np.bincount(flat, minlength=k_th * ns * nb).reshape(shape).astype(float)
        with np.errstate(all="ignore"):
            mean = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
        for o in offs:
            d = np.abs(centres - o)
            on = d < ON_HALF_PX
            side = (d >= SIDE_IN_PX) & (d <= SIDE_OUT_PX)
            n_on = cnt[:, :, on].sum(axis=2)
            with np.errstate(all="ignore"):
                v_on = np.where(n_on > 0, tot[:, :, on].sum(axis=2) / np.maximum(n_on, 1),
                                np.nan)
                # the median of the seen side bins (NaN sorts last)
                ms = np.sort(mean[:, :, side], axis=2)
                n_side = np.isfinite(ms).sum(axis=2)
                lo = np.take_along_axis(ms, np.maximum((n_side - 1) // 2, 0)[..., None], 2)
                hi = np.take_along_axis(ms, np.minimum(n_side // 2, ms.shape[2] - 1)[..., None],
                                        2)
                bg = 0.5 * (lo + hi)[..., 0]
            cs = np.where((n_side >= 3) & np.isfinite(v_on), v_on - bg, np.nan)
            # over the segments: the mean without the TRIM_SEGMENTS largest (a bright blob
            # that the ray crosses lights one or two segments, a line many)
            cc = _trimmed_mean(cs, 1, MIN_SEGMENTS)
            better = cc > con[s:s + k_th]
            con[s:s + k_th] = np.where(better, cc, con[s:s + k_th])
            best_o[s:s + k_th] = np.where(better, o, best_o[s:s + k_th])
        # the across-profile's FWHM at the best offset (all segments' pixels together), for
        # the directions of positive contrast: the profile less the median of its sides, the
        # bins near the offset at least half its peak there
        tot1, cnt1 = tot.sum(axis=1), cnt.sum(axis=1)
        with np.errstate(all="ignore"):
            m = np.where(cnt1 > 0, tot1 / np.maximum(cnt1, 1), np.nan)  # directions x bins
        d = np.abs(centres[None, :] - best_o[s:s + k_th, None])
        side = (d >= SIDE_IN_PX) & (d <= SIDE_OUT_PX) & np.isfinite(m)
        near = (d < SIDE_IN_PX) & np.isfinite(m)
        prof = m - _nanmedian(np.where(side, m, np.nan))[:, None]
        with np.errstate(all="ignore"):
            pk = np.max(np.where(near, prof, -np.inf), axis=1)
            good = np.isfinite(con[s:s + k_th]) & (con[s:s + k_th] > 0) & side.any(axis=1) & \
                (near.sum(axis=1) >= 3) & (pk > 0)
            width = BIN_PX * (near & (prof >= 0.5 * pk[:, None])).sum(axis=1)
        fwhm[s:s + k_th] = np.where(good, width, fwhm[s:s + k_th])
    return thetas, con, best_o, fwhm


def across_contrast(ys: np.ndarray, xs: np.ndarray, vals: np.ndarray, cy: float, cx: float,
                    theta: float, r1: float, offs: np.ndarray) -> np.ndarray:
    """The ray contrast of :func:`ray_contrast` (per ``SEG_PX`` segment the mean within
    ``ON_HALF_PX`` of the offset less the median of the bins ``SIDE_IN_PX``-``SIDE_OUT_PX``
    across from it, over the segments their mean without the ``TRIM_SEGMENTS`` largest) along
    the one direction ``theta`` from ``(cy, cx)``, at each across-offset of ``offs``
    (``-inf`` where fewer than ``MIN_SEGMENTS + TRIM_SEGMENTS`` segments are seen)."""
    reach = float(np.max(np.abs(offs))) + SIDE_OUT_PX
    nb = int(np.ceil(2 * reach / BIN_PX))
    half = nb * BIN_PX / 2
    centres = (np.arange(nb) + 0.5) * BIN_PX - half
    dy, dx = ys - cy, xs - cx
    al = dx * np.cos(theta) + dy * np.sin(theta)
    ac = -dx * np.sin(theta) + dy * np.cos(theta)
    ok = (al > RAY_R0_PX) & (al <= r1) & (np.abs(ac) < half)
    ns = max(1, int(np.ceil((r1 - RAY_R0_PX) / SEG_PX)))
    seg = np.minimum(((al[ok] - RAY_R0_PX) / SEG_PX).astype(int), ns - 1)
    b = np.minimum(((ac[ok] + half) / BIN_PX).astype(int), nb - 1)
    flat = seg * nb + b
    tot = np.bincount(flat, weights=vals[ok], minlength=ns * nb).reshape(ns, nb)
    cnt = np.bincount(flat, minlength=ns * nb).reshape(ns, nb).astype(float)
    with np.errstate(all="ignore"):
        mean = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
    # all offsets at once: per offset its on-line bins and its two sides (offsets x bins)
    d = np.abs(centres[None, :] - np.asarray(offs, float)[:, None])
    on = (d < ON_HALF_PX).astype(float)
    side = (d >= SIDE_IN_PX) & (d <= SIDE_OUT_PX)
    n_on = cnt @ on.T  # segments x offsets
    with np.errstate(all="ignore"):
        v_on = np.where(n_on > 0, (tot @ on.T) / np.maximum(n_on, 1), np.nan)
        ms = np.where(side[None, :, :], mean[:, None, :], np.nan)  # segments x offsets x bins
        n_side = np.isfinite(ms).sum(axis=2)
        bg = _nanmedian(np.where(n_side[..., None] > 0, ms, 0.0))
    cs = np.where((n_side >= 3) & np.isfinite(v_on), v_on - bg, np.nan)
    # over the segments: the mean without the TRIM_SEGMENTS largest
    return _trimmed_mean(cs, 0, MIN_SEGMENTS + TRIM_SEGMENTS)


def parallel_offsets(ys, xs, vals, cy: float, cx: float, theta: float, own: float, r1: float,
                     med: float, mad: float) -> list[dict]:
    """The parallel (stacked) lines beside the line of direction ``theta`` through ``(cy, cx)``
    at across-offset ``own`` (module docstring, *Stacked lines*): ``{"offset_px", "z"}``,
    strongest first; ``med``, ``mad``: the directions' null of the same emitter."""
    offs = np.arange(-STACK_REACH_PX, STACK_REACH_PX + 1e-9, BIN_PX) + own
    c = across_contrast(ys, xs, vals, cy, cx, theta, r1, offs)
    z = np.where(np.isfinite(c), (c - med) / max(mad, 1e-30), -np.inf)
    peak = np.zeros(len(z), bool)
    peak[1:-1] = (z[1:-1] >= z[:-2]) & (z[1:-1] > z[2:]) & (z[1:-1] >= Z_MIN)
    peak &= np.abs(offs - own) >= STACK_MIN_PX
    kept: list[dict] = []
    for i in np.flatnonzero(peak)[np.argsort(z[peak])[::-1]]:
        if all(abs(offs[i] - k["offset_px"]) >= STACK_SEP_PX for k in kept):
            kept.append({"offset_px": float(offs[i]), "z": float(z[i])})
        if len(kept) >= MAX_STACK:
            break
    return kept


def line_directions(excess: np.ndarray, use: np.ndarray, centres, r1: float | None = None
                    ) -> list[list[dict]]:
    """The significant thin-line directions through each of ``centres`` ((cy, cx) pairs) of
    ``excess`` (H x W, e.g. the thin part's maximum over channels) seen on the pixels ``use``
    (module docstring). Per centre a list of ``{"angle": radians, "z": ..., "contrast": ...,
    "offset_px": ..., "fwhm_px": ...}``, strongest first."""
    H, W = excess.shape
    ys, xs = np.nonzero(use & np.isfinite(excess))
    vals = excess[ys, xs].astype(np.float64)
    ys, xs = ys.astype(np.float64), xs.astype(np.float64)
    r1 = float(np.hypot(H, W)) if r1 is None else float(r1)
    sep = int(round(SEP_DEG / RAY_STEP_DEG))

    def scan(cy, cx) -> list[dict]:
        th, con, off, fw = ray_contrast(ys, xs, vals, float(cy), float(cx), r1)
        fin = np.isfinite(con)
        kept: list[dict] = []
        if fin.sum() >= 20:
            med = float(np.median(con[fin]))
            mad = 1.4826 * float(np.median(np.abs(con[fin] - med)))
            z = np.where(fin, (con - med) / max(mad, 1e-30), -np.inf)
            peak = (z >= np.roll(z, 1)) & (z > np.roll(z, -1)) & (z >= Z_MIN)
            idx: list[int] = []
            for i in np.flatnonzero(peak)[np.argsort(z[peak])[::-1]]:
                if all(min(abs(i - j), len(th) - abs(i - j)) >= sep for j in idx):
                    idx.append(int(i))
                    a, b, c = z[(i - 1) % len(th)], z[i], z[(i + 1) % len(th)]
                    den = a - 2 * b + c
                    sub = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) \
                        if np.isfinite(den) and den < 0 else 0.0
                    ang = float(th[i]) + sub * np.deg2rad(RAY_STEP_DEG)
                    kept.append({"angle": ang % (2 * np.pi), "z": float(z[i]),
                                 "contrast": float(con[i]), "offset_px": float(off[i]),
                                 "fwhm_px": float(fw[i])})
                    if STACK_DETECT:
                        kept[-1]["parallel"] = parallel_offsets(
                            ys, xs, vals, float(cy), float(cx), kept[-1]["angle"],
                            float(off[i]), r1, med, mad)
                if len(idx) >= MAX_LINES:
                    break
        return kept

    # a centre this close to one scanned before sees the same lines (the fit refines them):
    # it shares that centre's list; the others are scanned, in SCAN_THREADS threads
    twin_of: list = []
    done: list[tuple] = []
    for i, (cy, cx) in enumerate(centres):
        twin = [k for (a, b), k in done if np.hypot(cy - a, cx - b) <= SHARE_PX]
        twin_of.append(twin[0] if twin else None)
        if not twin:
            done.append(((cy, cx), i))
    todo = [(float(cy), float(cx)) for (cy, cx), _ in done]
    if SCAN_THREADS > 1 and len(todo) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(SCAN_THREADS, len(todo))) as ex:
            found = list(ex.map(lambda c: scan(*c), todo))
    else:
        found = [scan(*c) for c in todo]
    out: list = [None] * len(twin_of)
    for (_, i), kept in zip(done, found):
        out[i] = kept
    for i, t in enumerate(twin_of):
        if t is not None:
            out[i] = out[t]
    return out


def add_line_directions(ems: list[dict], thin_max: np.ndarray, detect: np.ndarray
                        ) -> list[dict]:
    """``ems`` with the significant thin-line directions (:func:`simgen.gap.lines.
    line_directions` of ``thin_max``, the thin part's maximum over channels, on ``detect``)
    of every free and region emitter added to its candidates (those more than
    ``LINE_SEP_DEG`` from one it has: the fit refines a direction by
    +-1 degree, :data:`simgen.gap.streaks.REFINE_DEG`); each scanned
    emitter records them as ``lines``; with ``STACK_DETECT`` each line's parallel (stacked)
    lines (:func:`parallel_offsets`, in its ``parallel``) are appended as free emitters of one
    direction at the centre shifted across to them (``parallel_of``: the emitter's centre).
    (A region's lines on a new point emitter at its
    centroid instead, thin rather than as wide as the region, lowered ``flare/3.jpg`` held
    out from 0.21 to 0.01, starburst alone, 2026-12-22.)"""
    idx = [i for i, e in enumerate(ems) if e["kind"] in ("free", "region")]
    found = line_directions(thin_max, detect, [ems[i]["centre"] for i in idx])
    out = [dict(e) for e in ems]
    sep = np.deg2rad(LINE_SEP_DEG)
    for i, lines in zip(idx, found):
        angles = list(out[i]["angles"])
        for ln in lines:
            d = [abs((ln["angle"] - a + np.pi) % (2 * np.pi) - np.pi) for a in angles]
            if not d or min(d) > sep:
                angles.append(ln["angle"])
        out[i]["angles"] = angles
        out[i]["lines"] = lines
    # stacked lines: each a thin spike of its own from the centre shifted across to it
    seen: set = set()
    for i, lines in zip(idx, found):
        if id(lines) in seen:  # a twin centre shares its lines (and their stacks)
            continue
        seen.add(id(lines))
        cy, cx = ems[i]["centre"]
        for ln in lines:
            for p in ln.get("parallel", []):
                a, o = ln["angle"], p["offset_px"]
                out.append({"centre": [float(cy + o * np.cos(a)), float(cx - o * np.sin(a))],
                            "angles": [a], "kind": "free", "parallel_of": [float(cy), float(cx)]})
    return out


# -- lines of no emitter: a source outside the frame, or one with no candidate ----------------
FRAME_LINES = False  # look for straight lines over the whole frame that no candidate covers
#   (off: on the 52 shared pairs 30 -> 30 starburst, mean change -0.002 [-0.005, +0.001], README)
FRAME_STEP_DEG = 1.0  # their direction grid (0-180 degrees: a line, not a ray)
FRAME_Z_MIN = 5.0  # kept: contrast this many robust sigmas over the null of all lines (the
#   one-sided Gaussian tail of a 5 % family-wise error over ~6e4 independent lines of a
#   200 x 267 frame, 180 directions x ~335 one-pixel offsets: 4.8, Bonferroni)
MAX_FRAME_LINES = 8  # at most this many
FRAME_SEP_DEG = 4.0  # a kept line this far in direction ...
FRAME_SEP_PX = 3.0  # ... or this far across from a stronger one
COVER_DEG = 2.0  # a line is covered by a candidate ray within this of its direction ...
COVER_PX = 2.0  # ... passing within this of it (the fit refines +-1 degree, +-2 px)
SOURCE_REACH_PX = 2.0  # a line through a clipped region within this: its emitter is there


def frame_lines(excess: np.ndarray, use: np.ndarray) -> list[dict]:
    """Straight lines of ``excess`` (H x W, the thin part's maximum over channels) seen on
    ``use``, wherever they pass (module docstring, *Lines of no emitter*): per direction of
    the ``FRAME_STEP_DEG`` grid over 0-180 degrees and across-offset ``rho`` (``BIN_PX`` bins,
    from the frame's centre) the segment contrast of :func:`ray_contrast` (per ``SEG_PX``
    segment the mean within ``ON_HALF_PX`` less the median of the bins ``SIDE_IN_PX`` -
    ``SIDE_OUT_PX`` to both sides; over the segments their mean without the
    ``TRIM_SEGMENTS`` largest, at least ``MIN_SEGMENTS + TRIM_SEGMENTS`` seen), times the square
    root of the segments averaged (a mean of ``n`` spreads as ``1 / sqrt(n)``: the lines near
    the frame's corners are short); ``z`` over the robust spread of all lines. Returns
    ``{"theta", "rho", "z", "contrast", "halves"}`` (``halves``: the trimmed contrast of the
    segments before and after the line's middle, along ``theta``), strongest first, at most
    ``MAX_FRAME_LINES``."""
    H, W = excess.shape
    ys, xs = np.nonzero(use & np.isfinite(excess))
    if ys.size < 100:
        return []
    vals = excess[ys, xs].astype(np.float64)
    dy, dx = ys - 0.5 * (H - 1), xs - 0.5 * (W - 1)
    R = 0.5 * float(np.hypot(H, W)) + 1.0
    nb = int(np.ceil(2 * R / BIN_PX))
    ns = int(np.ceil(2 * R / SEG_PX))
    centres = (np.arange(nb) + 0.5) * BIN_PX - R
    k_in, k_out = int(round(SIDE_IN_PX / BIN_PX)), int(round(SIDE_OUT_PX / BIN_PX))
    side_off = np.concatenate([-np.arange(k_in, k_out + 1), np.arange(k_in, k_out + 1)])
    on_off = np.arange(-int(np.ceil(ON_HALF_PX / BIN_PX)) + 1, int(np.ceil(ON_HALF_PX / BIN_PX)))
    j = np.arange(nb)
    side_idx = j[:, None] + side_off[None, :]
    side_ok = (side_idx >= 0) & (side_idx < nb)
    side_idx = np.clip(side_idx, 0, nb - 1)
    thetas = np.deg2rad(np.arange(0.0, 180.0, FRAME_STEP_DEG))
    con = np.full((len(thetas), nb), -np.inf)
    halves = np.full((len(thetas), nb, 2), -np.inf)
    for t, th in enumerate(thetas):
        al = dx * np.cos(th) + dy * np.sin(th)
        ac = -dx * np.sin(th) + dy * np.cos(th)
        seg = np.clip(((al + R) / SEG_PX).astype(int), 0, ns - 1)
        b = np.clip(((ac + R) / BIN_PX).astype(int), 0, nb - 1)
        flat = seg * nb + b
        tot = np.bincount(flat, weights=vals, minlength=ns * nb).reshape(ns, nb)
        cnt = np.bincount(flat, minlength=ns * nb).reshape(ns, nb).astype(float)
        with np.errstate(all="ignore"):
            mean = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
            ton = sum(np.roll(tot, -o, axis=1) for o in on_off)
            non = sum(np.roll(cnt, -o, axis=1) for o in on_off)
            v_on = np.where(non > 0, ton / np.maximum(non, 1), np.nan)
            ms = np.where(side_ok[None], mean[:, side_idx], np.nan)  # ns x nb x sides
            n_side = np.isfinite(ms).sum(axis=2)
            bg = _nanmedian(ms)
        cs = np.where((n_side >= 3) & np.isfinite(v_on), v_on - bg, np.nan)  # ns x nb
        # a mean of n segments spreads as 1 / sqrt(n): times sqrt(n), short lines (near the
        # frame's corners) and long ones share one null
        fin = np.isfinite(cs)
        con[t] = _trimmed_mean(cs, 0, MIN_SEGMENTS + TRIM_SEGMENTS) * \
            np.sqrt(np.maximum(fin.sum(axis=0) - TRIM_SEGMENTS, 1))
        # the two halves of each line's seen segments (which end is brighter)
        order = np.cumsum(fin, axis=0)
        first = fin & (order <= (fin.sum(axis=0) / 2.0)[None, :])
        for h, part in enumerate((first, fin & ~first)):
            halves[t, :, h] = _trimmed_mean(np.where(part, cs, np.nan), 0, MIN_SEGMENTS)
    fin = np.isfinite(con)
    if fin.sum() < 100:
        return []
    med = float(np.median(con[fin]))
    mad = 1.4826 * float(np.median(np.abs(con[fin] - med)))
    z = np.where(fin, (con - med) / max(mad, 1e-30), -np.inf)
    # local maxima over direction (wrapping) and offset
    from scipy.ndimage import maximum_filter

    peak = (z >= maximum_filter(z, size=3, mode="wrap")) & (z >= FRAME_Z_MIN)
    kept: list[dict] = []
    sep_t = int(round(FRAME_SEP_DEG / FRAME_STEP_DEG))
    ti, bi = np.nonzero(peak)
    for k in np.argsort(z[ti, bi])[::-1]:
        t, b = int(ti[k]), int(bi[k])
        if any(min(abs(t - q["t"]), len(thetas) - abs(t - q["t"])) < sep_t and
               abs(centres[b] - q["rho"]) < FRAME_SEP_PX for q in kept):
            continue
        kept.append({"t": t, "theta": float(thetas[t]), "rho": float(centres[b]),
                     "z": float(z[t, b]), "contrast": float(con[t, b]),
                     "halves": [float(halves[t, b, 0]), float(halves[t, b, 1])]})
        if len(kept) >= MAX_FRAME_LINES:
            break
    return kept


def _covered(ems: list[dict], theta: float, p0: np.ndarray) -> bool:
    """Whether a candidate ray of ``ems`` runs along the line through ``p0`` (y, x) of
    direction ``theta`` (within ``COVER_DEG`` and ``COVER_PX``)."""
    u = np.array([np.sin(theta), np.cos(theta)])
    for e in ems:
        c = np.asarray(e["centre"], float)
        d = c - p0
        if abs(d[0] * u[1] - d[1] * u[0]) > COVER_PX:
            continue
        for a in e["angles"]:
            if abs((a - theta + np.pi / 2) % np.pi - np.pi / 2) <= np.deg2rad(COVER_DEG):
                return True
    return False


def add_frame_lines(ems: list[dict], thin_max: np.ndarray, detect: np.ndarray,
                    sources: np.ndarray) -> list[dict]:
    """``ems`` with an emitter for each significant line of :func:`frame_lines` that no
    candidate ray covers (:func:`_covered`): where the line runs through a clipped region
    (within ``SOURCE_REACH_PX``; of several the largest), a free emitter there (the point of
    the line nearest to the region's centroid) with both directions along it; else (its
    source is outside the frame) a free emitter just outside the frame where the line leaves
    it at its brighter end (``halves``; a spike falls along its length from its source, Born
    & Wolf sec. 8.5), pointing in. Each is marked ``frame_line``."""
    from scipy import ndimage

    H, W = thin_max.shape
    lines = frame_lines(thin_max, detect)
    if not lines:
        return ems
    lab, n = ndimage.label(sources)
    dist, (iy, ix) = ndimage.distance_transform_edt(lab == 0, return_indices=True)
    area = np.bincount(lab.ravel(), minlength=n + 1)[1:]
    out = [dict(e) for e in ems]
    cy0, cx0 = 0.5 * (H - 1), 0.5 * (W - 1)
    for ln in lines:
        th, rho = ln["theta"], ln["rho"]
        u = np.array([np.sin(th), np.cos(th)])  # (y, x) along
        p0 = np.array([cy0, cx0]) + rho * np.array([np.cos(th), -np.sin(th)])
        if _covered(out, th, p0):
            continue
        t = np.arange(-np.hypot(H, W), np.hypot(H, W), 0.5)
        py, px = p0[0] + t * u[0], p0[1] + t * u[1]
        inside = (py >= -0.5) & (py <= H - 0.5) & (px >= -0.5) & (px <= W - 0.5)
        if not inside.any():
            continue
        t, py, px = t[inside], py[inside], px[inside]
        ry, rx = np.clip(np.rint(py).astype(int), 0, H - 1), np.clip(np.rint(px).astype(int), 0,
                                                                         W - 1)
        hit = dist[ry, rx] <= SOURCE_REACH_PX
        if n and hit.any():
            # the largest region it runs through (the brightest source: flux grows with the
            # clipped area, simgen.gap.photo.point_sources)
            js = np.unique(lab[iy[ry[hit], rx[hit]], ix[ry[hit], rx[hit]]])
            j = int(js[np.argmax(area[js - 1])])
            gy, gx = ndimage.center_of_mass(lab == j)
            s = (gy - p0[0]) * u[0] + (gx - p0[1]) * u[1]
            c = p0 + s * u
            angles = [th % (2 * np.pi), (th + np.pi) % (2 * np.pi)]
        else:
            h0, h1 = ln["halves"]
            # the brighter half's end: before the middle (-u side) or after it (+u side)
            if h0 >= h1:
                c, a = p0 + (t[0] - 1.0) * u, th
            else:
                c, a = p0 + (t[-1] + 1.0) * u, th + np.pi
            angles = [a % (2 * np.pi)]
        if _covered(out, angles[0], c):
            continue
        out.append({"centre": [float(c[0]), float(c[1])], "angles": angles, "kind": "free",
                    "frame_line": {"z": ln["z"], "rho": rho, "theta_deg": float(np.degrees(th))}})
    return out
