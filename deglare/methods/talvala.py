"""Computational veiling-glare removal with a measured GSF (after Talvala et al. 2007).

Talvala, Adams, Horowitz & Levoy, "Veiling glare in high dynamic range imaging", ACM TOG 26(3)
(SIGGRAPH 2007), sec. 3: with a measured glare spread function the recorded image is
``Y = p1 X + k * X`` (``p1 = g(0)`` the direct transmission at the centre pixel, ``k`` the glare
part of the sampled kernel); the glare is estimated from the image itself and subtracted,

    X_0 = Y / p1,    X_{j+1} = max(0, (Y - k * X_j) / p1),

which is the Jacobi (Neumann-series) iteration of the deconvolution, converging geometrically
with rate ``sum(k) / p1`` when that is below 1, and kept non-negative at every step (Talvala et
al. note that plain deconvolution of HDR captures yields negative, noisy radiance). The glare
``k * X_j`` is the full-size FFT convolution of :mod:`simgen.camera.convolve` minus the centre term.
No saturation handling: a linear-stage baseline.
"""

from __future__ import annotations

import numpy as np

from deglare.methods.common import as_image, central_value, gsf_channel, irfft_crop, require_gsf, rfft_stack
from simgen.camera.convolve import kernel_spectrum
from simgen.errors import InputError

PARAMS = {"iterations": "glare-subtraction iterations after X0 = Y / p1 (default 3)"}


def talvala(image, gsf, *, saturation=None, iterations: int = 3) -> np.ndarray:
    """Linear stage: iterated, non-negative glare subtraction; float32 out."""
    img = as_image(image, "talvala")
    H, W, C = img.shape
    require_gsf(gsf, "talvala", C)
    iterations = int(iterations)
    if iterations < 0:
        raise InputError(f"talvala: iterations = {iterations} must be >= 0")
    p1 = np.array([central_value(gsf, H, W, c) for c in range(C)])
    if np.any(p1 <= 0):
        raise InputError("talvala: the GSF's centre value g(0) must be > 0")
    # spectrum of the glare part k = g - g(0) delta (the delta's spectrum is the constant g(0))
    K = np.stack([kernel_spectrum(gsf, H, W, gsf_channel(gsf, c)) - p1[c] for c in range(C)])
    x = img / p1[None, None, :]
    for _ in range(iterations):
        glare = irfft_crop(rfft_stack(x) * K, H, W)
        x = np.maximum((img - glare) / p1[None, None, :], 0.0)
    return x.astype(np.float32)
