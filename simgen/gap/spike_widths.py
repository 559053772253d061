"""The spike bases of the photo-pair starburst's selection (:func:`spike_grid`), the selection
of wide spikes on the part of the excess that keeps them (:func:`wide_selection`) and a width
per spike (:func:`per_spike_widths`); the fit itself is :func:`simgen.gap.streaks.
fit_source_spikes`, whose module docstring states the physics (diffraction spikes of straight
aperture edges; Goodman, *Introduction to Fourier Optics*, 3rd ed., sec. 4.2-4.4).

Why wide spikes are selected on their own part and why each spike has its own width: a spike
of an extended source is the source convolved with the aperture's thin-spike pattern (the image
of an incoherent extended source is its radiance convolved with the point-spread function,
Goodman sec. 6.1), so it is as wide as the source seen across it: a lamp's unclipped halo, or
a source out of the frame, gives a bar several pixels wide, while a small glint in the same
photo gives a ray under 2 px. The thin part (the excess less its 5 px median) keeps 7-39 % of
such a bar's peak, so a bar that is not also a line there never becomes a candidate of the
selection on the thin part; and one width for all spikes makes the thin rays as wide as the
bars (or the bars as thin as the rays). Both are selected and fitted by the same rules as the
thin spikes: the BIC penalty per parameter (Schwarz, Ann. Stat. 6, 1978) and the two splits of
the fit tiles (:func:`simgen.gap.streaks._select`), and a spike's own width is one more
parameter, taken under the same BIC on the fit tiles' log gap.
"""

from __future__ import annotations

import numpy as np

from simgen.gap.spikes import CUT_SIGMA, R_CORE_PX, SCALES, _cross, _geometry, _profile, _projection

WIDE_TRIM = 2  # a wide spike is a line: without its 2 best segments it still lowers the SSE


