"""Inputs of the point-source GSF calibration: capture pairs, their valid pixels and the
stratified pixel sample the fit runs on.

The calibration follows Alam, Kaleem and Kelouwani (2024): a glare-free radiance map ``l_in`` of
a small source and its merged HDR capture ``l_capt`` per camera. A pixel is valid when it is
finite, not saturated in every exposure, and above the noise floor (``l_capt >= snr_min *
sigma``, :func:`valid_mask`).

Sampling (exact model, subsampled pixels)
-----------------------------------------
The fit uses a **stratified subsample** of the valid pixels: every valid pixel within ``near_px``
of the source centroid, and beyond it, in ``n_bins`` logarithmic radial bins, each valid pixel
with probability ``min(1, per_bin / n_bin)`` (Bernoulli sampling). Each sampled pixel carries the
weight ``1 / (probability * N_valid)``, so the weighted sum is an unbiased estimate of the
full-pixel mean of the objective (Horvitz-Thompson estimator); the model is exact at every
sampled pixel (:mod:`simgen.calibrate.objective`). All captures of one camera (pairs with the
same name) are pooled: their weights sum to one per camera.

Log-domain bias: with ``sigma`` known, the target is ``log c + sigma^2 / (2 c^2)``, the
second-order (delta-method) correction of ``E[log c_hat] = log c - sigma^2/(2 c^2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simgen.errors import InputError
from simgen.photometry import REC709_Y as LUMA

CHANNELS = ("Y", "R", "G", "B")


# -- inputs -----------------------------------------------------------------------------------

@dataclass
class CalibrationPair:
    """One point-source capture of camera ``name``: glare-free radiance map and merged capture.

    ``l_in``, ``l_capt``: H x W float64, same linear units (radiance). ``l_capt`` is NaN where the
    HDR value is unknown (saturated in every exposure). ``sigma``: H x W standard deviation of
    ``l_capt`` (same units) or None; ``noise_floor``: the capture's noise floor (the standard
    deviation at zero signal, same units) or None (then estimated from the data).
    """

    name: str
    l_in: np.ndarray
    l_capt: np.ndarray
    sigma: np.ndarray | None = None
    noise_floor: float | None = None
    source: str = "pair"
    meta: dict = field(default_factory=dict)

    @property
    def shape(self):
        return self.l_in.shape


def to_channel(img: np.ndarray, channel: str = "Y") -> np.ndarray:
    """H x W x C (or H x W) -> H x W float64: luminance ``Y`` (BT.709 weights) or one of R/G/B."""
    a = np.asarray(img, dtype=np.float64)
    if a.ndim == 2:
        return a
    if a.shape[2] == 1:
        return a[:, :, 0]
    if channel == "Y":
        if a.shape[2] != 3:
            raise InputError(f"luminance needs 3 channels, got {a.shape[2]}")
        return a[:, :, 0] * LUMA[0] + a[:, :, 1] * LUMA[1] + a[:, :, 2] * LUMA[2]
    if channel not in CHANNELS:
        raise InputError(f"channel {channel!r} unknown (one of {', '.join(CHANNELS)})")
    return a[:, :, "RGB".index(channel)]


def sigma_to_channel(sig: np.ndarray, channel: str = "Y") -> np.ndarray:
    """Standard deviation of :func:`to_channel` assuming independent channel noise."""
    s = np.asarray(sig, dtype=np.float64)
    if s.ndim == 2:
        return s
    if s.shape[2] == 1:
        return s[:, :, 0]
    if channel == "Y":
        return np.sqrt(sum((LUMA[c] * s[:, :, c]) ** 2 for c in range(3)))
    return s[:, :, "RGB".index(channel)]


def estimate_noise_floor(capt: np.ndarray) -> float:
    """Noise standard deviation of the darkest decile of ``capt`` (for captures without sigma).

    High-pass estimate: the residual of each pixel against the mean of its 4 neighbours has
    variance ``sigma^2 (1 + 1/4)`` for white noise; a robust scale (1.4826 * MAD, Hampel 1974)
    of the residuals over the darkest 10 % of the finite pixels gives ``sigma`` there.
    """
    c = np.asarray(capt, dtype=np.float64)
    if c.shape[0] < 3 or c.shape[1] < 3:
        raise InputError(f"capture of shape {c.shape} too small to estimate its noise floor")
    centre = c[1:-1, 1:-1]
    nb = (c[:-2, 1:-1] + c[2:, 1:-1] + c[1:-1, :-2] + c[1:-1, 2:]) / 4.0
    res = centre - nb
    ok = np.isfinite(res) & np.isfinite(centre)
    if not ok.any():
        raise InputError("capture has no finite pixels to estimate a noise floor from")
    thr = np.quantile(centre[ok], 0.10)
    sel = ok & (centre <= thr)
    r = res[sel]
    mad = np.median(np.abs(r - np.median(r)))
    return float(1.4826 * mad / math.sqrt(1.25))


def check_pair(pair: CalibrationPair) -> None:
    """Reject unusable pairs with a one-line message naming the pair's source."""
    src = pair.source
    if pair.l_in.shape != pair.l_capt.shape:
        raise InputError(f"{src}: shapes differ: IN {pair.l_in.shape} vs CAPT {pair.l_capt.shape}")
    if pair.l_in.ndim != 2 or min(pair.l_in.shape) < 3:
        raise InputError(f"{src}: images must be at least 3 x 3, got {pair.l_in.shape}")
    if pair.sigma is not None and pair.sigma.shape != pair.l_in.shape:
        raise InputError(f"{src}: sigma shape {pair.sigma.shape} differs from {pair.l_in.shape}")
    lin = pair.l_in
    if not np.all(np.isfinite(lin)):
        raise InputError(f"{src}: IN has non-finite values (it must be a glare-free radiance map)")
    if (lin < 0).any():
        raise InputError(f"{src}: IN has negative radiance")
    if not (lin > 0).any():
        raise InputError(f"{src}: IN is all zero (no aperture)")
    c = pair.l_capt
    fin = np.isfinite(c)
    if not fin.any():
        raise InputError(f"{src}: CAPT is all NaN (every pixel saturated or missing)")
    if not (c[fin] > 0).any():
        raise InputError(f"{src}: CAPT is all zero or negative (no light recorded)")
    ys, xs = np.nonzero(lin > 0)
    H, W = lin.shape
    if (ys.min() == 0 and ys.max() == H - 1) or (xs.min() == 0 and xs.max() == W - 1) \
            or ys.size > 0.25 * H * W:
        raise InputError(f"{src}: aperture larger than the frame (IN lit over rows "
                         f"{ys.min()}..{ys.max()}, columns {xs.min()}..{xs.max()} of {H} x {W}; "
                         "move the source back or use a smaller aperture)")


