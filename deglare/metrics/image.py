"""Image metrics for glare reduction.

Full-reference metrics compare a processed image with its glare-free counterpart (the same
camera, exposure and noise seed with a delta GSF):

* :func:`psnr_encoded`, :func:`ssim_encoded` -- in the encoded domain (values in [0, 1] after the
  transfer function); SSIM via scikit-image. SSIM uses the settings of Wang et al., "Image quality
  assessment: from error visibility to structural similarity", IEEE TIP 13(4), 2004: Gaussian
  window sigma 1.5, K1 = 0.01, K2 = 0.03, population covariance.
* :func:`log_radiance_rmse` -- RMSE of ``log10`` luminance over unsaturated pixels of the
  linear images (units: decades). Glare is a multiplicative error in dark regions (a veil of a few
  DN over a signal of a few DN), which a log error measures where PSNR hardly moves.
* :func:`residual_glare` -- glare energy left in dark regions: the mean excess luminance of the
  processed image over the glare-free one inside the dark-region mask, absolute (linear units) and
  as a fraction of the excess in the unprocessed glare input (1 = nothing removed, 0 = all of it,
  negative = over-subtraction).

No-reference statistics for real photos without a glare-free counterpart:
:func:`no_reference_stats` (dark-channel mean after He et al. 2009, black level, RMS contrast,
clipped fraction, mean gradient magnitude).

Luminance is Rec.709 / ITU-R BT.709-6 ``Y = 0.2126 R + 0.7152 G + 0.0722 B``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from simgen.errors import InputError
from simgen.photometry import REC709_Y


def luminance(image) -> np.ndarray:
    """Rec.709 luminance of an ``H x W x 3`` image (an ``H x W`` or ``H x W x 1`` image is returned
    as ``H x W``), float64."""
    a = np.asarray(image, dtype=np.float64)
    if a.ndim == 2:
        return a
    if a.ndim == 3 and a.shape[2] == 1:
        return a[..., 0]
    if a.ndim == 3 and a.shape[2] == 3:
        return a @ np.asarray(REC709_Y)
    raise InputError(f"image: expected H x W, H x W x 1 or H x W x 3, got shape {a.shape}")


def _same_shape(a, b, what):
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise InputError(f"{what}: shapes differ, {a.shape} vs {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise InputError(f"{what}: non-finite pixel values")
    return a, b


def psnr_encoded(test_encoded, ref_encoded, data_range: float = 1.0) -> float:
    """PSNR in dB of an encoded image against its reference: ``10 log10(range^2 / MSE)``
    (the definition of ``skimage.metrics.peak_signal_noise_ratio``, computed here directly to
    avoid importing scipy.stats). ``inf`` when the images are identical.
    """
    a, b = _same_shape(test_encoded, ref_encoded, "psnr")
    mse = float(np.mean((a - b) ** 2))
    if mse == 0.0:
        return float("inf")
    return float(10.0 * np.log10(data_range * data_range / mse))


def ssim_encoded(test_encoded, ref_encoded, data_range: float = 1.0,
                 channels: str = "luma") -> float:
    """Mean SSIM (Wang et al. 2004) of an encoded image against its reference.

    ``channels="luma"`` (default) scores the Rec.709 luma of the encoded RGB values, as SSIM was
    defined on grey-level images (and a third of the cost); ``"rgb"`` averages the per-channel
    SSIM.
    """
    from skimage.metrics import structural_similarity

    a, b = _same_shape(test_encoded, ref_encoded, "ssim")
    if min(a.shape[:2]) < 7:
        raise InputError(f"ssim: image {a.shape[:2]} smaller than the 7x7 SSIM window")
    kw = dict(data_range=data_range, gaussian_weights=True, sigma=1.5,
              use_sample_covariance=False)
    if channels == "luma":
        a, b = luminance(a), luminance(b)
    elif channels != "rgb":
        raise InputError(f"ssim: channels must be 'luma' or 'rgb', got {channels!r}")
    elif a.ndim == 3:
        kw["channel_axis"] = -1
    return float(structural_similarity(b, a, **kw))


def log_radiance_rmse(test_linear, ref_linear, mask=None, floor: float = 1e-6) -> float:
    """RMSE of ``log10(Y)`` between two linear images over ``mask`` (units: decades).

    ``mask`` (H x W bool) selects the pixels to score, normally the unsaturated pixels of the
    capture; luminance is clamped below at ``floor`` (same units as the images) so that black
    pixels do not dominate. ``nan`` when the mask is empty.
    """
    a, b = _same_shape(test_linear, ref_linear, "log_radiance_rmse")
    ya = np.log10(np.maximum(luminance(a), floor))
    yb = np.log10(np.maximum(luminance(b), floor))
    if mask is None:
        mask = np.ones(ya.shape, dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != ya.shape:
        raise InputError(f"log_radiance_rmse: mask shape {mask.shape} != image {ya.shape}")
    if not mask.any():
        return float("nan")
    d = ya[mask] - yb[mask]
    return float(np.sqrt(np.mean(d * d)))


def dark_region_mask(ref_linear, quantile: float = 0.3, exclude=None) -> np.ndarray:
    """Pixels whose reference luminance is at or below its ``quantile`` (H x W bool).

    ``exclude`` (H x W bool, e.g. saturated pixels) is removed from the mask and from the
    quantile's population. These are the regions where veiling glare matters most.
    """
    y = luminance(ref_linear)
    valid = np.ones(y.shape, dtype=bool) if exclude is None else ~np.asarray(exclude, bool)
    if not valid.any():
        return np.zeros(y.shape, dtype=bool)
    t = np.quantile(y[valid], quantile)
    return (y <= t) & valid


def residual_glare(test_linear, ref_linear, glare_linear, mask) -> dict:
    """Glare left in the dark regions ``mask`` after processing.

    Returns ``{"excess": mean(Y_test - Y_ref), "excess_input": mean(Y_glare - Y_ref),
    "fraction": excess / excess_input}`` over the mask (linear units of the inputs; ``fraction``
    is ``nan`` when the input carries no glare there).
    """
    a, b = _same_shape(test_linear, ref_linear, "residual_glare")
    g, _ = _same_shape(glare_linear, ref_linear, "residual_glare")
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return {"excess": float("nan"), "excess_input": float("nan"), "fraction": float("nan")}
    yr = luminance(b)[mask]
    ex = float(np.mean(luminance(a)[mask] - yr))
    ex_in = float(np.mean(luminance(g)[mask] - yr))
    frac = ex / ex_in if abs(ex_in) > 1e-12 * max(1.0, float(np.abs(yr).mean())) else float("nan")
    return {"excess": ex, "excess_input": ex_in, "fraction": float(frac)}


def dark_channel(image, patch: int = 15) -> np.ndarray:
    """Dark channel ``min over a patch of min over channels`` (He, Sun, Tang, "Single image haze
    removal using dark channel prior", CVPR 2009, eq. 5). H x W float64."""
    a = np.asarray(image, dtype=np.float64)
    m = a.min(axis=2) if a.ndim == 3 else a
    return ndimage.minimum_filter(m, size=patch, mode="nearest")


def no_reference_stats(encoded, clip_level: float = 250 / 255, patch: int = 15) -> dict:
    """Statistics of an encoded image in [0, 1] that need no reference.

    * ``dark_channel_mean`` -- mean dark channel (He et al. 2009): veiling glare lifts it.
    * ``black_level`` -- 1st percentile of luminance: the floor a veil raises.
    * ``rms_contrast`` -- std(Y) / mean(Y) (Peli, JOSA A 7(10), 1990).
    * ``clipped_fraction`` -- fraction of pixels with any channel at or above ``clip_level``.
    * ``mean_gradient`` -- mean Sobel gradient magnitude of Y (detail; also rises with ringing).
    """
    a = np.asarray(encoded, dtype=np.float64)
    y = luminance(a)
    gx = ndimage.sobel(y, axis=1) / 8.0
    gy = ndimage.sobel(y, axis=0) / 8.0
    clipped = (a >= clip_level).any(axis=2) if a.ndim == 3 else a >= clip_level
    mean_y = float(y.mean())
    return {
        "dark_channel_mean": float(dark_channel(a, patch).mean()),
        "black_level": float(np.percentile(y, 1)),
        "rms_contrast": float(y.std() / mean_y) if mean_y > 0 else float("nan"),
        "clipped_fraction": float(clipped.mean()),
        "mean_gradient": float(np.hypot(gx, gy).mean()),
    }
