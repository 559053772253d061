"""Where a gap lies and what structure it has: breakdowns of the residual between a real capture
and its simulation (:class:`simgen.gap.diagnose.GapProblem`) into bins of distance from the
sources, azimuth around the brightest source, signal level, image region, rows, columns and
channels. The functions take the problem as their first argument."""

from __future__ import annotations

import math

import numpy as np

STRUCTURE_SHARE = 0.2  # a structure is reported when it carries this share of the excess


def _bin_shares(sq: np.ndarray, labels: np.ndarray, names: list[str]) -> list[dict]:
    total = sq.sum()
    n = labels.size
    out = []
    for i, name in enumerate(names):
        sel = labels == i
        cnt = int(sel.sum())
        if cnt == 0:
            continue
        share = float(sq[sel].sum() / total) if total > 0 else 0.0
        frac = cnt / n
        out.append({"bin": name, "pixels": cnt, "share_of_gap": share,
                    "concentration": share / frac if frac > 0 else 0.0,
                    "rms_log": float(np.sqrt(sq[sel].mean()))})
    return out



def localise(prob, sim: np.ndarray) -> dict:
    """Where the residual gap of ``sim`` against the real capture of problem ``prob`` (a
    :class:`simgen.gap.diagnose.GapProblem`) lies: its share and concentration per bin of each
    breakdown (distance from the sources, azimuth, signal level, image region)."""
    from scipy import ndimage

    d = prob.residual(sim)
    m = prob.mask
    sq = d**2
    H, W = m.shape[:2]
    pix = m.any(axis=2)
    sq_pix = np.where(m, sq, 0).sum(axis=2) / np.maximum(m.sum(axis=2), 1)
    out = {}
    if prob.sources.any():
        dist = ndimage.distance_transform_edt(~prob.sources)
        edges = [0, 4, 16, 64, 256, math.inf]
        names = [f"{a}-{b} px" if b != math.inf else f">{a} px" for a, b in zip(edges, edges[1:])]
        lab = np.digitize(dist, edges[1:-1])
        out["distance_from_sources"] = _bin_shares(sq_pix[pix], lab[pix], names)
        # azimuthal structure around the brightest source (spikes, ghosts)
        cy, cx = ndimage.center_of_mass(prob.sources)
        yy, xx = np.mgrid[:H, :W]
        phi = np.mod(np.degrees(np.arctan2(yy - cy, xx - cx)), 360)
        ring = pix & (dist > 4)
        nb = 24
        lab_a = (phi // (360 / nb)).astype(int)
        az = _bin_shares(sq_pix[ring], lab_a[ring], [f"{i * 15}-{i * 15 + 15} deg"
                                                     for i in range(nb)])
        rms = np.array([a["rms_log"] for a in az]) if az else np.zeros(1)
        out["azimuthal_anisotropy"] = float(rms.std() / (rms.mean() + 1e-12))
    lvl = np.log10(np.clip(sim.mean(axis=2), 1e-6, None))
    q = np.quantile(lvl[pix], [0.25, 0.5, 0.75]) if pix.any() else [0, 0, 0]
    lab = np.digitize(lvl, q)
    out["signal_level"] = _bin_shares(sq_pix[pix], lab[pix],
                                      ["darkest 25 %", "25-50 %", "50-75 %", "brightest 25 %"])
    gy = np.minimum((np.arange(H) * 3) // H, 2)[:, None]
    gx = np.minimum((np.arange(W) * 3) // W, 2)[None, :]
    lab = (gy * 3 + gx)
    rows, cols = ("top", "middle", "bottom"), ("left", "centre", "right")
    out["region"] = _bin_shares(sq_pix[pix], lab[pix], [f"{r}-{c}" for r in rows for c in cols])
    chans = []
    for c, name in enumerate("RGB"):
        mc = m[:, :, c]
        chans.append({"channel": name, "rms_log": float(np.sqrt(sq[:, :, c][mc].mean()))
                      if mc.any() else 0.0,
                      "mean_log_ratio": float(d[:, :, c][mc].mean()) if mc.any() else 0.0})
    out["channel"] = chans
    out["mean_log_ratio"] = float(d[m].mean())
    # the most concentrated bin across the breakdowns: "where the gap lies"
    best = None
    for key in ("distance_from_sources", "signal_level", "region"):
        for b in out.get(key, []):
            if b["share_of_gap"] >= 0.1 and (best is None or b["concentration"] >
                                             best[1]["concentration"]):
                best = (key, b)
    out["summary"] = ({"breakdown": best[0], **best[1]} if best else None)
    return out

def structure(prob, sim: np.ndarray) -> dict:
    """What kind of structure the remaining excess has: for each labelling of the samples
    (rows, columns, channels, radius from the image centre, azimuth around the brightest
    source, distance from the sources, signal level) the share of the excess squared
    residual ``sum(d^2 - n^2)`` carried by the bin means of ``d`` (between-bin sum of
    squares, less its expectation under noise). ``signal_dependent_variance`` is the share
    of the excess whose variance (not mean) grows with the signal (a gain or read-noise
    mismatch). Kinds carrying at least ``STRUCTURE_SHARE`` are listed in ``kinds``."""
    from scipy import ndimage

    m = prob.mask
    d = prob.residual(sim)
    n2 = prob.noise_sq(sim)
    total = float(np.where(m, d * d - n2, 0.0).sum())
    H, W = m.shape[:2]
    yy, xx = np.mgrid[:H, :W]
    labels = {"row": yy, "column": xx}
    r = np.hypot(yy - (H - 1) / 2, xx - (W - 1) / 2)
    labels["radial"] = np.minimum((r / (r.max() + 1e-9) * 12).astype(int), 11)
    if prob.sources.any():
        dist = ndimage.distance_transform_edt(~prob.sources)
        labels["source_distance"] = np.digitize(dist, [2, 4, 8, 16, 32, 64, 128, 256])
        lab, nl = ndimage.label(prob.sources)
        sizes = ndimage.sum(np.ones_like(dist), lab, index=np.arange(1, nl + 1))
        cy, cx = ndimage.center_of_mass(lab == int(np.argmax(sizes)) + 1)
        phi = np.mod(np.arctan2(yy - cy, xx - cx), 2 * np.pi)
        labels["azimuthal"] = np.minimum((phi / (2 * np.pi) * 24).astype(int), 23)
    lvl = np.log10(np.clip(prob.base_sim.mean(axis=2), 1e-6, None))
    pix = m.any(axis=2)
    qs = np.quantile(lvl[pix], np.linspace(0, 1, 9)[1:-1]) if pix.any() else []
    labels["signal"] = np.digitize(lvl, qs)
    out = {"excess_sum": total}
    if total <= 0:
        return {**out, "kinds": [], "shares": {}}
    shares = {}
    dm = np.where(m, d, 0.0)
    for key, lab in labels.items():
        L = np.repeat(lab[:, :, None], 3, axis=2)[m].ravel()
        v = dm[m].ravel()
        cnt = np.bincount(L)
        s = np.bincount(L, weights=v)
        nn = np.bincount(L, weights=n2[m].ravel())
        ok = cnt > 0
        between = (s[ok] ** 2 / cnt[ok]).sum()
        # under pure noise each bin mean carries ~ its mean noise variance
        between -= (nn[ok] / cnt[ok]).sum()
        shares[key] = float(min(max(between, 0.0) / total, 1.0))
    ch = []
    for c in range(3):
        mc = m[:, :, c]
        ch.append(float(np.where(mc, d[:, :, c] ** 2 - n2[:, :, c], 0).sum()))
    tot_c = sum(max(v, 0) for v in ch)
    shares["channel"] = float(max(ch) / tot_c - 1 / 3) * 1.5 if tot_c > 0 else 0.0
    # signal-dependent variance: excess of d^2 over n^2 that rises with the signal level
    L = np.repeat(labels["signal"][:, :, None], 3, axis=2)[m].ravel()
    ex = (d * d - n2)[m].ravel()
    cnt = np.bincount(L)
    per = np.bincount(L, weights=ex) / np.maximum(cnt, 1)
    mean_part = np.bincount(L, weights=dm[m].ravel()) / np.maximum(cnt, 1)
    var_ex = per - mean_part**2
    shares["signal_dependent_variance"] = float(
        max(0.0, np.corrcoef(np.arange(len(var_ex)), var_ex)[0, 1]) if len(var_ex) > 2
        and var_ex.std() > 0 else 0.0) * float(max(0.0, (var_ex * cnt).sum() / total))
    out["shares"] = shares
    out["kinds"] = [k for k, v in sorted(shares.items(), key=lambda kv: -kv[1])
                    if v >= STRUCTURE_SHARE]
    out["channel_excess"] = dict(zip("RGB", ch))
    return out

