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
* **The brightest sources** (``BRIGHT_SOURCES``): a spike's amplitude is its emitter's flux
  times the aperture's pattern (the source convolved with the diffraction pattern; Goodman
  sec. 6.1), and a source's flux grows with its clipped area (``~ area ** 1.5``,
  :func:`simgen.gap.photo.point_sources`); but the sharpest profiles are often those of small
  glints that see a bright edge or another lamp's streak end-on (a line seen from a point on
  its extension falls in one angular bin). So each of the ``BRIGHT_SOURCES`` largest clipped
  regions is also offered a free emitter at its centroid (the clear shot's source position,
  refined to a quarter pixel like the others), whatever its sharpness.
* **Candidate directions**: the peaks of each centre's profile (*free*), the peaks of the summed
  profiles of the largest regions' centres (*shared*: one aperture serves every source), and
  the profiles of the ``MAX_REGIONS`` largest clipped regions (*region*: extended emitters,
  :func:`extended_regions`, whose spikes are as wide as they are; the thin part's median window
  grows with them, :func:`ridge_window`; Goodman sec. 6.1).
* **Whose line** (:func:`line_owners`, with ``LINE_OWNERS``): a spike falls along its length
  from its source (``r**-2`` for a clean edge; Born & Wolf, *Principles of Optics*, sec. 8.5),
  so a line through two sources belongs to the one it brightens towards. A free or shared
  candidate from ``E`` whose ray runs (within ``OWNER_ACROSS_PX``) into another clipped region
  ``L`` with a free emitter, where the line's light (per step the brightest of its across
  samples, on the detection pixels, ``OWNER_MIN_PX`` clear of both sources' glare) is higher on
  the half of the segment next to ``L`` than on the half next to ``E`` by more than ``OWNER_Z``
  standard errors (at least ``OWNER_MIN_SAMPLES`` steps seen on each half), is dropped from
  ``E``, and ``L``'s free emitter nearest to the line gets the reversed direction.
