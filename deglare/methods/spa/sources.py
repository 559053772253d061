"""One channel's source-radiance problem of spa (step 3 of Algorithm 1 of Alam, Kaleem and
Kelouwani (2024)): the basis at the dark pixels and the ring around ``S``, data, tolerances, and
the estimates (:class:`SourceEstimate`) its solution gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from deglare.methods.common import gsf_channel
from deglare.methods.spa.footprints import _components, _Footprint, _layers
from deglare.methods.spa.glare import _Kernel
from deglare.methods.spa.solver import _solve

SCENE_UNCERTAINTY = 0.25  # relative uncertainty of the scene's own glare removed at D
SOURCE_FACTOR = 2.0  # a source needs at least twice the clip-level radiance of its footprint
CLASSIFY_ROUNDS = 4
RING_MIN = 16  # ring points (and halo pairs) kept per group of components at least
HALO_NEAR = (1.0, 2.0)  # px outside the avoided set: the near point of a halo pair
HALO_GAP = 5.0  # px from the near to the far point of a halo pair
COMPACT_PX = 78  # footprints up to this area (diameter 2 HALO_GAP) get halo pairs
PAIR_SHARE = 4  # a group's halo pairs: a quarter of its ring quota (a median of >= 16 pairs)
# px from the avoided set up to which its distance map is exact (AvoidBand): beyond the floor
# rule's reach (FLOOR_REACH, 7.5) and the far points' test (HALO_NEAR[1] + HALO_GAP - 2)
REACH = HALO_NEAR[1] + HALO_GAP + 2.0
_IMMERKAER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])


@dataclass
class SourceEstimate:
    """One saturated connected component of one channel and its estimated radiance."""

    channel: int
    label: int
    area_px: int
    centroid_yx: tuple
    core_yx: tuple | None
    radiance_footprint: float  # per pixel on the whole footprint (layer 0), input units
    radiance_core: float  # integrated over the core pixel, input units
    merged: bool = False  # True: the group of the smallest components sharing one radiance
    label_ids: tuple = ()  # component labels (of this channel's labelling) in the group
    layers: tuple = ()  # (threshold_px, area_px, radiance per pixel) of each nested layer
    is_source: bool = True  # False: an extended clipped surface, held at s / g(0)
    fitted: float = 0.0  # integrated radiance the stray light asked for (before classing)
    clip_content: float = 0.0  # |footprint| s / g(0): the radiance the clipped capture holds

    @property
    def integrated(self) -> float:
        """Integrated radiance ``sum_j x_j |L_j| + c`` (input units x pixels)."""
        return sum(a * x for _, a, x in self.layers) + self.radiance_core


def _distance(mask):
    """Euclidean distance (px) of every pixel to the nearest ``True`` of ``mask`` (exact:
    OpenCV's ``DIST_MASK_PRECISE``, Felzenszwalb and Huttenlocher 2012)."""
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


BOX_TILE = 16  # px: the tiles whose grown clusters give the crops of _distance_near


def _distance_near(mask, reach):
    """``(distance, boxes)``: :func:`_distance` of ``mask`` where it is at most ``reach``,
    ``inf`` or some other value above ``reach`` elsewhere, computed on crops only.

    ``boxes`` (slice pairs): the frame in ``BOX_TILE`` tiles, a tile marked where it holds a
    pixel of ``mask``, the marks grown by ``k = ceil(r / BOX_TILE)`` tiles (``r = ceil(reach)
    + 1``), and each 8-connected cluster's bounding box in pixels. A pixel ``p`` within ``r``
    (per axis) of a pixel ``q`` of ``mask`` lies ``k`` tiles or less from ``q``'s tile, so in
    the same cluster: its crop holds both, and where ``q`` is ``p``'s nearest the crop's
    transform is the frame's at ``p`` (where boxes overlap the least value is kept). The same
    numbers up to one float32 unit in the last place at non-integer distances (OpenCV's float
    arithmetic depends on the crop), exact at integer ones, so a threshold at an integer or
    at a value no ``sqrt(k)`` lies next to (1.5, 7.5) decides as on the whole frame. Every
    pixel of ``mask`` with its ``r`` neighbourhood lies in a box. ``mask`` must hold a
    ``True``."""
    H, W = mask.shape
    b = BOX_TILE
    k = -(-(int(math.ceil(reach)) + 1) // b)
    ty, tx = -(-H // b), -(-W // b)
    pad = np.zeros((ty * b, tx * b), bool)
    pad[:H, :W] = mask
    tiles = pad.reshape(ty, b, tx, b).any(axis=(1, 3)).astype(np.uint8)
    grown = cv2.dilate(tiles, np.ones((2 * k + 1, 2 * k + 1), np.uint8),
                       borderType=cv2.BORDER_CONSTANT, borderValue=0)
    lab, _ = ndimage.label(grown, structure=np.ones((3, 3), bool))
    out = np.full((H, W), np.inf, np.float32)
    boxes = []
    for sy, sx in ndimage.find_objects(lab):
        box = (slice(sy.start * b, min(sy.stop * b, H)), slice(sx.start * b, min(sx.stop * b, W)))
        np.minimum(out[box], _distance(mask[box]), out=out[box])
        boxes.append(box)
    return out, boxes


def _in_boxes(boxes, W, select):
    """Row-major ``(rows, cols)`` of the pixels of the boxes where ``select(box)`` (a bool
    array of the box's shape) holds, each pixel once (boxes may overlap): what ``np.nonzero``
    of the whole frame gives when no pixel outside the boxes qualifies."""
    idx = []
    for box in boxes:
        yy, xx = np.nonzero(select(box))
        idx.append((yy + box[0].start) * W + (xx + box[1].start))
    u = np.unique(np.concatenate(idx)) if idx else np.zeros(0, np.intp)
    return u // W, u % W


class _Nearest:
    """The nearest pixel of ``mask`` to given points (a k-d tree of its boundary pixels: the
    nearest pixel of a set lies on its boundary); ``(rows, cols, distances)``. ``boxes``:
    crops that hold every pixel of ``mask`` with its 3 x 3 neighbours (:func:`_distance_near`),
    where the boundary is found; None: the whole frame."""

    def __init__(self, mask, boxes=None):
        from scipy.spatial import cKDTree

        H, W = mask.shape

        def boundary(box):  # on the box grown by 1 px, so that each pixel has its neighbours
            (y0, y1), (x0, x1) = ((box[0].start, box[0].stop), (box[1].start, box[1].stop))
            a, c = max(y0 - 1, 0), max(x0 - 1, 0)
            m = mask[a:min(y1 + 1, H), c:min(x1 + 1, W)]
            inner = cv2.erode(m.astype(np.uint8), np.ones((3, 3), np.uint8),
                              borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
            return (m & ~inner)[y0 - a:y1 - a, x0 - c:x1 - c]

        if boxes is None:
            boxes = [(slice(0, H), slice(0, W))]
        self.by, self.bx = _in_boxes(boxes, W, boundary)
        self.tree = cKDTree(np.stack([self.by, self.bx], axis=1))

    def __call__(self, py, px):
        if py.size == 0:
            return py, px, np.zeros(0)
        d, i = self.tree.query(np.stack([py, px], axis=1))
        return self.by[i], self.bx[i], d


class AvoidBand:
    """The set no row may lie in (``mask``) and its outside geometry, computed once and shared
    by the channels when they avoid the same set: the distance to it (exact up to ``REACH``,
    the farthest that a rule reads: the floor rule's ``FLOOR_REACH``, the far point of a halo
    pair), the ring (the first layer outside it) and the near band of the halo pairs, all on
    crops around it (:func:`_distance_near`)."""

    def __init__(self, mask):
        self.mask = mask
        W = mask.shape[1]
        self.da, self.boxes = _distance_near(mask, REACH)
        da = self.da
        self.ring = _in_boxes(self.boxes, W, lambda b: (da[b] > 0) & (da[b] < 1.5))
        self.near = _in_boxes(self.boxes, W,
                              lambda b: (da[b] >= HALO_NEAR[0]) & (da[b] <= HALO_NEAR[1]))


def _near_points(labels, groups, sat, band, quota_total, areas):
    """The ring and the halo pairs of one channel (module docstring of
    :mod:`deglare.methods.spa`): ``((ry, rx), (ny, nx), (fy, fx))``.

    Distances are taken from ``band`` (an :class:`AvoidBand` of the channel's saturated set and
    every pixel within the demosaicing reach of a pixel clipped in any channel: there an
    interpolated colour channel mixes clipped photosites, reads far below or above the truth,
    down to 0 after an undershoot, and is no datum). The ring: the first layer of pixels
    outside that set
    (non-exceedance rows). A halo pair: a *near* point ``HALO_NEAR`` px outside it and a
    *far* one ``HALO_GAP`` px farther out along the line from the nearest saturated pixel; a
    source's halo falls off between them as its GSF does, the scene locally does not (on
    average), so ``Y(near) - Y(far)`` measures the source's own glare where it is strongest,
    without the scene's level. Pairs only for compact components (area <= ``COMPACT_PX``,
    an equivalent diameter of at most twice ``HALO_GAP``): all of their radiance lies at about
    one distance from the pair, so the difference fixes its integrated radiance; the near
    field of an extended footprint depends on how deep inside it the radiance lies (a tunnel
    exit 1000 times the clip level inside its 3400-px clipped halo: a uniform footprint at 0.1
    of that explains the same near differences) and only the far dark points weigh its total.
    Each group of components gets an even share of
    ``quota_total`` ring points and pairs (at least ``RING_MIN``), evenly spaced: a uniform
    sample of the whole ring leaves the small components of a frame with one large clipped
    region without rows (their radiance was then bounded only by the far dark points: up to
    1e4 times the clip level on 9-px components of a tunnel capture). ``areas``: the pixel
    count of each label (index 0 the unsaturated pixels)."""
    H, W = sat.shape
    da = band.da
    nearest = _Nearest(sat, band.boxes)  # sat lies in the band's mask, 3 x 3 neighbours too
    areas = np.asarray(areas)
    gid = np.zeros(areas.size, np.int64)
    for gi, (ids, _) in enumerate(groups):
        gid[np.asarray(ids, np.int64)] = gi
    quota = max(RING_MIN, int(quota_total) // max(len(groups), 1))
    compact = np.array([not merged and areas[ids].sum() <= COMPACT_PX for ids, merged in groups])

    def pick(py, px, only_compact=False, n=quota):
        qy, qx, _ = nearest(py, px)
        g = gid[labels[qy, qx]]
        keep = []
        for gi in range(len(groups)):
            if only_compact and not compact[gi]:
                continue
            idx = np.flatnonzero(g == gi)
            if idx.size > n:
                idx = idx[np.linspace(0, idx.size - 1, n).astype(np.int64)]
            keep.append(idx)
        return np.sort(np.concatenate(keep)) if keep else np.zeros(0, np.int64)

    ry, rx = band.ring
    k = pick(ry, rx)
    ring = (ry[k], rx[k])
    cy, cx = band.near
    qy, qx, d = nearest(cy, cx)
    d = np.maximum(d, 1.0)
    f = (d + HALO_GAP) / d
    fy = np.rint(qy + (cy - qy) * f).astype(np.int64)
    fx = np.rint(qx + (cx - qx) * f).astype(np.int64)
    ok = (fy >= 0) & (fy < H) & (fx >= 0) & (fx < W)
    cy, cx, fy, fx = cy[ok], cx[ok], fy[ok], fx[ok]
    ok = da[fy, fx] >= HALO_NEAR[1] + HALO_GAP - 2.0  # not next to another component
    cy, cx, fy, fx = cy[ok], cx[ok], fy[ok], fx[ok]
    k = pick(cy, cx, only_compact=True, n=max(RING_MIN, quota // PAIR_SHARE))
    return ring, (cy[k], cx[k]), (fy[k], fx[k])


def _row_bounds(y, sat, py, px, bound_px):
    """How far each row's bound lies above its own value: ``max(0, max over the row and the
    column axes and r = 1..bound_px of min(Y(p - r e), Y(p + r e)) - Y(p))`` (clipped
    neighbours count as absent), added to the tolerance (0 where ``bound_px`` is 0).

    Why: a colour capture is demosaiced from a Bayer mosaic (period 2) and colour-matrixed
    after it; Menon's directional demosaicing (Menon, Andriani and Calvagno 2007, IEEE TIP
    16(1)) interpolates a missing colour from the photosites within 2 px along the chosen
    direction, and next to clipped photosites it leaves *zipper* artefacts of the mosaic's
    period, alternate pixels far below and above the light underneath (the demo's Canon EOS
    2000D: red or blue 3-5 px from a lamp's clipped set at 0.01-0.3 of ``G * truth`` beside
    pixels at 0.96-1.5, a column at a time; the colour matrix takes some red to 0). A
    non-exceedance row at such a pixel is an upper bound the true source breaks (the demo's
    lamps were capped at a median 0.06 of their radiance). A pixel of the low phase lies below
    both of its neighbours along the zipper's axis, and the lesser of them is a bound the
    zipper does not push below the light. A smooth halo never lies below both neighbours
    along an axis (it falls monotonically outwards and is a maximum along its tangent), so on
    it nothing moves; noise moves a row by about its own ``sigma`` (``tau`` holds 3). The
    data rows (the quantile fit at ``D``, the halo pairs) keep the raw value."""
    if bound_px <= 0 or py.size == 0:
        return np.zeros(py.size)
    H, W = y.shape

    def yy(qy, qx):  # the capture at the neighbours, -inf where clipped (absent)
        return np.where(sat[qy, qx], -np.inf, y[qy, qx])

    b = np.full(py.size, -np.inf)
    for ey, ex in ((0, 1), (1, 0)):
        for r in range(1, int(bound_px) + 1):
            ay, ax = np.clip(py - r * ey, 0, H - 1), np.clip(px - r * ex, 0, W - 1)
            cy, cx = np.clip(py + r * ey, 0, H - 1), np.clip(px + r * ex, 0, W - 1)
            b = np.maximum(b, np.minimum(yy(ay, ax), yy(cy, cx)))
    return np.maximum(b - y[py, px], 0.0)


FLOOR_REACH = HALO_NEAR[1] + HALO_GAP + 0.5  # px outside the avoided band: the floor rule
FLOOR_LIT = 10.0  # a 0 is censored where another channel reads this many noise sigmas


def _off_floor(y, lit_at, floor_px, da, dark, ring, pairs):
    """The rows that are data: none at a *censored* 0 or within ``floor_px`` of one (same
    channel), within ``FLOOR_REACH`` of the avoided band (``da``: the distance to it), where
    the halo pairs reach. A 0 is censored where the pixel is lit: another channel reads above
    ``lit`` there (``lit_at(qy, qx)``: bool at those pixels). Next to a clipped set such a 0 is not measured:
    it says only ``G * X_s + X_u <= 0``, and there the colour matrix takes the channel below 0
    beside a bright one (the demo's Canon EOS 2000D: red 0 where green reads 0.13 of its clip
    level and ``G * truth`` in red 0.12; the demosaicing's undershoot that reached 0 pulled
    its neighbours down too), so it bounds nothing of the sources; the dark channel picks
    those pixels as dark points first. A 0 where every channel is dark is the rectified noise
    floor and stays a datum, and so does any 0 farther out: without those rows the lower
    envelope rose into the noise's upper half (spa_check's GoPro night captures at low glare,
    1-3 clipped pixels: 2-10 dB lost). ``dark``: (dy, dx); ``ring``: (ry, rx); ``pairs``:
    (ny, nx, fy, fx), a pair dropped when either point is. Evaluated at the rows only (a row is at
    a censored 0 or within ``floor_px`` of one when a pixel of its ``floor_px`` disc is), not as
    a full-frame map."""
    (dy, dx), (ry, rx), (ny, nx, fy, fx) = dark, ring, pairs
    H, W = y.shape
    r = int(math.floor(max(floor_px, 0.0)))
    # the disc of the exact Euclidean distance (float32, as OpenCV's precise transform)
    disc = [(a, b) for a in range(-r, r + 1) for b in range(-r, r + 1)
            if np.float32(math.sqrt(a * a + b * b)) <= floor_px]
    if floor_px <= 0:
        disc = [(0, 0)]

    def bad(qy, qx):
        out = np.zeros(qy.size, bool)
        near = np.flatnonzero(da[qy, qx] <= FLOOR_REACH)
        if near.size:
            hy, hx = qy[near], qx[near]
            hit = np.zeros(near.size, bool)
            for a, b in disc:
                ty, tx = hy + a, hx + b
                ok = np.flatnonzero((ty >= 0) & (ty < H) & (tx >= 0) & (tx < W) & ~hit)
                if ok.size == 0:
                    continue
                zy, zx = ty[ok], tx[ok]
                at0 = y[zy, zx] <= 0
                if at0.any():
                    k = ok[at0]
                    hit[k] = lit_at(zy[at0], zx[at0])
            out[near] = hit
        return out

    kd, kr, kp = ~bad(dy, dx), ~bad(ry, rx), ~bad(ny, nx) & ~bad(fy, fx)
    if not kd.any():  # every dark point at the floor: keep them (the fit needs its data)
        kd[:] = True
    return (dy[kd], dx[kd]), (ry[kr], rx[kr]), (ny[kp], nx[kp], fy[kp], fx[kp])


def _immerkaer_at(y, py, px):
    """Immerkaer's 3 x 3 second-difference operator ``_IMMERKAER`` on ``y`` at the points (the
    frame's border replicated): the same numbers as ``cv2.filter2D`` over the whole frame
    (summed in the kernel's row-major order), at the points only."""
    H, W = y.shape
    e = np.zeros(py.size)
    for a in range(3):
        for b in range(3):
            e = e + _IMMERKAER[a, b] * y[np.clip(py + a - 1, 0, H - 1),
                                         np.clip(px + b - 1, 0, W - 1)]
    return e


class _ChannelProblem:
    """One channel's source-radiance problem: basis at D and the ring, data, tolerances."""

    def __init__(self, y, sat, s, gsf, c, W, dark_yx, blur_sigma, max_components,
                 ring_points, tol, lam, direct_budget, max_layers, g0=1.0, avoid=None,
                 bound_px=0, floor_px=None, others=None):
        # avoid: an AvoidBand shared by the channels (it covers every channel's S), or None;
        # bound_px, floor_px: see _row_bounds and _off_floor; others: others(qy, qx), the
        # largest other channel relative to its clip level at those pixels (None: a single
        # channel)
        self._others = others
        self._band = avoid if avoid is not None else AvoidBand(sat)
        self.g0 = float(g0)
        self._bound_px = int(bound_px)
        self._floor_px = floor_px
        self._build(y, sat, s, gsf, c, W, dark_yx, blur_sigma, max_components, ring_points,
                    tol, lam, direct_budget, max_layers)

    def _build(self, y, sat, s, gsf, c, W, dark_yx, blur_sigma, max_components, ring_points,
               tol, lam, direct_budget, max_layers):
        ch = gsf_channel(gsf, c)
        kern = _Kernel(gsf, ch, gsf.pixel_scale(W), y.shape[0], W)
        labels, groups, areas = _components(sat, max_components)
        objs = ndimage.find_objects(labels)
        dy, dx = dark_yx
        (ry, rx), (ny, nx), (fy2, fx2) = _near_points(labels, groups, sat, self._band,
                                                      ring_points, areas)
        if self._floor_px is not None and self._others is not None:
            # lit: another channel above FLOOR_LIT noise sigmas (this channel's, at D)
            sig0 = 1.4826 * float(np.median(np.abs(_immerkaer_at(y, dy, dx)))) / 6.0 / s
            others = self._others

            def lit(qy, qx):
                return others(qy, qx) > FLOOR_LIT * sig0

            (dy, dx), (ry, rx), (ny, nx, fy2, fx2) = _off_floor(
                y, lit, self._floor_px, self._band.da, (dy, dx), (ry, rx), (ny, nx, fy2, fx2))
        py = np.concatenate([dy, ry, ny, fy2]).astype(np.int64)
        px = np.concatenate([dx, rx, nx, fx2]).astype(np.int64)
        nd = dy.size
        i0 = nd + ry.size
        pairs = (np.arange(i0, i0 + ny.size), np.arange(i0 + ny.size, i0 + 2 * ny.size))
        # raw values: the blur only selects D (a blurred value is biased up where the glare
        # is curved, next to sources)
        vals = y[py, px] / s
        # noise at D: robust std of the 3x3 second-difference operator (Immerkaer 1996,
        # "Fast noise variance estimation", CVIU 64(2)), blind to linear trends; shot-noise
        # scaling sqrt(value / median value at D) elsewhere
        sigma = 1.4826 * float(np.median(np.abs(_immerkaer_at(y, dy, dx)))) / 6.0 / s
        vmed = max(float(np.median(vals[:nd])), 1e-30)
        sig_p = sigma * np.sqrt(np.maximum(vals / vmed, 1.0))
        sigma_blur = sigma
        tau = tol * np.abs(vals) + 3.0 * sig_p + _row_bounds(y, sat, py, px, self._bound_px) / s
        # per group: shells (disjoint footprints, outermost first), thresholds, core
        comps = []
        for ids, merged in groups:
            if merged:
                fy_l, fx_l = [], []
                for k in ids:
                    slc = objs[k - 1]
                    sy, sx = np.nonzero(labels[slc] == k)
                    fy_l.append(sy + slc[0].start)
                    fx_l.append(sx + slc[1].start)
                fy = np.concatenate(fy_l).astype(np.int64)
                fx = np.concatenate(fx_l).astype(np.int64)
                block = 1
                if py.size * fy.size > direct_budget / 4:
                    block = int(math.ceil(math.sqrt(4 * py.size * fy.size / direct_budget)))
                comps.append((ids, True, [0.0], [_Footprint(fy, fx, block, exact_near=False)], None))
            else:
                thr, shells, core = _layers(labels, ids[0], objs[ids[0] - 1], max_layers)
                area = sum(sy.size for sy, _ in shells)
                block = max(1, int(math.ceil(math.sqrt(area) / 8)))
                feet = [_Footprint(sy.astype(np.int64), sx.astype(np.int64), block)
                        for sy, sx in shells if sy.size]
                thr = [t for t, (sy, _) in zip(thr, shells) if sy.size]
                comps.append((ids, False, thr, feet, core))
        cols, owner, wint, first = [], [], [], []
        for gi, (_, merged, _, feet, core) in enumerate(comps):
            first.append(len(cols))
            owner.extend([gi] * (len(feet) + (0 if merged else 1)))
            wint.extend(sum(f.fy.size for f in feet[i:]) for i in range(len(feet)))
            if not merged:
                wint.append(1.0)
            shell_cols = [f.glare_at(py, px, kern) / s for f in feet]
            # layer j = union of shells j.. (inside out cumulative sums)
            acc = np.zeros(py.size)
            layer_cols = []
            for col in reversed(shell_cols):
                acc = acc + col
                layer_cols.append(acc)
            cols.extend(reversed(layer_cols))
            if not merged:
                cols.append(kern(py - core[0], px - core[1]).astype(np.float64) / s)
        A = np.stack(cols, axis=1)
        self.__dict__.update(y=y, sat=sat, s=s, c=c, kern=kern, labels=labels, comps=comps,
                             sat_yx=np.nonzero(sat), n_labels=int(areas.size - 1),
                             py=py, px=px, nd=nd, vals=vals, tau=tau, sigma=sigma, pairs=pairs,
                             sigma_blur=sigma_blur, tol=tol, lam=lam, A=A, ry=ry,
                             direct_budget=direct_budget, owner=np.asarray(owner),
                             wint=np.asarray(wint, dtype=np.float64), first=np.asarray(first),
                             comp_area=np.array([sum(f.fy.size for f in comp[3])
                                                 for comp in comps], dtype=np.float64))

    def _classify_fit(self, vals, tau):
        """Fit all components, class each as source or surface (module docstring), fix the
        surfaces at the clip-level radiance ``s / g(0)`` and re-fit the sources alone; repeat
        until the classes are stable (at most ``CLASSIFY_ROUNDS``)."""
        A, nd, s = self.A, self.nd, self.s
        ncomp = len(self.comps)
        surface_level = s / self.g0
        clip_content = self.comp_area * surface_level
        src = np.ones(ncomp, bool)
        x = np.zeros(A.shape[1])
        R = np.zeros(ncomp)
        for _ in range(CLASSIFY_ROUNDS):
            cols = src[self.owner]
            surf0 = np.zeros(A.shape[1], bool)
            surf0[self.first[~src]] = True  # layer 0 (the whole footprint) of each surface
            fixed = A[:, surf0].sum(axis=1) * surface_level  # the surfaces' glare, known
            v = vals - fixed
            t = np.maximum(tau, -v)  # a surface at the clip level never breaks a constraint
            i_n, i_f = self.pairs
            Ac = A[:, cols]
            xs, qinfo = _solve(Ac, v, t, nd, self.sigma_blur, self.tol, self.lam,
                               fit=(Ac[i_n] - Ac[i_f], v[i_n] - v[i_f]))
            x = np.zeros(A.shape[1])
            x[cols] = xs
            R = np.bincount(self.owner, weights=self.wint * x, minlength=ncomp)
            new = src & (R >= SOURCE_FACTOR * clip_content)
            if np.array_equal(new, src):
                break
            src = new
        x[surf0] = surface_level
        R = np.where(src, R, clip_content)
        info = {"solver": qinfo["status"], "solver_info": qinfo,
                "sources": int(src.sum()), "surfaces": int(ncomp - src.sum()),
                "constraint_violation": float(np.max(A[:, cols] @ xs - (v + t), initial=0.0)),
                "prior_outlier_share": float(np.mean(
                    (v[:nd] - A[:nd, cols] @ xs) > max(3 * self.sigma_blur, self.tol)))}
        return x, src, R, info

    def solve(self, offset=None, final=True):
        """Solve with ``offset`` (input units, at the points) removed from the data first.

        Returns (sources, info, X_s plane, capture on S): the capture on S summed directly, or
        None when an FFT is cheaper, and then the X_s plane for it (else None); a non-final
        solve is the LP only and skips both.
        """
        y, s, c, kern, comps = self.y, self.s, self.c, self.kern, self.comps
        A, ry, sigma, direct_budget = self.A, self.ry, self.sigma, self.direct_budget
        vals, tau = self.vals, self.tau
        if offset is not None:
            # the scene-glare estimate is uncertain by about its own glare fraction and noise:
            # widen the tolerance by SCENE_UNCERTAINTY of the removed amount
            off = np.maximum(np.asarray(offset, dtype=np.float64), 0.0) / s
            vals = np.maximum(vals - off, 0.0)
            tau = tau + SCENE_UNCERTAINTY * off
        x, is_src, R, sinfo = self._classify_fit(vals, tau)
        sources, j = [], 0
        sy, sx = self.sat_yx
        direct = final and (sum(f.near_pairs(sy, sx) for comp in comps for f in comp[3])
                            <= direct_budget)
        on_s = np.zeros(sy.size) if direct else None
        # the X_s plane only where an FFT convolution will read it
        plane = np.zeros(y.shape, dtype=np.float64) if final and not direct else None
        for ids, merged, thr, feet, core in comps:
            xl = [float(v) for v in x[j:j + len(feet)]]
            j += len(feet)
            xc = 0.0
            if not merged:
                xc = float(x[j])
                j += 1
            areas = [sum(f.fy.size for f in feet[i:]) for i in range(len(feet))]
            level = np.cumsum(xl)  # radiance of shell i = sum of the layers covering it
            for f, v in zip(feet, level):
                if plane is not None:
                    plane[f.fy, f.fx] += v
                if direct and v > 0:
                    on_s += v * f.glare_at(sy, sx, kern)
            if core is not None:
                if plane is not None:
                    plane[core] += xc
                if direct and xc > 0:
                    on_s += xc * kern(sy - core[0], sx - core[1])
            centroid = (float(np.mean(np.concatenate([f.fy for f in feet]))),
                        float(np.mean(np.concatenate([f.fx for f in feet]))))
            gi = len(sources)
            sources.append(SourceEstimate(c, -1 if merged else ids[0], areas[0], centroid, core,
                                          xl[0], xc, merged, tuple(ids),
                                          tuple(zip(thr, areas, xl)), bool(is_src[gi]),
                                          float(R[gi]), float(areas[0]) * s / self.g0))
        info = {"channel": c, "saturated_px": int(sy.size), "components": self.n_labels,
                "unknowns": int(A.shape[1]), "ring_points": int(ry.size), "noise_rel": sigma,
                "fill": "direct" if direct else "fft", **sinfo}
        return sources, info, plane, on_s
