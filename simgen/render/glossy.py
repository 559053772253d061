"""The emitter choice at glossy vertices of the spatial light sampling (:mod:`simgen.render.lights`).

The spatial choice ``p_j(x)`` follows each emitter's illuminance at the shading point's grid cell.
That is what a diffuse surface reflects, but not a glossy one. A glossy coat reflects the few
emitters near its mirror direction many times more than its diffuse base reflects all the
others. On the night road's oncoming car (windows: ``plastic``, alpha 0.05; README "Render
noise") 84 % of the glare group's light on the windows' flat pixels came from the next-event
estimate at the window itself (measured without the denoiser, 200x112, 8 spp, 8 seeds). Within
that, the bus's two headlamps, 47 m away and mirrored in the windows, gave 27 % of the mean and
nearly all the variance: per pixel 208 % of the mean, the windows' region mean 25 %. Their
``p_j`` in that cell is 0.009 each, against 0.85 for the street lamp 9 m away. A pixel picks them
0.3 times in its 32 estimates, and each pick is a firefly. After the part-mean matching the
whole part's level then moves with the few picks.

So at a vertex whose BSDF has a glossy lobe (``GlossyReflection``; in the light groups of
``lights.GLOSSY_SELECTION``, in scenes with ``render.glossy_selection`` on: both demo scenes,
README "Render noise") the emitter is
drawn from a defensive mixture (Hesterberg 1995, "Weighted average importance sampling and
defensive mixture distributions", Technometrics 37(2)) of the spatial choice and a
BSDF-weighted one:

    p'_j(x) = G p_j(x) + (1 - G) q_j(x) / B(x),   B = sum_k q_k,   q_j = b_j(x) s_j(c),

with ``G = DEFENSIVE`` and ``s_j = p_j - EPS g_j`` the cell's illuminance share of emitter ``j``
(:func:`simgen.render.lights.grid_pmf` without its global part). ``b_j`` is the BSDF's
``f cos`` (summed over the channels) towards the point of the emitter's bounding cone nearest the
mirror direction. That cone has the emitter's centre and bounding radius, so the direction is the
mirror direction itself where the cone contains it. ``b_j`` is multiplied by the emitter's own
bound at ``x``: a planar emitter's front half-space widened by its angular radius, or a spot's
cone. This is a light bound in the sense of the many-light importance of Conty Estevez & Kulla
2018, "Importance sampling of many lights with adaptive tree splitting" (PACMCGIT 1(2)), and of
PBRT 4th ed. 12.6.3, evaluated per emitter instead of per tree node. Where ``B = 0`` the choice is
the spatial one.

The draw inverts the cumulative distribution of ``q`` at the sample's uniform (rescaled to the
branch the sample took): two passes over the emitters that are on, the first for ``B``, the
second for the first emitter whose cumulative ``q`` passes ``u B``. The choice is monotone in
``u``, so the multi-jittered light samples stay stratified over the emitters, as in the spatial
choice. A one-pass weighted reservoir (Chao 1982, Biometrika 69(3); one uniform rescaled at each
step) was tried first: it scatters each emitter's share of ``u`` over many small intervals and
loses that stratification. Tunnel, forced on, 400x225, 8 spp, after the denoiser: bus body /
car05 body / car05 windows 1.73 / 1.82 / 2.24 % with the reservoir, 1.69 / 1.45 / 2.03 % with
this draw, 1.02 / 1.32 / 1.56 % without the glossy choice (at the glare group's spp). At the
demo's 4 x glare spp, in the glare group only (as the recipe sets it), the tunnel's car02
body goes 5.16 -> 2.62 % and car05's windows 1.68 -> 1.25 % (README, "Render noise"; the
earlier "same on or off" had the choice forced on in the ambient group too, where it raised
car05's windows' ambient noise 3.4 -> 9.3 % before the denoiser).
**Box bound** (``BOX_BOUND``): for a planar area emitter ``b_j`` is taken instead towards the
point of its axis-aligned box nearest the mirror ray, where that ray meets the emitter's plane
(clamped to the box; the mirror direction itself where the ray hits the emitter), else over
the cone. A long strip (a luminaire row) has a bounding sphere that holds many mirror
directions its strip is far from, and the cone gave it its whole spatial share there
(``tests/test_glossy_light_selection.py``: a 16 m strip beside a mirrored far lamp, noise on the
highlight 2.36 -> 0.09); on the demo scenes' compact luminaires it changes nothing measurable.
Any ``q_j >= 0`` keeps the estimate unbiased (below).
The estimate divides by ``p'_j``, which is at least ``G p_j > 0`` wherever the spatial choice
could pick ``j``, so it stays unbiased. Multiple importance sampling uses ``p'_j`` on both
strategies (Veach 1997, 9.2, power heuristic): the light estimate's own ``p'_j``, and for a
BSDF-sampled ray that hits emitter ``j``, ``p'_j`` recomputed at the previous vertex from the
same ``q_j`` and that vertex's ``B``. The weights of a path therefore still sum to 1. If the
spatial ``p_j`` were used in the MIS weights instead, the BSDF strategy would be left with most of
the weight of a small lamp in a cell that another emitter dominates, and its rare hits would be
fireflies: found on the test scene of ``tests/test_glossy_light_selection.py`` and removed.
Tests: that file (noise on a glossy floor mirroring a small far lamp; the mean against the sum,
over the emitters, of Mitsuba's ``path`` with that emitter alone).
"""

