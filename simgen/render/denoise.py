"""Denoising of the Monte Carlo (reflected-light) part of a light-group render.

The renderer splits each light group into

* the **directly seen emission** (primary rays that hit an emitter: Mitsuba's ``path``
  integrator with ``max_depth = 1``), which has no Monte Carlo noise except the anti-aliasing
  of emitter edges, and is never filtered: sources keep their luminance exactly;
* the **reflected light** (``path`` with ``hide_emitters = true``; light transport is linear,
  so emission + reflection is the full image of the group), which carries all of the noise.

Only the reflected part goes through the denoiser. ``"oidn"`` is Intel Open Image Denoise
(Áfra, *Intel Open Image Denoise*, 2019-2024, https://www.openimagedenoise.org; the ``RT``
filter, a U-Net trained on path-traced images) through the ``pyoidn`` binding, in HDR mode,
guided by the albedo and shading-normal AOVs, which are noise-free here (primary rays only,
box-filtered over >= 16 samples: ``cleanAux``). OIDN's HDR mode works in a log-like transfer
internally, so it takes absolute cd/m^2 values. It is not an unbiased estimator: on dim
surfaces beside bright ones it moved the mean by up to -11 % / +7 % (demo scenes, 8 spp), so
the denoised reflected light is rescaled per scene part to the noisy render's luminance sum
over that part, an unbiased estimate (:func:`match_part_means`). In the light groups of
``DIRECT_SPLIT`` (the glare group) the direct and the indirect light are denoised and matched
apart (:func:`denoise_split`). ``tests/test_render_noise.py`` checks the means of flat regions
against a high-spp reference. After that,
:func:`part_filter` smooths the residual low-frequency noise of the illumination (reflected
light over albedo) within each scene part, keeping each part's sum.

``"none"`` renders each group in one path-traced pass (as before the split). ``"auto"`` is
``"oidn"`` when ``pyoidn`` imports and ``"none"`` otherwise (with a warning).
"""

from __future__ import annotations

import warnings

import numpy as np

from simgen.errors import InputError
from simgen.photometry import REC709_Y

DENOISERS = ("oidn", "none", "auto")


def available() -> bool:
    """Whether the OIDN binding (``pyoidn``) imports on this machine."""
    try:
        import pyoidn  # noqa: F401
    except Exception:  # noqa: BLE001 - a missing or broken native library alike
        return False
    return True


def resolve(name: str) -> str:
    """The concrete denoiser of ``name`` (``auto`` -> ``oidn`` or ``none``)."""
    if name not in DENOISERS:
        raise InputError(f"denoiser: must be one of {', '.join(DENOISERS)}, got {name!r}")
    if name == "auto":
        if available():
            return "oidn"
        warnings.warn("render.denoiser = 'auto': pyoidn is not importable, rendering without "
                      "a denoiser (noisier images; pip install pyoidn)", RuntimeWarning,
                      stacklevel=3)
        return "none"
    if name == "oidn" and not available():
        raise InputError("denoiser: 'oidn' needs the pyoidn package (pip install pyoidn), "
                         "or set render.denoiser = 'none'")
    return name


def denoise(color: np.ndarray, albedo: np.ndarray | None, normal: np.ndarray | None,
            method: str = "oidn") -> np.ndarray:
    """Denoised copy of the HxWx3 linear radiance ``color`` (cd/m^2). ``albedo`` (0..1) and
    ``normal`` (unit vectors, any frame) are noise-free guides of the same size or None."""
    if method == "none":
        return color
    if method != "oidn":
        raise InputError(f"denoiser: unknown method {method!r}")
    import pyoidn

    c = np.ascontiguousarray(np.maximum(np.nan_to_num(color, nan=0.0, posinf=0.0), 0.0),
                             np.float32)
    if not np.any(c > 0):
        return c
    a = None if albedo is None else np.ascontiguousarray(np.clip(albedo, 0.0, 1.0), np.float32)
    n = None
    if normal is not None and a is not None:
        n = np.nan_to_num(np.asarray(normal, np.float32))
        n = np.ascontiguousarray(np.clip(n, -1.0, 1.0), np.float32)
    out = pyoidn.denoise(c, a, n, hdr=True, clean_aux=a is not None, quality="high")
    return np.maximum(np.asarray(out, np.float32), 0.0)


