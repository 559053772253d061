"""Joint parametric GSF fit from point-source HDR captures (the paper's calibration objective).

Objective (saturated-pixel-aware glare reduction, the GSF calibration; joint over cameras)::

    min_p  sum_i alpha_i * mean_{x in V_i} ( log (l_in,i conv g_p)(x) - log l_capt,i(x) )^2
           + lambda * ||p||^2

with ``g_p(r) = p1*delta(r) + sum_k b_k exp(-a_k r^c_k)`` (model ``exp``: one term,
``p2, p3, p4 = b, a, c``; model ``exp-sum``: ``K`` terms), ``V_i`` the valid pixels of camera
``i`` (finite, not saturated in every exposure, and above the noise floor: ``l_capt >=
snr_min * sigma``), ``||p||`` the L2 norm of the natural parameters. The data term of a camera is
the **mean** over its valid pixels (the squared norm divided by the pixel count), so ``alpha_i``
is a pure per-camera weight and cameras of different resolutions are not weighted by their
pixel count; all captures of one camera (pairs with the same name) are pooled.

Discrete convention: that of :mod:`simgen.camera.gsf` -- ``g`` sampled at integer pixel offsets with
``r = hypot(dx, dy)``, ``g(0) = p1 + sum_k b_k``, kernel ``(2H-1) x (2W-1)``, zero padding; radii
in the pixels of the captures (pixel scale 1). The saved GSF states ``reference_width_px`` = the
captures' width when all pairs share it, so :mod:`simgen.camera.gsf` resamples it to other widths.

Speed (exact, not approximated)
-------------------------------
``l_in`` is a small disk, so ``(l_in conv g)(x) = sum_j l_in(j) g(x - j)`` over the ``J``
aperture pixels ``j`` is evaluated exactly at the pixels used, without an FFT. The fit uses a
**stratified subsample** of the valid pixels: every valid pixel within ``near_px`` of the source
centroid, and beyond it, in ``n_bins`` logarithmic radial bins, each valid pixel with probability
``min(1, per_bin / n_bin)`` (Bernoulli sampling). Each sampled pixel carries the weight
``1 / (probability * N_valid)``, so the weighted sum is an unbiased estimate of the full-pixel
mean of the objective (Horvitz-Thompson estimator); the model is exact at every sampled pixel.

The model is linear in ``p1`` and the amplitudes ``b_k`` given the shape parameters ``(a_k,
c_k)``: the start point comes from a grid over the shapes with a non-negative linear solve for
the amplitudes on the linearised residual ``(m - c)/c ~ log m - log c`` (variable projection,
Golub & Pereyra 1973), then all parameters are refined with
``scipy.optimize.least_squares`` (trust-region reflective, box bounds, analytic Jacobian) in
``theta = (p1, log b_k, log a_k, c_k)``.

Log-domain bias: with ``sigma`` known, the target is ``log c + sigma^2 / (2 c^2)``, the
second-order (delta-method) correction of ``E[log c_hat] = log c - sigma^2/(2 c^2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares, nnls

from simgen.camera.gsf import ExpTerm, ParametricGSF
from simgen.errors import InputError
from simgen.photometry import REC709_Y as LUMA

CHANNELS = ("Y", "R", "G", "B")
MODELS = ("exp", "exp-sum")

# bounds of the natural parameters (the GSF stays physical: g >= 0, finite, decreasing terms)
P1_MAX = 1.0e3
B_MIN, B_MAX = 1.0e-14, 1.0e6
A_MIN, A_MAX = 1.0e-6, 1.0e3
C_MIN, C_MAX = 0.02, 4.0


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


# -- the model ---------------------------------------------------------------------------------

def n_params(n_terms: int) -> int:
    return 1 + 3 * n_terms


def theta_to_natural(theta: np.ndarray, n_terms: int) -> np.ndarray:
    """theta = (p1, log b_k, log a_k, c_k) -> natural (p1, b_k, a_k, c_k), term-major."""
    nat = np.empty_like(theta)
    nat[0] = theta[0]
    for k in range(n_terms):
        i = 1 + 3 * k
        nat[i] = math.exp(theta[i])
        nat[i + 1] = math.exp(theta[i + 1])
        nat[i + 2] = theta[i + 2]
    return nat


def natural_to_theta(nat: np.ndarray, n_terms: int) -> np.ndarray:
    th = np.asarray(nat, dtype=np.float64).copy()
    for k in range(n_terms):
        i = 1 + 3 * k
        th[i] = math.log(min(max(nat[i], B_MIN), B_MAX))
        th[i + 1] = math.log(min(max(nat[i + 1], A_MIN), A_MAX))
        th[i + 2] = min(max(nat[i + 2], C_MIN), C_MAX)
    return th


def theta_bounds(n_terms: int):
    lo = [0.0]
    hi = [P1_MAX]
    for _ in range(n_terms):
        lo += [math.log(B_MIN), math.log(A_MIN), C_MIN]
        hi += [math.log(B_MAX), math.log(A_MAX), C_MAX]
    return np.array(lo), np.array(hi)


def natural_to_gsf(nat, n_terms: int, model: str, reference_width_px=None) -> ParametricGSF:
    nat = [float(v) for v in nat]
    if model == "exp":
        return ParametricGSF.exp(nat[0], nat[1], nat[2], nat[3], reference_width_px)
    terms = [ExpTerm(nat[1 + 3 * k], nat[2 + 3 * k], nat[3 + 3 * k]) for k in range(n_terms)]
    return ParametricGSF.exp_sum(nat[0], terms, reference_width_px)


def gsf_to_natural(gsf: ParametricGSF) -> tuple[np.ndarray, int]:
    p1, terms = gsf.channel(0)
    nat = [p1]
    for t in terms:
        nat += [t.b, t.a, t.c]
    return np.array(nat, dtype=np.float64), len(terms)


class Design:
    """The exact discrete convolution at the sampled pixels as a sparse aggregation.

    Squared offsets are integers, so ``(l_in conv g)(x_s) = p1 l_in(x_s) + sum_u M[s, u] g_c(r_u)``
    with ``r_u`` the distinct distances ``sqrt(d2)`` among all (sample, aperture pixel) offsets
    and ``M[s, u] = sum of l_in(j) over aperture pixels j at squared distance d2_u from x_s``
    (a sparse S x U matrix). ``g_c`` (the exponential terms) is evaluated once per distinct
    distance: exact, and far cheaper than per offset.
    """

    def __init__(self, samples: list[PairSamples]):
        from scipy.sparse import csr_matrix

        keys = np.concatenate([s.d2.ravel() for s in samples])
        u, inv = np.unique(keys, return_inverse=True)
        self.r = np.sqrt(u.astype(np.float64))
        with np.errstate(divide="ignore"):
            self.logr = np.where(self.r > 0, np.log(np.where(self.r > 0, self.r, 1.0)), 0.0)
        self.centre = self.r == 0
        rows, data = [], []
        off = 0
        for s in samples:
            S, J = s.d2.shape
            rows.append(np.repeat(np.arange(S) + off, J))
            data.append(np.tile(s.lj, S))
            off += S
        self.M = csr_matrix((np.concatenate(data), (np.concatenate(rows), inv.ravel())),
                            shape=(off, u.size))
        self.M.sum_duplicates()
        self.lin = np.concatenate([s.lin for s in samples])
        self.bounds = np.cumsum([0] + [s.t.size for s in samples])

    def terms(self, nat, n_terms, jac=False):
        """``g_c`` at the distinct radii and, optionally, its theta-derivatives (U x 3K)."""
        g = np.zeros(self.r.size)
        dg = np.empty((self.r.size, 3 * n_terms)) if jac else None
        for k in range(n_terms):
            b, a, c = nat[1 + 3 * k], nat[2 + 3 * k], nat[3 + 3 * k]
            rc = np.exp(c * self.logr)
            rc[self.centre] = 0.0
            E = np.exp(-a * rc)
            g += b * E
            if jac:
                dg[:, 3 * k] = b * E
                dg[:, 3 * k + 1] = -a * b * rc * E
                dg[:, 3 * k + 2] = -a * b * rc * self.logr * E
        return g, dg

    def model(self, nat, n_terms, jac=False):
        g, dg = self.terms(nat, n_terms, jac)
        m = nat[0] * self.lin + self.M @ g
        if not jac:
            return m, None
        J = np.empty((m.size, n_params(n_terms)))
        J[:, 0] = self.lin
        J[:, 1:] = self.M @ dg
        return m, J


def model_values(s: PairSamples, nat: np.ndarray, n_terms: int, jac: bool = False):
    """Exact ``(l_in conv g)`` at the sampled pixels of one pair (and ``d m / d theta``)."""
    return Design([s]).model(nat, n_terms, jac)


_TINY = 1e-300
SIGMA_SYS = 0.01  # relative systematic floor of the snr weighting (PRNU-order, 1 %)
WEIGHTINGS = ("pixel", "snr")


class Problem:
    """The (joint) least-squares problem over sampled pairs, in theta.

    ``weighting = "pixel"``: the paper's plain mean over valid pixels; ``"snr"``: each pixel
    also weighted by the inverse variance of its log value, ``1 / (1/snr^2 + SIGMA_SYS^2)``
    (normalised to mean 1 over each camera's valid pixels, so ``alpha`` keeps its meaning) --
    the maximum-likelihood weighting for the log residuals. Scores (``rmse_log``) are always
    the plain, unweighted RMS.
    """

    def __init__(self, samples: list[PairSamples], n_terms: int, alpha: dict[str, float] | None,
                 lam: float = 0.0, weighting: str = "pixel"):
        if weighting not in WEIGHTINGS:
            raise InputError(f"--weighting {weighting!r} unknown (one of {', '.join(WEIGHTINGS)})")
        self.samples = samples
        self.n_terms = n_terms
        self.names = list(dict.fromkeys(s.name for s in samples))
        alpha = alpha or {}
        self.alpha = {n: float(alpha.get(n, 1.0)) for n in self.names}
        self.lam = float(lam)
        self.design = Design(samples)
        self.t = np.concatenate([s.t for s in samples])
        self.w = np.concatenate([s.w for s in samples])
        self.cam = np.concatenate([np.full(s.t.size, self.names.index(s.name)) for s in samples])
        v = np.concatenate([np.full(s.t.size, self.alpha[s.name]) * s.w for s in samples])
        if weighting == "snr":
            snr = np.concatenate([s.snr for s in samples])
            q = 1.0 / (1.0 / snr ** 2 + SIGMA_SYS ** 2)
            for ci in range(len(self.names)):
                sel = self.cam == ci
                q[sel] /= np.average(q[sel], weights=self.w[sel])
            v = v * q
        self.sqv = np.sqrt(v)
        self.nfev = 0

    def residuals(self, theta):
        self.nfev += 1
        nat = theta_to_natural(theta, self.n_terms)
        m, _ = self.design.model(nat, self.n_terms)
        r = self.sqv * (np.log(np.maximum(m, _TINY)) - self.t)
        if self.lam > 0:
            r = np.concatenate([r, math.sqrt(self.lam) * nat])
        return r

    def jacobian(self, theta):
        nat = theta_to_natural(theta, self.n_terms)
        m, J = self.design.model(nat, self.n_terms, jac=True)
        J *= (self.sqv / np.maximum(m, _TINY))[:, None]
        if self.lam > 0:
            d = np.ones_like(nat)
            for k in range(self.n_terms):
                d[1 + 3 * k] = nat[1 + 3 * k]
                d[2 + 3 * k] = nat[2 + 3 * k]
            J = np.vstack([J, math.sqrt(self.lam) * np.diag(d)])
        return J

    def rmse_by_camera(self, nat) -> dict[str, float]:
        m, _ = self.design.model(nat, self.n_terms)
        r2 = (np.log(np.maximum(m, _TINY)) - self.t) ** 2
        out = {}
        for ci, n in enumerate(self.names):
            sel = self.cam == ci
            out[n] = math.sqrt(float((self.w[sel] * r2[sel]).sum() / self.w[sel].sum()))
        return out

    def joint_rmse(self, nat) -> float:
        per = self.rmse_by_camera(nat)
        wsum = sum(self.alpha.values())
        return math.sqrt(sum(self.alpha[n] * per[n] ** 2 for n in self.names) / wsum)


# -- start point: shape grid + non-negative linear solve for the amplitudes ----------------------

_GRID_C = (0.04, 0.07, 0.12, 0.2, 0.3, 0.45, 0.65, 0.9, 1.25, 1.7, 2.3)
_GRID_A = tuple(np.geomspace(2e-3, 40.0, 18))


def _start_points(prob: Problem, n_best: int = 3, seed: int = 0, max_rows: int = 1500
                  ) -> list[np.ndarray]:
    """Best shape-grid candidates (natural parameters) by the log objective.

    For each shape (a, c) (K = 1) or pair of shapes (K = 2) the amplitudes (p1, b_k) solve a
    non-negative linear least-squares problem on the linearised residual ``(m - c) / c``; the
    candidates are ranked by the true (log) objective.
    """
    K = prob.n_terms
    rng = np.random.default_rng(seed)
    n = prob.t.size
    rows = np.sort(rng.choice(n, max_rows, replace=False)) if n > max_rows else np.arange(n)
    M = prob.design.M[rows]
    sqv = prob.sqv[rows]
    t = prob.t[rows]
    capt = np.exp(t)
    lin = prob.design.lin[rows]
    d = prob.design
    shapes = [(a, c) for c in _GRID_C for a in _GRID_A]
    cols = np.empty((rows.size, len(shapes)))
    for gi, (a, c) in enumerate(shapes):
        rc = np.exp(c * d.logr)
        rc[d.centre] = 0.0
        cols[:, gi] = M @ np.exp(-a * rc)
    alive = np.flatnonzero(cols.max(axis=0) > 1e-250)
    scale = sqv / capt

    def solve(idx):
        A = np.column_stack([lin] + [cols[:, i] for i in idx]) * scale[:, None]
        norms = np.linalg.norm(A, axis=0)
        norms[norms == 0] = 1.0
        x, _ = nnls(A / norms, sqv, maxiter=200)
        x = x / norms
        m = lin * x[0]
        for j, i in enumerate(idx):
            m = m + x[1 + j] * cols[:, i]
        if not (m > 0).all():
            return math.inf, x
        r = sqv * (np.log(m) - t)
        return float(r @ r), x

    cands = []
    if K == 1:
        for i in alive:
            cost, x = solve((i,))
            cands.append((cost, (i,), x))
    else:
        coarse = [i for i in alive if shapes[i][0] in _GRID_A[::3]]
        for u in range(len(coarse)):
            for v in range(u + 1, len(coarse)):
                i, j = coarse[u], coarse[v]
                if shapes[i][1] == shapes[j][1]:
                    continue
                cost, x = solve((i, j))
                cands.append((cost, (i, j), x))
        if K > 2:
            cands.sort(key=lambda z: z[0])
            grown = []
            for cost, idx, x in cands[:n_best]:
                for _ in range(K - 2):
                    best = (math.inf, idx, x)
                    for i in alive:
                        if i in idx:
                            continue
                        cst, xx = solve(idx + (i,))
                        if cst < best[0]:
                            best = (cst, idx + (i,), xx)
                    cost, idx, x = best
                grown.append((cost, idx, x))
            cands = grown
    cands = [c for c in cands if math.isfinite(c[0])]
    if not cands:
        raise InputError("fit: no start point gives a positive model on the valid pixels")
    cands.sort(key=lambda z: z[0])
    starts = []
    for _cost, idx, x in cands[:n_best]:
        nat = [max(x[0], 0.0)]
        order = sorted(range(len(idx)), key=lambda j: -shapes[idx[j]][1])
        for j in order:
            a, c = shapes[idx[j]]
            nat += [max(x[1 + j], B_MIN * 10), a, c]
        starts.append(np.array(nat))
    return starts


# -- public fitting API --------------------------------------------------------------------------

def _blas_single_thread():
    """Limit BLAS/LAPACK to one thread during the fit: the problem's matrices are tall and thin
    (S x <= 13), where threaded OpenBLAS SVDs are 20-50x slower than one thread on a loaded
    machine. Uses ``threadpoolctl`` when installed (a no-op otherwise)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional dependency
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1)


