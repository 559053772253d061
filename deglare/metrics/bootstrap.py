"""Paired percentile bootstrap (Efron and Tibshirani, "An introduction to the bootstrap", 1993,
ch. 13) of the difference of a statistic between two methods scored on the same units.

A *statistic* is a function ``stat(units, W) -> (B,)``: ``units`` is a list of per-unit payloads
(one capture's metric value, one capture's detection matches, one frame's CLEAR MOT counts) and
``W`` a ``B x n`` matrix of non-negative unit weights, one row per replicate; ``W`` of ones is
the original sample, a row of multinomial counts a resample with replacement. Every statistic of
the scorer is written this way (a weighted mean, a ratio of weighted sums, an AP of weighted
detections), so a pooled metric such as AP or MOTA is recomputed on each resample exactly as on
the original data.

:func:`paired_bootstrap` draws one set of resamples and evaluates both methods on it (the units
are paired: unit ``i`` of ``a`` and of ``b`` is the same capture or frame), giving the
difference ``stat(a) - stat(b)`` and its 95 % interval: the 2.5th and 97.5th percentiles of the
replicate differences, as order statistics (no interpolation, so infinite values stay exact).
"""

from __future__ import annotations

import math
import zlib

import numpy as np

N_BOOT = 1000
CONFIDENCE = 0.95


def cell_seed(seed: int, *key) -> int:
    """A seed for one comparison, from ``seed`` and a key (stable across runs and orders)."""
    return zlib.crc32("|".join([str(seed), *map(str, key)]).encode()) & 0x7FFFFFFF


def resample_weights(n: int, n_boot: int, rng) -> np.ndarray:
    """``n_boot x n`` multinomial counts: how often each of ``n`` units is drawn in each of
    ``n_boot`` resamples of size ``n`` with replacement."""
    idx = rng.integers(0, n, size=(n_boot, n))
    w = np.zeros((n_boot, n))
    for b in range(n_boot):
        w[b] = np.bincount(idx[b], minlength=n)
    return w


def percentile_interval(values, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The central ``confidence`` interval of ``values`` by order statistics (NaN ignored)."""
    v = np.sort(np.asarray(values, np.float64)[~np.isnan(np.asarray(values, np.float64))])
    if v.size == 0:
        return math.nan, math.nan
    a = (1.0 - confidence) / 2.0
    lo = v[int(math.floor(a * v.size))]
    hi = v[min(v.size - 1, int(math.ceil((1.0 - a) * v.size)) - 1)]
    return float(lo), float(hi)


def mean_stat(units, w) -> np.ndarray:
    """Weighted mean of scalar units."""
    v = np.asarray(units, np.float64)
    with np.errstate(invalid="ignore"):
        return (w * v[None, :]).sum(axis=1) / w.sum(axis=1)


def ratio_stat(num_key: str, den_key: str):
    """``sum(w * num) / sum(w * den)`` of dict units (``nan`` where the denominator is 0)."""

    def stat(units, w):
        num = np.asarray([u[num_key] for u in units], np.float64)
        den = np.asarray([u[den_key] for u in units], np.float64)
        n, d = w @ num, w @ den
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(d > 0, n / np.where(d > 0, d, 1.0), np.nan)

    return stat


def paired_bootstrap(stat, units_a, units_b, n_boot: int = N_BOOT, seed: int = 0,
                     confidence: float = CONFIDENCE) -> dict:
    """``stat(a) - stat(b)`` on paired units with its bootstrap interval.

    Returns ``{"value", "baseline", "diff", "ci95": [lo, hi], "n", "n_boot"}``; ``n_boot`` counts
    the replicates where both statistics are defined (a resample can lose every object of a
    class). ``diff`` and the interval are NaN when either statistic is undefined on the data.
    """
    n = len(units_a)
    if n != len(units_b):
        raise ValueError(f"paired_bootstrap: {n} units against {len(units_b)}")
    out = {"value": math.nan, "baseline": math.nan, "diff": math.nan,
           "ci95": [math.nan, math.nan], "n": n, "n_boot": 0}
    if n == 0:
        return out
    ones = np.ones((1, n))
    va, vb = float(stat(units_a, ones)[0]), float(stat(units_b, ones)[0])
    out.update(value=va, baseline=vb)
    if math.isnan(va) or math.isnan(vb):
        return out
    out["diff"] = _sub(va, vb)
    rng = np.random.default_rng(seed)
    w = resample_weights(n, n_boot, rng)
    with np.errstate(invalid="ignore"):
        d = np.asarray(stat(units_a, w), np.float64) - np.asarray(stat(units_b, w), np.float64)
    if va == vb and not np.isfinite(va):  # inf - inf: both exact everywhere
        d = np.where(np.isnan(d), 0.0, d)
    ok = ~np.isnan(d)
    out["n_boot"] = int(ok.sum())
    out["ci95"] = list(percentile_interval(d[ok], confidence))
    return out


def _sub(a: float, b: float) -> float:
    if a == b:
        return 0.0
    return a - b


def call(result: dict, higher_is_better: bool, min_units: int = 3) -> str:
    """``up`` / ``down`` when the interval excludes 0 (better / worse), ``level`` when it contains
    0, ``n/a`` when the difference is undefined or rests on fewer than ``min_units`` units."""
    lo, hi = result["ci95"]
    if result["n"] < min_units or math.isnan(lo) or math.isnan(hi):
        return "n/a"
    if lo > 0:
        return "up" if higher_is_better else "down"
    if hi < 0:
        return "down" if higher_is_better else "up"
    return "level"