#: parts with fewer pixel centres than this keep the denoiser's output as it is. Rule: the
#: threshold of 256 / 128 / 64 that lowers the flat-region mean error of the mean of two renders
#: and the largest single-frame error on the parts it changes (README, "Render noise"; both
#: demo scenes at 400x225, 8 spp and 160x90, 48 spp, seeds 1 and 2): 128 against 256 took the
#: tunnel's car02 body from -3.03 % (frames -5.08 / -0.98 %) to -0.88 % (-2.31 / +0.55 %) and
#: the pedestrian's torso (244 px) from -1.08 % (-1.44 / -0.72) to -0.89 % (-1.37 / -0.41);
#: the largest single-frame change the other way: the left walkway at 160x90, -0.56 -> -0.79 %;
#: 64 changed nothing more on these scenes
MIN_PART_PIXELS = 128
#: the per-part factor is clipped to this range; above it, on the glossy parts, the part is left
#: unmatched (:func:`match_part_means`)
MAX_PART_SCALE = 1.1


def match_part_means(noisy: np.ndarray, denoised: np.ndarray, part_index: np.ndarray | None,
                     min_pixels: int = MIN_PART_PIXELS, outlier_parts=None) -> np.ndarray:
    """``denoised`` rescaled so that over each scene part (the pixels whose centre ray hits
    that part, ``part_index``) its summed luminance equals the noisy render's.

    The noisy Monte Carlo estimate is unbiased, so its sum over a part is an unbiased estimate
    of the part's reflected light (relative standard error about ``sigma_pixel / sqrt(N)`` over
    N pixels: random, it averages out over frames and seeds); the denoiser is not unbiased (it
    dims or brightens dim surfaces beside bright ones by a few %, the same way every frame).
    One factor per part, applied to all three channels, keeps the denoised chromaticity and adds
    no pixel noise. Parts with fewer than ``min_pixels`` pixels, or a non-positive sum, are left
    unchanged. The factor is clipped to ``[1 / MAX_PART_SCALE, MAX_PART_SCALE]``: the
    denoiser's bias measured on the demo scenes is within about +-10 %, and a larger ratio is
    a Monte Carlo outlier of the noisy sum (a firefly on a dim part: +17 % on a treeline at
    400x225, 8 spp), which the clip keeps from brightening the whole part by more than 10 %.
    On a diffuse part a firefly's place is random, so its light belongs to the whole part and
    the clipped factor spreads it there. On the parts of ``outlier_parts`` (bool per part; the
    renderer's: those that are not ``diffuse``) a noisy sum more than ``MAX_PART_SCALE`` above
    the denoised one leaves the part as denoised (factor 1): on a glossy coat the firefly (one
    or two pixels of 100-200x the part's median) sits at its highlights and edges, so a
    whole-part factor brightened the part's other pixels by 10 %. Measured (README, "Render
    noise"): the night road's oncoming car's windows at 400x225, 8 spp, the ambient group at 8
    spp (23 % of their flat luminance),
    fireflies in 4 of 14 seeded renders (noisy / denoised 1.17-1.32), their flat mean +0.91 +-
    0.31 % over seeds 1-14 (+2.33 % on seeds 1-2) with the clip, +0.29 +- 0.17 % (+0.13 %)
    with the part left to OIDN; the whole part -0.58 -> -0.94 % (reference SE 0.53 %). The
    same rule on every part took the night road's left treeline at 160x90 (diffuse, an
    ambient firefly in one render) from 1.13 to 1.40 % noise."""
    if part_index is None:
        return denoised
    w = np.asarray(REC709_Y, np.float64)
    yn = noisy.astype(np.float64) @ w
    yd = denoised.astype(np.float64) @ w
    idx = np.asarray(part_index).ravel() + 1  # -1 (nothing hit) -> 0
    n = np.bincount(idx, minlength=1)
    sn = np.bincount(idx, weights=yn.ravel(), minlength=len(n))
    sd = np.bincount(idx, weights=yd.ravel(), minlength=len(n))
    ok = (n >= min_pixels) & (sd > 0) & (sn > 0)
    ok[0] = False
    scale = np.where(ok, sn / np.where(ok, sd, 1.0), 1.0)
    if outlier_parts is not None:   # an outlier of the noisy sum: the part left as denoised
        op = np.zeros(len(scale), bool)
        flags = np.asarray(outlier_parts, bool)[:len(scale) - 1]
        op[1:1 + len(flags)] = flags
        unmatched = op & (scale > MAX_PART_SCALE)
        scale = np.where(unmatched, 1.0, scale)
    scale = np.clip(scale, 1.0 / MAX_PART_SCALE, MAX_PART_SCALE).astype(np.float32)
    return (denoised * scale[idx].reshape(part_index.shape)[..., None]).astype(np.float32)