def load_pair(name: str, in_path, capt_path, channel: str = "Y") -> CalibrationPair:
    """Read ``IN.exr`` and ``CAPT.exr`` (or .npy). CAPT may carry ``sigma.R/G/B`` channels and a
    ``noise_floor_<channel>`` header attribute (written by :mod:`simgen.calibrate.merge`)."""
    from simgen.io.exr import exr_attributes, read_exr, read_image_linear

    in_path, capt_path = Path(in_path), Path(capt_path)
    lin = to_channel(read_image_linear(in_path), channel)
    capt = to_channel(read_image_linear(capt_path), channel)
    sigma = None
    floor = None
    meta: dict = {}
    if capt_path.suffix.lower() == ".exr":
        try:
            attrs = exr_attributes(capt_path)
        except Exception:
            attrs = {}
        names = [f"sigma.{c}" for c in "RGB"]
        try:
            sig = read_exr(capt_path, channels=names)
            sigma = sigma_to_channel(sig, channel)
        except InputError:
            try:
                sigma = read_exr(capt_path, channels=("sigma.Y",))[:, :, 0].astype(np.float64)
            except InputError:
                sigma = None
        ref = attrs.get("reference_width_px")
        if ref is not None:
            try:
                meta["reference_width_px"] = float(ref)
            except (TypeError, ValueError):
                pass
        v = attrs.get(f"noise_floor_{channel}")
        if v is not None:
            try:
                floor = float(v)
            except (TypeError, ValueError):
                floor = None
    pair = CalibrationPair(name, lin, capt, sigma, floor, f"{capt_path}", meta)
    if lin.shape != capt.shape:
        raise InputError(f"{capt_path}: shapes differ: IN {in_path} {lin.shape} vs CAPT "
                         f"{capt.shape}")
    check_pair(pair)
    return pair