"""

from __future__ import annotations

import numpy as np

MAX_SOURCES = 12  # candidate emitters (the sharpest over all sources) ...
CENTRES_PER_SOURCE = 3  # ... at most this many per clipped region ...
CENTRE_SEP_PX = 2.0  # ... at least this far apart
BRIGHT_SOURCES = 8  # and a free emitter at the centroid of each of this many largest regions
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
WIDE_KEEP = 4.16  # a median window this many FWHM wide keeps a Gaussian bar (part_window)
RIDGE_MAX_PX = 21  # the thin part's median window grows to twice the widest such region, to this
LINE_OWNERS = False  # hand a line through two sources to the one it brightens towards (off:
#   52-pair loss, README) ...
OWNER_ACROSS_PX = 1.0  # ... a ray runs into a clipped region within this across ...
OWNER_MIN_PX = 6.0  # ... at least this far out ...
OWNER_MIN_SAMPLES = 4  # ... with this many seen steps on each half of the segment ...
OWNER_Z = 2.0  # ... brighter on the half next to it by this many standard errors


def _sharpness(q: np.ndarray) -> np.ndarray:
    """Per row of ``q`` (profiles less their running median): the sum of the ``SHARP_PEAKS``
    highest local maxima."""
    peak = (q >= np.roll(q, 1, axis=1)) & (q > np.roll(q, -1, axis=1)) & (q > 0)
    v = np.sort(np.where(peak, q, 0.0), axis=1)[:, ::-1]
    return v[:, :SHARP_PEAKS].sum(axis=1)


def angular_profiles(ys, xs, vals, cy: np.ndarray, cx: np.ndarray, r1: float) -> np.ndarray:
    """Angular profiles (``len(cy)`` x ``PROFILE_BINS``) of the excess samples ``vals`` at
    ``(ys, xs)`` around each centre: the sum of ``vals`` per 1-degree bin of direction, at
    radii ``PROFILE_R0_PX .. r1``, less its running mean over ``PROFILE_MEDIAN_DEG``.

    The plain sum, not ``vals * r``: a line from the centre
    puts about one sample per pixel of its length into its bin, so the bin sums its light along
    it (the Radon line integral), while independent clutter falls into a bin in proportion to
    its area, ``r dr`` per 1-degree bin. For a line of constant light the bin's signal to the
    clutter's spread is ``int w dr / sqrt(int w**2 r dr)`` over ``r0 .. r1``: for ``r0 << r1``
    ``sqrt(2)`` with ``w = 1`` (the code), ``1`` with ``w = r``, ``sqrt(ln(r1 / r0))`` with
    ``w = 1 / r`` (the matched weight; not tried on the pairs)."""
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


def part_window(width_px: float, ridge_px: int = RIDGE_PX) -> int:
    """The median window (odd, at least ``ridge_px``) whose :func:`thin_part` keeps a bar of
    Gaussian cross-section of FWHM ``width_px``: a square median of side ``L`` centred on a
    straight bar along a side returns its profile at ``L / 4`` across (half the window lies
    nearer its axis), at most 5 % of the peak when ``L / 4 >= 2.45 sigma``, ``L >= 4.16
    FWHM`` (measured on bars of 3-8 px, ``tests/test_gap_wide_bars.py``: 90-96 % kept)."""
    return max(int(ridge_px), int(np.ceil(WIDE_KEEP * width_px)) | 1)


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
    pixels), the ``MAX_SOURCES`` sharpest of those refined to a quarter pixel, and the centroids
    of the ``BRIGHT_SOURCES`` largest regions; and the extended ``regions``
    (:func:`extended_regions` of ``sources``, computed when None)."""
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
    out: list[dict] = []

    def add_free(cy0, cx0):  # refined to a quarter pixel, unless one is already this close
        if any(np.hypot(cy0 - e["centre"][0], cx0 - e["centre"][1]) < CENTRE_SEP_PX
               for e in out):
            return
        oy, ox = (a.ravel() for a in np.meshgrid(np.arange(-2, 3) * 0.25, np.arange(-2, 3) * 0.25))
        cy, cx = cy0 + oy, cx0 + ox
        q = angular_profiles(ys, xs, vals, cy, cx, r1)
        k = int(np.argmax(_sharpness(q)))
        out.append({"centre": [float(cy[k]), float(cx[k])], "angles": _candidate_angles(q[k]),
                    "kind": "free"})

    for _, cy0, cx0 in found:
        add_free(cy0, cx0)
        if len(out) >= MAX_SOURCES:
            break
    # the brightest sources throw the strongest spikes (a spike's amplitude is its emitter's
    # flux times the aperture's pattern, Goodman sec. 6.1; flux ~ clipped area ** 1.5,
    # simgen.gap.photo.point_sources): each of the BRIGHT_SOURCES largest regions is offered
    # a free emitter at its centroid (the clear shot's source position), whatever the
    # sharpness elsewhere
    if BRIGHT_SOURCES:
        big = np.argsort(-area, kind="stable")[:BRIGHT_SOURCES]
        for cy0, cx0 in ndimage.center_of_mass(np.ones(sources.shape), lab, big + 1):
            add_free(float(cy0), float(cx0))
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


def _nearest_label(lab: np.ndarray, cy: float, cx: float, reach: float) -> int:
    """The label of ``lab`` (connected clipped regions) nearest to ``(cy, cx)`` within
    ``reach`` pixels (0: none)."""
    H, W = lab.shape
    r = int(np.ceil(reach))
    y0, y1 = max(int(round(cy)) - r, 0), min(int(round(cy)) + r + 1, H)
    x0, x1 = max(int(round(cx)) - r, 0), min(int(round(cx)) + r + 1, W)
    py, px = np.nonzero(lab[y0:y1, x0:x1])
    if not py.size:
        return 0
    d = np.hypot(py + y0 - cy, px + x0 - cx)
    k = int(np.argmin(d))
    return int(lab[py[k] + y0, px[k] + x0]) if d[k] <= reach else 0


