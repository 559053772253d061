"""Saturated-pixel-aware glare reduction (the paper's Algorithm 1, "spa").

Model: the capture is ``Y = min(G * X, s)`` (GSF convolution, then clipping at the saturation
level ``s``; DESIGN.md order of the camera model). Split ``Y`` into the saturated set ``S`` and the
unsaturated set ``U``, and the radiance into ``X_s`` (on ``S``) and ``X_u`` (on ``U``). Wiener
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
3. Solve ``min_{x, c >= 0, v >= 0} ||Y(D) - (G*X_s)(D) - v||_2^2 + lam * ||v||_1`` with
   ``v = (G*X_u)(D)`` subject to ``Y - G*X_s >= -tau`` on ``D`` and on the ring of ``U`` pixels
   bordering ``S`` (the paper's ``Y_u - G*(X_s + X~_u) >= 0`` with the unsaturated radiance at its
   least admissible value, 0; ``X_u(D) >= 0`` makes ``v >= 0``). The optimal ``v`` is
   ``max(0, r - lam/2)`` for the residual ``r``, so ``v`` is eliminated exactly and the objective
   becomes the one-sided Huber loss of ``r`` in the few unknowns ``(x, c)``. Solved in two steps:
   the ``lam -> inf`` limit, a linear programme (maximise the explained stray light, HiGHS
   ``linprog``), then the Huber objective by an active set on its pieces, each step an exact
   least-squares problem with inequality constraints (Lawson & Hanson 1974, ch. 23, LSI -> LDP
   -> ``scipy.optimize.nnls``), accepted only while it lowers the objective and stays feasible.
   ``tau = tol * Y + 3 sigma`` with ``sigma`` the noise at ``D`` (Immerkaer's second-difference
   estimator, scaled as shot noise for brighter points); the default ``lam`` is
   ``2 * max(3 sigma, tol * median Y(D))`` (relative to ``s``): residuals within the noise are
   fitted in least squares, larger ones are scene content and cost linearly.
   The scene's own stray light (``scene_glare``): the prior attributes all light at ``D`` to
   the sources, but the scene glares too (``v``); after a first solve, the pixels whose source
   glare (the estimate as point sources) is below ``scene_fraction`` of the capture are taken as
   scene with radiance ``Y / g(0)``, their glare at the points (direct sums, the 3 x 3
   neighbouring 16-px blocks exactly, farther blocks at their centroids) is removed from the data
   with its uncertainty (``SCENE_UNCERTAINTY`` = 25 %) added to ``tau``, and step 3 is solved
   again. On the published camera GSFs this halves the overestimate when the sources barely clip.
   The paper's third constraint ``((G*X_s) + Y_u) deconv G >= 0`` (a non-negative output) equals
   the non-exceedance constraint to first order in the glare fraction, because the inverse of
   ``G = p1 delta + k`` is ``(delta - k/p1)/p1 + O(k^2)``; it is not imposed separately.
4. Substitute: ``Y^ = Y`` on ``U`` and ``max(G*X_s, s)`` on ``S`` (a clipped pixel was at least
   ``s``), with ``G*X_s`` summed directly on ``S`` when that is cheap, else from one full-size
   FFT convolution (:func:`simgen.camera.convolve.convolve`).
5. ``Y' = Wiener(Y^, G, nsr)`` (:mod:`deglare.methods.wiener`, same ``nsr``): with no saturated
   pixel, ``Y^ = Y`` and spa is exactly Wiener.

Guard (a choice the paper does not face): when more than ``max_saturated_fraction`` (50 %) of the
pixels clip, the saturated set is the scene itself rather than a few light sources, and the
dark-channel estimate of their stray light has no basis (measured on the demo's heavy-saturation
captures, 57 % clipped: the estimate ruined the frame, PSNR 20.5 dB against 24.0 for the input);
``S`` then stays at the clip level and spa is Wiener on the clipped capture.

The basis ``(G * 1[S_k])(p)`` is summed directly at the few hundred/thousand points ``p`` of
``D`` and the ring (exact); when ``points x saturated pixels`` exceeds ``direct_budget`` the
footprint is summed in blocks of ``b x b`` pixels placed at their centroids (error of order
``b/distance`` at the far points). Everything is per channel, so chromatic GSFs and per-channel
clip levels (white balance) work.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import linalg, ndimage, optimize

from deglare.methods.common import (
    as_image,
    central_value,
    check_not_all_saturated,
    check_nsr,
    gsf_channel,
    require_gsf,
    saturated_mask,
    saturation_levels,
    wiener_deconvolve,
)
from simgen.camera.convolve import convolve
from simgen.camera.gsf import ParametricGSF, RadialTableGSF
from simgen.errors import InputError

PARAMS = {
    "nsr": "noise-to-signal ratio of the final Wiener deconvolution (default 1e-4)",
    "refine": "residual-correction steps of the final Wiener deconvolution (default 0)",
    "patch_px": "dark-channel patch (He et al.), the smallest cell for D (default 15)",
    "dark_points": "target number of dark pixels D (one per cell; default 800)",
    "cell_px": "cell size for D in pixels (default: from dark_points, at least patch_px)",
    "blur_sigma_px": "Gaussian blur before the dark channel (default 1.5 px)",
    "margin_px": "D keeps this far from saturated pixels (default 3 px)",
    "max_components": "saturated components with their own radiance (default 24)",
    "max_saturated_fraction": "above this clipped share of the frame, no source estimate "
                              "(Wiener on the clipped capture; default 0.5)",
    "max_layers": "nested footprint layers per component (default 6)",
    "scene_glare": "remove the scene's own stray light at D and re-estimate (default true)",
    "scene_fraction": "pixels whose estimated source glare is below this fraction of the capture "
                      "count as scene (default 0.1)",
    "ring_points": "U pixels bordering S used as constraints (default 800)",
    "tol": "relative tolerance of the non-exceedance constraint (default 0.02)",
    "lam": "L1 weight on (G*X_u)(D), relative to the clip level (default: from the noise)",
    "direct_budget": "largest points x pixels for the exact direct-sum basis (default 3e7)",
}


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

    @property
    def integrated(self) -> float:
        """Integrated radiance ``sum_j x_j |L_j| + c`` (input units x pixels)."""
        return sum(a * x for _, a, x in self.layers) + self.radiance_core


@dataclass
class SpaResult:
    output: np.ndarray  # H x W x C float32
    sources: list = field(default_factory=list)
    filled: np.ndarray | None = None  # Y^: the capture with S substituted (float64)
    info: dict = field(default_factory=dict)


def spa(image, gsf, *, saturation=None, **params) -> np.ndarray:
    """Linear stage: saturated-pixel-aware deconvolution; returns ``H x W x C`` float32."""
    return spa_estimate(image, gsf, saturation=saturation, **params).output


def spa_estimate(image, gsf, *, saturation=None, nsr: float = 1e-4, refine: int = 0,
                 patch_px: int = 15,
                 dark_points: int = 800, cell_px: int | None = None,
                 blur_sigma_px: float = 1.5, margin_px: int = 3, max_components: int = 24,
                 ring_points: int = 800, tol: float = 0.02, lam: float | None = None,
                 direct_budget: float = 3e7, max_layers: int = 6, scene_glare: bool = True,
                 scene_fraction: float = 0.1, max_saturated_fraction: float = 0.5) -> SpaResult:
    """Algorithm 1 with its intermediate estimates (see the module docstring)."""
    img = as_image(image, "spa")
    H, W, C = img.shape
    require_gsf(gsf, "spa", C)
    nsr = check_nsr(nsr, "spa")
    patch_px = int(patch_px)
    if patch_px < 1:
        raise InputError(f"spa: patch_px = {patch_px} must be >= 1")
    if H < patch_px or W < patch_px:
        raise InputError(f"spa: image {H}x{W} is smaller than the {patch_px}x{patch_px} "
                         "dark-channel patch")
    if max_components < 1:
        raise InputError(f"spa: max_components = {max_components} must be >= 1")
    if not (0 <= tol < 1):
        raise InputError(f"spa: tol = {tol} must be in [0, 1)")
    levels = saturation_levels(saturation, C, "spa")
    mask = saturated_mask(img, levels)
    check_not_all_saturated(mask, "spa")
    if not mask.any():
        out = wiener_deconvolve(img, gsf, nsr, refine)
        return SpaResult(out.astype(np.float32), [], img,
                         {"saturated_px": 0, "note": "no saturated pixel: Wiener"})

    any_sat = mask.any(axis=2)
    unsat = ~any_sat
    frac = float(any_sat.mean())
    if frac > max_saturated_fraction:
        # most of the scene itself clipped: the saturated set is no longer a few light sources
        # and the dark-channel stray-light estimate has nothing to stand on; keep S at the clip
        # level (the least that was there) and deconvolve, i.e. Wiener on the clipped capture
        out = wiener_deconvolve(img, gsf, nsr, refine)
        return SpaResult(out.astype(np.float32), [], img,
                         {"saturated_px": int(any_sat.sum()),
                          "note": f"{100 * frac:.1f} % of the pixels clipped (> "
                                  f"{100 * max_saturated_fraction:.0f} %): no source estimate, "
                                  "Wiener on the clipped capture"})
    # 1. blurred unsaturated image (normalised convolution, float32 on values normalised by
    #    the clip level) and its dark channel; channels that never clipped (level inf) are
    #    normalised by their maximum instead
    norm = np.where(np.isfinite(levels), levels, np.maximum(img.reshape(-1, C).max(axis=0), 1e-30))
    den = _gauss(unsat.astype(np.float32), blur_sigma_px)
    num = _gauss(np.where(unsat[:, :, None], img / norm[None, None, :], 0.0).astype(np.float32),
                 blur_sigma_px)
    blurred_n = num / np.maximum(den, 1e-12)[:, :, None]
    dark = blurred_n.min(axis=2)
    near = _dilate(any_sat, max(int(margin_px), 1))
    cand = unsat & ~near & (den > 0.5)
    if cell_px is None:
        cell = max(patch_px, int(math.ceil(math.sqrt(H * W / max(int(dark_points), 1)))))
    else:
        cell = max(int(cell_px), 1)
    dy, dx = _cell_argmin(np.where(cand, dark, np.inf), cell)
    if dy.size < 3:
        raise InputError(f"spa: only {dy.size} unsaturated pixel(s) at least {margin_px} px away "
                         "from saturated ones; cannot estimate stray light")

    info: dict = {"saturated_px": int(any_sat.sum()), "dark_points": int(dy.size),
                  "cell_px": cell, "channels": []}
    probs = {c: _ChannelProblem(
        img[:, :, c], blurred_n[:, :, c] * norm[c], mask[:, :, c], float(levels[c]), gsf, c, W,
        (dy, dx), blur_sigma_px, max_components, ring_points, tol, lam, direct_budget,
        max(int(max_layers), 1)) for c in range(C) if mask[:, :, c].any()}
    results = {c: p.solve(final=not scene_glare) for c, p in probs.items()}
    if scene_glare:
        # 3b. the scene's own stray light: the scene is the unsaturated pixels where the first
        #     estimate's source glare (point sources at the cores, on a 4-px grid) is below
        #     scene_fraction of the capture, with radiance Y / g(0); its glare at the points
        #     (minus each pixel's own term) is removed from the data, sources re-estimated
        for c, p in probs.items():
            pts = [(src.core_yx if src.core_yx is not None else
                    tuple(int(round(v)) for v in src.centroid_yx), src.integrated)
                   for src in results[c][0] if src.integrated > 0]
            glare_s = _point_glare_map(pts, p.kern, H, W, step=4)
            y = img[:, :, c]
            g0 = central_value(gsf, H, W, c)
            scene = np.where(~mask[:, :, c] & (glare_s < scene_fraction * y),
                             np.maximum(y, 0.0) / g0, 0.0)
            off = np.zeros(p.py.size)  # at D only: next to S the sources' glare dominates
            off[:p.nd] = _image_glare_at(scene, p.py[:p.nd], p.px[:p.nd], p.kern)
            results[c] = p.solve(offset=off)
    sources: list[SourceEstimate] = []
    xs_stack = np.zeros_like(img)
    for c in range(C):
        if c in results:
            sources.extend(results[c][0])
            info["channels"].append(results[c][1])
            xs_stack[:, :, c] = results[c][2]
        else:
            info["channels"].append({"channel": c, "saturated_px": 0})

    # 4. substitute the capture G*X_s (at least the clip level) into S
    filled = img.copy()
    if any(r[3] is None for r in results.values()):
        glare_s = convolve(xs_stack, gsf)
    for c, r in results.items():
        sc = mask[:, :, c]
        g = r[3] if r[3] is not None else glare_s[:, :, c][sc]
        filled[:, :, c][sc] = np.maximum(g, levels[c])
    out = wiener_deconvolve(filled, gsf, nsr, refine)
    return SpaResult(out.astype(np.float32), sources, filled, info)


# -- pieces ------------------------------------------------------------------------------------

SCENE_UNCERTAINTY = 0.25  # relative uncertainty of the scene's own glare removed at D
_IMMERKAER = np.array([[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]])


def _gauss(a: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur (OpenCV, +-4 sigma, replicated border), float32, same shape as ``a``
    (OpenCV drops a trailing axis of length 1)."""
    out = cv2.GaussianBlur(a, (0, 0), sigmaX=float(sigma), sigmaY=float(sigma),
                           borderType=cv2.BORDER_REPLICATE)
    return out.reshape(a.shape)