def spike_grid(ys: np.ndarray, xs: np.ndarray, w: np.ndarray, cols: list, n: int,
               widths, falloffs, seg_px: float, core: np.ndarray | None = None):
    """Per candidate column of ``cols`` its ``core`` (the flat inner radius; ``core`` when
    given) and, over ``widths`` x ``falloffs``, the weighted sparse basis of the selection
    (:func:`simgen.gap.streaks._select`): ``(core, [(width, fall-off, B, support, segments,
    {})])`` (segments: ``along // seg_px``; the dict: the selection's per-basis sums, filled on
    first use). It depends on the emitters, the fit pixels and the weights only (not on the
    excess), so :func:`simgen.gap.streaks.fit_source_spikes` reuses it across the fits of one
    pair."""
    from scipy import sparse

    geo = [_geometry(ys.astype(float), xs.astype(float), e["centre"][0], e["centre"][1], a)
           for e, a in cols]
    # no extrapolation towards the source: a spike is flat from its emitter out to the nearest
    # fit pixel that sees it (within its FWHM at the widest grid width), never brighter inside
    # the basis is sparse: per column, the pixels ahead of its emitter (for a point emitter,
    # within the cut of the widest grid width) are the only ones it can light
    s_max = widths[-1] / 2.3548
    core_l, near = [], []
    for (al, ac), (e, a) in zip(geo, cols):
        pj = _projection(e, a)
        ok = al > 0
        if pj is None:
            ok &= np.abs(ac) < CUT_SIGMA * s_max
        idx = np.flatnonzero(ok)
        seen = _cross(ac[idx], s_max, pj) >= 0.5
        core_l.append(max(R_CORE_PX, float(al[idx][seen].min())) if seen.any() else R_CORE_PX)
        near.append((idx, pj))
    core = np.array(core_l) if core is None else core
    k_all = len(cols)
    grid = []  # (width, fall-off, weighted basis, support) over widths x falloffs
    for width in widths:
        s = width / 2.3548
        rows, vals, cnt, logal, segs = [], [], [], [], []
        for j, ((al, ac), (idx, pj)) in enumerate(zip(geo, near)):
            v = _cross(ac[idx], s, pj)
            nz = v != 0
            rows.append(idx[nz])
            vals.append(v[nz])
            cnt.append(int(nz.sum()))
            logal.append(np.log(np.maximum(al[idx[nz]], core[j])))
            segs.append((al[idx[nz]] // seg_px).astype(np.int64))
        rows, vals, logal, segs = (np.concatenate(x) if x else np.zeros(0)
                                   for x in (rows, vals, logal, segs))
        segs = segs.astype(np.int64)
        rows = rows.astype(np.int64)
        indptr = np.concatenate([[0], np.cumsum(cnt)]).astype(np.int64)
        support = np.bincount(np.repeat(np.arange(k_all), cnt), weights=vals >= 0.5,
                              minlength=k_all)
        for fall in falloffs:
            B = sparse.csc_matrix((vals * (np.exp(-fall * logal) * w[rows]), rows, indptr),
                                  shape=(n, k_all))
            grid.append((width, fall, B, support, segs, {}))
    return core, grid


def shifted_projection(e: dict, theta: float, cy: float, cx: float):
    """:func:`simgen.gap.spikes._projection` of ``e``'s pixels about the shifted origin
    ``(cy, cx)``."""
    if e.get("pixels") is None:
        return None
    py, px = e["pixels"]
    return _geometry(py, px, cy, cx, theta)[1]


def wide_selection(select, wgrid, wide_y, penalty, sig0, halves, halves_b, barred, n):
    """The wide spikes the selection on the thin part missed: for each basis of ``wgrid``
    (:func:`spike_grid` at the wide selection widths) the greedy selection ``select`` on
    ``wide_y(width)`` (the weighted part of the excess that keeps a spike of that width, less
    what the spikes already chosen add to it) with the same BIC penalty per parameter
    (``penalty``, scaled from the thin part's robust spread ``sig0`` to this target's) and the
    same splits; the columns ``barred`` (those chosen already, and the ones barred) stay out.
    Per width the fall-off of the lowest BIC; returns the amplitudes of every width's choice
    (the largest where two take one column; 0 for the others)."""
    best: dict = {}
    for width, _fall, B, support, segs, pre in wgrid:
        yw = wide_y(width)
        sig = 1.4826 * float(np.median(np.abs(yw - np.median(yw))))
        pen = penalty * (max(sig, 1e-9) / max(sig0, 1e-9)) ** 2  # BIC_FACTOR log(n) sig^2
        amp = select(B, yw, halves, pen, support, segs, halves_b, barred, pre, WIDE_TRIM,
                     True)
        k_on = int((amp > 0).sum())
        sse = float(((yw - B @ amp) ** 2).sum())
        bic = n * np.log(max(sse, 1e-300) / n) + 2 * k_on * np.log(n)
        if k_on and (width not in best or bic < best[width][0]):
            best[width] = (bic, amp)
    out = np.zeros(len(barred))
    for _, amp in best.values():
        out = np.maximum(out, amp)
    return out


def per_spike_widths(geo, proj, core, amps, width, fall, colour, w, target, lr, s0, sat,
                     halves, widths, p_log, sweeps: int = 2):
    """A width per kept spike (module docstring): from the common ``width``, each spike in
    turn takes the width of ``widths`` (its amplitude by least squares on ``target(width)``,
    the weighted part that keeps it, against the other spikes, then times the common scale of
    ``SCALES`` that fits best) that lowers the fit tiles' log gap most, if it lowers it by
    more than ``p_log`` (the BIC penalty of the extra parameter on that scale) and on both
    ``halves``; ``sweeps`` rounds over the spikes. Returns (widths per spike, amplitudes)."""
    k = len(amps)
    wds = np.full(k, float(width))
    amps = np.asarray(amps, float).copy()
    cols = [_profile(al, ac, width, fall, pj, c0) for (al, ac), pj, c0 in zip(geo, proj, core)]
    F = np.zeros(lr.shape[0])
    for a, c in zip(amps, cols):
        F += a * c
    tgt = {}

    def q_of(sel, f):
        return ((lr[sel] - np.log(np.clip(s0[sel] + f[:, None] * colour[None, :], 1e-12,
                                          sat))) ** 2).sum(axis=1)

    for _ in range(sweeps):
        moved = False
        for i in range(k):  # a spike the common width left at 0 may come back at its own
            rest = F - amps[i] * cols[i]
            best = None
            for wd in widths:
                if wd == wds[i]:
                    continue
                b = _profile(geo[i][0], geo[i][1], wd, fall, proj[i], core[i])
                sel = np.flatnonzero((b != 0) | (cols[i] != 0))
                if wd not in tgt:
                    tgt[wd] = target(wd)  # weighted, rows
                bw = b[sel] * w[sel]
                a = max(float(bw @ (tgt[wd][sel] - rest[sel] * w[sel])) / (float(bw @ bw)
                                                                          + 1e-30), 0.0)
                q_old = q_of(sel, F[sel])
                for ks in SCALES:
                    d = q_of(sel, rest[sel] + ks * a * b[sel]) - q_old
                    dh = np.array([d[halves[sel]].sum(), d[~halves[sel]].sum()])
                    if dh.sum() < -p_log and np.all(dh < 0) and \
                            (best is None or dh.sum() < best[0]):
                        best = (float(dh.sum()), wd, ks * a, b)
            if best is not None:
                _, wds[i], amps[i], cols[i] = best
                F = rest + amps[i] * cols[i]
                moved = True
        if not moved:
            break
    return wds, amps
