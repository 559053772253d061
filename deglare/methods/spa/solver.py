"""The constrained solver of spa (step 3 of Algorithm 1 of Alam, Kaleem and Kelouwani (2024)),
independent of images::

    min_{x, v}  ||Y(D) - A_D x - v||_1 + lam ||v||_1   s.t.   A x <= Y + tau,   0 <= x <= ub,
                                                           v >= 0

This is the paper's step 3 (``v = (G*X_u)(D) >= 0`` the scene's own light at the dark points,
penalised by ``lam``) with the data misfit in the L1 norm instead of L2. Eliminating ``v``: a
positive residual ``r`` costs ``min(1, lam) r``, a negative one ``-r``; that is the check loss of
quantile regression (Koenker and Bassett 1978, "Regression quantiles", Econometrica 46(1)) at
quantile ``q = min(1, lam) / (1 + min(1, lam))``. Why L1: on rendered scenes the dark-channel
prior fails at most dark points (most of their light is the scene's own, a positive
contamination of unknown size); the L2 fit is pulled up by it, the quantile fit is a robust
*lower envelope* of the stray light (an alternative to the prior), exact when the prior
holds. Default ``lam = 1/3``: ``q = 0.25``.

Further data rows (``fit``: the halo pairs of :mod:`~deglare.methods.spa.sources`, a difference
of two captures whose scene part has no sign) enter the same objective with the check loss at
``q = 0.5`` (least absolute deviations).

Lambda limits: ``lam -> 0`` makes positive residuals free: the answer explains as much stray
light as the constraints allow (the old "maximise the explained stray light" linear programme);
``lam >= 1`` is least absolute deviations (the median).

The problem is a linear programme in ``(x, r+, r-)`` (``A_D x + r+ - r- = Y(D)``), solved
exactly by HiGHS (Huangfu and Hall 2018, "Parallelizing the dual revised simplex method", Math.
Prog. Comp. 10; ``scipy.optimize.linprog(method="highs")``); ``x = 0`` is always feasible
(``A >= 0``, ``Y + tau >= 0``) and the cost is bounded below, so HiGHS ends at an optimum. The
status is reported, never assumed: ``"optimal"`` when HiGHS reports an optimum and every
non-exceedance row holds within ``FEAS_TOL`` (relative), else the failure.

:func:`_lsi` (Lawson & Hanson 1974, ch. 23: LSI -> LDP -> NNLS) is kept for small exact
inequality-constrained least-squares problems.
"""

from __future__ import annotations

import numpy as np
from scipy import linalg, optimize, sparse

FEAS_TOL = 1e-6  # a row holds when A x <= b + FEAS_TOL (1 + |b|) (scaled units)
DEFAULT_LAM = 1.0 / 3.0  # the check loss's quantile 0.25: a robust lower envelope


def _solve(A, vals, tau, nd, sigma_blur, tol, lam, fit=None):
    """Solve the problem of the module docstring; returns ``(x, info)`` with ``info`` the HiGHS
    status, iterations, the quantile used and the largest scaled constraint violation."""
    yD = vals[:nd]
    m = max(float(np.median(np.abs(yD))), 1e-12)
    n = A.shape[1]
    q = _quantile(lam)
    if n == 0:
        return np.zeros(0), {"status": "optimal", "iterations": 0, "quantile": q,
                             "max_violation": 0.0}
    colmax = np.maximum(A.max(axis=0), 1e-300)
    As = A / colmax / m
    ys, ts = vals / m, tau / m
    ts = np.maximum(ts, -ys)  # noise can take a capture below -tau: keep x = 0 feasible
    b = ys + ts
    ADs, yDs = As[:nd], ys[:nd]
    qrow = np.full(nd, q)
    if fit is not None and fit[1].size:
        # the halo differences: their scene part has no sign, so their median (q = 0.5)
        ADs = np.vstack([ADs, fit[0] / colmax / m])
        yDs = np.concatenate([yDs, fit[1] / m])
        qrow = np.concatenate([qrow, np.full(fit[1].size, 0.5)])
    nd = yDs.size
    # each constraint alone bounds each variable (A >= 0): x_j <= min_i b_i / A_ij
    with np.errstate(divide="ignore"):
        ub = np.where(As > 0, b[:, None] / As, np.inf).min(axis=0)
    ub = np.minimum(ub, 1e12)
    # variables (x, r+, r-): A_D x + r+ - r- = y_D, r+- >= 0; cost q r+ + (1 - q) r-
    I = sparse.identity(nd, format="csr")
    A_eq = sparse.hstack([sparse.csr_matrix(ADs), I, -I], format="csr")
    A_ub = sparse.hstack([sparse.csr_matrix(As), sparse.csr_matrix((As.shape[0], 2 * nd))],
                         format="csr")
    cost = np.concatenate([np.zeros(n), qrow, 1.0 - qrow])
    bounds = [(0.0, float(u)) for u in ub] + [(0.0, None)] * (2 * nd)
    res = optimize.linprog(cost, A_ub=A_ub, b_ub=b, A_eq=A_eq, b_eq=yDs, bounds=bounds,
                           method="highs")
    if res.status != 0 or res.x is None:
        # cannot happen for this problem (x = 0 is feasible, the cost is bounded below);
        # reported, and the feasible x = 0 returned
        return np.zeros(n), {"status": f"failed: {res.message}", "iterations": int(res.nit),
                             "quantile": q, "max_violation": 0.0}
    x = np.clip(res.x[:n], 0.0, ub)
    viol = float(np.max((As @ x - b) / (1 + np.abs(b)), initial=0.0))
    status = "optimal" if viol <= FEAS_TOL else "infeasible-answer"
    return x / colmax, {"status": status, "iterations": int(res.nit), "quantile": q,
                        "max_violation": max(viol, 0.0), "objective": float(res.fun)}


def _quantile(lam):
    """The quantile of the check loss: ``min(1, lam) / (1 + min(1, lam))`` (``lam`` relative to
    the clip level; default ``DEFAULT_LAM``)."""
    lam = DEFAULT_LAM if lam is None else float(lam)
    w = min(max(lam, 0.0), 1.0)
    return w / (1.0 + w)


def _lsi(E, f, c, G, h):
    """``min ||E x - f||^2 + c.x  s.t.  G x <= h`` via LDP and NNLS (Lawson & Hanson, ch. 23).

    A tiny ridge (1e-9 of the mean diagonal) makes the quadratic strictly convex. Returns None
    when infeasible.
    """
    n = G.shape[1]
    H = E.T @ E
    H = H + (1e-9 * max(float(np.trace(H)) / n, 1e-12)) * np.eye(n)
    R = linalg.cholesky(H)  # H = R^T R, upper triangular
    x0 = linalg.cho_solve((R, False), E.T @ f - 0.5 * c)
    # x = x0 + R^-1 u: minimise ||u|| subject to -(G R^-1) u >= G x0 - h
    Gu = -linalg.solve_triangular(R, G.T, trans="T").T
    hu = G @ x0 - h
    if np.all(hu <= 0):
        return x0
    M = np.vstack([Gu.T, hu[None, :]])
    e = np.zeros(n + 1)
    e[-1] = 1.0
    w, _ = optimize.nnls(M, e, maxiter=50 * M.shape[1])
    res = M @ w - e
    if abs(res[-1]) < 1e-12:
        return None
    u = -res[:n] / res[-1]
    return x0 + linalg.solve_triangular(R, u)
