"""Real photo pairs, robustly: registration, a tone-curve nuisance, scene change, then the flare.

A flare shot and a clear shot of the same view (:mod:`simgen.gap.pairs`) are separate exposures
of a phone camera: the view shifts a little between them, the phone's tone processing differs,
and things in the scene move (a person walks in, a car leaves). Those differences are not glare,
and they must not be explained by (or drive the fit of) a glare effect. This module removes them
before the diagnosis, each by a stated rule:

1. **Sources at full resolution, as points.** A light source is a connected region of clear-shot
   pixels clipped in any channel (``CLIP``) at the file's own resolution (so a small lamp
   survives downsampling instead of being averaged below the clip level); its emitter is a
   point at the region's centroid whose flux grows with the clipped area
   (:func:`point_sources`); the clipped pixels themselves are held at the clip level.
2. **Registration.** Sub-pixel translation by phase correlation (Kuglin & Hines, "The phase
   correlation image alignment method", IEEE Conf. Cybernetics and Society, 1975; the peak is
   located to sub-pixel by OpenCV's weighted centroid) of the log luminance under a Hanning window,
   at twice the analysis width, iterated once on the re-warped clear shot (the second estimate
   corrects the first's bias from the non-overlapping border).
3. **Tone-curve nuisance.** Per channel, a smooth monotone map ``log F = T_c(log C)`` from the
   clear shot to the flare shot: piecewise linear in log-log with ``TONE_KNOTS`` segments at
   quantiles of ``log C``, every segment slope >= 0 (monotone; non-negative least squares), a
   second-difference penalty (smooth), fitted **away from the sources** (farther than
   ``SOURCE_GUARD`` of the image width from any source) with the Tukey biweight by iteratively
   reweighted least squares (Huber, *Robust Statistics*, 1981; Beaton & Tukey 1974, ``c = 4.685``
   robust sigmas): streaks, a moved person or a car are outliers and get weight 0. Outside the
   fitted range the map continues with slope 1. The exposure ratio is part of ``T`` (its offset).
4. **Scene change.** After the tone map, the residual ``d = log F - log T(C)`` in robust sigmas
   (``z = d / sigma(level)``, ``sigma`` the MAD per signal-level bin). Glare only adds light and
   its streaks are thin; a scene change is a *blob*: ``|z| > SCENE_Z`` and ``|d| >
   SCENE_MIN_LOG`` (a person or a car changes a pixel by far more than a tone misfit) that
   survives a
   morphological opening with a disk of ``SCENE_OPEN`` of the image width (thin streaks and
   edges do not), of at least ``SCENE_MIN_AREA`` of the frame, grown by the opening radius.
   A blob *brighter* in the flare shot (median ``d`` > 0) that touches a light source (grown by
   the opening radius + 1 px) is that source's glare (a bar as wide as a big lamp, the veil
   around it), not a change, and stays in: glare only adds light and starts at its source.
   (Before this exception the rule set aside the very streaks of big lamps and the veils around
   them: on ``flare/69.jpg`` and ``33.jpg`` the whole cross of bars.) Its pixels are set aside
   (not fitted, not scored) and reported as ``scene_change`` (area share, regions, mask).
5. **Processing floor.** What a perfect glare model would still leave: the phone's noise,
   denoising and JPEG differences between two exposures. It is *measured* the way the data is
   made, from the pair itself: the robust (MAD) spread of ``d`` per signal-level bin over the
   pixels kept, which the sparse streaks do not move (a median ignores a minority), floored by
   8-bit quantisation plus one code of JPEG noise (:meth:`PairGapProblem.noise_sigma`). The
   noise draws, the excess test and every explained share use this floor.
6. **Edges.** Where the clear shot has strong edges, sub-pixel misregistration and the two
   exposures' different sharpening leave a residual that is not glare. By default the 70 % of
   the pixels with the strongest (dilated) gradient are set aside (``edge_quantile``). Opt-in
   (``edge_sigma_ratio=EDGE_SIGMA_RATIO``; not the default, see below), **measured edges**
   (:func:`_edge_rule`): instead of a fixed share, the pair's own residual ``d`` is measured per decile of the
   clear shot's (dilated) log gradient, away from the sources and scene changes, by a spread
   that sees heavy tails (the ``EDGE_SPREAD_Q`` quantile of ``|d - median|``; a misregistered
   edge is a tail, the sparse streaks a minority above it): deciles are kept from the smoothest
   up while their spread stays within ``EDGE_SIGMA_RATIO`` of the smoothest's, never fewer than
   the smoothest ``EDGE_MIN_KEEP`` of the pixels; the rest is set aside like clipped pixels. The
   floor (step 5) of a kept pixel is scaled by its decile's measured spread over the
   smoothest's (non-decreasing in the gradient), so that the extra residual of the edges kept
   is floor, not excess. Reported as ``preprocessing.edge_rule``. Measured 2026-12-21 on the
   shared pairs, it *lowered* the held-out explained shares where the fixed rule worked
   (``flare/22.jpg`` 1.05 -> 0.21, ``9.jpg`` 0.80 -> 0.63, ``7.jpg`` 0.31 -> 0.22) and raised
   them little elsewhere (``4.jpg`` 0.05 -> 0.16): the texture kept is scored as excess that no
   candidate explains, so it stays opt-in. Opt-in (``misreg_tiles=8``; ``MISREG_TILES``, off by
   default), a **local misregistration nuisance** (:mod:`simgen.gap.misreg`): a smooth
   displacement field (one vector per tile, first-order model, Tukey IRLS on the tone-fit
   pixels, bounded to +-1.5 px) resamples the toned clear shot, so the baseline holds it, and then
   only the ``MISREG_EDGE_QUANTILE`` strongest-gradient share is set aside (README: measured).

The flare is then explained by the registry effects exactly as for a simulated capture
(:meth:`simgen.gap.diagnose.GapProblem.diagnose`), except ``starburst``, which is fitted in its
photo-pair form (:mod:`simgen.gap.streaks`: an emitter per source where its streaks meet,
unequal spike directions from the angular profile of the excess, per-spike amplitudes;
:meth:`RobustPairGapProblem.fit_effect`). The explained share is that of the excess left once
the tone nuisance and the scene changes are set aside: the simulation's baseline is the *toned*
clear shot ``T(C)`` (so the tone curve and the exposure are in the baseline, not in the
excess), and the scene-change pixels, like clipped and edge pixels, are out of the scored
samples (``mask``), on the fit and the held-out tiles alike.
"""

