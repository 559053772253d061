"""Full-size Fourier-domain GSF convolution (no wrap-around), float64 real FFTs.

For an ``H x W`` image the GSF kernel spans ``(2H-1) x (2W-1)`` offsets. The image is zero-padded
to ``P x Q`` with ``P >= 2H-1``, ``Q >= 2W-1`` (``scipy.fft.next_fast_len``) and the kernel is laid
out circularly on the same grid (offset ``d`` at index ``d mod P``). Then for output pixel ``i`` and
input ``j`` (both in ``[0, H)``) the circular index ``(i - j) mod P`` addresses exactly offset
``i - j`` because ``|i - j| <= H - 1 < P - (H - 1)``: the cyclic convolution equals the linear one on
the ``H x W`` crop, i.e. nothing wraps around (the lens-hood zero padding of DESIGN.md).

Precision: HDR frames span 1e6-1e7:1 and FFT round-off is relative to the brightest content,
so transforms are float64 (relative error ~1e-10 in the darkest pixel of a 1.6e6:1 frame versus
2.4 % with float32). Kernel spectra are cached per (GSF, shape, channel).
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict

import numpy as np
import scipy.fft as sfft

from simgen.camera.gsf import GSF, ParametricGSF
from simgen.errors import InputError

WORKERS = int(os.environ.get("SIMGEN_FFT_WORKERS", os.cpu_count() or 1))
STREAM_ROWS = 128  # rows per band of the row transforms in :meth:`Convolver._streamed`


def padded_shape(height: int, width: int) -> tuple[int, int]:
    """FFT grid for an ``H x W`` image: fast lengths at least ``(2H-1, 2W-1)``."""
    return (sfft.next_fast_len(2 * height - 1, real=True),
            sfft.next_fast_len(2 * width - 1, real=True))


def circular_kernel(gsf: GSF, height: int, width: int, channel: int = 0,
                    shape: tuple[int, int] | None = None, image_width: int | None = None
                    ) -> np.ndarray:
    """The GSF on the ``P x Q`` FFT grid, offset ``d`` stored at index ``d mod P`` (float64)."""
    P, Q = shape or padded_shape(height, width)
    iy = np.arange(P)
    ix = np.arange(Q)
    dy = np.where(iy < height, iy, iy - P)  # offsets 0..H-1 then negative
    dx = np.where(ix < width, ix, ix - Q)
    s = gsf.pixel_scale(width if image_width is None else image_width)
    k = gsf.sample(dy[:, None], dx[None, :], channel, s)
    # offsets beyond the kernel's reach (|d| > H-1) cannot touch the H x W crop: keep them 0
    k[(np.abs(dy) > height - 1)] = 0.0
    k[:, (np.abs(dx) > width - 1)] = 0.0
    return k


def forward(image: np.ndarray, workers: int | None = None, dtype=np.float64) -> np.ndarray:
    """Spectrum of ``H x W x C`` zero-padded to :func:`padded_shape`: ``(C, P, Q//2 + 1)`` complex,
    equal to ``rfft2(x, s=(P, Q))`` per channel. Transformed axis by axis so that the zero padding
    is never transformed: the row pass runs on the H image rows only (not P); with
    :func:`inverse` about 2/3 of the work of ``rfft2``/``irfft2`` (the column passes are full).

    ``dtype`` float64 (default, HDR precision, see the module docstring) or float32: about half
    the time, for callers that transform a quantity of small dynamic range (e.g. Richardson-Lucy's
    ratio minus one); the spectrum is then complex64 and :func:`inverse` returns float32."""
    H, W, _ = image.shape
    P, Q = padded_shape(H, W)
    w = WORKERS if workers is None else workers
    x = np.moveaxis(image, 2, 0).astype(dtype, copy=False)
    X = sfft.rfft(x, n=Q, axis=-1, workers=w)
    return sfft.fft(X, n=P, axis=-2, workers=w, overwrite_x=True)


def inverse(spectrum: np.ndarray, height: int, width: int, workers: int | None = None
            ) -> np.ndarray:
    """Inverse of :func:`forward` cropped to the ``H x W`` frame: ``(C, H, W)`` float64 (float32
    for a complex64 spectrum; the inverse row pass runs on the H output rows only). ``spectrum``
    is overwritten."""
    P, Q = padded_shape(height, width)
    w = WORKERS if workers is None else workers
    X = sfft.ifft(spectrum, axis=-2, workers=w, overwrite_x=True)[:, :height]
    return sfft.irfft(X, n=Q, axis=-1, workers=w)[:, :, :width]


class Convolver:
    """Cached GSF convolution. ``Convolver()(image, gsf)`` -> ``L conv g`` (float64)."""

    def __init__(self, max_cached: int = 6, workers: int | None = None):
        self._cache: OrderedDict = OrderedDict()
        self.max_cached = max_cached
        self.workers = WORKERS if workers is None else workers
        self._buffer = None  # the spectrum buffer of :meth:`_streamed`
        self._lock = threading.Lock()

    def spectrum(self, gsf: GSF, height: int, width: int, channel: int = 0) -> np.ndarray:
        """Real-FFT spectrum of the circularly laid kernel (cached)."""
        key = (gsf.cache_key(), height, width, channel if gsf.chromatic else 0)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        shape = padded_shape(height, width)
        spec = sfft.rfft2(circular_kernel(gsf, height, width, channel, shape), workers=self.workers)
        self._cache[key] = spec
        while len(self._cache) > self.max_cached:
            self._cache.popitem(last=False)
        return spec

    def __call__(self, image: np.ndarray, gsf: GSF, out_dtype=np.float64,
                 image_spectrum: np.ndarray | None = None) -> np.ndarray:
        """``image conv gsf``. ``image_spectrum``: :func:`forward` of ``image`` when the caller
        has it (many GSFs on one image); it is not modified."""
        img = np.asarray(image)
        squeeze = img.ndim == 2
        if squeeze:
            img = img[:, :, None]
        if img.ndim != 3:
            raise InputError(f"convolve: image must be H x W or H x W x C, got {img.shape}")
        H, W, C = img.shape
        if gsf.chromatic and C != gsf.n_channels:
            raise InputError(f"convolve: chromatic GSF has {gsf.n_channels} channels, image {C}")
        if isinstance(gsf, ParametricGSF) and gsf.is_delta():
            out = img.astype(out_dtype, copy=True)
            return out[:, :, 0] if squeeze else out
        if image_spectrum is None:
            out = self._streamed(img, gsf, out_dtype)
            return out[:, :, 0] if squeeze else out
        X = image_spectrum.copy()
        if gsf.chromatic:
            for c in range(C):
                X[c] *= self.spectrum(gsf, H, W, c)
        else:
            X *= self.spectrum(gsf, H, W, 0)[None]
        y = inverse(X, H, W, self.workers)
        del X
        out = np.moveaxis(y, 0, 2).astype(out_dtype)
        return out[:, :, 0] if squeeze else out


    def _streamed(self, img: np.ndarray, gsf: GSF, out_dtype) -> np.ndarray:
        """:func:`forward`, the kernel product and :func:`inverse`, channel by channel in one
        reused ``P x (Q//2 + 1)`` spectrum buffer (kept by the convolver for its next call):
        the same 1-D transforms on the same values, so bit-equal to them, but the row passes
        run in bands of :data:`STREAM_ROWS` rows (float64 copies of the input made band by
        band), the column passes in place, and no multi-channel spectrum, padded copy or
        moved-axis copy is made -- a frame's convolution then allocates little more than its
        output (each fresh page costs a fault; the arrays of the batched path are above the
        allocator's reuse limit, so every call faulted ~0.8 GB in again). The buffer (70 MB
        for 1936 x 1096) stays with the convolver, as its kernel spectra do."""
        H, W, C = img.shape
        P, Q = padded_shape(H, W)
        w = self.workers
        with self._lock:  # taken while in use (a concurrent call makes its own)
            buf, self._buffer = self._buffer, None
        if buf is None or buf.shape != (P, Q // 2 + 1):
            buf = np.empty((P, Q // 2 + 1), np.complex128)
        out = np.empty((H, W, C), out_dtype)
        bands = [(y0, min(H, y0 + STREAM_ROWS)) for y0 in range(0, H, STREAM_ROWS)]
        for c in range(C):
            for y0, y1 in bands:
                buf[y0:y1] = sfft.rfft(img[y0:y1, :, c].astype(np.float64), n=Q, axis=-1,
                                       workers=w)
            buf[H:] = 0.0
            # in place where pocketfft can (it can for a C-ordered complex128 buffer); the
            # returned array is used, so a copy would only cost memory, never the result
            buf = sfft.fft(buf, axis=0, workers=w, overwrite_x=True)
            buf *= self.spectrum(gsf, H, W, c)
            buf = sfft.ifft(buf, axis=0, workers=w, overwrite_x=True)
            for y0, y1 in bands:
                out[y0:y1, :, c] = sfft.irfft(buf[y0:y1], n=Q, axis=-1, workers=w)[:, :W]
        self._buffer = buf
        return out


_default = Convolver()


def convolve(image: np.ndarray, gsf: GSF, out_dtype=np.float64) -> np.ndarray:
    """``image conv g`` with the module-level cached :class:`Convolver` (float64 by default)."""
    return _default(image, gsf, out_dtype)


def kernel_spectrum(gsf: GSF, height: int, width: int, channel: int = 0) -> np.ndarray:
    """Cached spectrum of ``gsf`` on the ``padded_shape(H, W)`` grid (for deconvolution)."""
    return _default.spectrum(gsf, height, width, channel)
