"""The ``starburst`` of a real photo pair: diffraction spikes through the light sources, with
the unknowns of an LDR photo left free (:func:`fit_source_spikes`).

Physics. A straight edge of the aperture (a blade, or the edge of a scratch or a smear on a
filter or cover glass, which acts as an aperture edge) diffracts light into a thin spike
perpendicular to it, on both sides of the source: the Fraunhofer pattern of an aperture is the
squared modulus of its Fourier transform (Goodman, *Introduction to Fourier Optics*, 3rd ed.,
sec. 4.2-4.4), and the transform of a straight edge is concentrated on the line through the
origin perpendicular to it, falling as ``r**-2`` for a clean edge (Born & Wolf, *Principles of
Optics*, sec. 8.5); rendered the same way by Hullin, Eisemann, Seidel & Lee, "Physically-based
real-time lens flare rendering", ACM TOG 30(4), 2011, sec. 5 (the starburst as the aperture's
Fourier power spectrum). The registry's ``starburst`` (:func:`simgen.camera.effects.optics.
starburst_kernel`) is the special case of a *regular* polygon: ``N`` equally spaced, equally
bright spikes through every source, each source's spikes scaled by its assumed flux.

In a phone photo pair three of those are unknown, so they are free here (the emitters and their
candidate directions, with the constants named below, are :mod:`simgen.gap.emitters`):

* **where each emitter is**: a lamp is much smaller than its clipped blob (its own saturated
  glare core, :func:`simgen.gap.photo.point_sources`), and blobs of nearby lamps merge. For
  every clipped region the centre is the whole pixel within ``EMITTER_REACH_PX`` of it whose
  **angular profile** of the excess is sharpest (the sum of its ``SHARP_PEAKS`` highest peaks
  above a running mean over ``PROFILE_MEDIAN_DEG``): a line seen from a point off it spreads
  over angles. The profile is a polar transform of the excess's *thin part* (:func:`thin_part`:
  the excess less its ``RIDGE_PX`` median, which removes the veiling glare, the sky's tone
  residual and wide structure): the sum per 1-degree bin over radii ``PROFILE_R0_PX`` to
  ``PROFILE_REACH`` of the image, of the pixels above the ``BRIGHT_QUANTILE`` of the positive
  thin part. ``CENTRES_PER_SOURCE`` centres per region and the ``MAX_SOURCES`` sharpest overall
  are refined to a quarter pixel, and so are the centroids of the ``BRIGHT_SOURCES`` largest
  regions (the brightest sources throw the strongest spikes, Goodman sec. 6.1, whatever the
  sharpness of small glints that see a bright line end-on);
* **which edges diffract**: an irregular aperture (blades not equal, a scratch, a smear) gives
  spikes at unequal angles with unequal strengths. Candidate directions are the peaks of each
  centre's profile (``MAX_CANDIDATES``, at least ``SPIKE_SEP_DEG`` apart): *free* spikes. One
  aperture serves every source, so directions are also taken from the sum of the profiles of
  the ``MAX_SHARED_SOURCES`` largest regions' centres (each scaled to its own peak): *shared*
  spikes through every one of those sources (``MAX_SHARED_DIRS``); with ``LINE_DETECT`` also
  the thin-line directions of :mod:`simgen.gap.lines` (a per-ray ridge contrast, z >= 4), and
  with :data:`simgen.gap.lines.STACK_DETECT` the *stacked* lines beside each of them (a lamp of
  several small emitters hidden in one clipped blob gives one parallel spike per emitter, the
  source convolved with the spike pattern, Goodman sec. 6.1): each a free spike of its own from
  the centre shifted across to it; with :data:`simgen.gap.lines.FRAME_LINES` (off by default)
  an emitter for each straight line of the frame that no candidate covers (a source outside
  the frame, or one with no emitter);
* **extended emitters**: a big lamp (or a light bar) is not a point: the flare shot's streaks
  are the clear shot's source convolved with the thin-spike pattern of the aperture (the image
  of an extended incoherent source is its radiance convolved with the point-spread function;
  Goodman sec. 6.1), so a spike from it is as wide as the source seen across the spike. The
  ``MAX_REGIONS`` largest clipped regions of equivalent diameter >= ``REGION_MIN_DIAM_PX``
  (:func:`extended_regions`) are also emitters of kind *region*: at their centroid, directions
  from their own angular profile, and a cross-section that is the region's pixels projected
  across the spike, each spread by the spike's Gaussian (:func:`_cross`). The thin part's median
  window then grows to twice the widest such region plus one (:func:`ridge_window`, at most
  ``RIDGE_MAX_PX``), so that a bar as wide as its lamp survives it;
* **how bright**: every spike has its own non-negative amplitude (the flux of a clipped source
  is unknown, and so is each edge's length), with one colour (3 channel gains) for all.

Each spike is a Gaussian cross-section of FWHM ``width_px`` (cut at ``CUT_SIGMA``; an extended
emitter's projected shape) that falls as ``max(along, core)**-falloff`` along its length
(:func:`spike_basis`). ``core`` is ``R_CORE_PX``, or, further, the distance of the nearest fit
pixel that sees the spike: no spike is extrapolated towards its source brighter than where it
was seen (with a steep fall-off a line seen only far out would else be bright on held-out
pixels near the source that the fit never saw).

Fit (all on the *fit* tiles, :meth:`simgen.gap.diagnose.GapProblem.part`; the candidate is
scored on the held-out tiles like every other). The thin part of the excess against the
spikes, weighted by ``1 / real`` (the first-order form of the log residual the diagnosis
scores), by greedy non-negative forward selection (:func:`_select`): a spike joins while it
lowers the weighted squared residual by more than the BIC penalty (Schwarz, "Estimating the
dimension of a model", Ann. Stat. 6, 1978) of its parameters, ``BIC_FACTOR * log(n) *
sigma^2`` each (``sigma``: the robust spread of the weighted residual), *and* by a quarter of it
on each of two halves of the fit tiles that alternate along every tile row and column (a
line on both, not a blob on one), seen on at least ``MIN_SUPPORT_PX`` pixels; amplitudes by
NNLS on the spikes chosen so far. That split is blind to lines at 36-56 degrees (their fit
tiles lie mostly on one half, :func:`fit_halves`), so a spike also joins when it lowers it
by a quarter of the penalty on each half of a second split *and* its drop is spread along
its length (``SECOND_SPLIT``: without its best ``SEG_PX`` segment it still lowers the SSE by
``SEG_SHARE`` of the penalty; a blob lights one segment). With ``BLIND_ONLY`` (off by
default) also only where the first split is blind to it: a line of its drop would lower the
SSE on the first split's smaller half by at most a quarter of the penalty (too few of its
pixels there); where a line could pass the first split and the spike does not, that split has
seen it dark on one half, and the second does not overrule it. (Such a spike took the light of
``68.jpg``'s stacked line in the greedy selection and was then eliminated, the stacked line
with it: held out 0.32, with the rule 0.59; but over the 52 shared pairs it lost more than it
gained elsewhere, ``starburst`` 27 -> 26, 6 pairs down, 4 up, 2026-12-22, README.) Width
and fall-off on the grid ``WIDTHS_PX`` x ``FALLOFFS``, by BIC. Then each kept spike's offset
across its line (``REFINE_OFFSET_PX``) and, for a free spike, its direction (``REFINE_DEG``) are refined,
and the width, the fall-off (``FINE_WIDTHS_PX`` + ``WIDE_WIDTHS_PX`` x ``FINE_FALLOFFS``) and
one common scale (``SCALES``) are chosen on the fit tiles' log gap; a wide width's amplitudes are
fitted on the part that keeps it (the excess less its median over
:func:`simgen.gap.emitters.part_window`): a spike is the source convolved with the diffraction
pattern (Goodman sec. 6.1), as wide as a lamp's unclipped halo. With ``WIDE_SELECT`` the
candidates are also selected on the part that keeps a spike of ``WIDE_SELECT_PX`` (less the
thin part's choice; the same BIC and splits, and a line on either split), and with
``PER_SPIKE_WIDTH`` each kept spike may then take its own width of that grid, one parameter
more, by BIC on the fit tiles' log gap (:mod:`simgen.gap.spike_widths`: a glint's thin ray and
a big lamp's bar in one fit). Last, backward elimination on
that log gap: a spike stays only while removing it would raise the log gap of the fit tiles (the
linear fit of the thin part can take a line the log gap does not want); the least useful
goes first. (Requiring a rise on each of
the two halves of the fit tiles dropped true rays of the test's streaks.)

Re-entry (``REENTRY``; stepwise selection, Efroymson, "Multiple regression analysis", in
Ralston & Wilf (eds.), *Mathematical Methods for Digital Computers*, Wiley, 1960): a spike the
elimination drops may have pushed other candidates out of the greedy selection (they were
rejected while it held their light). Then the dropped spikes are barred and the whole pass
(the selection on the grid with the same tests, the refinement, the fine grid, the
elimination) is run again, until a pass drops none, at most ``MAX_REENTRY`` more; of the passes
the one of the lowest log gap on the fit tiles is kept. (In Efroymson's procedure a removed
variable may enter again, an F-to-enter above the F-to-remove preventing a cycle; here the
entry test, the linear fit of the thin part, and the removal test, the log gap, differ, so a
dropped spike would join again at once: it stays out.) On the 52 shared pairs (2026-12-22,
README) ``starburst`` 27 -> 28, median held-out share 0.496 -> 0.516, mean change +0.007
[-0.001, +0.017]; ``68.jpg`` 0.32 -> 0.52 (its stacked line is kept again). With
``BLIND_ONLY`` too: 27, 3 pairs up and 5 down against re-entry alone.

Chromatic form (:mod:`simgen.gap.streaks_chroma`): after the elimination, the colour is
refitted on the kept spikes, and spikes stretched with wavelength (width and a length
envelope) replace the mono ones when they win on the fit tiles' log gap by more than the BIC
penalty of the extra parameter (reported as ``chromatic``, else ``None``).

Parameter count (``n_params``): 3 per free or region spike (direction, offset, amplitude; a
region spike's offset moves nothing but is still counted), 2 per spike on
a shared direction (offset, amplitude) plus 1 per shared direction used, 2 colour ratios, the
width and the fall-off, plus the chromatic form's extra parameters.
"""

