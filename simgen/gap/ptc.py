"""Gain and read-noise mismatch from the noise-versus-signal statistics of flat regions
(photon transfer).

The photon-transfer relation of a linear camera (EMVA 1288 Release 4.0, 2021, eq. (9); Janesick,
*Photon Transfer*, SPIE 2007, ch. 4) is ``sigma_y^2 = K^2 sigma_d^2 + K mu_y`` (DN above black;
quantisation and PRNU aside): the slope of the temporal variance against the mean is the
conversion gain ``K``, the intercept the dark (read) noise. Fitting the simulator's ``K`` and read
noise to a real capture's statistics therefore needs no calibration shots, only *flat* regions:
tiles where the noise-free simulation is nearly constant, so their spread is noise, not scene.
PRNU adds ``(prnu mu_y)^2`` to a tile's spatial variance, a small bend at high signal that a
line through both captures absorbs alike.

The CFA, demosaicing and white balance change those statistics (demosaicing averages noise),
so the real capture is not compared with the EMVA prediction but with **noisy captures of the
simulator itself processed the same way** (pooled) (:meth:`simgen.gap.diagnose.GapProblem.noise_draws`),
on the same tiles: with a real gain ``g K`` and ``sigma_x`` electrons of extra read noise the
real slope is ``g`` times the simulated one and the real intercept ``g^2 (a_sim + (K sigma_x)^2
c)``, ``c`` the share of read-noise variance the pipeline keeps (measured as ``a_sim / (K
sigma_d)^2``). Hence ``gain_ratio = b_real / b_sim`` and ``read_noise_e = sqrt(max(0,
a_real / g^2 - a_sim) / c) / K``, the parameters of the registry effect ``noise_mismatch``.
Intervals: percentile bootstrap over the tiles (``BOOT`` resamples), widened in quadrature by
the spread between the estimates from two independent simulated draws (the bootstrap holds the
draws fixed).
"""

from __future__ import annotations

import numpy as np

TILE = 6  # tile side (pixels)
FLAT_SIGMA = 2.0  # a tile is flat when the noise-free simulation varies by < 2 noise sigmas
BOOT = 200
TRIM = 6.0  # tiles this many robust sigmas above the line are dropped


def tile_stats(img: np.ndarray, sim: np.ndarray, sat: float, sigma, tile: int = TILE):
    """Per flat tile and channel: the mean of ``img`` and its variance about the simulation's
    shape scaled to that mean;
    flat: the range of ``sim`` over the tile below ``FLAT_SIGMA`` times ``sigma(mean)`` (the
    expected temporal noise), unsaturated and no pixel clipped at 0 (the clip truncates the
    noise of dark tiles). Returns
    ``(means, variances, tile_index)`` (1-D arrays; the index names the tile and channel)."""
    H, W = img.shape[:2]
    h, w = H // tile, W // tile
    def blocks(a):
        return a[:h * tile, :w * tile].reshape(h, tile, w, tile, -1).transpose(0, 2, 4, 1, 3) \
            .reshape(h, w, a.shape[2], tile * tile)
    bi, bs = blocks(img.astype(np.float64)), blocks(sim.astype(np.float64))
    smean = bs.mean(axis=3)
    flat = ((bs.max(axis=3) - bs.min(axis=3)) < FLAT_SIGMA * sigma(smean)) & \
        (smean > 0) & (bi.max(axis=3) < 0.95 * sat) & (bi.min(axis=3) > 0)
    imean = bi.mean(axis=3)
    # spread about the simulation's (scaled) shape: what little structure a flat tile has goes
    resid = bi - bs * (imean / np.maximum(smean, 1e-12))[..., None]
    mu = imean[flat]
    var = resid.var(axis=3, ddof=1)[flat]
    return mu, var, np.flatnonzero(flat.ravel())


