"""Gradient-boosted depth-2 decision trees on quantised features (numpy only): the second stage
of the default detector (window classification and box regression).

Training (:func:`fit_trees`) is Newton boosting (as XGBoost) of depth-2 trees on histograms of
features quantised to ``n_bins`` quantile bins: each tree splits its root and both children on
the best of a seeded random fraction of the features, leaves get ``-lr * G / (H + l2)``. Losses:
``"logistic"`` (labels 0/1, sample weights; the margin is a logit) and ``"squared"``
(regression). Dollar et al. (PAMI 2014) use AdaBoost over depth-2 trees on the same channel
features; the trees here are the same shape.

A tree ensemble is four arrays: ``feat (T, 3)`` int32 (root, left child, right child feature
indices), ``thr (T, 3)`` float32 (go right when ``x > thr``), ``leaf (T, 4)`` float32 (left-left,
left-right, right-left, right-right) and a float ``base``; :func:`predict_trees` evaluates it
with a handful of numpy gathers.
"""

from __future__ import annotations

import numpy as np


def quantile_edges(X: np.ndarray, n_bins: int = 32, max_rows: int = 20000,
                   rng=None) -> np.ndarray:
    """``(D, n_bins - 1)`` bin edges per feature: quantiles of (a sample of) ``X``."""
    X = np.asarray(X, np.float32)
    if len(X) > max_rows:
        rng = rng or np.random.default_rng(0)
        X = X[rng.choice(len(X), max_rows, replace=False)]
    q = np.linspace(0, 1, n_bins + 1)[1:-1]
    return np.quantile(X, q, axis=0).T.astype(np.float32)