from __future__ import annotations

import numpy as np

from simgen.camera.model import Camera
from simgen.camera.transfer import decode
from simgen.errors import InputError
from simgen.gap.pairbase import CLIP, SOURCE_LEVEL, PairGapProblem, _split_options, edge_gradient
from simgen.io.png import read_png

TONE_KNOTS = 8  # segments of the piecewise-linear log-log tone curve
TONE_SMOOTH = 0.3  # weight of the second-difference penalty (per unit of total weight)
TONE_SAMPLES = 6000  # pixels per channel the tone curve is fitted on
TUKEY_C = 4.685  # Tukey biweight constant, in robust sigmas (95 % Gaussian efficiency)
SOURCE_GUARD = 0.04  # tone fit: at least this share of the width from any source
SCENE_Z = 4.0  # scene change: |residual| above this many robust sigmas ...
SCENE_MIN_LOG = 0.15  # ... and by more than 15 % (a tone-curve misfit stays below) ...
SCENE_OPEN = 0.025  # ... surviving an opening with a disk of this share of the width ...
SCENE_MIN_AREA = 0.001  # ... in a region of at least this share of the frame
SOURCE_GAMMA = 0.5  # a source's flux ~ (clipped area) ** (1 + SOURCE_GAMMA)
LEVEL_BINS = 12  # signal-level bins of the measured processing floor
EDGE_BINS = 10  # edges: gradient bins (deciles) of the measured residual spread ...
EDGE_SIGMA_RATIO = 2.0  # ... kept up to the last one within this factor of the smoothest's
EDGE_SPREAD_Q = 0.9  # ... the spread: this quantile of the absolute residual (tails count)
EDGE_MIN_KEEP = 0.3  # ... and never fewer than this share of the pixels (the old rule's)
MISREG_TILES = None  # local misregistration nuisance (simgen.gap.misreg): tiles per side, or off
MISREG_EDGE_QUANTILE = 0.35  # ... with it on, this share of strongest-gradient pixels set aside