def _dilate(mask: np.ndarray, r: int) -> np.ndarray:
    """Dilation by a (2r+1) x (2r+1) square (= r iterations of the 3 x 3 square)."""
    k = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT,
                      borderValue=0).astype(bool)


def _cell_argmin(values: np.ndarray, cell: int):
    """Row/col of the minimum of ``values`` in each ``cell x cell`` tile (finite minima only)."""
    H, W = values.shape
    nby, nbx = -(-H // cell), -(-W // cell)
    pad = np.full((nby * cell, nbx * cell), np.inf)
    pad[:H, :W] = values
    blocks = pad.reshape(nby, cell, nbx, cell).transpose(0, 2, 1, 3).reshape(nby, nbx, -1)
    arg = blocks.argmin(axis=2)
    best = np.take_along_axis(blocks, arg[:, :, None], axis=2)[:, :, 0]
    ok = np.isfinite(best)
    by, bx = np.nonzero(ok)
    a = arg[ok]
    return by * cell + a // cell, bx * cell + a % cell


def _components(sat: np.ndarray, max_components: int):
    """Label 8-connected components; groups: list of (label ids, merged?) largest first."""
    labels, n = ndimage.label(sat, structure=np.ones((3, 3), bool))
    areas = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    order = np.argsort(-areas, kind="stable") + 1
    if n <= max_components:
        return labels, [([int(k)], False) for k in order]
    own = [([int(k)], False) for k in order[:max_components - 1]]
    return labels, own + [([int(k) for k in order[max_components - 1:]], True)]


_LUTS: dict = {}


def _radial_lut(gsf, ch, scale, max_r2):
    """``g`` at every integer squared radius ``0..max_r2`` (radially symmetric GSFs), cached."""
    key = (gsf.cache_key(), ch, float(scale))
    hit = _LUTS.get(key)
    if hit is not None and hit.size > max_r2:
        return hit
    r = np.sqrt(np.arange(max_r2 + 1, dtype=np.float64))
    lut = gsf.sample(r, np.zeros_like(r), ch, scale).astype(np.float64)
    if len(_LUTS) > 8:
        _LUTS.clear()
    _LUTS[key] = lut
    return lut


class _Kernel:
    """Sampled GSF ``g(dy, dx)`` at integer offsets: a squared-radius table when radial."""

    def __init__(self, gsf, ch, scale, H, W):
        self.gsf, self.ch, self.scale = gsf, ch, scale
        self.lut = None
        if isinstance(gsf, (ParametricGSF, RadialTableGSF)):
            # + margin: the exact windows of _image_glare_at reach 2 blocks past the frame
            self.lut = _radial_lut(gsf, ch, scale, (H - 1) ** 2 + (W - 1) ** 2 + 2 * 48 ** 2)

    def __call__(self, dy, dx):
        if self.lut is None:
            return self.gsf.sample(dy, dx, self.ch, self.scale)
        return self.lut[dy * dy + dx * dx]


def _point_glare_map(points, kern, H, W, step=4):
    """``sum_k R_k g(p - q_k)`` for point sources ``(q_k, R_k)``, on a ``step`` grid, H x W."""
    gy = np.arange(0, H, step)
    gx = np.arange(0, W, step)
    out = np.zeros((gy.size, gx.size))
    for (qy, qx), R in points:
        out += R * kern(gy[:, None] - int(qy), gx[None, :] - int(qx))
    return np.repeat(np.repeat(out, step, axis=0), step, axis=1)[:H, :W]


def _block_summary(image, block):
    """Tile sums and radiance-weighted (rounded) centroids of ``block x block`` tiles."""
    H, W = image.shape
    nby, nbx = -(-H // block), -(-W // block)
    pad = np.zeros((nby * block, nbx * block))
    pad[:H, :W] = image
    t = pad.reshape(nby, block, nbx, block)
    w = t.sum(axis=(1, 3))
    ys = np.arange(nby * block, dtype=np.float64).reshape(nby, block)
    xs = np.arange(nbx * block, dtype=np.float64).reshape(nbx, block)
    with np.errstate(invalid="ignore", divide="ignore"):
        cy = np.where(w > 0, np.einsum("aibj,ai->ab", t, ys) / w, 0.0)
        cx = np.where(w > 0, np.einsum("aibj,bj->ab", t, xs) / w, 0.0)
    return w, np.rint(cy).astype(np.int64), np.rint(cx).astype(np.int64)


def _image_glare_at(image, py, px, kern, block=16, super_block=64, chunk=256):
    """``(g * image)(p) - g(0) image(p)`` at points ``p`` by direct summation on three levels:
    the pixels of the 3 x 3 ``block`` tiles around a point exactly, the other ``block`` tiles of
    the 3 x 3 ``super_block`` tiles around it at their radiance-weighted centroids, and the
    remaining ``super_block`` tiles at theirs (midpoint rule; relative error ~ (tile/distance)^2).
    """
    H, W = image.shape
    r = super_block // block
    w1, cy1, cx1 = _block_summary(image, block)
    w2, cy2, cx2 = _block_summary(image, super_block)
    nz = w2.ravel() > 0
    out = _basis_column(py, px, cy2.ravel()[nz], cx2.ravel()[nz], w2.ravel()[nz], kern)
    g0 = float(kern(np.zeros(1, np.int64), np.zeros(1, np.int64))[0])
    out -= g0 * image[py, px]
    # zero-padded copies so that every neighbourhood has a fixed size
    pad0 = np.zeros((H + 3 * block, W + 3 * block))
    pad0[block:block + H, block:block + W] = image
    p1w, p1y, p1x = (np.pad(a, ((r, 2 * r), (r, 2 * r))) for a in (w1, cy1, cx1))
    p2w, p2y, p2x = (np.pad(a, 1) for a in (w2, cy2, cx2))
    j0 = np.arange(3 * block)
    j1 = np.arange(3 * r)
    j2 = np.arange(3)
    for i0 in range(0, py.size, chunk):
        y = py[i0:i0 + chunk].astype(np.int64)
        x = px[i0:i0 + chunk].astype(np.int64)
        by, bx, sy, sx = y // block, x // block, y // super_block, x // super_block
        # level 2: remove the 3 x 3 super tiles around the point
        ry, rx = (sy[:, None] + j2)[:, :, None], (sx[:, None] + j2)[:, None, :]
        acc = -(p2w[ry, rx] * kern(p2y[ry, rx] - y[:, None, None],
                                   p2x[ry, rx] - x[:, None, None])).sum(axis=(1, 2))
        # level 1: their tiles (rows (sy-1)r .. (sy+2)r-1), except the 3 x 3 around the point
        ry, rx = (sy[:, None] * r + j1)[:, :, None], (sx[:, None] * r + j1)[:, None, :]
        t = p1w[ry, rx] * kern(p1y[ry, rx] - y[:, None, None], p1x[ry, rx] - x[:, None, None])
        oy = (by - (sy - 1) * r)[:, None]
        ox = (bx - (sx - 1) * r)[:, None]
        keep = ~((np.abs(j1[None, :] - oy) <= 1)[:, :, None]
                 & (np.abs(j1[None, :] - ox) <= 1)[:, None, :])
        acc += (t * keep).sum(axis=(1, 2))
        # level 0: the pixels of the 3 x 3 tiles exactly (image rows (by-1)b .. (by+2)b-1)
        ry, rx = (by[:, None] * block + j0)[:, :, None], (bx[:, None] * block + j0)[:, None, :]
        acc += (pad0[ry, rx] * kern(ry - block - y[:, None, None],
                                    rx - block - x[:, None, None])).sum(axis=(1, 2))
        out[i0:i0 + chunk] += acc
    return out


def _basis_column(py, px, fy, fx, fw, kern, chunk=2_000_000):
    """``sum_j fw_j g(p - f_j)`` at points ``p`` (direct summation of the sampled GSF)."""
    out = np.zeros(py.size, dtype=np.float64)
    step = max(1, chunk // max(py.size, 1))
    for j in range(0, fy.size, step):
        k = kern(py[:, None] - fy[None, j:j + step], px[:, None] - fx[None, j:j + step])
        out += k @ fw[j:j + step]
    return out


def _aggregate(fy, fx, block):
    """Footprint pixels summed into ``block x block`` tiles at their (rounded) centroids."""
    if block <= 1:
        return fy, fx, np.ones(fy.size)
    key = (fy // block) * 1_000_003 + (fx // block)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    cy = np.bincount(inv, weights=fy) / cnt
    cx = np.bincount(inv, weights=fx) / cnt
    return np.rint(cy).astype(np.int64), np.rint(cx).astype(np.int64), cnt.astype(np.float64)


NEAR_FACTOR = 20  # points closer than NEAR_FACTOR * block to a footprint are summed exactly


@dataclass
class _Footprint:
    """Pixels of one saturated component (or of the merged group) and their block summary."""

    fy: np.ndarray
    fx: np.ndarray
    block: int
    exact_near: bool = True

    def __post_init__(self):
        self.by, self.bx, self.bw = _aggregate(self.fy, self.fx, self.block)
        self.box = (self.fy.min(), self.fy.max(), self.fx.min(), self.fx.max())

    def glare_at(self, py, px, kern):
        """``(g * 1[F])(p)`` at points ``p``: exact near the footprint, by blocks far away."""
        if self.block <= 1:
            return _basis_column(py, px, self.fy, self.fx, np.ones(self.fy.size), kern)
        if not self.exact_near:
            return _basis_column(py, px, self.by, self.bx, self.bw, kern)
        y0, y1, x0, x1 = self.box
        d = np.hypot(np.maximum(np.maximum(y0 - py, py - y1), 0),
                     np.maximum(np.maximum(x0 - px, px - x1), 0))
        near = d < NEAR_FACTOR * self.block
        out = np.empty(py.size, dtype=np.float64)
        out[near] = _basis_column(py[near], px[near], self.fy, self.fx, np.ones(self.fy.size),
                                  kern)
        out[~near] = _basis_column(py[~near], px[~near], self.by, self.bx, self.bw, kern)
        return out

    def near_pairs(self, py, px) -> int:
        if self.block <= 1 or not self.exact_near:
            return self.fy.size * py.size if self.block <= 1 else self.by.size * py.size
        y0, y1, x0, x1 = self.box
        d = np.hypot(np.maximum(np.maximum(y0 - py, py - y1), 0),
                     np.maximum(np.maximum(x0 - px, px - x1), 0))
        nn = int((d < NEAR_FACTOR * self.block).sum())
        return nn * self.fy.size + (py.size - nn) * self.by.size


def _layers(labels, k, slc, max_layers):
    """Nested layers of component ``k``: shells (disjoint pixel sets) and thresholds."""
    sub = labels[slc] == k
    dist = ndimage.distance_transform_edt(np.pad(sub, 1))[1:-1, 1:-1] - 1.0
    iy, ix = np.nonzero(sub)
    d = dist[iy, ix]
    thr = [0.0]
    while len(thr) < max_layers and (2.0 ** (len(thr) - 1)) <= d.max():
        thr.append(2.0 ** (len(thr) - 1))
    edges = np.asarray(thr + [np.inf])
    shell = np.searchsorted(edges, d, side="right") - 1
    y0, x0 = slc[0].start, slc[1].start
    shells = [(iy[shell == j] + y0, ix[shell == j] + x0) for j in range(len(thr))]
    j = int(np.argmax(d))
    return thr, shells, (int(iy[j] + y0), int(ix[j] + x0))


class _ChannelProblem:
    """One channel's source-radiance problem: basis at D and the ring, data, tolerances."""

    def __init__(self, y, yb, sat, s, gsf, c, W, dark_yx, blur_sigma, max_components,
                 ring_points, tol, lam, direct_budget, max_layers):
        self._build(y, yb, sat, s, gsf, c, W, dark_yx, blur_sigma, max_components, ring_points,
                    tol, lam, direct_budget, max_layers)

    def _build(self, y, yb, sat, s, gsf, c, W, dark_yx, blur_sigma, max_components, ring_points,
               tol, lam, direct_budget, max_layers):
        ch = gsf_channel(gsf, c)
        kern = _Kernel(gsf, ch, gsf.pixel_scale(W), y.shape[0], W)
        labels, groups = _components(sat, max_components)
        objs = ndimage.find_objects(labels)
        dy, dx = dark_yx
        # ring: unsaturated (in this channel) pixels bordering S
        ring = _dilate(sat, 1) & ~sat
        ry, rx = np.nonzero(ring)
        if ry.size > ring_points:
            pick = np.linspace(0, ry.size - 1, int(ring_points)).astype(np.int64)
            ry, rx = ry[pick], rx[pick]
        py = np.concatenate([dy, ry]).astype(np.int64)
        px = np.concatenate([dx, rx]).astype(np.int64)
        nd = dy.size
        # raw values: the blur only selects D (a blurred value is biased up where the glare
        # is curved, next to sources)
        vals = np.concatenate([y[dy, dx], y[ry, rx]]) / s
        # noise at D: robust std of the 3x3 second-difference operator (Immerkaer 1996,
        # "Fast noise variance estimation", CVIU 64(2)), blind to linear trends; shot-noise
        # scaling sqrt(value / median value at D) elsewhere
        e = cv2.filter2D(y.astype(np.float64), -1, _IMMERKAER, borderType=cv2.BORDER_REPLICATE)
        sigma = 1.4826 * float(np.median(np.abs(e[dy, dx]))) / 6.0 / s
        vmed = max(float(np.median(vals[:nd])), 1e-30)
        sig_p = sigma * np.sqrt(np.maximum(vals / vmed, 1.0))
        sigma_blur = sigma
        tau = tol * np.abs(vals) + 3.0 * sig_p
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
        cols = []
        for _, merged, _, feet, core in comps:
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
                             py=py, px=px, nd=nd, vals=vals, tau=tau, sigma=sigma,
                             sigma_blur=sigma_blur, tol=tol, lam=lam, A=A, ry=ry,
                             direct_budget=direct_budget)

    def solve(self, offset=None, final=True):
        """Solve with ``offset`` (input units, at the points) removed from the data first.

        Returns (sources, info, X_s plane, capture on S or None when an FFT is cheaper); a
        non-final solve is the LP only and skips the capture on S.
        """
        y, sat, s, c, kern, labels, comps = (self.y, self.sat, self.s, self.c, self.kern,
                                             self.labels, self.comps)
        A, ry, sigma, direct_budget = self.A, self.ry, self.sigma, self.direct_budget
        vals, tau = self.vals, self.tau
        if offset is not None:
            # the scene-glare estimate is uncertain by about its own glare fraction and noise:
            # widen the tolerance by SCENE_UNCERTAINTY of the removed amount
            off = np.maximum(np.asarray(offset, dtype=np.float64), 0.0) / s
            vals = np.maximum(vals - off, 0.0)
            tau = tau + SCENE_UNCERTAINTY * off
        x, status = _solve(A, vals, tau, self.nd, self.sigma_blur, self.tol, self.lam,
                           huber=final)
        sources, j = [], 0
        plane = np.zeros(y.shape, dtype=np.float64)
        sy, sx = np.nonzero(sat)
        direct = final and (sum(f.near_pairs(sy, sx) for comp in comps for f in comp[3])
                            <= direct_budget)
        on_s = np.zeros(sy.size) if direct else None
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
                plane[f.fy, f.fx] += v
                if direct and v > 0:
                    on_s += v * f.glare_at(sy, sx, kern)
            if core is not None:
                plane[core] += xc
                if direct and xc > 0:
                    on_s += xc * kern(sy - core[0], sx - core[1])
            centroid = (float(np.mean(np.concatenate([f.fy for f in feet]))),
                        float(np.mean(np.concatenate([f.fx for f in feet]))))
            sources.append(SourceEstimate(c, -1 if merged else ids[0], areas[0], centroid, core,
                                          xl[0], xc, merged, tuple(ids),
                                          tuple(zip(thr, areas, xl))))
        info = {"channel": c, "saturated_px": int(sy.size), "components": int(labels.max()),
                "unknowns": int(A.shape[1]), "ring_points": int(ry.size), "noise_rel": sigma,
                "solver": status, "fill": "direct" if direct else "fft"}
        return sources, info, plane, on_s


def _solve(A, vals, tau, nd, sigma_blur, tol, lam, huber=True):
    """min sum_D h(vals - A x) s.t. A x <= vals + tau, x >= 0 (h: one-sided Huber, see doc)."""
    yD = vals[:nd]
    m = max(float(np.median(np.abs(yD))), 1e-12)
    thr = (0.5 * lam if lam is not None else max(3.0 * sigma_blur, tol * m)) / m
    thr = max(thr, 1e-9)
    colmax = np.maximum(A.max(axis=0), 1e-300)
    As = A / colmax / m
    ys, ts = vals / m, tau / m
    ts = np.maximum(ts, -ys)  # noise can take a capture below -tau: keep x = 0 feasible
    ADs, yDs = As[:nd], ys[:nd]
    # each constraint alone bounds each variable (A >= 0): x_j <= min_i (y_i + t_i) / A_ij
    with np.errstate(divide="ignore"):
        ub = np.where(As > 0, (ys + ts)[:, None] / As, np.inf).min(axis=0)
    bounds = [(0.0, float(min(b, 1e12))) for b in ub]

    def f(x):
        r = yDs - ADs @ x
        q = np.where(r <= thr, r * r, 2 * thr * r - thr * thr)
        return float(q.sum())

    def grad(x):
        r = yDs - ADs @ x
        d = np.where(r <= thr, 2 * r, 2 * thr)
        return -(ADs.T @ d)

    # 1. the lam -> inf limit, a linear programme (HiGHS): maximise the explained stray light
    lp = optimize.linprog(-ADs.sum(axis=0), A_ub=As, b_ub=ys + ts, bounds=bounds,
                          method="highs")
    if lp.status != 0:
        raise InputError(f"spa: the source-radiance estimate failed ({lp.message})")
    x_lp = np.maximum(lp.x, 0.0)
    if not huber:
        return x_lp / colmax, "linprog"
    # 2. the Huber objective from there: active set on the Huber pieces (rows within the
    #    threshold quadratic, the others linear), each step a least-squares problem with linear
    #    inequality constraints solved exactly (Lawson & Hanson 1974, ch. 23: LSI -> LDP -> NNLS)
    n = A.shape[1]
    G = np.vstack([As, -np.eye(n), np.eye(n)])
    h = np.concatenate([ys + ts, np.zeros(n), np.minimum(ub, 1e12)])
    x, status = x_lp, "linprog"
    fx = f(x)
    quad_prev = None
    for _ in range(20):
        r = yDs - ADs @ x
        quad = r <= thr
        if quad_prev is not None and np.array_equal(quad, quad_prev):
            break
        quad_prev = quad
        c = -2.0 * thr * ADs[~quad].sum(axis=0)
        # constraints near binding at the current point first; the rest checked afterwards
        slack = h - G @ x
        cand = slack <= 0.5 * (np.abs(h) + 1e-12)
        xn = None
        for _ in range(4):
            xn = _lsi(ADs[quad], yDs[quad], c, G[cand], h[cand])
            if xn is None:
                break
            viol = G @ xn > h + 1e-9 * (1 + np.abs(h))
            if not (viol & ~cand).any():
                break
            cand |= viol
        if xn is None:
            break
        xn = np.maximum(xn, 0.0)
        if np.any(As @ xn > ys + ts + 1e-7 * (1 + np.abs(ys))):
            break
        fn = f(xn)
        if fn >= fx - 1e-12 * abs(fx):
            break
        x, fx, status = xn, fn, "huber"
    return np.maximum(x, 0.0) / colmax, status


def _lsi(E, f, c, G, h):
    """``min ||E x - f||^2 + c.x  s.t.  G x <= h`` via LDP and NNLS (Lawson & Hanson, ch. 23).

    A tiny ridge (1e-9 of the mean diagonal) makes the quadratic strictly convex. Returns None
    when infeasible.
    """
    n = G.shape[1]
    H = E.T @ E
    H = H + (1e-9 * max(float(np.trace(H)) / n, 1e-12)) * np.eye(n)
    R = linalg.cholesky(H)  # H = R^T R, upper triangular
    x0 = linalg.cho_solve((R, False), E.T @ f - 0.5 * c)
    # x = x0 + R^-1 u: minimise ||u|| subject to -(G R^-1) u >= G x0 - h
    Gu = -linalg.solve_triangular(R, G.T, trans="T").T
    hu = G @ x0 - h
    if np.all(hu <= 0):
        return x0
    M = np.vstack([Gu.T, hu[None, :]])
    e = np.zeros(n + 1)
    e[-1] = 1.0
    w, _ = optimize.nnls(M, e, maxiter=50 * M.shape[1])
    res = M @ w - e
    if abs(res[-1]) < 1e-12:
        return None
    u = -res[:n] / res[-1]
    return x0 + linalg.solve_triangular(R, u)