@dataclass
class FitResult:
    """A fitted GSF. ``rmse_log``: alpha-weighted RMS log residual over the valid pixels
    (estimated from the weighted subsample); ``per_camera_rmse``: that of each camera."""

    gsf: ParametricGSF
    model: str
    n_terms: int
    natural: np.ndarray
    rmse_log: float
    per_camera_rmse: dict
    cameras: list
    alpha: dict
    lam: float
    cost: float
    nfev: int
    success: bool
    message: str

    @property
    def params(self) -> dict:
        return params_dict(self.natural, self.n_terms, self.model)


def params_dict(nat, n_terms: int, model: str) -> dict:
    nat = [float(v) for v in nat]
    if model == "exp":
        return {"p1": nat[0], "p2": nat[1], "p3": nat[2], "p4": nat[3]}
    return {"p1": nat[0], "terms": [{"b": nat[1 + 3 * k], "a": nat[2 + 3 * k],
                                     "c": nat[3 + 3 * k]} for k in range(n_terms)]}


def _resolve_model(model: str, n_terms: int | None) -> int:
    if model not in MODELS:
        raise InputError(f"--model {model!r} unknown (one of {', '.join(MODELS)})")
    if model == "exp":
        if n_terms not in (None, 1):
            raise InputError(f"model 'exp' has one term, got --terms {n_terms}")
        return 1
    n = 2 if n_terms is None else int(n_terms)
    if not 1 <= n <= 4:
        raise InputError(f"--terms {n} out of range (1..4)")
    return n