def quantise(X: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin index of every value: the number of edges below it (uint8, so ``x <= edges[f, b]``
    exactly when ``bin <= b``)."""
    X = np.asarray(X, np.float32)
    out = np.empty(X.shape, np.uint8)
    for f in range(X.shape[1]):
        out[:, f] = np.searchsorted(edges[f], X[:, f], side="left")
    return out


def _hist(Xb, idx, F, g, h, n_bins):
    sub = Xb[np.ix_(idx, F)].astype(np.int32)
    sub += (np.arange(len(F), dtype=np.int32) * n_bins)[None, :]
    flat = sub.ravel()
    G = np.bincount(flat, np.broadcast_to(g[idx, None], sub.shape).ravel(), len(F) * n_bins)
    H = np.bincount(flat, np.broadcast_to(h[idx, None], sub.shape).ravel(), len(F) * n_bins)
    return G.reshape(len(F), n_bins), H.reshape(len(F), n_bins)


def _best_split(G, H, l2, min_hess):
    """``(gain, feature row, bin)`` of the best split ``bin <= b`` of one node's histograms."""
    GL, HL = np.cumsum(G, axis=1)[:, :-1], np.cumsum(H, axis=1)[:, :-1]
    Gt, Ht = G.sum(axis=1, keepdims=True), H.sum(axis=1, keepdims=True)
    GR, HR = Gt - GL, Ht - HL
    gain = GL ** 2 / (HL + l2) + GR ** 2 / (HR + l2) - Gt ** 2 / (Ht + l2)
    gain[(HL < min_hess) | (HR < min_hess)] = -np.inf
    k = int(np.argmax(gain))
    r, b = divmod(k, gain.shape[1])
    return float(gain[r, b]), r, b


def fit_trees(X, y, weight=None, loss: str = "logistic", n_trees: int = 200, lr: float = 0.2,
              l2: float = 1.0, frac_features: float = 0.25, n_bins: int = 32,
              min_hess: float | None = None, seed: int = 0, edges=None):
    """Boost ``n_trees`` depth-2 trees; returns ``{"feat", "thr", "leaf", "base"}``."""
    rng = np.random.default_rng(seed)
    X = np.asarray(X, np.float32)
    y = np.asarray(y, np.float64)
    n, D = X.shape
    w = np.ones(n) if weight is None else np.asarray(weight, np.float64)
    w = w * (n / w.sum())  # mean weight 1
    if edges is None:
        edges = quantile_edges(X, n_bins, rng=rng)
    Xb = quantise(X, edges)
    if loss == "logistic":
        pm = np.clip(np.sum(w * y) / np.sum(w), 1e-4, 1 - 1e-4)
        base = float(np.log(pm / (1 - pm)))
    elif loss == "squared":
        base = float(np.sum(w * y) / np.sum(w))
    else:
        raise ValueError(f"loss {loss!r}")
    if min_hess is None:
        min_hess = 1.0 if loss == "logistic" else 5.0
    F_all = np.arange(D)
    nf = max(1, int(round(frac_features * D)))
    score = np.full(n, base)
    feat = np.zeros((n_trees, 3), np.int32)
    thr = np.zeros((n_trees, 3), np.float32)
    leaf = np.zeros((n_trees, 4), np.float32)
    everyone = np.arange(n)
    for t in range(n_trees):
        if loss == "logistic":
            p = 1.0 / (1.0 + np.exp(-score))
            g, h = w * (p - y), w * np.maximum(p * (1 - p), 1e-6)
        else:
            g, h = w * (score - y), w.copy()
        F = np.sort(rng.choice(F_all, nf, replace=False)) if nf < D else F_all
        G0, H0 = _hist(Xb, everyone, F, g, h, n_bins)
        _, r0, b0 = _best_split(G0, H0, l2, min_hess)
        f0 = F[r0]
        right = Xb[:, f0] > b0
        li, ri = np.flatnonzero(~right), np.flatnonzero(right)
        small, large = (li, ri) if len(li) <= len(ri) else (ri, li)
        Gs, Hs = _hist(Xb, small, F, g, h, n_bins)
        Gl, Hl = G0 - Gs, H0 - Hs
        (GL, HL), (GR, HR) = ((Gs, Hs), (Gl, Hl)) if small is li else ((Gl, Hl), (Gs, Hs))
        node = [(f0, b0)]
        leaves = []
        for idx, Gc, Hc in ((li, GL, HL), (ri, GR, HR)):
            gain, rc, bc = _best_split(Gc, Hc, l2, min_hess)
            if not np.isfinite(gain):  # no valid split: both leaves the same
                rc, bc = 0, n_bins - 1
            fc = F[rc]
            node.append((fc, bc))
            go = Xb[idx, fc] > bc
            for part in (idx[~go], idx[go]):
                leaves.append((part, -lr * g[part].sum() / (h[part].sum() + l2)))
        for j, (f, b) in enumerate(node):
            feat[t, j] = f
            thr[t, j] = edges[f, b] if b < n_bins - 1 else np.inf
        for j, (part, v) in enumerate(leaves):
            leaf[t, j] = v
            score[part] += v
    return {"feat": feat, "thr": thr, "leaf": leaf, "base": base}


def predict_trees(X, feat, thr, leaf, base) -> np.ndarray:
    """Margin of every row of ``X`` (``(N,)`` float64)."""
    X = np.asarray(X, np.float32)
    n = len(X)
    if n == 0 or len(feat) == 0:
        return np.full(n, float(base))
    rows = np.arange(n)[:, None]
    go = X[rows, feat[None, :, 0]] > thr[None, :, 0]
    f2 = np.where(go, feat[None, :, 2], feat[None, :, 1])
    t2 = np.where(go, thr[None, :, 2], thr[None, :, 1])
    go2 = X[rows, f2] > t2
    li = 2 * go.astype(np.int64) + go2
    vals = leaf[np.arange(len(feat))[None, :], li]
    return float(base) + vals.sum(axis=1, dtype=np.float64)


__all__ = ["fit_trees", "predict_trees", "quantile_edges", "quantise"]
