"""The ``starburst`` of a real photo pair: diffraction spikes through the light sources, with
the unknowns of an LDR photo left free (:func:`fit_source_spikes`).

Physics. A straight edge of the aperture (a blade, or the edge of a scratch or a smear on a
filter or cover glass, which acts as an aperture edge) diffracts light into a thin spike
perpendicular to it, on both sides of the source: the Fraunhofer pattern of an aperture is the
squared modulus of its Fourier transform (Goodman, *Introduction to Fourier Optics*, 3rd ed.,
sec. 4.2-4.4), and the transform of a straight edge is concentrated on the line through the
origin perpendicular to it, falling as ``r**-2`` for a clean edge (Born & Wolf, *Principles of
Optics*, sec. 8.5); rendered the same way by Hullin, Eisemann, Seidel & Lee, "Physically-based
real-time lens flare rendering", ACM TOG 30(4), 2011, sec. 5 (the starburst as the aperture's
Fourier power spectrum). The registry's ``starburst`` (:func:`simgen.camera.effects.optics.
starburst_kernel`) is the special case of a *regular* polygon: ``N`` equally spaced, equally
bright spikes through every source, each source's spikes scaled by its assumed flux.

In a phone photo pair three of those are unknown, so they are free here:

* **where each emitter is**: a lamp is much smaller than its clipped blob (its own saturated
  glare core, :func:`simgen.gap.photo.point_sources`), and blobs of nearby lamps merge. For
  every clipped region the centre is the whole pixel within ``EMITTER_REACH_PX`` of it whose
  **angular profile** of the excess is sharpest (the sum of its ``SHARP_PEAKS`` highest peaks
  above a running mean over ``PROFILE_MEDIAN_DEG``): a line seen from a point off it spreads
  over angles. The profile is a polar transform of the excess's *thin part* (:func:`thin_part`:
  the excess less its ``RIDGE_PX`` median, which removes the veiling glare, the sky's tone
  residual and wide structure): the sum per 1-degree bin over radii ``PROFILE_R0_PX`` to
  ``PROFILE_REACH`` of the image, of the pixels above the ``BRIGHT_QUANTILE`` of the positive
  thin part. ``CENTRES_PER_SOURCE`` centres per region and the ``MAX_SOURCES`` sharpest overall
  are refined to a quarter pixel;
* **which edges diffract**: an irregular aperture (blades not equal, a scratch, a smear) gives
  spikes at unequal angles with unequal strengths. Candidate directions are the peaks of each
  centre's profile (``MAX_CANDIDATES``, at least ``SPIKE_SEP_DEG`` apart): *free* spikes. One
  aperture serves every source, so directions are also taken from the sum of the profiles of
  the ``MAX_SHARED_SOURCES`` largest regions' centres (each scaled to its own peak): *shared*
  spikes through every one of those sources (``MAX_SHARED_DIRS``); with ``LINE_DETECT`` also
  the thin-line directions of :mod:`simgen.gap.lines` (a per-ray ridge contrast, z >= 4);
* **extended emitters**: a big lamp (or a light bar) is not a point: the flare shot's streaks
  are the clear shot's source convolved with the thin-spike pattern of the aperture (the image
  of an extended incoherent source is its radiance convolved with the point-spread function;
  Goodman sec. 6.1), so a spike from it is as wide as the source seen across the spike. The
  ``MAX_REGIONS`` largest clipped regions of equivalent diameter >= ``REGION_MIN_DIAM_PX``
  (:func:`extended_regions`) are also emitters of kind *region*: at their centroid, directions
  from their own angular profile, and a cross-section that is the region's pixels projected
  across the spike, each spread by the spike's Gaussian (:func:`_cross`). The thin part's median
  window then grows to twice the widest such region plus one (:func:`ridge_window`, at most
  ``RIDGE_MAX_PX``), so that a bar as wide as its lamp survives it;
* **how bright**: every spike has its own non-negative amplitude (the flux of a clipped source
  is unknown, and so is each edge's length), with one colour (3 channel gains) for all.

Each spike is a Gaussian cross-section of FWHM ``width_px`` (cut at ``CUT_SIGMA``; an extended
emitter's projected shape) that falls as ``max(along, core)**-falloff`` along its length
(:func:`spike_basis`). ``core`` is ``R_CORE_PX``, or, further, the distance of the nearest fit
pixel that sees the spike: no spike is extrapolated towards its source brighter than where it
was seen (with a steep fall-off a line seen only far out would else be bright on held-out
pixels near the source that the fit never saw).

Fit (all on the *fit* tiles, :meth:`simgen.gap.diagnose.GapProblem.part`; the candidate is
scored on the held-out tiles like every other). The thin part of the excess against the
spikes, weighted by ``1 / real`` (the first-order form of the log residual the diagnosis
scores), by greedy non-negative forward selection (:func:`_select`): a spike joins while it
lowers the weighted squared residual by more than the BIC penalty (Schwarz, "Estimating the
dimension of a model", Ann. Stat. 6, 1978) of its parameters, ``BIC_FACTOR * log(n) *
sigma^2`` each (``sigma``: the robust spread of the weighted residual), *and* by a quarter of it
on each of two halves of the fit tiles that alternate along every tile row and column (a
line on both, not a blob on one), seen on at least ``MIN_SUPPORT_PX`` pixels; amplitudes by
NNLS on the spikes chosen so far. Width and fall-off on the grid ``WIDTHS_PX`` x ``FALLOFFS``,
by BIC. Then each kept spike's offset across its line (``REFINE_OFFSET_PX``) and, for a free
spike, its direction (``REFINE_DEG``) are refined, and the width, the fall-off
(``FINE_WIDTHS_PX`` x ``FINE_FALLOFFS``) and one common scale (``SCALES``) are chosen on the
fit tiles' log gap. Last, backward elimination on that log gap: a spike stays only while
removing it would raise the log gap of the fit tiles (the linear fit of the thin part can take
a line the log gap does not want); the least useful goes first. (Requiring a rise on each of
the two halves of the fit tiles dropped true rays of the test's streaks.)

Chromatic form (:mod:`simgen.gap.streaks_chroma`): after the elimination, the colour is
refitted on the kept spikes, and spikes stretched with wavelength (width and a length
envelope) replace the mono ones when they win on the fit tiles' log gap by more than the BIC
penalty of the extra parameter (reported as ``chromatic``, else ``None``).

Parameter count (``n_params``): 3 per free or region spike (direction, offset, amplitude; a
region spike's offset moves nothing but is still counted), 2 per spike on
a shared direction (offset, amplitude) plus 1 per shared direction used, 2 colour ratios, the
width and the fall-off, plus the chromatic form's extra parameters.
"""