from __future__ import annotations

import numpy as np

#: ``G``: the share of the spatial choice in the glossy mixture (module docstring; a defensive
#: share chosen, not tuned: it bounds the weight ``1 / p'_j`` by ``1 / (G p_j)``, 4x the spatial
#: choice's)
DEFENSIVE = 0.25
#: the BSDF weight of a planar area emitter taken towards the nearest point of its box to the
#: mirror ray (where that ray meets the emitter's plane) instead of its bounding cone
BOX_BOUND = True


def buffers(mi, table: dict, on, npad: int, f, u, eps_g: np.ndarray, kinds: tuple) -> dict:
    """The per-emitter arrays of the glossy choice (the emitters' order of
    :func:`simgen.render.lights.emitter_table`, padded to ``npad``; ``f`` / ``u`` make opaque
    float / uint32 JIT arrays): the indices of the emitters ``on`` and their count, centres,
    bounding radii (area emitters; 0 for spots), ``EPS g_j``, the emitter-side bound's axis
    (unit: a planar area emitter's normal or a spot's beam axis; 0: no bound), a spot's
    cut-off cosine (-2: not a spot), and 0 for the environment (no direction to weigh).
    ``eps_g``: ``EPS g_j`` per emitter; ``kinds``: the table's (area, spot, environment) codes."""
    import drjit as dr

    area, spot, env = kinds
    on = np.asarray(on, bool)
    n = len(table["keys"])
    on_idx = np.flatnonzero(on)
    cen = np.zeros((npad, 3), np.float32)
    cen[:n] = table["centre"]
    not_env = np.zeros(npad, np.float32)
    not_env[:n] = table["kind"] != env
    gsh = np.zeros(npad, np.float32)
    gsh[:n] = eps_g
    radius = np.zeros(npad, np.float32)
    radius[:n] = np.where(table["kind"] == area, np.sqrt(table["r2"]), 0.0)
    # the emitter's side of the glossy target: a planar area emitter's axis (front half-space),
    # a spot's beam axis and cut-off cosine (its cone); zero axis: no bound
    axn = np.linalg.norm(table["axis"], axis=1)
    facing = (table["kind"] == spot) | ((table["kind"] == area) & (axn > 0.9))
    axis = np.zeros((npad, 3), np.float32)
    axis[:n] = np.where(facing[:, None], table["axis"] / np.maximum(axn, 1e-12)[:, None], 0.0)
    cos_cut = np.full(npad, -2.0, np.float32)
    cos_cut[:n] = np.where(table["kind"] == spot, np.cos(table["cutoff"]), -2.0)
    # a planar area emitter's box (its half extents; 0: no box, the bounding cone only)
    half = np.zeros((npad, 3), np.float32)
    if BOX_BOUND and "half" in table:
        half[:n] = np.where(((table["kind"] == area) & (axn > 0.9))[:, None], table["half"], 0.0)
    return {"on_idx": u(np.pad(on_idx, (0, npad - len(on_idx)))),
            "n_on": dr.opaque(mi.UInt32, len(on_idx)),
            "centre": [f(cen[:, k]) for k in range(3)], "not_env": f(not_env),
            "radius": f(radius), "eps_g": f(gsh), "axis": [f(axis[:, k]) for k in range(3)],
            "cos_cut": f(cos_cut), "half": [f(half[:, k]) for k in range(3)]}


