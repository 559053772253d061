"""The regions the render-noise rule is measured on (README, "Render noise"): a part's 3x3
interior, and its flat pixels. Shared by the tests and ``benchmarks/render_noise.py``."""

from __future__ import annotations

import numpy as np


def interior(mask: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood is inside ``mask`` (fully covered by one surface)."""
    m = mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            m &= np.roll(np.roll(mask, dy, 0), dx, 1)
    m[0, :] = m[-1, :] = m[:, 0] = m[:, -1] = False
    return m


def flat(mask: np.ndarray, yref: np.ndarray, sigma: float = 2.0,
         max_grad: float = 0.05) -> np.ndarray:
    """The flat pixels of a part: its 3x3 interior where the reference's luminance, smoothed
    inside the part (Gaussian, ``sigma`` px), changes by at most ``max_grad`` of itself per
    pixel: light-pool boundaries and shadow edges are not flat."""
    from scipy.ndimage import gaussian_filter

    num = gaussian_filter(np.where(mask, yref, 0.0), sigma)
    den = gaussian_filter(mask.astype(float), sigma)
    sm = num / np.maximum(den, 1e-9)
    gy, gx = np.gradient(sm)
    return interior(mask) & (np.hypot(gx, gy) <= max_grad * np.maximum(sm, 1e-12))


#: the mean rule (README, "Render noise"): a region's mean must be within ``MEAN_TOL`` of the
#: reference's where the reference's own relative standard error is at most ``MAX_REF_SE``
#: (a quarter of the tolerance: its error then moves the verdict by at most a quarter of the
#: bound); where it is larger the mean is not judged (n/a), and the SE is always reported
MEAN_TOL = 0.01
MAX_REF_SE = 0.0025
#: the noise rule: relative std between two independent renders on a flat region
MAX_NOISE = 0.02


def spatial_reference(desc, width: int, height: int, spp: int, seeds, variant: str) -> dict:
    """The reference the mean rule is judged against: ``len(seeds)`` independent renders at
    ``spp`` with the spatial light sampling and no denoiser (unbiased, checked against
    Mitsuba's own ``path`` integrator in ``tests/test_render_noise.py``, and about 10x less
    noisy per sample than it). ``Y``: the K luminance images (cd/m^2, glare + ambient), so that
    :func:`reference_stats` gives each region's mean and its standard error from the spread
    of the K independent region means."""
    from simgen.render.renderer import Y_WEIGHTS, render_description

    ys, fr = [], None
    for s in seeds:
        fr = render_description(desc, width, height, spp, int(s), 0, variant, denoiser="none",
                                light_sampling="spatial", groups_to_render=("glare", "ambient"))
        ys.append((fr.glare_scene() @ Y_WEIGHTS).astype(np.float64))
    return {"Y": np.stack(ys), "part_index": fr.part_index, "names": list(fr.part_names)}


def reference_stats(ys: np.ndarray, mask: np.ndarray) -> tuple:
    """(mean, relative standard error) over the pixels ``mask`` of the K independent
    reference renders ``ys`` (K x H x W): the mean of the K region means, and the std of those
    means (ddof 1) over sqrt(K), relative to the mean. (nan, nan) for an empty region or K < 2."""
    if ys.shape[0] < 2 or not mask.any():
        return float("nan"), float("nan")
    means = ys[:, mask].mean(axis=1)
    m = float(means.mean())
    return m, float(means.std(ddof=1) / np.sqrt(len(means)) / m) if m > 0 else float("nan")


def judge_mean(mean: float, ref_mean: float, ref_se: float) -> bool | None:
    """The mean rule: True / False where the reference can judge it (``ref_se`` <=
    ``MAX_REF_SE``), None (n/a) where it cannot."""
    if not np.isfinite(ref_se) or ref_se > MAX_REF_SE or not ref_mean > 0:
        return None
    return bool(abs(mean / ref_mean - 1.0) <= MEAN_TOL)


#: :func:`noise_interval`'s block size (px): the residual noise after the denoiser is
#: correlated over a few pixels (on the demo scenes a Gaussian blur of sigma 2-4 px of the
#: difference of two renders only halves it; README, "Render noise"), so single pixels are not
#: independent draws and a per-pixel bootstrap would give too narrow an interval
NOISE_BLOCK_PX = 8


def noise_interval(ya: np.ndarray, yb: np.ndarray, mask: np.ndarray,
                   block: int = NOISE_BLOCK_PX, n_boot: int = 2000, level: float = 0.95,
                   seed: int = 0) -> tuple:
    """The relative noise between two independent renders on ``mask``,
    ``sqrt(mean((ya - yb)^2) / 2) / mean((ya + yb) / 2)`` (the rule's statistic), and its
    ``level`` confidence interval: (estimate, low, high). The interval is a percentile
    bootstrap (Efron & Tibshirani, *An Introduction to the Bootstrap*, 1993, ch. 13) over
    ``block`` x ``block`` px tiles of the image resampled with replacement (the block
    bootstrap for spatially dependent data: Kuensch, *The jackknife and the bootstrap for
    general stationary observations*, Ann. Statist. 17(3), 1989), each tile carrying its
    masked pixels' sums. Fewer than 2 tiles, or an empty mask: the estimate alone, with
    (nan, nan): no interval from nothing.

    ``ya`` and ``yb`` may also be K x H x W stacks: K independent pairs of renders (each
    render its own seed). The statistic is then pooled over the pairs, ``sqrt(mean_k,p (ya -
    yb)^2 / 2) / mean_k,p (ya + yb) / 2``, and the bootstrap resamples the (pair, tile) cells,
    which are independent across pairs: more pairs narrow the interval where a few tiles of one
    pair dominate (a firefly that OIDN keeps)."""
    m = np.asarray(mask, bool)
    if not m.any():
        return float("nan"), float("nan"), float("nan")
    ya, yb = np.asarray(ya, np.float64), np.asarray(yb, np.float64)
    if ya.ndim == 2:
        ya, yb = ya[None], yb[None]
    if ya.shape != yb.shape or ya.shape[1:] != m.shape:
        raise ValueError(f"noise_interval: renders {ya.shape} / {yb.shape}, mask {m.shape}")
    k = ya.shape[0]
    ya, yb = ya[:, m].ravel(), yb[:, m].ravel()   # pair-major
    d2, s = (ya - yb) ** 2 / 2, (ya + yb) / 2
    est = float(np.sqrt(d2.mean()) / s.mean()) if s.mean() > 0 else float("nan")
    yy, xx = np.nonzero(m)
    tile = (yy // block) * (m.shape[1] // block + 1) + xx // block
    _, inv = np.unique(tile, return_inverse=True)
    nt = int(inv.max()) + 1
    inv = (np.arange(k)[:, None] * nt + inv[None]).ravel()   # (pair, tile) cells
    n = np.bincount(inv).astype(np.float64)
    if len(n) < 2 or not np.isfinite(est):
        return est, float("nan"), float("nan")
    D, S = np.bincount(inv, d2), np.bincount(inv, s)
    pick = np.random.default_rng(seed).integers(0, len(n), (n_boot, len(n)))
    nb = n[pick].sum(1)
    bs = np.sqrt(D[pick].sum(1) / nb) / np.maximum(S[pick].sum(1) / nb, 1e-300)
    lo, hi = np.percentile(bs, [50 * (1 - level), 50 * (1 + level)])
    return est, float(lo), float(hi)