def fit_samples(samples: list[PairSamples], model: str = "exp", n_terms: int | None = None,
                alpha: dict | None = None, lam: float = 0.0, reference_width_px=None,
                n_starts: int = 2, start: np.ndarray | None = None, seed: int = 0,
                max_nfev: int = 100, weighting: str = "snr", ftol: float = 1e-9) -> FitResult:
    """Fit one GSF to sampled pairs (one camera or several: the joint fit)."""
    K = _resolve_model(model, n_terms)
    if lam < 0 or not math.isfinite(lam):
        raise InputError(f"--lambda {lam} must be finite and >= 0")
    names = list(dict.fromkeys(s.name for s in samples))
    if alpha:
        unknown = [n for n in alpha if n not in names]
        if unknown:
            raise InputError(f"--alpha: unknown camera name {unknown[0]!r} (cameras: "
                             f"{', '.join(names)})")
        for n, v in alpha.items():
            if not (v >= 0 and math.isfinite(v)):
                raise InputError(f"--alpha {n}={v}: weight must be finite and >= 0")
        if sum(alpha.get(n, 1.0) for n in names) <= 0:
            raise InputError("--alpha: all camera weights are zero")
    prob = Problem(samples, K, alpha, lam, weighting)
    lo, hi = theta_bounds(K)
    best = None
    with _blas_single_thread():
        starts = [np.asarray(start, dtype=np.float64)] if start is not None else \
            _start_points(prob, n_starts, seed)
        for nat0 in starts:
            th0 = np.clip(natural_to_theta(nat0, K), lo + 1e-12, hi - 1e-12)
            res = least_squares(prob.residuals, th0, jac=prob.jacobian, bounds=(lo, hi),
                                method="trf", x_scale="jac", ftol=ftol, xtol=ftol, gtol=ftol,
                                max_nfev=max_nfev)
            if best is None or res.cost < best.cost:
                best = res
    nat = theta_to_natural(best.x, K)
    if model == "exp-sum" and K > 1:  # canonical order: slowest-decaying term last
        terms = sorted([tuple(nat[1 + 3 * k: 4 + 3 * k]) for k in range(K)], key=lambda z: -z[2])
        nat = np.array([nat[0]] + [v for tt in terms for v in tt])
    gsf = natural_to_gsf(nat, K, model, reference_width_px)
    nfev = prob.nfev
    if weighting != "pixel":
        prob = Problem(samples, K, alpha, lam, "pixel")
    per = prob.rmse_by_camera(nat)
    return FitResult(gsf, model, K, nat, prob.joint_rmse(nat), per, names, dict(prob.alpha),
                     lam, float(best.cost), nfev, bool(best.success), str(best.message))