def line_owners(ems: list[dict], thin: np.ndarray, detect: np.ndarray, sources: np.ndarray
                ) -> list[dict]:
    """``ems`` with every candidate direction handed to its line's owner (module docstring,
    *Whose line*): a free or shared candidate from emitter ``E`` whose ray (within
    ``OWNER_ACROSS_PX``) runs into another clipped region ``L`` that has a free emitter, and
    along which the thin part ``thin`` (H x W, on ``detect``) is brighter on the half of the
    segment ``E``-``L`` next to ``L`` than on the half next to ``E`` by more than
    ``OWNER_Z`` standard errors, is dropped from ``E`` (the first such ``L`` along the ray);
    ``L``'s free emitter nearest to the line gets the reversed direction (unless within
    :data:`simgen.gap.lines.LINE_SEP_DEG` of one it has). A spike falls along
    its length from its source (``r**-2`` for a clean edge; Born & Wolf sec. 8.5), so a line
    through two sources that brightens towards ``L`` is ``L``'s spike seen from ``E``."""
    from scipy import ndimage

    from simgen.gap.lines import LINE_SEP_DEG

    lab, n = ndimage.label(sources)
    if not n:
        return ems
    H, W = lab.shape
    own = [_nearest_label(lab, e["centre"][0], e["centre"][1], EMITTER_REACH_PX + 1.0)
           for e in ems]
    free_of: dict[int, list[int]] = {}
    for i, (e, j) in enumerate(zip(ems, own)):
        if e["kind"] == "free" and j:
            free_of.setdefault(j, []).append(i)
    out = [dict(e, angles=list(e["angles"])) for e in ems]
    t = np.arange(1.0, float(np.hypot(H, W)), 1.0)
    offs = np.arange(-OWNER_ACROSS_PX, OWNER_ACROSS_PX + 1e-9, 1.0)
    gifts: list[tuple[int, float]] = []
    for i, e in enumerate(ems):
        if e["kind"] not in ("free", "shared"):
            continue
        cy, cx = e["centre"]
        keep = []
        for a in e["angles"]:
            c, s = np.cos(a), np.sin(a)
            # the ray's samples: along t, across offs (rows: t, columns: offsets)
            yy = cy + t[:, None] * s + offs[None, :] * c
            xx = cx + t[:, None] * c - offs[None, :] * s
            iy, ix = np.rint(yy).astype(int), np.rint(xx).astype(int)
            inside = (iy >= 0) & (iy < H) & (ix >= 0) & (ix < W)
            iy, ix = np.clip(iy, 0, H - 1), np.clip(ix, 0, W - 1)
            hit = np.where(inside, lab[iy, ix], 0)
            hit[(hit == own[i]) | (t[:, None] < OWNER_MIN_PX)] = 0
            # the line's light per step (the brightest of its across samples, seen ones only)
            seen = inside & detect[iy, ix] & (lab[iy, ix] == 0)
            v = np.where(seen, thin[iy, ix], -np.inf).max(axis=1)
            owner = 0
            done: set = set()
            for k in np.flatnonzero((hit > 0).any(axis=1)):  # each region it runs into
                j = int(hit[k][hit[k] > 0][0])
                if j in done:
                    continue
                done.add(j)
                if j not in free_of:
                    continue
                # the two halves, each without OWNER_MIN_PX next to its source (its glare)
                tk = t[:k]
                ok = np.isfinite(v[:k]) & (tk >= OWNER_MIN_PX) & (tk <= t[k] - OWNER_MIN_PX)
                ve = v[:k][ok & (tk < t[k] / 2)]
                vl = v[:k][ok & (tk >= t[k] / 2)]
                if min(ve.size, vl.size) < OWNER_MIN_SAMPLES:
                    continue
                se = np.sqrt(ve.var() / ve.size + vl.var() / vl.size)
                if vl.mean() - ve.mean() > OWNER_Z * max(se, 1e-30):
                    owner = j
                    break
            if owner:  # to the owner's free emitter nearest to the line
                dist = [abs(-(ems[m]["centre"][1] - cx) * s + (ems[m]["centre"][0] - cy) * c)
                        for m in free_of[owner]]
                gifts.append((free_of[owner][int(np.argmin(dist))], (a + np.pi) % (2 * np.pi)))
            else:
                keep.append(a)
        out[i]["angles"] = keep
    sep = np.deg2rad(LINE_SEP_DEG)
    for i, a in gifts:
        d = [abs((a - b + np.pi) % (2 * np.pi) - np.pi) for b in out[i]["angles"]]
        if not d or min(d) > sep:
            out[i]["angles"].append(a)
    return out
