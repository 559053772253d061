"""The exact discrete model and the least-squares objective of the joint GSF fit.

The objective is that of Alam, Kaleem and Kelouwani (2024), joint over cameras (see
:mod:`simgen.calibrate.fit`), with ``g_p(r) = p1*delta(r) + sum_k b_k exp(-a_k r^c_k)``.

Discrete convention: that of :mod:`simgen.camera.gsf` -- ``g`` sampled at integer pixel offsets with
``r = hypot(dx, dy)``, ``g(0) = p1 + sum_k b_k``, kernel ``(2H-1) x (2W-1)``, zero padding; radii
in the pixels of the captures (pixel scale 1).

Speed (exact, not approximated): ``l_in`` is a small disk, so ``(l_in conv g)(x) = sum_j l_in(j)
g(x - j)`` over the ``J`` aperture pixels ``j`` is evaluated exactly at the sampled pixels
(:mod:`simgen.calibrate.pairs`), without an FFT (:class:`Design`).

The model is linear in ``p1`` and the amplitudes ``b_k`` given the shape parameters ``(a_k,
c_k)``: the start point comes from a grid over the shapes with a non-negative linear solve for
the amplitudes on the linearised residual ``(m - c)/c ~ log m - log c`` (variable projection,
Golub & Pereyra 1973, :func:`start_points`); the fit (:func:`simgen.calibrate.fit.fit_samples`)
refines all parameters in ``theta = (p1, log b_k, log a_k, c_k)``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import nnls

from simgen.calibrate.pairs import PairSamples
from simgen.camera.gsf import ExpTerm, ParametricGSF
from simgen.errors import InputError

# bounds of the natural parameters (the GSF stays physical: g >= 0, finite, decreasing terms)
P1_MAX = 1.0e3
B_MIN, B_MAX = 1.0e-14, 1.0e6
A_MIN, A_MAX = 1.0e-6, 1.0e3
C_MIN, C_MAX = 0.02, 4.0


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

    ``weighting = "pixel"``: the plain mean over valid pixels of Alam, Kaleem and Kelouwani
    (2024); ``"snr"``: each pixel also weighted by the inverse variance of its log value,
    ``1 / (1/snr^2 + SIGMA_SYS^2)`` (normalised to mean 1 over each camera's valid pixels, so
    ``alpha`` keeps its meaning) -- the maximum-likelihood weighting for the log residuals.
    Scores (``rmse_log``) are always the plain, unweighted RMS.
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


def start_points(prob: Problem, n_best: int = 3, seed: int = 0, max_rows: int = 1500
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