from __future__ import annotations

import numpy as np

from simgen.gap.lines import add_line_directions
from simgen.gap.spikes import (
    CUT_SIGMA,
    R_CORE_PX,
    SCALES,
    _cross,
    _geometry,
    _nnls_gram,
    _nnls_tall,
    _profile,
    _projection,
    spike_basis,
)
from simgen.gap.streaks_chroma import fit_chromatic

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
BIC_FACTOR = 2.0  # a spike joins when it lowers the weighted SSE by BIC_FACTOR * log(n) sigma^2
WIDTHS_PX = (0.8, 1.4)  # spike FWHM grid (analysis pixels)
FALLOFFS = (0.0, 1.0, 2.0)  # decay exponent grid along a spike
MAX_SPIKES_TOTAL = 40  # at most this many spikes in all
MIN_SUPPORT_PX = 1  # a spike is seen on at least this many fit pixels within its FWHM
FINE_WIDTHS_PX = (0.6, 0.8, 1.0, 1.2, 1.5, 2.0)  # then width and fall-off on a finer grid
FINE_FALLOFFS = (0.0, 0.5, 1.0, 1.5, 2.0)
REFINE_DEG = np.linspace(-1.0, 1.0, 9)  # a kept spike's direction refined over these offsets
REFINE_OFFSET_PX = np.linspace(-2.0, 2.0, 17)  # ... and its line shifted across by these
REGION_MIN_DIAM_PX = 3.0  # a clipped region this wide (equivalent diameter) or more is also ...
MAX_REGIONS = 4  # ... an extended emitter (the largest this many): its spikes are its shape's
RIDGE_MAX_PX = 21  # the thin part's median window grows to twice the widest such region, to this
LINE_DETECT = True  # add the thin-line directions of simgen.gap.lines to the candidates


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