def _line(mu: np.ndarray, var: np.ndarray) -> tuple[float, float]:
    """Least squares ``var = a + b mu`` over the tiles, after dropping those more than
    ``TRIM`` robust sigmas above a first fit (a little structure slipped in). Plain means, not
    medians: a tile variance is chi-square distributed, and its median is biased low by a
    factor that depends on the (demosaicing-reduced) degrees of freedom."""
    b, a = np.polyfit(mu, var, 1)
    r = var - (a + b * mu)
    s = 1.4826 * np.median(np.abs(r - np.median(r)))
    keep = r < TRIM * s if s > 0 else np.ones(mu.size, bool)
    if keep.sum() >= 10:
        b, a = np.polyfit(mu[keep], var[keep], 1)
    return float(a), float(b)


def compare_noise(prob, rng_seed: int = 0) -> dict:
    """Gain ratio and extra read noise of the real capture of ``prob`` (a
    :class:`~simgen.gap.diagnose.GapProblem`) against its simulator (module docstring); n/a
    (``None``) with a ``reason`` where there are too few flat tiles or no signal range."""
    s = prob.camera.profile.sensor
    K = s.conversion_gain_dn_per_e
    mu_r, var_r, idx_r = tile_stats(prob.real, prob.base_sim, prob.sat, prob.noise_sigma)
    sims = [tile_stats(d, prob.base_sim, prob.sat, prob.noise_sigma) for d in prob.noise_draws()]
    common = idx_r
    for _, _, idx_s in sims:
        common = np.intersect1d(common, idx_s)
    out = {"method": "photon transfer on flat tiles, real vs a simulated noisy capture",
           "tiles": int(common.size), "gain_ratio": None, "gain_ratio_ci": None,
           "read_noise_e": None, "read_noise_e_ci": None}
    if common.size < 30 or np.ptp(mu_r) <= 0:
        out["reason"] = f"only {common.size} flat tiles"
        return out
    sel_r = np.isin(idx_r, common)
    mr, vr = mu_r[sel_r], var_r[sel_r]
    # the simulated side: every noise draw's tiles, pooled (aligned with the real ones)
    ms = np.stack([m[np.isin(i, common)] for m, _, i in sims])
    vs = np.stack([v[np.isin(i, common)] for _, v, i in sims])
    read_var = (K * s.read_noise_e) ** 2 + (K * s.dsnu_e) ** 2

    def estimate(ii, draws=slice(None)):
        a_s, b_s = _line(ms[draws, ii].ravel(), vs[draws, ii].ravel())
        a_r, b_r = _line(mr[ii], vr[ii])
        if b_s <= 0:
            return np.nan, np.nan
        g = b_r / b_s
        c = a_s / read_var if read_var > 0 else 1.0
        c = min(max(c, 0.05), 1.0)
        extra = max(0.0, a_r / max(g * g, 1e-12) - a_s) / c
        return g, float(np.sqrt(extra) / K)

    g, rn = estimate(np.arange(mr.size))
    rng = np.random.default_rng(rng_seed)
    boots = np.array([estimate(rng.integers(0, mr.size, mr.size)) for _ in range(BOOT)])
    ok = np.isfinite(boots).all(axis=1)
    if not np.isfinite(g) or ok.sum() < BOOT // 2:
        out["reason"] = "no positive slope of variance against mean in the simulation"
        return out
    lo, hi = np.percentile(boots[ok], [2.5, 97.5], axis=0)
    if ms.shape[0] >= 2:
        # the tile bootstrap holds the simulated draws' realisation fixed; the spread between
        # two draws' estimates measures that part (sd of their pooled mean ~ |e0 - e1| / 2)
        e = np.array([estimate(np.arange(mr.size), k) for k in range(2)])
        centre = np.array([g, rn])
        half = np.sqrt(((hi - lo) / 2) ** 2 + (1.96 * np.abs(e[0] - e[1]) / 2) ** 2)
        lo, hi = centre - half, centre + half
        lo[1] = max(lo[1], 0.0)
    out.update(gain_ratio=float(g), gain_ratio_ci=[float(lo[0]), float(hi[0])],
               read_noise_e=float(rn), read_noise_e_ci=[float(lo[1]), float(hi[1])],
               mismatch=bool(not (lo[0] <= 1.0 <= hi[0]) or lo[1] > 0))
    return out