def common_width(pairs) -> float | None:
    """The pixel-scale reference of the fit: the width the radii refer to (a capture's
    ``reference_width_px`` attribute, e.g. the full sensor width for a native-pitch window, else
    its width), when all pairs share it; None otherwise."""
    widths = {float(p.meta.get("reference_width_px", p.shape[1])) for p in pairs}
    return widths.pop() if len(widths) == 1 else None


@dataclass
class Calibration:
    """Joint fit plus each camera fitted alone."""

    joint: FitResult
    single: dict  # name -> FitResult
    samples: list

    def to_json(self) -> dict:
        per = {}
        for n, r in self.single.items():
            per[n] = {"params": r.params, "rmse_log": r.rmse_log,
                      "rmse_log_joint": self.joint.per_camera_rmse[n],
                      "alpha": self.joint.alpha[n]}
        return {"model": self.joint.model, "params": self.joint.params,
                "per_camera": per, "rmse_log": self.joint.rmse_log,
                "lambda": self.joint.lam, "nfev": self.joint.nfev,
                "success": self.joint.success}


def calibrate(pairs: list[CalibrationPair], model: str = "exp", n_terms: int | None = None,
              alpha: dict | None = None, lam: float = 0.0, per_camera: bool = True,
              snr_min: float = 5.0, per_bin: int = 160, n_bins: int = 48, seed: int = 0,
              weighting: str = "snr") -> Calibration:
    """Sample the pairs, fit the joint GSF and (optionally) each camera alone."""
    if not pairs:
        raise InputError("fit: no pairs given (use --pair NAME IN.exr CAPT.exr)")
    names = list(dict.fromkeys(p.name for p in pairs))
    if alpha:
        unknown = [n for n in alpha if n not in names]
        if unknown:
            raise InputError(f"--alpha: unknown camera name {unknown[0]!r} (cameras: "
                             f"{', '.join(names)})")
    _resolve_model(model, n_terms)
    samples = sample_pairs(pairs, snr_min=snr_min, per_bin=per_bin, n_bins=n_bins, seed=seed)
    ref = common_width(pairs)
    joint = fit_samples(samples, model, n_terms, alpha, lam, ref, seed=seed, weighting=weighting)
    single = {}
    if per_camera:
        for n in names:
            sub = [s for s in samples if s.name == n]
            if len(names) == 1:
                single[n] = joint
            else:
                single[n] = fit_samples(sub, model, n_terms, None, lam, ref, seed=seed,
                                        weighting=weighting)
    return Calibration(joint, single, samples)


