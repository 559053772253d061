"""Saturated-pixel-aware glare reduction (the paper's Algorithm 1, "spa").

The paper: Alam, Kaleem and Kelouwani (2024). Modules: :mod:`~deglare.methods.spa.estimate` (the
algorithm, :func:`spa` / :func:`spa_estimate`), :mod:`~deglare.methods.spa.dark_points` (step 1),
:mod:`~deglare.methods.spa.footprints` (step 2's layers), :mod:`~deglare.methods.spa.sources`
(one channel's problem, step 3), :mod:`~deglare.methods.spa.solver` (its constrained solver),
:mod:`~deglare.methods.spa.glare` (glare sums of the sampled GSF), :mod:`~deglare.methods.spa.colour`
(step 6, the output on the saturated set).

Model: the capture is ``Y = min(G * X, s)`` (GSF convolution, then clipping at the saturation
level ``s``; DESIGN.md order of the camera model). Split ``Y`` into the saturated set ``S`` and the
unsaturated set ``U`` (per channel). Within ``near_clip_px`` (2) of a pixel clipped in any
channel no channel is a datum: a colour-filter-array capture clips at its photosites, before
demosaicing, and an interpolated channel next to clipped sites mixes clipped and unclipped
ones (a Bayer capture of a disk 200 times the clip level: blue reads 0.94 of its clip level on
the disk's pixels around the one that clips, 196 times in truth; Menon's demosaicing
undershoots next to them, down to 0 after the ISP's clip). No constraint or data row lies in
that band (a 0 there capped every source of the channel at 0). By default the band is 2 px,
and none when the channels are identical (a mono sensor's replicated channels were never
demosaiced, and there the band only loosens the tightest constraints: on the mono night
captures of ``spa_check`` it doubled the log-RMSE next to the sources). Split the radiance into
``X_s`` (on ``S``) and ``X_u`` (on ``U``). Wiener
deconvolution of the clipped capture underestimates the glare of the sources (their capture was
cut at ``s``); Algorithm 1 estimates ``X_s`` from the stray light it leaves in the dark parts of
``U``, substitutes the capture it implies into ``S`` and then deconvolves:

1. Dark pixels ``D`` (dark channel prior, He et al. 2009/2011, on a Gaussian-blurred image): the
   unsaturated image is blurred with a Gaussian (``blur_sigma_px``, normalised convolution that
   ignores saturated pixels), divided per channel by the clip level, and its dark channel (minimum
   over channels) is taken; the frame is tiled in cells of ``cell_px`` (at least the 15 x 15
   dark-channel patch; by default sized for about ``dark_points`` cells) and the darkest pixel of
   each cell, outside a ``margin_px`` band around ``S``, joins ``D``. There, by the prior, the
   scene radiance is near 0 and the capture is the stray-light estimate (the raw value at the
   selected pixel: blurred values are biased up where the glare is curved, near the sources).
2. Per channel and saturated connected component ``k`` (8-connectivity) ``X_s`` is a
   non-negative combination of nested layers of the clipped footprint plus a point core:
   ``X_s = sum_j x_kj 1[d_k >= t_j] + c_k delta(q_k)``, with ``d_k`` the distance (px) of a pixel
   to the component's boundary (distance transform minus 1), thresholds ``t_j = 0, 1, 2, 4, 8,
   ...`` (up to ``max_layers``) and ``q_k`` the innermost pixel. That is: a radiance that does not
   decrease inwards, the shape of a source whose own halo saturated the pixels around it. Why not
   per pixel: the far glare only depends on the integrated radiance ``sum_j x_kj |L_kj| + c_k``,
   so a per-pixel ``X_s`` is not identifiable from ``U``; one uniform radiance per component
   (layer 0 only) fails for compact sources (a headlamp's footprint is mostly its saturated halo)
   and a point fails for extended ones (a tunnel exit); the layers span both, and the
   non-exceedance constraints next to the footprint choose among them. Components beyond the
   ``max_components - 1`` largest share one uniform radiance (their glare is minor).
3. Solve, per channel, ``min_{x, c >= 0} sum_{p in D} rho_q(Y(p) - (G*X_s)(p)) + sum_pairs
   rho_0.5(dY - d(G*X_s))`` subject to ``(G*X_s)(p) <= Y(p) + tau(p)`` on ``D``, on the ring
   (the first layer of ``U`` outside the avoided band around ``S``) and on the pairs' points
   (:mod:`~deglare.methods.spa.solver`). The ring and the *halo pairs* are sampled per group of
   components (an even share of ``ring_points`` each, at least 16; a uniform sample of the
   whole ring left the small components of a tunnel frame without rows, and their radiance
   went to 1e4 times the clip level). A halo pair (compact components only, area <= 78 px):
   a near point just outside the avoided band and a far one 5 px farther out, ``dY =
   Y(near) - Y(far)``: a source's halo falls off between them as its GSF does, the scene
   locally does not on average, so the difference measures the source's own glare where it is
   strongest without the scene's level (median fit: its scene part has no sign). Without the
   pairs the far dark points alone weigh the sources, and on camera captures, where the halo
   of a 200-times-clip disk is below the scene 5 px out, most sources were classed as clipped
   surfaces (median error 80 % on the camera test captures of
   ``tests/test_deglare_methods_spa_camera.py``; with the pairs 20 %).
   This is the paper's step 3 (the scene's own light at
   ``D``, ``v = (G*X_u)(D) >= 0``, penalised by ``lam``, with the paper's
   ``Y_u - G*(X_s + X~_u) >= 0`` at the least admissible ``X~_u = 0``) with the data misfit
   in the L1 norm: eliminating ``v`` gives the check loss ``rho_q`` of quantile regression
   (Koenker and Bassett 1978) at ``q = min(1, lam) / (1 + min(1, lam))``; the default
   ``lam = 1/3`` is ``q = 0.25``, a robust *lower envelope* of the stray light (on rendered
   scenes most light at ``D`` is the scene's own, a positive contamination the L2 fit follows).
   ``lam -> 0`` (``q -> 0``): positive residuals are free, the answer explains as much stray
   light as the constraints allow; ``lam >= 1``: least absolute deviations (the median). The
   problem is one linear programme solved exactly by HiGHS (``scipy.optimize.linprog``); its
   status, iterations and largest scaled constraint violation are recorded per channel in
   ``info["channels"][c]["solver_info"]`` (``"solver"``: ``"optimal"`` or the failure,
   ``"constraint_violation"``, ``"prior_outlier_share"``: the share of ``D`` whose light the
   fit leaves to the scene, a measure of how far the dark-channel prior fails there).
   ``tau = tol * Y + 3 sigma`` with ``sigma`` the noise at ``D`` (Immerkaer's second-difference
   estimator, scaled as shot noise for brighter points), plus, on a colour capture, how far the
   row's value lies below the lesser of its two neighbours along a row or a column
   (``bound_px`` 1; :func:`~deglare.methods.spa.sources._row_bounds`): the demosaicing's
   zipper next to clipped photosites takes alternate pixels far below the light underneath
   (the Bayer mosaic's period 2), and those rows capped the demo's lamps at a median 0.06 of
   their radiance; a smooth halo (monotone outwards, a maximum along its tangent) never lies
   below both neighbours, so there nothing moves. Within 7.5 px of the avoided band no row
   lies at a *censored* 0 or within ``floor_px`` (1.5) of one
   (:func:`~deglare.methods.spa.sources._off_floor`): a 0 where another channel is lit
   (above 10 noise sigmas) is the colour matrix's or the demosaicing's undershoot cut at the
   ISP's floor, and the scene's part of it can be negative; a 0 where every channel is dark
   is the rectified noise floor and stays a datum.
   Sources and surfaces (:mod:`~deglare.methods.spa.sources`): a saturated component is a glare
   *source* only if its halo asks for more light than its clipped capture holds: its fitted
   integrated radiance is at least ``SOURCE_FACTOR`` (2) times the clip-level content of its
   footprint, ``|F| s / g(0)``. The others are extended clipped *surfaces*, held at ``s / g(0)``
   (the radiance that just clips), with their glare subtracted as known, and the sources are
   re-fitted without them until the classes are stable (at most 4 rounds). The classes are
   decided per channel, so a coloured light can be a source in one channel and a surface in
   another (a hue shift that is not yet corrected).
   The scene's own stray light (``scene_glare``): the prior attributes all light at ``D`` to
   the sources, but the scene glares too; after a first solve, the pixels whose source glare
   (the estimate as point sources) is below ``scene_fraction`` of the capture are taken as
   scene with radiance ``Y / g(0)``, their glare at the points (direct sums, the 3 x 3
   neighbouring 16-px blocks exactly, farther blocks at their centroids) is removed from the
   data with its uncertainty (``SCENE_UNCERTAINTY`` = 25 %) added to ``tau``, and step 3 is
   solved again.
   The paper's third constraint ``((G*X_s) + Y_u) deconv G >= 0`` (a non-negative output) equals
   the non-exceedance constraint to first order in the glare fraction, because the inverse of
   ``G = p1 delta + k`` is ``(delta - k/p1)/p1 + O(k^2)``; it is not imposed separately.
4. Substitute: ``Y^ = Y`` on ``U`` and ``max(G*X_s, s)`` on ``S`` (a clipped pixel was at least
   ``s``), with ``G*X_s`` summed directly on ``S`` when that
   is cheap, else from one full-size FFT convolution (:func:`simgen.camera.convolve.convolve`).
5. ``Y' = Wiener(Y^, G, nsr)`` (:mod:`deglare.methods.wiener`, same ``nsr``), its correction
   ``Y' - Y^`` weighted by the local signal-to-noise ratio (``keep_noise``, default on:
   :mod:`deglare.methods.noise_gain`; the full inverse scales the capture's noise by ``1 / g0``
   where nothing glares, 0.5-1.5 dB of PSNR lost at low glare on the demo's cameras): with no
   saturated pixel, ``Y^ = Y`` and spa is exactly ``wiener(Y, keep_noise=True)`` (and with
   ``keep_noise=False`` plain Wiener).
6. The output on ``S`` (:mod:`~deglare.methods.spa.colour`): each clipped channel at most its
   clip level (the glare-free capture clips there too), and the core of a coloured light
   classed as a source in some channel in its fringe's colour (no hue flips).

Guard (a choice the paper does not face): when more than ``max_saturated_fraction`` (18 %) of
the pixels clip in some channel, ``S`` stays at the clip level and spa is Wiener on the clipped
capture. Set from a measured curve: spa's log-RMSE minus Wiener's, per capture, by spa's own
clipped share (any channel at its clip level), on the current camera model's ``demo`` and
``spa_check`` datasets (2026-12-15; 320 captures, both TFs counted), the guard at 25 %:

=====================  ===  ==========================  ======================================
spa's clipped share    n    spa - Wiener log-RMSE       where
=====================  ===  ==========================  ======================================
1 - 8.1 %              ...  -0.153 .. +0.207 by bin     spa better on most (GoPro tunnel e3:
                                                        +0.21, surfaces read as sources)
8.1 - 19.2 %           0    (no capture)
19.2 % (IDS mono)      2    +0.146                      tunnel, exposure 4: -10.5 dB PSNR
20.9 %                 2    +0.110                      -11.0 dB
23.9 %                 2    +0.207                      -13.7 dB
25.9 % and above       ...  0 (the guard)
=====================  ===  ==========================  ======================================

Every capture from 19 % on is worse with the estimate (its clipped set is the lit tunnel walls,
the dark points' light the scene's own) and none lies between 8.1 and 19.2 %; 18 % sits in that
gap, below the three that lost. (An earlier curve, on datasets of an older camera model, had two
captures at 10-20 % that spa improved and none at 20-30 %, hence the former 25 %.) Above it the
clipped set is the scene itself (tunnel walls, a bus side, the exit) rather than a few lights,
the dark points' light is the scene's own (``prior_outlier_share`` 0.86-1.0) and the fit turns
that light into source radiance: 4-20 times too much on the 1.1-4-times-clip surfaces of a
tunnel frame.

The basis ``(G * 1[S_k])(p)`` is summed directly at the few hundred/thousand points ``p`` of
``D`` and the ring (exact); when ``points x saturated pixels`` exceeds ``direct_budget`` the
footprint is summed in blocks of ``b x b`` pixels placed at their centroids (error of order
``b/distance`` at the far points). Everything is per channel, so chromatic GSFs and per-channel
clip levels (white balance) work.
"""

# the _-names: internals the tests check directly
from deglare.methods.spa.dark_points import _cell_argmin as _cell_argmin
from deglare.methods.spa.estimate import PARAMS, SpaResult, spa, spa_estimate
from deglare.methods.spa.glare import _image_glare_at as _image_glare_at
from deglare.methods.spa.glare import _Kernel as _Kernel
from deglare.methods.spa.solver import _lsi as _lsi
from deglare.methods.spa.sources import SourceEstimate

__all__ = ["PARAMS", "SourceEstimate", "SpaResult", "spa", "spa_estimate"]