#: the light groups whose reflected light is denoised as two components
#: (:func:`denoise_split`): the glare group, which carries the render noise (README, "Render
#: noise"); the ambient group's indirect light is smooth (sky, moon, fill) and its noise at
#: most 0.3 % of the luminance on the flat regions, so it keeps one OIDN pass
DIRECT_SPLIT = {"glare": True, "ambient": False, "all": True}


def denoise_split(color: np.ndarray, direct: np.ndarray, albedo: np.ndarray | None,
                  normal: np.ndarray | None, part_index: np.ndarray | None,
                  method: str = "oidn", one_pass: np.ndarray | None = None) -> np.ndarray:
    """The reflected light ``color`` denoised as two components, the direct light ``direct``
    (the integrator's ``direct.*`` channels: :func:`simgen.render.lights.integrator`) and the
    indirect light ``color - direct``, each by :func:`denoise` and matched to its own noisy
    sums per part (:func:`match_part_means`), then added. Light transport is linear in the
    paths, so the sum is the group's reflected light and each part keeps the noisy render's
    sum of each component (the mean is not moved).

    Why (README, "Render noise"): on a dim surface lit directly by far lamps and indirectly by
    small, very bright surfaces (a street lamp's head beside its luminaire, the road in front
    of a headlamp), the indirect light is a few rare large samples: at the night road's left
    treeline (160x90) about 10 % of the glare group's mean and nearly all of its variance,
    while the direct light is smooth (0.45 % per pixel at 195 spp). In one image OIDN treats a
    rare sample of a few times the local level as noise at low spp, but as a real feature at
    higher spp, where the sample's share of its pixel (1 / spp) makes it a bump of only
    0.5-0.8x above a clean direct-light background: it keeps a blob of it, and the noise
    between two renders after the denoiser grew with the samples (2.6 -> 4.7 % from 48 to 195
    spp). Denoised alone, the indirect light is a noisy image throughout and OIDN smooths it
    as such. Denoising the components of the path space apart is the decomposition of
    Zimmer et al., *Path-space motion estimation and decomposition for robust animation
    filtering*, CGF 34(4) (EGSR 2015), and of the diffuse / specular split of Bako et al.,
    *Kernel-predicting convolutional networks for denoising Monte Carlo renderings*, ACM TOG
    36(4) (SIGGRAPH 2017).

    ``one_pass`` (bool per part, or None): parts that keep the one-pass result, exactly that of
    :func:`denoise` and :func:`match_part_means` on ``color`` with ``outlier_parts=one_pass``
    (a third OIDN pass, run only where
    such a part is in view). The renderer passes the parts that are not ``diffuse``: on a glossy
    coat the direct light is the lamps' highlights, and denoised apart from the rest OIDN
    spread more of them into the part's flat pixels (400x225, the glare group at 35 spp, 4
    seeds, paired: the night road's car windows' flat mean +0.54 +- 0.08 %, car body +0.19 +-
    0.06 %; the tunnel's car05 body +0.77 -> +1.01 %, past the 1 % rule); with their pixels'
    whole light put in the direct image instead, the night road's car body's went +0.35 ->
    +1.53 % (OIDN's output on a part depends on its surroundings)."""
    c = np.asarray(color, np.float32)
    indirect = c - np.asarray(direct, np.float32)
    out = match_part_means(direct, denoise(direct, albedo, normal, method), part_index)
    out = out + match_part_means(indirect, denoise(indirect, albedo, normal, method), part_index)
    if one_pass is not None and part_index is not None:
        keep = np.append(np.asarray(one_pass, bool), False)   # index -1 (nothing hit): split
        whole = keep[np.asarray(part_index)]
        if whole.any():
            one = match_part_means(c, denoise(c, albedo, normal, method), part_index,
                                   outlier_parts=one_pass)
            out = np.where(whole[..., None], one, out)
    return out.astype(np.float32)


