"""Saturated footprints of spa (step 2 of Algorithm 1 of Alam, Kaleem and Kelouwani (2024)):
connected components, their nested layers and block summaries for the glare sums.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from deglare.methods.spa.glare import _basis_column


def _components(sat: np.ndarray, max_components: int):
    """Label 8-connected components: ``(labels, groups, counts)``, the groups a list of (label
    ids, merged?) largest first, ``counts`` the pixel count of each label (index 0: the other
    pixels)."""
    labels, n = ndimage.label(sat, structure=np.ones((3, 3), bool))
    counts = np.bincount(labels.ravel(), minlength=n + 1)
    areas = counts[1:]
    order = np.argsort(-areas, kind="stable") + 1
    if n <= max_components:
        return labels, [([int(k)], False) for k in order], counts
    own = [([int(k)], False) for k in order[:max_components - 1]]
    return labels, own + [([int(k) for k in order[max_components - 1:]], True)], counts


def _aggregate(fy, fx, block):
    """Footprint pixels summed into ``block x block`` tiles at their (rounded) centroids."""
    if block <= 1:
        return fy, fx, np.ones(fy.size)
    key = (fy // block) * 1_000_003 + (fx // block)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    cy = np.bincount(inv, weights=fy) / cnt
    cx = np.bincount(inv, weights=fx) / cnt
    return np.rint(cy).astype(np.int64), np.rint(cx).astype(np.int64), cnt.astype(np.float64)


NEAR_FACTOR = 20  # points closer than NEAR_FACTOR * block to a footprint are summed exactly


@dataclass
class _Footprint:
    """Pixels of one saturated component (or of the merged group) and their block summary."""

    fy: np.ndarray
    fx: np.ndarray
    block: int
    exact_near: bool = True

    def __post_init__(self):
        self.by, self.bx, self.bw = _aggregate(self.fy, self.fx, self.block)
        self.box = (self.fy.min(), self.fy.max(), self.fx.min(), self.fx.max())

    def glare_at(self, py, px, kern):
        """``(g * 1[F])(p)`` at points ``p``: exact near the footprint, by blocks far away."""
        if self.block <= 1:
            return _basis_column(py, px, self.fy, self.fx, np.ones(self.fy.size), kern)
        if not self.exact_near:
            return _basis_column(py, px, self.by, self.bx, self.bw, kern)
        y0, y1, x0, x1 = self.box
        d = np.hypot(np.maximum(np.maximum(y0 - py, py - y1), 0),
                     np.maximum(np.maximum(x0 - px, px - x1), 0))
        near = d < NEAR_FACTOR * self.block
        out = np.empty(py.size, dtype=np.float64)
        out[near] = _basis_column(py[near], px[near], self.fy, self.fx, np.ones(self.fy.size),
                                  kern)
        out[~near] = _basis_column(py[~near], px[~near], self.by, self.bx, self.bw, kern)
        return out

    def near_pairs(self, py, px) -> int:
        if self.block <= 1 or not self.exact_near:
            return self.fy.size * py.size if self.block <= 1 else self.by.size * py.size
        y0, y1, x0, x1 = self.box
        d = np.hypot(np.maximum(np.maximum(y0 - py, py - y1), 0),
                     np.maximum(np.maximum(x0 - px, px - x1), 0))
        nn = int((d < NEAR_FACTOR * self.block).sum())
        return nn * self.fy.size + (py.size - nn) * self.by.size


def _layers(labels, k, slc, max_layers):
    """Nested layers of component ``k``: shells (disjoint pixel sets) and thresholds."""
    sub = labels[slc] == k
    dist = ndimage.distance_transform_edt(np.pad(sub, 1))[1:-1, 1:-1] - 1.0
    iy, ix = np.nonzero(sub)
    d = dist[iy, ix]
    thr = [0.0]
    while len(thr) < max_layers and (2.0 ** (len(thr) - 1)) <= d.max():
        thr.append(2.0 ** (len(thr) - 1))
    edges = np.asarray(thr + [np.inf])
    shell = np.searchsorted(edges, d, side="right") - 1
    y0, x0 = slc[0].start, slc[1].start
    shells = [(iy[shell == j] + y0, ix[shell == j] + x0) for j in range(len(thr))]
    j = int(np.argmax(d))
    return thr, shells, (int(iy[j] + y0), int(ix[j] + x0))