from __future__ import annotations

import numpy as np

from simgen.gap import emitters as gap_emitters
from simgen.gap import lines as gap_lines
from simgen.gap.emitters import (
    extended_regions,
    find_emitters,
    line_owners,
    part_window,
    ridge,
    ridge_window,
    thin_part,
)
from simgen.gap.lines import add_frame_lines, add_line_directions
from simgen.gap.spike_widths import per_spike_widths, shifted_projection, spike_grid, wide_selection
from simgen.gap.spikes import (
    CUT_SIGMA,
    SCALES,
    _cross,
    _geometry,
    _nnls_gram,
    _nnls_tall,
    _profile,
    _projection,
    spike_basis,
)
from simgen.gap.streaks_chroma import fit_chromatic

BIC_FACTOR = 2.0  # a spike joins when it lowers the weighted SSE by BIC_FACTOR * log(n) sigma^2
WIDTHS_PX = (0.8, 1.4)  # spike FWHM grid (analysis pixels)
FALLOFFS = (0.0, 1.0, 2.0)  # decay exponent grid along a spike
MAX_SPIKES_TOTAL = 40  # at most this many spikes in all
MIN_SUPPORT_PX = 1  # a spike is seen on at least this many fit pixels within its FWHM
FINE_WIDTHS_PX = (0.6, 0.8, 1.0, 1.2, 1.5, 2.0)  # then width and fall-off on a finer grid
FINE_FALLOFFS = (0.0, 0.5, 1.0, 1.5, 2.0)
WIDE_WIDTHS_PX = (3.0, 4.5, 6.0, 8.0)  # wide bars (the 2 px bound was chosen on 5 of 7 bar pairs)
WIDE_SELECT = False  # wide candidates also selected on the part that keeps them (off: README) ...
WIDE_SELECT_PX = (6.0,)  # ... at these widths
PER_SPIKE_WIDTH = True  # each kept spike may take its own width (spike_widths.per_spike_widths)
REFINE_DEG = np.linspace(-1.0, 1.0, 9)  # a kept spike's direction refined over these offsets
REFINE_OFFSET_PX = np.linspace(-2.0, 2.0, 17)  # ... and its line shifted across by these
LINE_DETECT = True  # add the thin-line directions of simgen.gap.lines to the candidates
SECOND_SPLIT = True  # a spike may also pass on a second split of the fit tiles (_select) ...
SEG_PX = 16.0  # ... if its gain is spread along it: in segments this long (a tile's side) ...
TRIM_SEGMENTS = 1  # ... without this many with the largest gain ...
SEG_SHARE = 0.25  # ... it still lowers the SSE by this share of the penalty
BLIND_ONLY = False  # ... and only where the first split is blind to it (off: 52-pair loss)
REENTRY = True  # the columns an eliminated spike pushed out are offered again (stepwise) ...
MAX_REENTRY = 3  # ... in at most this many more passes