def weight(integ, si, bsdf, ctx, row, j, active):
    """``q_j = b_j s_j`` (module docstring) of the emitters ``j`` at ``si`` (0 where not
    ``active``); ``integ``: the integrator (its ``lights`` tables), ``row``: ``si``'s grid row."""
    import drjit as dr
    import mitsuba as mi

    lt = integ.lights
    wi = si.wi
    mirror = si.to_world(mi.Vector3f(-wi.x, -wi.y, wi.z))
    c = mi.Point3f(*(dr.gather(mi.Float, a, j, active) for a in lt["centre"]))
    d = c - si.p
    dist = dr.norm(d)
    d = d / dist
    sin_e = dr.minimum(dr.gather(mi.Float, lt["radius"], j, active)
                       / dr.maximum(dist, 1e-6), 1.0)
    cos_e = dr.safe_sqrt(1.0 - dr.square(sin_e))
    # the emitter's side: a planar emitter's front half-space widened by its angular
    # radius, a spot's cone, 1 for the others
    ax = mi.Vector3f(*(dr.gather(mi.Float, a, j, active) for a in lt["axis"]))
    cos_em = -dr.dot(ax, d)
    cc = dr.gather(mi.Float, lt["cos_cut"], j, active)
    side = dr.select(cc > -1.5, dr.select(cos_em >= cc, 1.0, 0.0),
                     dr.select(dr.squared_norm(ax) > 0,
                               dr.clip(cos_em + sin_e, 0.0, 1.0), 1.0))
    # the direction of the emitter's bounding cone nearest the mirror direction
    cos_a = dr.dot(d, mirror)
    t = mirror - cos_a * d
    tn = dr.norm(t)
    d = dr.select(cos_a >= cos_e, mirror,
                  dr.select(tn > 1e-7, cos_e * d + sin_e * t / tn, d))
    # a planar emitter: the point of its box where the mirror ray meets its plane, clamped
    # to the box (the mirror direction itself where the ray hits the emitter)
    hb = mi.Vector3f(*(dr.gather(mi.Float, a, j, active) for a in lt["half"]))
    den = dr.dot(mirror, ax)
    tp = dr.dot(c - si.p, ax) / dr.select(dr.abs(den) > 1e-6, den, 1.0)
    boxed = (dr.squared_norm(hb) > 0) & (dr.abs(den) > 1e-6) & (tp > 0)
    x = dr.clip(si.p + tp * mirror, c - hb, c + hb)
    dx = x - si.p
    d = dr.select(boxed & (dr.squared_norm(dx) > 1e-12), dr.normalize(dx), d)
    f = mi.unpolarized_spectrum(bsdf.eval(ctx, si, si.to_local(d), active))
    b = dr.sum(f, axis=0) * side * dr.gather(mi.Float, lt["not_env"], j, active)
    # the cell's illuminance share w_j / sum_k w_k: p_j without its EPS g_j part
    share = dr.maximum(dr.gather(mi.Float, lt["pmf"], row + j, active)
                       - dr.gather(mi.Float, lt["eps_g"], j, active), 0.0)
    return dr.select(active, b * share, 0.0)


def select(integ, si, bsdf, ctx, row, us, glossy, active):
    """([(j, p'_j)] for the light samples of uniforms ``us``, ``B``): the emitter choices
    (module docstring) at the vertices ``glossy``; elsewhere (and where ``B = 0``) the
    spatial choice ``p_j`` of the grid row ``row``, with ``us`` as they are (``B`` 0)."""
    import drjit as dr
    import mitsuba as mi

    lt = integ.lights
    g = DEFENSIVE
    nl = len(us)
    spat = [u < g for u in us]
    ur = [dr.select(glossy, dr.select(s_, u / g, (u - g) / (1.0 - g)), u)
          for s_, u in zip(spat, us)]
    js = [integ._select(row, u, active)[0] for u in ur]

    def cond(k, *st):
        return glossy & (k < lt["n_on"])

    def total(k, W, *qs):  # pass 1: B, and q of each sample's spatial candidate
        j = dr.gather(mi.UInt32, lt["on_idx"], k, glossy)
        q = weight(integ, si, bsdf, ctx, row, j, glossy)
        return (k + 1, W + q, *[dr.select(j == js[i], q, qs[i]) for i in range(nl)])

    st = dr.while_loop((mi.UInt32(0), mi.Float(0.0), *[mi.Float(0.0) for _ in range(nl)]),
                       cond, total)
    W, qs = dr.select(glossy, st[1], 0.0), st[2:]
    thr = [u * W for u in ur]

    def scan(k, C, *st):  # pass 2: the inverse cumulative distribution at u B
        jr, qr, done = (list(st[i * nl:(i + 1) * nl]) for i in range(3))
        j = dr.gather(mi.UInt32, lt["on_idx"], k, glossy)
        q = weight(integ, si, bsdf, ctx, row, j, glossy)
        C = C + q
        for i in range(nl):
            # the first emitter whose cumulative weight passes the threshold; the last one
            # with q > 0 where rounding leaves the threshold at B
            take = ~done[i] & (q > 0)
            jr[i] = dr.select(take, j, jr[i])
            qr[i] = dr.select(take, q, qr[i])
            done[i] = done[i] | (take & (C > thr[i]))
        return (k + 1, C, *jr, *qr, *done)

    st = dr.while_loop((mi.UInt32(0), mi.Float(0.0), *[mi.UInt32(0) for _ in range(nl)],
                        *[mi.Float(0.0) for _ in range(nl)], *[mi.Bool(False) for _ in range(nl)]),
                       cond, scan)
    out = []
    for i in range(nl):
        use = ~spat[i] & (W > 0)
        j = dr.select(use, st[2 + i], js[i])
        q = dr.select(use, st[2 + nl + i], qs[i])
        pj = dr.gather(mi.Float, lt["pmf"], row + j, active)
        out.append((j, dr.select(W > 0, g * pj + (1.0 - g) * q / W, pj)))
    return out, W
