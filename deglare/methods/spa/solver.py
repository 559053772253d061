"""The constrained solver of spa (step 3 of Algorithm 1 of Alam, Kaleem and Kelouwani (2024)),
independent of images: ``min sum_D h(vals - A x)  s.t.  A x <= vals + tau, x >= 0`` with ``h``
the one-sided Huber loss, by a linear programme (HiGHS) then an active set of exact
inequality-constrained least-squares steps (Lawson & Hanson 1974, ch. 23: LSI -> LDP -> NNLS).
"""

from __future__ import annotations

import numpy as np
from scipy import linalg, optimize

from simgen.errors import InputError


def _solve(A, vals, tau, nd, sigma_blur, tol, lam, huber=True):
    """min sum_D h(vals - A x) s.t. A x <= vals + tau, x >= 0 (h: one-sided Huber, see doc)."""
    yD = vals[:nd]
    m = max(float(np.median(np.abs(yD))), 1e-12)
    thr = (0.5 * lam if lam is not None else max(3.0 * sigma_blur, tol * m)) / m
    thr = max(thr, 1e-9)
    colmax = np.maximum(A.max(axis=0), 1e-300)
    As = A / colmax / m
    ys, ts = vals / m, tau / m
    ts = np.maximum(ts, -ys)  # noise can take a capture below -tau: keep x = 0 feasible
    ADs, yDs = As[:nd], ys[:nd]
    # each constraint alone bounds each variable (A >= 0): x_j <= min_i (y_i + t_i) / A_ij
    with np.errstate(divide="ignore"):
        ub = np.where(As > 0, (ys + ts)[:, None] / As, np.inf).min(axis=0)
    bounds = [(0.0, float(min(b, 1e12))) for b in ub]

    def f(x):
        r = yDs - ADs @ x
        q = np.where(r <= thr, r * r, 2 * thr * r - thr * thr)
        return float(q.sum())

    def grad(x):
        r = yDs - ADs @ x
        d = np.where(r <= thr, 2 * r, 2 * thr)
        return -(ADs.T @ d)

    # 1. the lam -> inf limit, a linear programme (HiGHS): maximise the explained stray light
    lp = optimize.linprog(-ADs.sum(axis=0), A_ub=As, b_ub=ys + ts, bounds=bounds,
                          method="highs")
    if lp.status != 0:
        raise InputError(f"spa: the source-radiance estimate failed ({lp.message})")
    x_lp = np.maximum(lp.x, 0.0)
    if not huber:
        return x_lp / colmax, "linprog"
    # 2. the Huber objective from there: active set on the Huber pieces (rows within the
    #    threshold quadratic, the others linear), each step a least-squares problem with linear
    #    inequality constraints solved exactly (Lawson & Hanson 1974, ch. 23: LSI -> LDP -> NNLS)
    n = A.shape[1]
    G = np.vstack([As, -np.eye(n), np.eye(n)])
    h = np.concatenate([ys + ts, np.zeros(n), np.minimum(ub, 1e12)])
    x, status = x_lp, "linprog"
    fx = f(x)
    quad_prev = None
    for _ in range(20):
        r = yDs - ADs @ x
        quad = r <= thr
        if quad_prev is not None and np.array_equal(quad, quad_prev):
            break
        quad_prev = quad
        c = -2.0 * thr * ADs[~quad].sum(axis=0)
        # constraints near binding at the current point first; the rest checked afterwards
        slack = h - G @ x
        cand = slack <= 0.5 * (np.abs(h) + 1e-12)
        xn = None
        for _ in range(4):
            xn = _lsi(ADs[quad], yDs[quad], c, G[cand], h[cand])
            if xn is None:
                break
            viol = G @ xn > h + 1e-9 * (1 + np.abs(h))
            if not (viol & ~cand).any():
                break
            cand |= viol
        if xn is None:
            break
        xn = np.maximum(xn, 0.0)
        if np.any(As @ xn > ys + ts + 1e-7 * (1 + np.abs(ys))):
            break
        fn = f(xn)
        if fn >= fx - 1e-12 * abs(fx):
            break
        x, fx, status = xn, fn, "huber"
    return np.maximum(x, 0.0) / colmax, status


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