def _read_linear(path) -> np.ndarray:
    code = read_png(path)
    if code.ndim != 3 or code.shape[2] != 3 or code.dtype != np.uint8:
        raise InputError(f"{path}: expected an 8-bit RGB photo, got {code.dtype} {code.shape}")
    # decoding the 256 code values once is exact and ~50x faster than decoding every pixel
    lut = decode(np.arange(256) / 255.0, "srgb").astype(np.float32)
    return lut[code]


def _downsample(v: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    if (v.shape[1], v.shape[0]) == size:
        return v.astype(np.float64)
    return cv2.resize(v, size, interpolation=cv2.INTER_AREA).astype(np.float64)


def _log_lum(v: np.ndarray) -> np.ndarray:
    return np.log(np.clip(v, 0, 1).mean(axis=2) + 1e-3).astype(np.float32)


def register(flare: np.ndarray, clear: np.ndarray) -> tuple[np.ndarray, dict]:
    """The clear shot shifted onto the flare shot (step 2 of the module docstring)."""
    import cv2

    H, W = flare.shape[:2]
    win = cv2.createHanningWindow((W, H), cv2.CV_32F)
    total, resp, out = np.zeros(2), 0.0, clear
    for _ in range(2):
        (dx, dy), resp = cv2.phaseCorrelate(_log_lum(out), _log_lum(flare), win)
        total += (dx, dy)
        M = np.float32([[1, 0, total[0]], [0, 1, total[1]]])
        out = cv2.warpAffine(clear, M, (W, H), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_REFLECT)
    return out, {"shift_px": [float(total[0]), float(total[1])],
                 "registration_response": float(resp), "method": "phase correlation x2"}


def load_pair_robust(flare_path, clear_path, width: int | None = 200
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Linear flare shot, registered clear shot (sources at ``SOURCE_LEVEL``) and the source
    mask, all at ``width`` (steps 1-2); the shift is measured at twice that width."""
    import cv2

    F0 = _read_linear(flare_path)
    C0 = _read_linear(clear_path)
    if C0.shape != F0.shape:
        C0 = cv2.resize(C0, (F0.shape[1], F0.shape[0]), interpolation=cv2.INTER_AREA)
    H0, W0 = F0.shape[:2]
    w = W0 if not width or width >= W0 else int(width)
    h = int(round(H0 * w / W0))
    w2 = min(W0, 2 * w)
    h2 = int(round(H0 * w2 / W0))
    F2, C2 = _downsample(F0, (w2, h2)), _downsample(C0, (w2, h2))
    _, info = register(F2, C2)
    scale = w / w2
    src0 = (C0 >= CLIP).any(axis=2)
    if not src0.any():
        raise InputError(f"{clear_path}: no clipped light source (no pixel >= {CLIP} linear)")
    C = _downsample(np.minimum(C0, 1.0), (w, h))
    F = _downsample(F0, (w, h))
    src_share = _downsample(src0.astype(np.float32), (w, h)).astype(np.float32)
    dx, dy = (s * scale for s in info["shift_px"])
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    C = cv2.warpAffine(C, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    src_share = cv2.warpAffine(src_share, M, (w, h), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)
    sources = src_share > 0.0
    # the emitters: one point per clipped source, at its centroid, carrying its assumed flux
    C = C + point_sources(src0, w / W0, (h, w), (dx, dy))[:, :, None]
    sources |= C.max(axis=2) >= 1.0
    info.update(shift_px=[float(dx), float(dy)], size=[w, h],
                source_fraction=float(sources.mean()))
    return F, C, sources, info


def point_sources(clipped: np.ndarray, scale: float, shape: tuple, shift=(0.0, 0.0)
                  ) -> np.ndarray:
    """The light sources of a clear shot as points (``shape`` image, radiance x pixels of the
    analysis grid): each connected clipped region of the full-resolution ``clipped`` mask is one
    emitter at its centroid (scaled by ``scale``, shifted by ``shift`` = (dx, dy); bilinear
    splat), with flux ``SOURCE_LEVEL * a_ref * (a / a_ref) ** (1 + SOURCE_GAMMA)`` full-resolution
    pixel units times ``scale**2`` (``a`` its clipped area, ``a_ref`` = 100 pixels).

    Why points: a lamp in a night shot is much smaller than its clipped blob, which is mostly
    its own saturated glare core; streaks and spikes are as wide as the *emitter*, so spreading
    the flux over the blob would smear every spike to the blob's width. Why that flux: a
    brighter source clips over a wider core; where the lens's point-spread function falls as
    ``r**-p`` (the power-law wing of the glare spread function; Vos, "Disability glare", CIE J.
    3, 1984) a source ``L`` times brighter clips out to ``L**(1/p)`` times the radius, so flux
    ``~ a**(p/2)``; ``p = 3`` gives ``1 + SOURCE_GAMMA = 1.5``."""
    from scipy import ndimage

    h, w = shape
    out = np.zeros((h, w), np.float64)
    lab, n = ndimage.label(clipped)
    if not n:
        return out
    idx = np.arange(1, n + 1)
    area = ndimage.sum(np.ones(clipped.shape), lab, index=idx)
    cy, cx = np.array(ndimage.center_of_mass(np.ones(clipped.shape), lab, idx)).T
    flux = SOURCE_LEVEL * 100.0 * (area / 100.0) ** (1.0 + SOURCE_GAMMA) * scale**2
    x = (cx + 0.5) * scale - 0.5 + shift[0]
    y = (cy + 0.5) * scale - 0.5 + shift[1]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    for ox, oy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = np.clip(x0 + ox, 0, w - 1), np.clip(y0 + oy, 0, h - 1)
        np.add.at(out, (yi, xi), flux * wt)
    return out


# ---------------------------------------------------------------------------------------------
# tone curve


def _tone_design(lx: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ramp basis: column j is the length of segment j covered below ``lx``; ``extra`` is the
    part of ``lx`` outside the knots (continued with slope 1)."""
    t = np.clip(lx, knots[0], knots[-1])
    cols = [np.clip(t, knots[j], knots[j + 1]) - knots[j] for j in range(len(knots) - 1)]
    return np.stack(cols, axis=-1), lx - t


class ToneCurve:
    """Per-channel monotone piecewise-linear map in log-log (step 3 of the module docstring)."""

    def __init__(self, knots: list, offsets: list, slopes: list):
        self.knots = [np.asarray(k, float) for k in knots]
        self.offsets = [float(a) for a in offsets]
        self.slopes = [np.asarray(s, float) for s in slopes]

    def __call__(self, lin: np.ndarray) -> np.ndarray:
        out = np.empty_like(lin, dtype=np.float64)
        for c in range(lin.shape[2]):
            lx = np.log(np.clip(lin[:, :, c], 1e-6, None))
            A, extra = _tone_design(lx, self.knots[c])
            out[:, :, c] = np.exp(self.offsets[c] + A @ self.slopes[c] + extra)
        return out

    def to_dict(self) -> dict:
        return {"knots_log": [k.tolist() for k in self.knots], "offset_log": self.offsets,
                "slopes": [s.tolist() for s in self.slopes], "model": "monotone piecewise-"
                f"linear log-log, {TONE_KNOTS} segments, Tukey biweight IRLS"}


def _robust_sigma(r: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if r.size else 0.0


def fit_tone(flare: np.ndarray, clear: np.ndarray, use: np.ndarray, iters: int = 6
             ) -> tuple[ToneCurve, np.ndarray]:
    """Fit :class:`ToneCurve` on the pixels ``use`` (H x W); returns it and the final Tukey
    weights (H x W x 3, 0 outside ``use``)."""
    from scipy.optimize import nnls

    knots_all, offs, slopes = [], [], []
    weights = np.zeros(flare.shape)
    n = TONE_KNOTS
    for c in range(3):
        x = np.log(np.clip(clear[:, :, c][use], 1e-6, None))
        y = np.log(np.clip(flare[:, :, c][use], 1e-6, None))
        if x.size < 50:
            raise InputError(f"gap pair: only {x.size} pixels to fit the tone curve on")
        sub = np.arange(x.size)
        if x.size > TONE_SAMPLES:  # a fixed, evenly spread subset: the curve has 10 parameters
            sub = np.linspace(0, x.size - 1, TONE_SAMPLES).astype(int)
        x_all, x, y = x, x[sub], y[sub]
        knots = np.quantile(x, np.linspace(0.0, 1.0, n + 1))
        knots = np.maximum.accumulate(knots + np.arange(n + 1) * 1e-6)
        A, extra = _tone_design(x, knots)
        yy = y - extra
        # offset as a free column: two non-negative columns (+1, -1)
        X = np.column_stack([np.ones_like(x), -np.ones_like(x), A])
        D = np.zeros((n - 2, n + 2))
        for j in range(n - 2):
            D[j, 2 + j:5 + j] = (1.0, -2.0, 1.0)
        w = np.ones_like(x)
        for _ in range(iters):
            sw = np.sqrt(w)
            lam = np.sqrt(TONE_SMOOTH * w.sum() / max(n - 2, 1))
            sol, _ = nnls(np.vstack([X * sw[:, None], lam * D]),
                          np.concatenate([yy * sw, np.zeros(n - 2)]), maxiter=2000)
            r = yy - X @ sol
            s = max(_robust_sigma(r), 1e-4)
            u = r / (TUKEY_C * s)
            w = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        knots_all.append(knots)
        offs.append(sol[0] - sol[1])
        slopes.append(sol[2:])
        A, extra = _tone_design(x_all, knots)
        y_all = np.log(np.clip(flare[:, :, c][use], 1e-6, None))
        u = (y_all - extra - sol[0] + sol[1] - A @ sol[2:]) / (TUKEY_C * s)
        wc = np.zeros(use.shape)
        wc[use] = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
        weights[:, :, c] = wc
    return ToneCurve(knots_all, offs, slopes), weights


# ---------------------------------------------------------------------------------------------
# scene change and the processing floor


def _level_sigma(level: np.ndarray, d: np.ndarray, keep: np.ndarray):
    """Robust sigma of ``d`` per bin of ``level`` (log signal) over ``keep``: bin edges and sigmas,
    for :func:`numpy.interp`."""
    lv, dv = level[keep], d[keep]
    edges = np.quantile(lv, np.linspace(0, 1, LEVEL_BINS + 1))
    mids, sig = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (lv >= a) & (lv <= b)
        if sel.sum() >= 20:
            mids.append(0.5 * (a + b))
            sig.append(_robust_sigma(dv[sel]))
    if not mids:
        return np.array([0.0]), np.array([max(_robust_sigma(dv), 1e-4)])
    return np.asarray(mids), np.maximum(np.asarray(sig), 1e-4)


def scene_change_mask(z: np.ndarray, valid: np.ndarray, signed: np.ndarray | None = None,
                      sources: np.ndarray | None = None) -> np.ndarray:
    """Blobs of ``|z| > SCENE_Z`` (H x W, max over channels) that survive an opening with a disk
    of ``SCENE_OPEN`` of the width and cover ``SCENE_MIN_AREA`` of the frame, grown by the disk
    (step 4 of the module docstring). With ``signed`` (H x W, the residual's sign-carrying
    channel mean) and ``sources`` (H x W), a blob that is *brighter* in the flare shot (median
    ``signed`` > 0) and touches a light source (grown by the disk's radius plus one pixel) is
    glare, not scene change, and stays in."""
    import cv2
    from scipy import ndimage

    H, W = z.shape[:2]
    r = max(1, int(round(SCENE_OPEN * W / 2)))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    big = ((np.abs(z) > SCENE_Z) & valid).astype(np.uint8)
    # invalid pixels inside a blob (clipped, too dark) must not break it apart
    big = cv2.morphologyEx(big, cv2.MORPH_CLOSE, disk)
    opened = cv2.morphologyEx(big, cv2.MORPH_OPEN, disk)
    lab, n = ndimage.label(opened)
    if n == 0:
        return np.zeros((H, W), bool)
    idx = np.arange(1, n + 1)
    area = ndimage.sum(np.ones_like(lab), lab, index=idx)
    big_enough = area >= SCENE_MIN_AREA * H * W
    if signed is not None and sources is not None and sources.any():
        near = cv2.dilate(sources.astype(np.uint8), cv2.getStructuringElement(
            cv2.MORPH_ELLIPSE, (2 * r + 3, 2 * r + 3))).astype(bool)
        touches = ndimage.maximum(near, lab, index=idx).astype(bool)
        brighter = np.asarray(ndimage.median(signed, lab, index=idx)) > 0
        big_enough &= ~(touches & brighter)
    keep = np.flatnonzero(big_enough) + 1
    mask = np.isin(lab, keep).astype(np.uint8)
    return cv2.dilate(mask, disk).astype(bool)


class RobustPairGapProblem(PairGapProblem):
    """:class:`PairGapProblem` after registration, tone-curve and scene-change handling and with
    the measured processing floor (see the module docstring)."""

    def __init__(self, flare_linear: np.ndarray, clear_linear: np.ndarray, sources: np.ndarray,
                 snr_floor: float = 3.0, edge_quantile: float | None = None,
                 edge_sigma_ratio: float | None = None, misreg_tiles: int | None = None):
        from scipy import ndimage

        self._gfac = None
        H, W = flare_linear.shape[:2]
        unclipped = (flare_linear.max(axis=2) < CLIP) & ~sources & \
            (clear_linear.max(axis=2) < CLIP) & (clear_linear.min(axis=2) > 1e-3) & \
            (flare_linear.min(axis=2) > 1e-3)
        dist = ndimage.distance_transform_edt(~sources)
        use = unclipped & (dist > SOURCE_GUARD * W)
        if use.sum() < 200:
            use = unclipped
        self.tone, self.tone_weights = fit_tone(flare_linear, clear_linear, use)
        toned = self.tone(clear_linear)
        # sources keep their (area-averaged) assumed radiance
        with np.errstate(divide="ignore", invalid="ignore"):
            # the exposure part of the tone map: its median gain where it was fitted
            self.exposure_ratio = float(np.exp(np.median(
                np.log(toned[use]) - np.log(np.clip(clear_linear[use], 1e-6, None)))))
        self.misreg = None
        if misreg_tiles:
            from simgen.gap.misreg import refine

            # fitted where the tone curve is (away from the glare round the sources); the emitters
            # are held out of the resampling (their flux would smear)
            toned, self.misreg = refine(flare_linear, self.tone(np.minimum(clear_linear, 1.0)),
                                        use, misreg_tiles)
        if edge_quantile is None:
            edge_quantile = MISREG_EDGE_QUANTILE if misreg_tiles else 0.7
        toned = np.where(sources[:, :, None], clear_linear, toned)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.log(np.clip(flare_linear, 1e-6, None)) - np.log(np.clip(toned, 1e-6, None))
        level = np.log(np.clip(toned, 1e-6, None))
        keep = unclipped[:, :, None] & np.ones((1, 1, 3), bool)
        self._sig_tables = [_level_sigma(level[:, :, c], d[:, :, c], keep[:, :, c])
                            for c in range(3)]
        z = np.abs(d / self._rel_sigma(toned)).max(axis=2)
        z = np.where(np.abs(d).max(axis=2) > SCENE_MIN_LOG, z, 0.0)
        # a brighter blob touching a source is its glare (a wide bar, the veil), not a change
        self.scene_change = scene_change_mask(z, unclipped, d.mean(axis=2), sources)
        grad_max = None
        if edge_sigma_ratio is not None:
            grad = edge_gradient(toned)
            grad_max, self._gfac, self.edge_rule = _edge_rule(
                grad, d.mean(axis=2), use & ~self.scene_change, edge_sigma_ratio)
            d = d / self._gfac[:, :, None]  # the floor per level, of the edge-normalised residual
        super().__init__(flare_linear, toned, snr_floor=snr_floor, edge_quantile=edge_quantile,
                         edge_grad_max=grad_max)
        self.sources = sources | self.sources
        # partly clipped blocks (a source's edge at the analysis resolution) are not scored
        self.mask &= ~(self.scene_change | self.sources)[:, :, None]
        # the processing floor, measured on the pixels that are scored (step 5)
        self._sig_tables = [_level_sigma(level[:, :, c], d[:, :, c], self.mask[:, :, c])
                            for c in range(3)]
        self._draws = None
        if self.mask.sum() < 100:
            raise InputError(f"gap pair: only {int(self.mask.sum())} valid pixels once the scene "
                             "changes are set aside")

    # -- the photo-pair starburst (simgen.gap.streaks) -----------------------------------------
    def fit_effect(self, name: str, sweeps=None, grid=None, base=None, start=None) -> dict:
        """``starburst`` is fitted as the photo-pair starburst of :mod:`simgen.gap.streaks`
        (per-source centres, spike directions from the angular profile, per-spike amplitudes),
        on the fit tiles; every other candidate as in :meth:`GapProblem.fit_effect`."""
        if name != "starburst":
            return super().fit_effect(name, sweeps, grid, base=base, start=start)
        from simgen.gap.streaks import fit_source_spikes

        base_effects = list(self.camera.effects) if base is None else list(base)
        base_cam = Camera(self.camera.profile, gsf=self.camera.gsf,
                          effects=[(e.name, p) for e, p in base_effects],
                          convolver=self.camera.convolver)
        sim0 = self.base_sim if not base_effects else self.simulate(base_cam)
        # the directions are found on the fit tiles' unclipped pixels, edges included (a
        # streak crossing an edge of the clear shot is still a line); amplitudes on the
        # valid fit samples
        detect = self.tile_split("fit")[:, :, 0] & ~self.sources & ~self.scene_change & \
            (self.real.max(axis=2) < CLIP) & (self.radiance.min(axis=2) > 1e-3)
        # the emitters and their directions are found once (on the first residual: its thin
        # part, which another effect's smooth light does not change) and reused in combinations
        m = fit_source_spikes(self.real, sim0, self.part("fit"), self.sources, self.tile_px,
                              self.sat, detect=detect, emitters=self.__dict__.get("_emitters"),
                              cache=self.__dict__.setdefault("_spike_cache", {}))
        if m is not None:
            self._emitters = m.pop("emitters")
        flux = float(self.radiance[self.sources].sum())
        if m is None:
            params = {"strength": 0.0, "blades": 6.0, "width_px": 1.5, "rotation_deg": 0.0,
                      "falloff": 2.0}
            field, extra = np.zeros_like(sim0), {"spikes": [], "n_params": 1}
        else:
            field = m.pop("field")
            first = m["spikes"][0]["angles_deg"][0] if m["spikes"] else 0.0
            params = {"strength": float(min(max(field.sum() / max(flux, 1e-12), 0.0), 0.1)),
                      "blades": float(min(max(m["n_spikes"], 3), 18)),
                      "width_px": float(min(max(m["width_px"], 0.3), 12.0)),
                      "rotation_deg": float(first % 180.0), "falloff": m["falloff"]}
            extra = m
        self.__dict__.setdefault("_spike_fields", {})[_spike_key(params)] = field
        cam = Camera(self.camera.profile, gsf=self.camera.gsf,
                     effects=[(e.name, p) for e, p in base_effects] + [("starburst", params)],
                     convolver=self.camera.convolver)
        sim = self.simulate(cam)
        return {"effect": name, "params": params, "gap_after": self.gap(sim),
                "gap_fit": self.gap(sim, "fit"), "gap_test": self.gap(sim, "test"),
                "n_params": int(extra["n_params"]), "model": "photo-pair starburst "
                "(simgen.gap.streaks)", "spikes": extra["spikes"],
                **{k: extra[k] for k in ("width_px", "falloff", "colour", "chromatic") if k in extra},
                "camera": cam, "sim": sim}

    def optical(self, camera: Camera) -> np.ndarray:
        """A ``starburst`` fitted by :meth:`fit_effect` adds its stored field (the per-source
        spikes, which the registry's kernel cannot express); the rest as in
        :meth:`GapProblem.optical`."""
        fields = self.__dict__.get("_spike_fields", {})
        hit = [p for e, p in camera.effects if e.name == "starburst" and
               _spike_key(p) in fields]
        if not hit:
            return super().optical(camera)
        rest = [(e.name, p) for e, p in camera.effects
                if not (e.name == "starburst" and _spike_key(p) in fields)]
        img = super().optical(Camera(camera.profile, gsf=camera.gsf, effects=rest,
                                     convolver=camera.convolver))
        for p in hit:
            img = img + fields[_spike_key(p)]
        return img

    def _rel_sigma(self, mean: np.ndarray) -> np.ndarray:
        """Measured relative processing noise per channel at signal ``mean`` (step 5), times the
        measured edge factor of each pixel when ``mean`` is an image of the pair."""
        out = np.empty(mean.shape, dtype=np.float64)
        lv = np.log(np.clip(mean, 1e-6, None))
        for c, (mids, sig) in enumerate(self._sig_tables):
            out[..., c] = np.interp(lv[..., c], mids, sig)
        g = self.__dict__.get("_gfac")
        if g is not None and out.ndim == 3 and out.shape[:2] == g.shape:
            out *= g[:, :, None]
        return out

    def noise_sigma(self, mean: np.ndarray) -> np.ndarray:
        """The larger of the measured processing floor and 8-bit + JPEG noise (step 5)."""
        return np.maximum(super().noise_sigma(mean), self._rel_sigma(mean) * np.clip(mean, 0, None))

    def scene_change_report(self) -> dict:
        from scipy import ndimage

        _, n = ndimage.label(self.scene_change)
        return {"area_fraction": float(self.scene_change.mean()), "regions": int(n),
                "rule": {"z": SCENE_Z, "opening_disk_share_of_width": SCENE_OPEN,
                         "min_area_share": SCENE_MIN_AREA}}


def _tail_spread(r: np.ndarray) -> float:
    """The ``EDGE_SPREAD_Q`` quantile of ``|r - median(r)|``: a spread that sees heavy tails (a
    misregistered edge's residual) yet ignores a minority above it (streaks on a few % of the
    pixels)."""
    return float(np.quantile(np.abs(r - np.median(r)), EDGE_SPREAD_Q)) if r.size else 0.0


def _edge_rule(grad: np.ndarray, d: np.ndarray, use: np.ndarray, ratio: float):
    """Which edges are set aside, measured on the pair (step 6 of the module docstring): the
    robust spread of the residual ``d`` per decile of the clear shot's gradient ``grad`` over
    the pixels ``use`` (away from the sources, no scene change); deciles are kept from the
    smoothest up while their spread stays within ``ratio`` of the smoothest's (at least the
    ``EDGE_MIN_KEEP`` smoothest share of all pixels). Returns the gradient limit, the per-pixel
    edge factor of the floor (the kept deciles' spread over the smoothest's, non-decreasing,
    interpolated; 1 at most smooth pixels) and the rule's record."""
    g, r = grad[use], d[use]
    if g.size < 20 * EDGE_BINS:
        lim = float(np.quantile(grad, EDGE_MIN_KEEP))
        return lim, np.ones(grad.shape), {"grad_max": lim, "kept_deciles": None}
    edges = np.quantile(g, np.linspace(0, 1, EDGE_BINS + 1))
    sig = np.array([_tail_spread(r[(g >= a) & (g <= b)]) for a, b in zip(edges[:-1], edges[1:])])
    rel = np.maximum.accumulate(np.maximum(sig / max(sig[0], 1e-6), 1.0))
    k = int(np.flatnonzero(rel <= ratio).max())
    lim = max(float(edges[k + 1]), float(np.quantile(grad, EDGE_MIN_KEEP)))
    mids = 0.5 * (edges[:-1] + edges[1:])
    fac = np.interp(grad, mids, rel)
    return lim, fac, {"grad_max": lim, "kept_deciles": k + 1, "spread_ratio": rel.tolist(),
                      "kept_share": float((grad <= lim).mean())}


def _spike_key(params: dict) -> tuple:
    return tuple(sorted((k, float(v)) for k, v in params.items()))


def diagnose_pair_robust(flare_path, clear_path, width: int = 200,
                         candidates=("starburst", "extra_glare", "ghosts"), cross_fit: bool | None = None,
                         polar: bool | None = None):
    """:func:`simgen.gap.pairs.diagnose_pair` after steps 1-5 of the module docstring; the report
    gains ``tone`` (the fitted curve), ``scene_change`` (also inside ``verdict``) and
    ``preprocessing`` (registration and sources)."""
    F, C, sources, info = load_pair_robust(flare_path, clear_path, width)
    prob = RobustPairGapProblem(F, C, sources, misreg_tiles=MISREG_TILES)
    _split_options(prob, cross_fit, polar)
    rep = prob.diagnose(list(candidates))
    sc = prob.scene_change_report()
    info["exposure_ratio"] = prob.exposure_ratio
    info["edge_rule"] = getattr(prob, "edge_rule", None)
    info["misregistration"] = prob.misreg
    rep.update(flare=str(flare_path), clear=str(clear_path), preprocessing=info,
               spikes=prob.spike_directions(), tone=prob.tone.to_dict(), scene_change=sc)
    rep["verdict"]["scene_change"] = sc
    if sc["area_fraction"] > 0:
        rep["verdict"]["text"] += (f"; scene change set aside: {100 * sc['area_fraction']:.1f} %"
                                   f" of the frame in {sc['regions']} region(s)")
    return prob, rep
