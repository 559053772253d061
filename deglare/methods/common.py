"""Shared input checks and Fourier-domain helpers for the glare-reduction methods.

Conventions (DESIGN.md): images are ``H x W x C`` float arrays, linear-stage methods take linear
radiance-proportional data (e.g. DN after black-level subtraction), encoded-stage methods take
encoded values in ``[0, 1]``. Fourier-domain work uses :func:`simgen.camera.convolve.kernel_spectrum` on
the ``padded_shape(H, W)`` grid (2x zero padding, float64, no wrap-around).
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from simgen.camera.convolve import WORKERS, forward, inverse, kernel_spectrum
from simgen.camera.gsf import GSF
from simgen.errors import InputError, check_finite


def as_image(image, method: str, dtype=np.float64) -> np.ndarray:
    """Validate an image (H x W or H x W x C, finite) and return it as ``H x W x C`` ``dtype``."""
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[0] < 1 or arr.shape[1] < 1 or arr.shape[2] < 1:
        raise InputError(f"{method}: image must be H x W or H x W x C, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"{method}: image must be numeric, got dtype {arr.dtype}")
    arr = arr.astype(dtype, copy=False)
    check_finite(arr, method)
    return arr


def require_gsf(gsf, method: str, channels: int) -> GSF:
    if gsf is None:
        raise InputError(f"{method}: needs a GSF (--gsf GSF.toml)")
    if not isinstance(gsf, GSF):
        raise InputError(f"{method}: gsf must be a simgen.camera.gsf.GSF, got {type(gsf).__name__}")
    if gsf.chromatic and gsf.n_channels != channels:
        raise InputError(f"{method}: chromatic GSF has {gsf.n_channels} channels, image has "
                         f"{channels}")
    return gsf


def gsf_channel(gsf: GSF, c: int) -> int:
    return c if gsf.chromatic else 0


def saturation_levels(saturation, channels: int, method: str) -> np.ndarray | None:
    """``saturation`` (None, a number or one number per channel) as a float64 (C,) array.

    ``inf`` marks a channel that never clipped.
    """
    if saturation is None:
        return None
    s = np.atleast_1d(np.asarray(saturation, dtype=np.float64))
    if s.ndim != 1 or s.size not in (1, channels):
        raise InputError(f"{method}: saturation must be a number or {channels} numbers, "
                         f"got {saturation!r}")
    if np.any(np.isnan(s)) or np.any(s <= 0):
        raise InputError(f"{method}: saturation = {saturation!r} must be > 0 (inf: never clips)")
    return np.broadcast_to(s, (channels,)).copy()


def saturated_mask(image: np.ndarray, levels: np.ndarray | None) -> np.ndarray:
    """``H x W x C`` bool: a channel sample at or above its clip level (1e-6 relative slack)."""
    if levels is None:
        return np.zeros(image.shape, dtype=bool)
    return image >= levels[None, None, :] * (1.0 - 1e-6)


def check_not_all_saturated(mask: np.ndarray, method: str) -> None:
    if mask.size and mask.all():
        raise InputError(f"{method}: every pixel is saturated; nothing unsaturated to "
                         "estimate stray light from")


def central_value(gsf: GSF, H: int, W: int, c: int) -> float:
    """``g(0)``: the centre-pixel value of the sampled kernel (delta term included)."""
    return float(gsf.sample(np.zeros(1, np.int64), np.zeros(1, np.int64), gsf_channel(gsf, c),
                            gsf.pixel_scale(W))[0])


def rfft_stack(image: np.ndarray) -> np.ndarray:
    """rfft2 of each channel of ``H x W x C`` zero-padded to ``padded_shape`` -> (C, P, Q//2+1)
    (:func:`simgen.camera.convolve.forward`, the project's pruned transform)."""
    return forward(image, WORKERS)


def irfft_crop(spec: np.ndarray, H: int, W: int, dtype=np.float64) -> np.ndarray:
    """Inverse of :func:`rfft_stack`, cropped back to ``H x W x C`` (``spec`` is overwritten)."""
    y = inverse(spec, H, W, WORKERS)
    return np.moveaxis(y, 0, 2).astype(dtype)


_filters: OrderedDict = OrderedDict()


def wiener_filter(gsf: GSF, H: int, W: int, c: int, nsr: float) -> np.ndarray:
    """``conj(G) / (|G|^2 + nsr)`` on the padded grid (cached; float64 complex)."""
    key = (gsf.cache_key(), H, W, gsf_channel(gsf, c), float(nsr))
    hit = _filters.get(key)
    if hit is not None:
        _filters.move_to_end(key)
        return hit
    G = kernel_spectrum(gsf, H, W, gsf_channel(gsf, c))
    f = np.conj(G) / (G.real ** 2 + G.imag ** 2 + nsr)
    _filters[key] = f
    while len(_filters) > 4:
        _filters.popitem(last=False)
    return f


def wiener_deconvolve(image: np.ndarray, gsf: GSF, nsr: float, refine: int = 0) -> np.ndarray:
    """Wiener deconvolution of ``H x W x C`` by ``gsf`` on the 2x zero-padded grid (float64).

    ``X = conj(G) Y / (|G|^2 + nsr)`` (Wiener 1949; e.g. Gonzalez & Woods, *Digital Image
    Processing*, 4th ed., eq. 5-85, with a constant noise-to-signal power ratio ``nsr``).

    The frame holds only the crop of ``G * X``: the glare that left the frame is missing, which
    biases the estimate near the borders by about the glare fraction times the fraction of the
    glare that leaves. ``refine`` residual-correction steps ``X <- X + W(Y - crop(G * X))``
    (iterative refinement with the Wiener filter as approximate inverse) remove that bias; each
    costs one convolution and one Wiener filtering.
    """
    H, W, C = image.shape
    filt = [wiener_filter(gsf, H, W, c, nsr) for c in range(C)]
    spec = rfft_stack(image)
    for c in range(C):
        spec[c] *= filt[c]
    x = irfft_crop(spec, H, W)
    for _ in range(int(refine)):
        X = rfft_stack(x)
        for c in range(C):
            X[c] *= kernel_spectrum(gsf, H, W, gsf_channel(gsf, c))
        resid = image - irfft_crop(X, H, W)
        R = rfft_stack(resid)
        for c in range(C):
            R[c] *= filt[c]
        x += irfft_crop(R, H, W)
    return x


def map_channels(fn, items) -> list:
    """``[fn(i) for i in items]``, the items in up to ``WORKERS`` threads (the FFT's thread
    count, ``SIMGEN_FFT_WORKERS``): for per-channel work whose large NumPy / OpenCV operations
    release the GIL. Each item's result is what the serial loop gives (the items must be
    independent); the order is kept."""
    items = list(items)
    n = min(len(items), max(int(WORKERS), 1))
    if n <= 1:
        return [fn(i) for i in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=n) as ex:
        return list(ex.map(fn, items))


def check_nsr(nsr, method: str) -> float:
    nsr = float(nsr)
    if not np.isfinite(nsr) or nsr < 0:
        raise InputError(f"{method}: nsr = {nsr} must be finite and >= 0")
    return nsr