# -- the sampled problem -------------------------------------------------------------------------

@dataclass
class PairSamples:
    """Sampled pixels of one pair with everything the exact model needs.

    ``d2``: S x J integer squared distances (pixels^2) from each sampled pixel to each aperture
    pixel; ``lj``: the aperture radiances; ``lin``: ``l_in`` at the samples (the delta term);
    ``t``: the (bias-corrected) log capture; ``w``: weights (sum over the camera ~ 1);
    ``snr``: ``capt / sigma`` (inf without sigma).
    """

    name: str
    ys: np.ndarray
    xs: np.ndarray
    rho: np.ndarray
    d2: np.ndarray
    lj: np.ndarray
    lin: np.ndarray
    t: np.ndarray
    capt: np.ndarray
    w: np.ndarray
    n_valid: int
    centre: tuple
    shape: tuple
    noise_floor: float
    snr: np.ndarray

    def subset(self, idx) -> PairSamples:
        return PairSamples(self.name, self.ys[idx], self.xs[idx], self.rho[idx], self.d2[idx],
                           self.lj, self.lin[idx], self.t[idx], self.capt[idx], self.w[idx],
                           self.n_valid, self.centre, self.shape, self.noise_floor,
                           self.snr[idx])


def valid_mask(pair: CalibrationPair, snr_min: float = 5.0, smooth_px: int = 5
               ) -> tuple[np.ndarray, float]:
    """Valid pixels and the capture's noise floor (the standard deviation at zero signal).

    A pixel is valid when its HDR value is finite and positive and **above the noise floor**
    defined by the Rose criterion (A. Rose, "The sensitivity performance of the human eye on an
    absolute scale", JOSA 38, 1948: a signal needs SNR >= 5 to be detected): the local mean of
    the capture over ``smooth_px x smooth_px`` pixels is at least ``snr_min`` standard
    deviations. Deciding on the local mean (noise ``~ 1/smooth_px`` of a pixel's) rather than on
    the pixel's own noisy value avoids the selection bias of keeping only upward fluctuations;
    a pixel at twice the threshold on its own (e.g. an isolated source pixel) is valid too.
    """
    from scipy.ndimage import uniform_filter

    c = pair.l_capt
    floor = pair.noise_floor
    if floor is None or not (floor > 0):
        floor = estimate_noise_floor(c)
    fin = np.isfinite(c)
    all_fin = bool(fin.all())
    cz = (c if all_fin else np.where(fin, c, 0.0)).astype(np.float32)
    if smooth_px > 1:
        # local mean (float32 is ample for a threshold test); frame edges and NaNs excluded
        num = uniform_filter(cz, smooth_px, mode="constant")
        den = uniform_filter(fin.astype(np.float32), smooth_px, mode="constant")
        with np.errstate(invalid="ignore", divide="ignore"):
            loc = num / np.maximum(den, np.float32(1e-6))
        del num, den
    else:
        loc = cz
    with np.errstate(invalid="ignore"):
        if pair.sigma is not None:
            sig = np.where(np.isfinite(pair.sigma), pair.sigma, np.inf)
            thr = snr_min * np.maximum(sig, floor)
        else:
            thr = snr_min * floor
        ok = fin & (c > 0) & ((loc >= thr) | (c >= 2.0 * thr))
    return ok, float(floor)