def _select(B: np.ndarray, y: np.ndarray, halves: np.ndarray, penalty, support) -> np.ndarray:
    """Greedy non-negative forward selection of the columns of ``B`` (weighted basis) for
    ``y``: the column with the largest drop of the squared residual joins while that drop
    exceeds ``penalty`` (per column) *and* a quarter of it on each of the two ``halves`` of the rows (True /
    False: a spike must be a line on both, not a blob on one); amplitudes by NNLS on the
    active set. ``support``: per column, the fit pixels within its line's FWHM (at least
    ``MIN_SUPPORT_PX``). Returns the amplitudes (0 for columns left out)."""

    from scipy import sparse

    amp = np.zeros(B.shape[1])
    active: list[int] = []
    B = sparse.csc_matrix(B)  # a spike covers a few % of the pixels
    H2 = np.stack([halves, ~halves], axis=1).astype(np.float64)
    n2 = np.asarray(B.multiply(B).T @ H2) + 1e-30  # each column's squared norm on each half

    r = y.copy()
    G = np.zeros((0, 0))
    while len(active) < min(B.shape[1], MAX_SPIKES_TOTAL):
        c = np.asarray(B.T @ (H2 * r[:, None]))
        gains = np.where(c > 0, c * c / n2, 0.0)
        g = gains.sum(axis=1)
        # a spike must be seen on both halves (gain) and over some length (support)
        ok = (g > penalty) & (gains.min(axis=1) > 0.25 * penalty) & (support >= MIN_SUPPORT_PX)
        ok[active] = False
        if not ok.any():
            break
        j = int(np.argmax(np.where(ok, g, -1.0)))
        # the active columns' Gram matrix, grown by the new column
        gj = (B[:, active + [j]].T @ B[:, j]).toarray().ravel()
        G = np.block([[G, gj[:-1, None]], [gj[None, :-1], gj[-1:, None]]])
        active.append(j)
        sol = _nnls_gram(G, np.asarray(B[:, active].T @ y).ravel())
        amp[:] = 0.0
        amp[active] = sol
        r = y - np.asarray(B @ amp).ravel()
    return amp


def _shifted_projection(e: dict, theta: float, cy: float, cx: float):
    """:func:`_projection` of ``e``'s pixels about the shifted origin ``(cy, cx)``."""
    if e.get("pixels") is None:
        return None
    py, px = e["pixels"]
    return _geometry(py, px, cy, cx, theta)[1]