def score(gsf: ParametricGSF, samples: list[PairSamples]) -> dict[str, float]:
    """RMS log residual of ``gsf`` per camera on sampled pairs (held-out scoring)."""
    nat, K = gsf_to_natural(gsf)
    return Problem(samples, K, None).rmse_by_camera(nat)


def predict_full(l_in: np.ndarray, gsf) -> np.ndarray:
    """The full-frame model ``l_in conv g`` through the project's FFT convolution (float64)."""
    from simgen.camera.convolve import convolve

    return convolve(np.asarray(l_in, dtype=np.float64), gsf)


def provenance(pairs, result: FitResult, extra: dict | None = None) -> dict:
    """Provenance table for the GSF file."""
    from simgen import __version__

    prov = {
        "method": "joint log-domain point-source fit (simgen.calibrate.fit)",
        "objective": "sum_i alpha_i mean_V_i (log(l_in conv g) - log l_capt)^2 + lambda ||p||^2",
        "model": result.model,
        "n_terms": result.n_terms,
        "lambda": result.lam,
        "alpha": dict(result.alpha),
        "rmse_log": result.rmse_log,
        "rmse_log_per_camera": dict(result.per_camera_rmse),
        "pairs": [p.source for p in pairs],
        "cameras": list(result.cameras),
        "simgen_version": __version__,
    }
    if extra:
        prov.update(extra)
    return prov