def fit_halves(ys: np.ndarray, xs: np.ndarray, tile_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Two splits of the fit tiles (a checkerboard: tile row + column even) into halves, for
    the pixels ``(ys, xs)``: ``a`` alternates every two tiles along every tile row and column
    (``(ty // 2 + tx // 2) % 2``), ``b`` every two fit tiles along tile rows, columns and the
    diagonal ``(ty + 1, tx + 1)``, every one along the other diagonal (``(3 ty - tx) / 2
    mod 4 < 2``). On a 45-degree line the fit tiles have a constant tile row - column, along
    which ``ty // 2 + tx // 2`` keeps its parity: the line is on one half of ``a``; for lines
    100 px long at 36-56 degrees (or 216-236; +x towards +y) the median share on the smaller
    half of ``a`` is under 10 %. ``b`` splits them; its own such directions (near 15-21 and
    74-78 degrees) ``a`` splits: of such lines from random origins at every whole degree, 16 %
    have under a fifth of their fit pixels on one half of ``a``, 20 % of ``b``, 2 % of both
    (measured 2026-12-22, 16 px tiles)."""
    ty, tx = ys // tile_px, xs // tile_px
    return (ty // 2 + tx // 2) % 2 == 0, ((3 * ty - tx) // 2) % 4 < 2


def _select(B: np.ndarray, y: np.ndarray, halves: np.ndarray, penalty, support,
            seg: np.ndarray | None = None, halves_b: np.ndarray | None = None,
            barred: np.ndarray | None = None, pre: dict | None = None,
            trim_n: int = TRIM_SEGMENTS, line_only: bool = False) -> np.ndarray:
    """Greedy non-negative forward selection of the columns of ``B`` (weighted basis, CSC,
    rows sorted in each column) for ``y``: the column with the largest drop of the squared
    residual joins while that drop exceeds ``penalty`` (per column) *and* a quarter of it on
    each of the two ``halves`` of the rows (True / False, split ``a`` of :func:`fit_halves`:
    a line on both, not a blob on one); amplitudes by NNLS on the active set. ``support``: per
    column, the fit pixels within its line's FWHM (at least ``MIN_SUPPORT_PX``).

    With ``SECOND_SPLIT`` (and ``seg``, per stored entry of ``B`` its segment along its spike,
    ``along // SEG_PX``, and ``halves_b``, split ``b``) a column also passes where it lowers
    the residual by a quarter of the penalty on each half of ``halves_b`` *and* is a line, not
    a blob: with its one amplitude ``a = c / |b|^2``, each segment's share of the drop is
    ``2 a c_s - a^2 |b_s|^2`` (they sum to the drop ``c^2 / |b|^2``), and their sum without
    the ``TRIM_SEGMENTS`` largest must exceed ``SEG_SHARE`` of the penalty (a blob lights one
    segment, and the spike's empty rest costs; the same trimmed statistic as the line
    detector's, :mod:`simgen.gap.lines`); with ``BLIND_ONLY`` only where split ``a`` is blind
    to it: a line of its drop ``g`` (per half ``a^2 |b_h|^2``) would lower it on ``a``'s
    smaller half by at most a quarter of the penalty, ``g min_h |b_h|^2 / |b|^2 <= penalty /
    4``. With ``line_only`` (the wide part's selection, :mod:`simgen.gap.spike_widths`) the
    trimmed rule (without the ``trim_n`` largest segments) holds on either split. Returns the
    amplitudes (0 for columns left out).

    ``pre``: a dict kept with ``B`` (and its ``halves``, ``seg``, ``halves_b``) across calls:
    the sums that do not depend on ``y`` (per column and half ``|b|^2``, per segment, the Gram
    matrix ``B^T B``) are computed once into it (the same values: each entry is the same sum
    of the same products in the same order)."""

    from scipy import sparse

    k = B.shape[1]
    amp = np.zeros(k)
    active: list[int] = []
    B = sparse.csc_matrix(B)  # a spike covers a few % of the pixels
    second = SECOND_SPLIT and seg is not None and halves_b is not None

    def split(h):
        H2 = np.stack([h, ~h], axis=1).astype(np.float64)
        return H2, np.asarray(B.multiply(B).T @ H2) + 1e-30  # each column's |b|^2 per half

    def both_halves(H2, n2, r):
        c = np.asarray(B.T @ (H2 * r[:, None]))
        gains = np.where(c > 0, c * c / n2, 0.0)
        return gains.sum(axis=1), gains.min(axis=1) > 0.25 * penalty

    pre = {} if pre is None else pre
    if "a" not in pre:  # "a" last: a fit in another thread may be reading it
        pre["gram"] = (B.T @ B).toarray()
        pre["a"] = split(halves)
    H2a, n2a = pre["a"]
    gram = pre["gram"]
    if second:
        if "b" not in pre:
            ns = int(seg.max()) + 1 if seg.size else 1
            key = np.repeat(np.arange(k), np.diff(B.indptr)) * ns + seg
            pre["b"] = split(halves_b) + (ns, key, np.bincount(
                key, weights=B.data ** 2, minlength=k * ns).reshape(k, ns))
        H2b, n2b, ns, key, n2s = pre["b"]
    By = np.asarray(B.T @ y).ravel()  # each column's b . y
    r = y.copy()
    G = np.zeros((0, 0))
    while len(active) < min(k, MAX_SPIKES_TOTAL):
        # a spike must be seen on both halves (gain) and over some length (support)
        g, shape = both_halves(H2a, n2a, r)
        if second:
            _, on_b = both_halves(H2b, n2b, r)
            cs = np.bincount(key, weights=B.data * r[B.indices], minlength=k * ns).reshape(k, ns)
            a = np.clip(cs.sum(axis=1) / (n2s.sum(axis=1) + 1e-30), 0.0, None)
            gs = 2.0 * a[:, None] * cs - (a * a)[:, None] * n2s  # per segment; sum: the drop
            trim = np.sort(gs, axis=1)[:, : max(ns - trim_n, 0)].sum(axis=1)
            # split a is blind to the column only where a line of its drop would lower the
            # residual by under a quarter of the penalty on a's smaller half (too few of its
            # pixels there); where a line could pass a and the column does not, a has seen
            # that it is not a line, and b does not overrule it
            if BLIND_ONLY:
                on_b &= g * n2a.min(axis=1) / n2a.sum(axis=1) <= 0.25 * penalty
            line = trim > SEG_SHARE * penalty
            shape = (shape | on_b) & line if line_only else shape | (on_b & line)
        ok = (g > penalty) & shape & (support >= MIN_SUPPORT_PX)
        ok[active] = False
        if barred is not None:
            ok &= ~barred
        if not ok.any():
            break
        j = int(np.argmax(np.where(ok, g, -1.0)))
        # the active columns' Gram matrix, grown by the new column
        gj = gram[active + [j], j]
        G = np.block([[G, gj[:-1, None]], [gj[None, :-1], gj[-1:, None]]])
        active.append(j)
        sol = _nnls_gram(G, By[active])
        amp[:] = 0.0
        amp[active] = sol
        r = y - np.asarray(B @ amp).ravel()
    return amp


def fit_source_spikes(real: np.ndarray, sim0: np.ndarray, fit: np.ndarray, sources: np.ndarray,
                      tile_px: int, sat: float = 1.0, detect: np.ndarray | None = None,
                      emitters: list | None = None, cache: dict | None = None) -> dict | None:
    """Fit the photo-pair starburst (module docstring) to ``real`` on top of ``sim0`` on the
    fit pixels ``fit`` (H x W x 3, bool; directions found on ``detect``, H x W, default the
    same pixels, unless ``emitters`` (:func:`find_emitters`) are given); ``None`` when no spike
    is kept; ``cache``: a dict kept across the fits of one pair (the selection's basis,
    :func:`simgen.gap.spike_widths.spike_grid`, reused while the emitters, fit pixels and
    weights are the same). Returns
    ``field`` (H x W x 3, what the spikes add), ``spikes`` (per emitter:
    centre, angles in degrees, amplitudes), ``width_px``, ``falloff``, ``colour``,
    ``n_spikes``, ``n_candidates``, ``n_params`` and ``emitters``."""
    H, W = real.shape[:2]
    use = fit.all(axis=2)
    if detect is None:
        detect = use
    excess = real - sim0
    regs = extended_regions(sources)
    rpx = ridge_window(regs)
    thin_all = thin_part(excess, detect, rpx)
    ems = emitters if emitters is not None else find_emitters(
        ridge(excess.mean(axis=2), detect, rpx), sources, regs)
    if emitters is None and LINE_DETECT:
        ems = add_line_directions(ems, thin_all.max(axis=2), detect)
    if emitters is None and gap_lines.FRAME_LINES:
        ems = add_frame_lines(ems, thin_all.max(axis=2), detect, sources)
    if emitters is None and gap_emitters.LINE_OWNERS:
        ems = line_owners(ems, thin_all.max(axis=2), detect, sources)
    cols = [(e, a) for e in ems for a in e["angles"]]
    if not cols or use.sum() < 50:
        return None
    ys, xs = np.nonzero(use)
    w = 1.0 / np.clip(real[ys, xs].mean(axis=1), 1e-4, None)
    thin = thin_all[ys, xs]  # rows x 3
    y = thin.mean(axis=1) * w
    # the fit tiles in two halves alternating along every tile row and column (a spike crosses
    # both), and a second split for the directions the first is blind to (fit_halves)
    halves, halves_b = fit_halves(ys, xs, tile_px)
    sig = 1.4826 * float(np.median(np.abs(y - np.median(y))))
    n = y.size
    # BIC (Schwarz 1978) per parameter: free spike 3 (direction, offset, amplitude), shared 2
    p1 = BIC_FACTOR * np.log(n) * max(sig, 1e-9) ** 2
    penalty = np.array([(2.0 if e["kind"] == "shared" else 3.0) * p1 for e, _ in cols])
    hit = None if cache is None else cache.get("spike_grid")
    if hit is not None and hit[0] is ems and np.array_equal(hit[1], use) and \
            np.array_equal(hit[2], w):
        core, grid, wgrid = hit[3]
    else:
        core, grid = spike_grid(ys, xs, w, cols, n, WIDTHS_PX, FALLOFFS, SEG_PX)
        wgrid = spike_grid(ys, xs, w, cols, n, WIDE_SELECT_PX, FALLOFFS, SEG_PX, core)[1] \
            if WIDE_SELECT and WIDE_SELECT_PX else []
        if cache is not None:  # the emitters, fit pixels and weights: the same in every fit
            cache["spike_grid"] = (ems, use, w, (core, grid, wgrid))
    k_all = len(cols)
    lr = np.log(np.clip(real[ys, xs], 1e-12, None))
    s0 = sim0[ys, xs]
    ysf, xsf = ys.astype(float), xs.astype(float)

    def log_gap(Bk, sel, colour):
        """The fit tiles' log gap per half of split ``a`` with the spikes ``Bk[:, sel]``."""
        add = Bk[:, sel].sum(axis=1)[:, None] * colour[None, :]
        q = ((lr - np.log(np.clip(s0 + add, 1e-12, sat))) ** 2).sum(axis=1)
        return np.array([q[halves].sum(), q[~halves].sum()])

    cands = tuple(cols)
    mids = {rpx: thin}

    def target(wd):
        """The excess less its median over :func:`part_window` (rows x 3): a spike of FWHM
        ``wd`` survives it whole (the thin part for the narrow widths)."""
        win = part_window(wd, rpx)
        if win not in mids:
            mids[win] = thin_part(excess, detect, win)[ys, xs]
        return mids[win]

    def target_y(wd):
        """The weighted selection target for width ``wd``: ``y`` (the thin part) for the narrow
        widths, the part that keeps it (:func:`target`) for the wide ones."""
        return target(wd).mean(axis=1) * w if wd in WIDE_WIDTHS_PX else y

    def one_pass(barred):
        """Selection, refinement, fine grid and elimination with the columns ``barred`` out;
        ``None`` when the selection keeps none."""
        best = None
        for width, fall, B, support, segs, pre in grid:
            amp = _select(B, y, halves, penalty, support, segs, halves_b, barred, pre)
            k_on = int((amp > 0).sum())
            sse = float(((y - B @ amp) ** 2).sum())
            bic = n * np.log(max(sse, 1e-300) / n) + 2 * k_on * np.log(n)
            if k_on and (best is None or bic < best[0]):
                f = B @ amp
                # one colour for all spikes: per-channel gains by least squares, mean 1
                yc = thin * w[:, None]
                colour = np.clip((yc * f[:, None]).sum(0) / ((f * f).sum() + 1e-30), 0, None)
                colour = colour / colour.mean() if colour.mean() > 0 else np.ones(3)
                best = (bic, width, fall, amp, colour, f)
        if best is None and not wgrid:
            return None
        if best is None:  # none on the thin part: the wide part's alone, one colour for now
            best = (0.0, WIDTHS_PX[-1], FALLOFFS[0], np.zeros(k_all), np.ones(3), np.zeros(n))
        _, width, fall, amp, colour, f = best
        # wide candidates on the part that keeps them, less the thin spikes (spike_widths)
        wide = wide_selection(_select, wgrid, lambda wd: target(wd).mean(axis=1) * w - f,
                              penalty, sig, halves, halves_b, barred | (amp > 0), n) \
            if wgrid else np.zeros(k_all)
        amp = np.where(amp > 0, amp, wide)
        if not (amp > 0).any():
            return None
        # refine each kept spike's direction and offset (a line one pixel off its streak
        # explains little of it), one spike at a time against the others, then the amplitudes
        on = np.flatnonzero(amp > 0)

        def column(e, a, off, c0):
            cy = e["centre"][0] + off * np.cos(a)
            cx = e["centre"][1] - off * np.sin(a)
            al, ac = _geometry(ysf, xsf, cy, cx, a)
            return _profile(al, ac, width, fall, shifted_projection(e, a, cy, cx), c0) * w

        cl = list(cands)  # refined per pass; the candidates stay as found
        B = np.stack([column(cl[j][0], cl[j][1], 0.0, core[j]) for j in on], axis=1)
        a_on = np.where(wide[on] > 0, 0.0, amp[on])  # the wide ones are not refined here
        for i, j in enumerate(on):
            if wide[j] > 0:
                continue
            r = y - B @ a_on + B[:, i] * a_on[i]
            e, a = cl[j]
            bestg, bestc = -1.0, None
            for da in np.deg2rad([0.0] if e["kind"] == "shared" else REFINE_DEG):
                # a line shifted across by ``off`` has the same along-coordinate and its
                # across-coordinate less ``off`` (that of :func:`column`): the geometry once
                # per direction, on the pixels ahead of the emitter (and, for a point emitter,
                # within the cut of the widest shift; the spike is 0 elsewhere)
                al0, ac0 = _geometry(ysf, xsf, e["centre"][0], e["centre"][1], a + da)
                sub = al0 > 0
                if e.get("pixels") is None:
                    sub &= np.abs(ac0) < CUT_SIGMA * width / 2.3548 + \
                        np.abs(REFINE_OFFSET_PX).max()
                sub = np.flatnonzero(sub)
                pw = np.maximum(al0[sub], core[j]) ** (-fall)
                ws, rs, acs = w[sub], r[sub], ac0[sub]
                pj0 = _projection(e, a + da)
                # a point emitter's shifted lines all at once (the same values, row by row)
                bs = None if pj0 is not None else _cross(
                    acs[None, :] - REFINE_OFFSET_PX[:, None], width / 2.3548) * pw * ws
                for k_off, off in enumerate(REFINE_OFFSET_PX):
                    b = bs[k_off] if bs is not None else \
                        _cross(acs - off, width / 2.3548, pj0 - off) * pw * ws
                    c = float(b @ rs)
                    g = c * c / (float(b @ b) + 1e-30) if c > 0 else 0.0
                    if g > bestg:
                        cen = (e["centre"][0] + off * np.cos(a + da),
                               e["centre"][1] - off * np.sin(a + da))
                        bestg, bestc = g, ((sub, b), a + da, cen)
            full = np.zeros(y.size)
            full[bestc[0][0]] = bestc[0][1]
            B[:, i] = full
            cl[j] = ({"centre": [float(bestc[2][0]), float(bestc[2][1])], "kind": e["kind"],
                      "pixels": e.get("pixels")}, bestc[1])
            a_on[i] = max(float(full @ r) / (float(full @ full) + 1e-30), 0.0)

        # then the width and fall-off of the kept spikes on a finer grid
        geo_on = [_geometry(ysf, xsf, cl[j][0]["centre"][0], cl[j][0]["centre"][1], cl[j][1])
                  for j in on]
        proj_on = [_projection(*cl[j]) for j in on]
        core_on = core[on]
        fine = None
        for wd in FINE_WIDTHS_PX + WIDE_WIDTHS_PX:
            yw = target_y(wd)
            for fo in FINE_FALLOFFS:
                Bf = np.stack([_profile(al, ac, wd, fo, pj, c0)
                               for (al, ac), pj, c0 in zip(geo_on, proj_on, core_on)],
                              axis=1) * w[:, None]
                a_f = _nnls_tall(Bf, yw)
                # judged on the fit pixels' log gap, the score of the diagnosis
                add = (Bf @ a_f / w)[:, None] * colour[None, :]
                for k in SCALES:  # and one common scale (the linearised fit's bias)
                    g = float(((lr - np.log(np.clip(s0 + k * add, 1e-12, sat))) ** 2).sum())
                    if fine is None or g < fine[0]:
                        fine = (g, wd, fo, a_f * k)
        _, width, fall, a_on = fine
        wds = np.full(len(on), float(width))
        if PER_SPIKE_WIDTH:  # each spike its own width, by BIC on the log gap (spike_widths)
            wds, a_on = per_spike_widths(
                geo_on, proj_on, core_on, a_on, width, fall, colour, w, target_y, lr, s0, sat,
                halves, FINE_WIDTHS_PX + WIDE_WIDTHS_PX, BIC_FACTOR * np.log(n) * fine[0] / n)
        # backward elimination on the fit pixels' log gap, the diagnosis's score: a spike
        # stays only while it lowers it (the linear fit of the thin part can take a line that
        # the log gap does not want); the spike of least worth goes first
        Bk = np.stack([_profile(al, ac, wd, fall, pj, c0)
                       for (al, ac), pj, c0, wd in zip(geo_on, proj_on, core_on, wds)],
                      axis=1) * a_on[None, :]
        keep = a_on > 0
        g_cur = log_gap(Bk, keep, colour)
        while keep.sum():
            worth = []
            for i in np.flatnonzero(keep):
                k2 = keep.copy()
                k2[i] = False
                worth.append((float((log_gap(Bk, k2, colour) - g_cur).sum()), i))
            v, i = min(worth)
            if v > 0:
                break
            keep[i] = False
            g_cur = log_gap(Bk, keep, colour)
        return {"on": on, "keep": keep, "cols": cl, "a_on": np.where(keep, a_on, 0.0),
                "width": width, "wds": wds, "fall": fall, "colour": colour, "geo_on": geo_on,
                "proj_on": proj_on, "core_on": core_on, "g_cur": g_cur, "gap": float(g_cur.sum())}

    # stepwise with re-entry (REENTRY, module docstring): the columns the elimination dropped
    # are barred and the rest re-offered, until a pass drops none; the pass of the lowest fit
    # tiles' log gap is kept
    barred = np.zeros(k_all, bool)
    res = one_pass(barred)
    passes = [res] if res is not None else []
    while REENTRY and res is not None and len(passes) <= MAX_REENTRY:
        dropped = res["on"][~res["keep"]]
        if not dropped.size:
            break
        barred[dropped] = True
        res = one_pass(barred)
        if res is not None:
            passes.append(res)
    passes = [p for p in passes if p["keep"].any()]
    if not passes:
        return None
    res = min(passes, key=lambda p: p["gap"])
    on, cols, a_on, width, fall, colour = (res[k] for k in ("on", "cols", "a_on", "width",
                                                             "fall", "colour"))
    geo_on, proj_on, core_on, g_cur, wds = (res[k] for k in ("geo_on", "proj_on", "core_on",
                                                              "g_cur", "wds"))
    # the chromatic form (spikes stretched with wavelength, simgen.gap.streaks_chroma) when it
    # wins on the fit tiles' log gap by more than its one extra parameter's BIC penalty
    chroma = fit_chromatic(geo_on, proj_on, core_on, a_on, wds, fall, w,
                           target(wds.max()) if wds.max() in WIDE_WIDTHS_PX else thin, lr, s0,
                           sat, halves, g_cur, max(H, W))
    if chroma is not None:
        colour = np.asarray(chroma["gains"]) / max(float(np.mean(chroma["gains"])), 1e-30)
        a_on = np.asarray(chroma["amps"]) * float(np.mean(chroma["gains"]))
        fall = chroma["falloff"]
    amp, wd_all = np.zeros(len(cols)), np.full(len(cols), float(width))
    amp[on], wd_all[on] = a_on, wds
    sc = chroma["scales"] if chroma else [1.0, 1.0, 1.0]
    ext = chroma["extent_px"] if chroma and chroma["form"] else None
    field = np.zeros((H, W, 3))
    spikes, i = [], 0
    n_free = n_shared = 0
    dirs_used = set()
    for e in ems:
        ang, a_s, cen, wdl = [], [], [], []
        for a0 in e["angles"]:
            if amp[i] > 0:
                (cy, cx), a = cols[i][0]["centre"], cols[i][1]
                for c in range(3):
                    field[:, :, c] += amp[i] * colour[c] * spike_basis(
                        (H, W), cy, cx, a, wd_all[i] * sc[c], fall, _projection(*cols[i]),
                        core[i], (ext, sc[c]))
                ang.append(float(np.degrees(a)) % 360.0)
                a_s.append(float(amp[i]))
                cen.append([float(cy), float(cx)])
                wdl.append(float(wd_all[i]))
                if e["kind"] != "shared":
                    n_free += 1
                else:
                    n_shared += 1
                    dirs_used.add(round(a0, 9))
            i += 1
        if ang:
            spikes.append({"centre": e["centre"], "kind": e["kind"], "angles_deg": ang,
                           "amplitudes": a_s, "origins": cen, "widths_px": wdl})
    n_spk = int((amp > 0).sum())
    return {"field": field, "spikes": spikes,
            "width_px": float(width), "falloff": float(fall),
            "colour": [float(c) for c in colour], "n_spikes": n_spk,
            "n_candidates": len(cols),
            "chromatic": None if chroma is None or chroma["form"] is None else {
                k: chroma[k] for k in ("form", "extent_px", "scales", "wavelength_nm")},
            # 3 per free spike, 2 per spike on a shared direction, 1 per shared direction
            # used, 2 colour ratios, the width and the fall-off (+ the chromatic form's)
            "n_params": 3 * n_free + 2 * n_shared + len(dirs_used) + 4
            + int((wd_all[amp > 0] != width).sum())  # a spike's own width: 1 more
            + (chroma["n_extra"] if chroma else 0),
            "emitters": ems}