def denoise_reflected(color: np.ndarray, direct: np.ndarray | None, albedo: np.ndarray,
                      normal: np.ndarray, part_index: np.ndarray | None, method: str = "oidn",
                      one_pass=None, filtered: bool = True) -> np.ndarray:
    """The renderer's denoise chain for one light group's reflected light ``color``: OIDN and
    the part match (:func:`denoise`, :func:`match_part_means`), or, given the group's direct
    light ``direct`` (the integrator's ``direct.*`` channels; None: one pass; the renderer
    gives them in the groups of ``DIRECT_SPLIT``, RGB variants, ``adaptive_spp`` off),
    :func:`denoise_split` with the parts ``one_pass`` (bools per part: the renderer's are
    those that are not ``diffuse``) on one pass; then :func:`part_filter` if ``filtered``."""
    if direct is not None:
        out = denoise_split(color, direct, albedo, normal, part_index, method, one_pass=one_pass)
    else:
        out = match_part_means(color, denoise(color, albedo, normal, method), part_index,
                               outlier_parts=one_pass)
    return part_filter(out, albedo, normal, part_index) if filtered else out


BAND_TILE_PX = 16  # :func:`guide_bands`: the cells are parts intersected with 16 x 16 px tiles


def guide_bands(bands: np.ndarray, guide_y: np.ndarray, part_index: np.ndarray | None,
                tile: int = BAND_TILE_PX) -> np.ndarray:
    """The reflected light's multispectral bands (spectral variant, H x W x N, not denoised:
    Mitsuba's ``specfilm`` has no denoiser and the N bands share each path's one sampled
    wavelength set, so each band is far noisier than the RGB render) guided by the denoised RGB
    of the same light group (``guide_y``: its luminance, H x W).

    Rule: in each *cell* (one part label intersected with one ``tile`` x ``tile`` px tile) the
    spectrum's shape is taken as constant and the luminance distribution as the guide's:
    ``b_j(x) = guide_y(x) sum_cell b_j / sum_cell guide_y``. So the cell's band sums are the
    noisy render's (unbiased, as :func:`match_part_means` keeps part sums: the guide moves
    light within a cell, never between cells), the per-pixel noise is the guide's (the
    denoised RGB) plus the cell mean's, and the spectral shape is resolved per part and tile
    (a part lit by two lamp spectra mixes them per 16 px). A cross-spectral guide in the sense
    of joint (cross) filtering (Eisemann & Durand, SIGGRAPH 2004; Petschnigg et al., SIGGRAPH
    2004): the guide supplies the spatial detail, the target the cell-mean values. Pixels
    without a label, and cells whose guide or band sum is not positive, keep their bands."""
    b = np.asarray(bands, np.float32)
    if part_index is None:
        return b
    pi = np.asarray(part_index)
    H, W = pi.shape
    ty, tx = np.divmod(np.arange(H * W), W)
    nt = (W + tile - 1) // tile
    cell = np.where(pi.ravel() >= 0,
                    (pi.ravel().astype(np.int64) * ((H + tile - 1) // tile) + ty // tile) * nt
                    + tx // tile + 1, 0)
    _, inv = np.unique(cell, return_inverse=True)
    g = np.asarray(guide_y, np.float64).ravel()
    sg = np.bincount(inv, weights=g)
    flat = b.reshape(H * W, -1)
    sb = np.stack([np.bincount(inv, weights=flat[:, j].astype(np.float64), minlength=len(sg))
                   for j in range(flat.shape[1])], 1)
    ok = (sg > 0) & (sb.sum(1) > 0)
    if cell.min() == 0:
        ok[0] = False  # unlabelled pixels
    shape = np.where(ok[:, None], sb / np.where(ok, sg, 1.0)[:, None], 0.0)
    out = np.where(ok[inv][:, None], g[:, None] * shape[inv], flat)
    return out.reshape(b.shape).astype(np.float32)


#: :func:`part_filter`'s parameters (README, "Render noise": chosen on the demo scenes at
#: 400x225, 8 spp, against the 256-spp reference). The window's radius is a fraction of the
#: image width (14 px at 400 px wide, 6 px at 160, at least 2 px), sampled every ``radius // 4`` px
#: (at least 1) so that the cost per pixel stays the same at any size; ``sigma_s`` is half of it.
#: ``sigma_r_log`` (rule): the widest range Gaussian, of 0.05 / 0.07 / 0.1 / 0.12 / 0.14 / 0.2,
#: whose mean shift on flat regions (filtered against unfiltered, the same two renders: no
#: reference noise in it) is within 1 % on every flat region of both demo scenes at 400x225 and
#: at 160x90 (0.1: at most 0.7 %; 0.12: 1.0 %, 0.2: 2.9 %, a small verge patch beside a
#: light-pool boundary, where the range term pulls in the darker side)
PART_FILTER = {"radius_frac": 0.035, "sigma_r_log": 0.1,
               "min_normal_cos": 0.95, "min_albedo": 0.02, "ridge": 0.01}

_YW32 = np.asarray(REC709_Y, np.float32)
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def _shift(a: np.ndarray, dy: int, dx: int, fill) -> np.ndarray:
    """``out[y, x] = a[y + dy, x + dx]`` where that is inside the image, else ``fill``."""
    H, W = a.shape[:2]
    o = np.full_like(a, fill)
    o[max(0, -dy):H - max(0, dy), max(0, -dx):W - max(0, dx)] = \
        a[max(0, dy):H - max(0, -dy), max(0, dx):W - max(0, -dx)]
    return o


def part_core(part_index: np.ndarray) -> np.ndarray:
    """Pixels whose 3x3 neighbourhood has their own part label (no part edge, no anti-aliased
    mix of two surfaces in the albedo guide)."""
    core = part_index >= 0
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            core &= _shift(part_index, dy, dx, -2) == part_index
    return core


def part_filter(color: np.ndarray, albedo: np.ndarray, normal: np.ndarray,
                part_index: np.ndarray, params: dict | None = None) -> np.ndarray:
    """Label-aware smoothing of the *illumination* of a denoised reflected-light image.

    After OIDN the reflected light keeps a low-frequency residual where the denoiser has little
    to work with: the ceiling (lit only by light reflected from the walls and road) and thin
    strips like the left walkway (2.4-2.5 % between two renders at 400x225, 8 spp). On a
    diffuse surface the reflected radiance is ``albedo * E / pi`` (Lambert; Pharr, Jakob &
    Humphreys, *PBRT* 3rd ed., 5.5 / 8.3), so the illumination ``I = color / albedo`` is smooth
    where the texture is not; it is smoothed and multiplied back by the albedo, which keeps the
    texture. The filter is a weighted local-linear regression (a kernel regression of order 1:
    no bias on a linear gradient, also at a part's edge where the window is one-sided;
    Takeda, Farsiu & Milanfar, *Kernel regression for image processing and reconstruction*,
    IEEE TIP 16(2), 2007) with the cross-bilateral weight (Tomasi & Manduchi, ICCV 1998;
    Eisemann & Durand, SIGGRAPH 2004) of a pixel ``q`` for a pixel ``p``:

    * ``q`` has the same part label as ``p`` and both are in :func:`part_core` (never across
      labels, never from an edge pixel whose albedo and radiance mix two surfaces);
    * the shading normals agree (cosine >= ``min_normal_cos``): creases are not blurred;
    * a spatial Gaussian (``PART_FILTER``: window radius 3.5 % of the image width, sigma half
      of it);
    * a range Gaussian on the log luminance of the illumination (``sigma_r_log``, 0.1):
      differences of a few % (the residual noise) are averaged, real steps (light-pool
      boundaries, shadow edges: 20 % and more) are not; a wider one (0.2) took a few weight-%
      from the darker side of a 25-30 % step and lowered the brighter side's mean by 1-3 %
      (and, through the part-sum rescale below, the part's flat pixels against the rest).

    Edge pixels and pixels without a label keep ``color``. The result is rescaled per part so
    that its luminance sum over the part's core pixels equals ``color``'s (the denoised light,
    itself matched to the unbiased noisy sum by :func:`match_part_means`): the filter moves
    light within a part, never between parts, and keeps each part's total."""
    p = dict(PART_FILTER, **(params or {}))
    pi = np.asarray(part_index)
    r = max(2, int(round(p["radius_frac"] * pi.shape[1])))
    st, sigma_s = max(1, r // 4), 0.5 * r
    core = part_core(pi)
    c = np.asarray(color, np.float32)
    a = np.maximum(np.asarray(albedo, np.float32), np.float32(p["min_albedo"]))
    n = np.nan_to_num(np.asarray(normal, np.float32))
    n = n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-6)
    ill = c / a
    logy = np.log(np.maximum(ill @ _YW32, 1e-12)).astype(np.float32)
    H, W = pi.shape
    # weighted sums of the linear fit's normal equations, basis (1, dx / r, dy / r):
    # S[k] = sum w * u_a * u_b over (a, b) in _PAIRS, T[a] = sum w * u_a * ill (per channel)
    S = np.zeros((6, H, W), np.float32)
    T = np.zeros((3, H, W, 3), np.float32)
    lab = np.where(core, pi, -2)          # edge pixels neither give nor take
    inv2r = np.float32(1.0 / (2 * p["sigma_r_log"] ** 2))
    offsets = st * np.arange(-(r // st), r // st + 1)   # symmetric, with the centre
    for dy in offsets.tolist():
        for dx in offsets.tolist():
            if dy * dy + dx * dx > r * r:
                continue
            # the overlap of the image and its copy shifted by (dy, dx): views, no copies
            ys, yq = slice(max(0, -dy), H - max(0, dy)), slice(max(0, dy), H - max(0, -dy))
            xs, xq = slice(max(0, -dx), W - max(0, dx)), slice(max(0, dx), W - max(0, -dx))
            w = (lab[ys, xs] == lab[yq, xq]) & core[ys, xs]
            if dy or dx:  # a pixel always agrees with itself, also where its normal is
                # degenerate (an anti-aliased AOV whose samples' normals cancel): so every
                # core pixel has weight >= 1 and its normal equations are regular
                w &= np.einsum("ijk,ijk->ij", n[ys, xs], n[yq, xq]) >= p["min_normal_cos"]
            d = logy[yq, xq] - logy[ys, xs]
            w = w * np.exp(-(d * d) * inv2r - np.float32((dy * dy + dx * dx)
                                                          / (2 * sigma_s ** 2)))
            u = (1.0, dx / r, dy / r)
            for k, (i, j) in enumerate(_PAIRS):
                S[k, ys, xs] += np.float32(u[i] * u[j]) * w
            wi = w[..., None] * ill[yq, xq]
            for i in range(3):
                T[i, ys, xs] += np.float32(u[i]) * wi
    M = np.empty((H, W, 3, 3), np.float32)
    for k, (i, j) in enumerate(_PAIRS):
        M[..., i, j] = M[..., j, i] = S[k]
    B = np.moveaxis(T, 0, 2)              # (H, W, 3 basis, 3 channels)
    wsum = S[0]
    M[..., 1, 1] += p["ridge"] * wsum
    M[..., 2, 2] += p["ridge"] * wsum
    M[~core] = np.eye(3, dtype=np.float32)
    fit = np.maximum(np.linalg.solve(M, B)[..., 0, :], 0.0)
    out = np.where(core[..., None], a * fit, c).astype(np.float32)
    # per part: the core's luminance sum back to color's (light moves within a part only)
    idx = np.where(core, pi, -1).ravel() + 1
    s_in = np.bincount(idx, weights=(c @ _YW32).ravel().astype(np.float64))
    s_out = np.bincount(idx, weights=(out @ _YW32).ravel().astype(np.float64),
                        minlength=len(s_in))
    scale = np.where(s_out > 0, s_in / np.where(s_out > 0, s_out, 1.0), 1.0)
    scale[0] = 1.0
    return (out * scale[idx].reshape(H, W, 1).astype(np.float32)).astype(np.float32)