def fit_source_spikes(real: np.ndarray, sim0: np.ndarray, fit: np.ndarray, sources: np.ndarray,
                      tile_px: int, sat: float = 1.0, detect: np.ndarray | None = None,
                      emitters: list | None = None) -> dict | None:
    """Fit the photo-pair starburst (module docstring) to ``real`` on top of ``sim0`` on the
    fit pixels ``fit`` (H x W x 3, bool; directions found on ``detect``, H x W, default the
    same pixels, unless ``emitters`` (:func:`find_emitters`) are given); ``None`` when no spike
    is kept. Returns ``field`` (H x W x 3, what the spikes add), ``spikes`` (per emitter:
    centre, angles in degrees, amplitudes), ``width_px``, ``falloff``, ``colour``,
    ``n_spikes``, ``n_candidates``, ``n_params`` and ``emitters``."""
    H, W = real.shape[:2]
    use = fit.all(axis=2)
    if detect is None:
        detect = use
    excess = real - sim0
    regs = extended_regions(sources)
    rpx = ridge_window(regs)
    thin_all = thin_part(excess, detect, rpx)
    ems = emitters if emitters is not None else find_emitters(
        ridge(excess.mean(axis=2), detect, rpx), sources, regs)
    if emitters is None and LINE_DETECT:
        ems = add_line_directions(ems, thin_all.max(axis=2), detect)
    cols = [(e, a) for e in ems for a in e["angles"]]
    if not cols or use.sum() < 50:
        return None
    from scipy import sparse

    ys, xs = np.nonzero(use)
    w = 1.0 / np.clip(real[ys, xs].mean(axis=1), 1e-4, None)
    thin = thin_all[ys, xs]  # rows x 3
    y = thin.mean(axis=1) * w
    # the fit tiles in two halves alternating along every tile row and column (a spike crosses both)
    halves = ((ys // tile_px) // 2 + (xs // tile_px) // 2) % 2 == 0
    sig = 1.4826 * float(np.median(np.abs(y - np.median(y))))
    n = y.size
    # BIC (Schwarz 1978) per parameter: free spike 3 (direction, offset, amplitude), shared 2
    p1 = BIC_FACTOR * np.log(n) * max(sig, 1e-9) ** 2
    penalty = np.array([(2.0 if e["kind"] == "shared" else 3.0) * p1 for e, _ in cols])
    geo = [_geometry(ys.astype(float), xs.astype(float), e["centre"][0], e["centre"][1], a)
           for e, a in cols]
    best = None
    # no extrapolation towards the source: a spike is flat from its emitter out to the nearest
    # fit pixel that sees it (within its FWHM at the wider grid width), never brighter inside
    # the basis is sparse: per column, the pixels ahead of its emitter (for a point emitter,
    # within the cut of the widest grid width) are the only ones it can light
    s_max = WIDTHS_PX[-1] / 2.3548
    core, near = [], []
    for (al, ac), (e, a) in zip(geo, cols):
        pj = _projection(e, a)
        ok = al > 0
        if pj is None:
            ok &= np.abs(ac) < CUT_SIGMA * s_max
        idx = np.flatnonzero(ok)
        seen = _cross(ac[idx], s_max, pj) >= 0.5
        core.append(max(R_CORE_PX, float(al[idx][seen].min())) if seen.any() else R_CORE_PX)
        near.append((idx, pj))
    core = np.array(core)
    k_all = len(cols)
    for width in WIDTHS_PX:
        s = width / 2.3548
        rows, vals, cnt, logal = [], [], [], []
        for j, ((al, ac), (idx, pj)) in enumerate(zip(geo, near)):
            v = _cross(ac[idx], s, pj)
            nz = v != 0
            rows.append(idx[nz])
            vals.append(v[nz])
            cnt.append(int(nz.sum()))
            logal.append(np.log(np.maximum(al[idx[nz]], core[j])))
        rows, vals, logal = (np.concatenate(x) if x else np.zeros(0)
                             for x in (rows, vals, logal))
        rows = rows.astype(np.int64)
        indptr = np.concatenate([[0], np.cumsum(cnt)]).astype(np.int64)
        support = np.bincount(np.repeat(np.arange(k_all), cnt), weights=vals >= 0.5,
                              minlength=k_all)
        for fall in FALLOFFS:
            B = sparse.csc_matrix((vals * (np.exp(-fall * logal) * w[rows]), rows, indptr),
                                  shape=(n, k_all))
            amp = _select(B, y, halves, penalty, support)
            k_on = int((amp > 0).sum())
            sse = float(((y - B @ amp) ** 2).sum())
            bic = n * np.log(max(sse, 1e-300) / n) + 2 * k_on * np.log(n)
            if k_on and (best is None or bic < best[0]):
                f = B @ amp
                # one colour for all spikes: per-channel gains by least squares, mean 1
                yc = thin * w[:, None]
                colour = np.clip((yc * f[:, None]).sum(0) / ((f * f).sum() + 1e-30), 0, None)
                colour = colour / colour.mean() if colour.mean() > 0 else np.ones(3)
                best = (bic, width, fall, amp, colour)
    if best is None:
        return None
    _, width, fall, amp, colour = best
    lr = np.log(np.clip(real[ys, xs], 1e-12, None))
    s0 = sim0[ys, xs]
    # refine each kept spike's direction and offset (a line one pixel off its streak explains
    # little of it), one spike at a time against the others, then the amplitudes again
    on = np.flatnonzero(amp > 0)
    ysf, xsf = ys.astype(float), xs.astype(float)

    def column(e, a, off, c0):
        cy = e["centre"][0] + off * np.cos(a)
        cx = e["centre"][1] - off * np.sin(a)
        al, ac = _geometry(ysf, xsf, cy, cx, a)
        return _profile(al, ac, width, fall, _shifted_projection(e, a, cy, cx), c0) * w, (cy, cx)

    cols = list(cols)
    B = np.stack([column(cols[j][0], cols[j][1], 0.0, core[j])[0] for j in on], axis=1)
    a_on = amp[on].copy()
    for i, j in enumerate(on):
        r = y - B @ a_on + B[:, i] * a_on[i]
        e, a = cols[j]
        bestg, bestc = -1.0, None
        for da in np.deg2rad([0.0] if e["kind"] == "shared" else REFINE_DEG):
            # a line shifted across by ``off`` has the same along-coordinate and its
            # across-coordinate less ``off`` (that of :func:`column`): the geometry once per
            # direction, on the pixels ahead of the emitter (and, for a point emitter, within
            # the cut of the widest shift; the spike is 0 elsewhere)
            al0, ac0 = _geometry(ysf, xsf, e["centre"][0], e["centre"][1], a + da)
            sub = al0 > 0
            if e.get("pixels") is None:
                sub &= np.abs(ac0) < CUT_SIGMA * width / 2.3548 + np.abs(REFINE_OFFSET_PX).max()
            sub = np.flatnonzero(sub)
            pw = np.maximum(al0[sub], core[j]) ** (-fall)
            ws, rs, acs = w[sub], r[sub], ac0[sub]
            pj0 = _projection(e, a + da)
            for off in REFINE_OFFSET_PX:
                b = _cross(acs - off, width / 2.3548, None if pj0 is None else pj0 - off) * pw * ws
                c = float(b @ rs)
                g = c * c / (float(b @ b) + 1e-30) if c > 0 else 0.0
                if g > bestg:
                    cen = (e["centre"][0] + off * np.cos(a + da),
                           e["centre"][1] - off * np.sin(a + da))
                    bestg, bestc = g, ((sub, b), a + da, cen)
        full = np.zeros(y.size)
        full[bestc[0][0]] = bestc[0][1]
        bestc = (full,) + bestc[1:]
        B[:, i] = bestc[0]
        cols[j] = ({"centre": [float(bestc[2][0]), float(bestc[2][1])], "kind": e["kind"],
                    "pixels": e.get("pixels")}, bestc[1])
        a_on[i] = max(float(bestc[0] @ r) / (float(bestc[0] @ bestc[0]) + 1e-30), 0.0)

    # then the width and fall-off of the kept spikes on a finer grid
    geo_on = [_geometry(ysf, xsf, cols[j][0]["centre"][0], cols[j][0]["centre"][1], cols[j][1])
              for j in on]
    proj_on = [_projection(*cols[j]) for j in on]
    core_on = core[on]
    fine = None
    for wd in FINE_WIDTHS_PX:
        for fo in FINE_FALLOFFS:
            Bf = np.stack([_profile(al, ac, wd, fo, pj, c0)
                           for (al, ac), pj, c0 in zip(geo_on, proj_on, core_on)],
                          axis=1) * w[:, None]
            a_f = _nnls_tall(Bf, y)
            # judged on the fit pixels' log gap, the score of the diagnosis
            add = (Bf @ a_f / w)[:, None] * colour[None, :]
            for k in SCALES:  # and one common scale (the linearised fit's bias)
                g = float(((lr - np.log(np.clip(s0 + k * add, 1e-12, sat))) ** 2).sum())
                if fine is None or g < fine[0]:
                    fine = (g, wd, fo, a_f * k)
    _, width, fall, a_on = fine
    # backward elimination on the fit pixels' log gap, the diagnosis's score: a spike stays
    # only while it lowers it (the linear fit of the thin part can take a line that the log
    # gap does not want); the spike of least worth goes first
    Bk = np.stack([_profile(al, ac, width, fall, pj, c0)
                   for (al, ac), pj, c0 in zip(geo_on, proj_on, core_on)], axis=1) * a_on[None, :]
    keep = a_on > 0

    def log_gap(sel):
        add = Bk[:, sel].sum(axis=1)[:, None] * colour[None, :]
        q = ((lr - np.log(np.clip(s0 + add, 1e-12, sat))) ** 2).sum(axis=1)
        return np.array([q[halves].sum(), q[~halves].sum()])

    g_cur = log_gap(keep)
    while keep.sum():
        worth = []
        for i in np.flatnonzero(keep):
            k2 = keep.copy()
            k2[i] = False
            worth.append((float((log_gap(k2) - g_cur).sum()), i))
        v, i = min(worth)
        if v > 0:
            break
        keep[i] = False
        g_cur = log_gap(keep)
    if not keep.any():
        return None
    a_on = np.where(keep, a_on, 0.0)
    # the chromatic form (spikes stretched with wavelength, simgen.gap.streaks_chroma) when it
    # wins on the fit tiles' log gap by more than its one extra parameter's BIC penalty
    chroma = fit_chromatic(geo_on, proj_on, core_on, a_on, width, fall, w, thin, lr, s0, sat,
                           halves, g_cur, max(H, W))
    if chroma is not None:
        colour = np.asarray(chroma["gains"]) / max(float(np.mean(chroma["gains"])), 1e-30)
        a_on = np.asarray(chroma["amps"]) * float(np.mean(chroma["gains"]))
        fall = chroma["falloff"]
    amp = np.zeros(len(cols))
    amp[on] = a_on
    sc = chroma["scales"] if chroma else [1.0, 1.0, 1.0]
    ext = chroma["extent_px"] if chroma and chroma["form"] else None
    field = np.zeros((H, W, 3))
    spikes, i = [], 0
    n_free = n_shared = 0
    dirs_used = set()
    for e in ems:
        ang, a_s, cen = [], [], []
        for a0 in e["angles"]:
            if amp[i] > 0:
                (cy, cx), a = cols[i][0]["centre"], cols[i][1]
                for c in range(3):
                    field[:, :, c] += amp[i] * colour[c] * spike_basis(
                        (H, W), cy, cx, a, width * sc[c], fall, _projection(*cols[i]),
                        core[i], (ext, sc[c]))
                ang.append(float(np.degrees(a)) % 360.0)
                a_s.append(float(amp[i]))
                cen.append([float(cy), float(cx)])
                if e["kind"] != "shared":
                    n_free += 1
                else:
                    n_shared += 1
                    dirs_used.add(round(a0, 9))
            i += 1
        if ang:
            spikes.append({"centre": e["centre"], "kind": e["kind"], "angles_deg": ang,
                           "amplitudes": a_s, "origins": cen})
    n_spk = int((amp > 0).sum())
    return {"field": field, "spikes": spikes,
            "width_px": float(width), "falloff": float(fall),
            "colour": [float(c) for c in colour], "n_spikes": n_spk,
            "n_candidates": len(cols),
            "chromatic": None if chroma is None or chroma["form"] is None else {
                k: chroma[k] for k in ("form", "extent_px", "scales", "wavelength_nm")},
            # 3 per free spike, 2 per spike on a shared direction, 1 per shared direction
            # used, 2 colour ratios, the width and the fall-off (+ the chromatic form's)
            "n_params": 3 * n_free + 2 * n_shared + len(dirs_used) + 4
            + (chroma["n_extra"] if chroma else 0),
            "emitters": ems}