def sample_pair(pair: CalibrationPair, snr_min: float = 5.0, per_bin: int = 160,
                n_bins: int = 48, near_px: float | None = None, seed: int = 0,
                max_entries: int = 2.5e7, n_valid_total: int | None = None,
                mask: tuple | None = None) -> PairSamples:
    """Stratified Bernoulli subsample of the valid pixels of ``pair`` (see module docstring).

    ``mask``: a precomputed ``valid_mask(pair, snr_min)`` result (of a checked pair)."""
    if mask is None:
        check_pair(pair)
    ok, floor = valid_mask(pair, snr_min) if mask is None else mask
    n_valid = int(ok.sum())
    if n_valid == 0:
        raise InputError(f"{pair.source}: no valid pixels (none finite and above {snr_min} x the "
                         f"noise floor {floor:.4g})")
    lin = pair.l_in
    H, W = lin.shape
    ay, ax = np.nonzero(lin > 0)
    lj = lin[ay, ax].astype(np.float64)
    cy = float((ay * lj).sum() / lj.sum())
    cx = float((ax * lj).sum() / lj.sum())
    r_ap = float(np.sqrt(((ay - cy) ** 2 + (ax - cx) ** 2).max())) if ay.size > 1 else 0.5
    if near_px is None:
        near_px = r_ap + 8.0
    yy = (np.arange(H, dtype=np.float32) - np.float32(cy))[:, None]
    xx = (np.arange(W, dtype=np.float32) - np.float32(cx))[None, :]
    rho = np.hypot(yy, xx)  # float32 H x W
    rho_v = rho[ok]
    rmax = float(rho_v.max()) + 1.0
    edges = np.geomspace(max(near_px, 1.0), max(rmax, near_px * 1.01 + 1.0), n_bins + 1)
    b = np.searchsorted(edges, rho_v, side="right") - 1  # -1: near region
    b = np.clip(b, -1, n_bins - 1)
    counts = np.bincount(b + 1, minlength=n_bins + 1).astype(np.float64)
    J = lj.size
    per_bin_eff = int(max(8, min(per_bin, max_entries / max(J, 1) / max(n_bins, 1))))
    prob_bin = np.minimum(1.0, per_bin_eff / np.maximum(counts, 1.0))
    prob_bin[0] = 1.0  # every near pixel
    rng = np.random.default_rng(seed)
    prob = prob_bin[b + 1]
    keep = rng.random(prob.size, dtype=np.float32) < prob
    flat = np.flatnonzero(ok.ravel())[keep]
    prob = prob[keep]
    ys, xs = np.divmod(flat, W)
    total = n_valid if n_valid_total is None else n_valid_total
    w = 1.0 / (prob * total)
    dy = ys[:, None].astype(np.int64) - ay[None, :]
    dx = xs[:, None].astype(np.int64) - ax[None, :]
    d2 = dy * dy + dx * dx
    capt = pair.l_capt[ys, xs].astype(np.float64)
    t = np.log(capt)
    snr = np.full(capt.shape, np.inf)
    if pair.sigma is not None:
        sig = pair.sigma[ys, xs].astype(np.float64)
        t = t + np.where(np.isfinite(sig), 0.5 * (sig / capt) ** 2, 0.0)
        with np.errstate(divide="ignore"):
            snr = np.where(np.isfinite(sig) & (sig > 0), capt / sig, np.inf)
    else:
        snr = capt / floor
    return PairSamples(pair.name, ys, xs, rho[ys, xs].astype(np.float64), d2, lj,
                       lin[ys, xs].astype(np.float64), t, capt, w, n_valid, (cy, cx), (H, W),
                       floor, snr)


def sample_pairs(pairs: list[CalibrationPair], **kw) -> list[PairSamples]:
    """Sample every pair; the weights of one camera's pairs are pooled (one mean per camera)."""
    snr_min = kw.get("snr_min", 5.0)
    totals: dict[str, int] = {}
    masks = []
    for p in pairs:
        check_pair(p)
        masks.append(valid_mask(p, snr_min))
        totals[p.name] = totals.get(p.name, 0) + int(masks[-1][0].sum())
    for name, n in totals.items():
        if n == 0:
            src = ", ".join(p.source for p in pairs if p.name == name)
            raise InputError(f"{src}: no valid pixels for camera {name!r} (nothing finite and "
                             f"above {snr_min} x the noise floor)")
    out = []
    for i, p in enumerate(pairs):
        kw2 = dict(kw)
        kw2["seed"] = kw.get("seed", 0) + i
        ok_n = totals[p.name]
        out.append(sample_pair(p, n_valid_total=ok_n, mask=masks[i], **kw2))
        masks[i] = None
    return out
