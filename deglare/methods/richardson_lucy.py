"""Richardson-Lucy deconvolution by the GSF (Fourier domain, 2x zero padding, no wrap-around).

Richardson (1972, JOSA 62:55) and Lucy (1974, AJ 79:745): the maximum-likelihood estimate of a
Poisson image ``Y = crop(G * X)``, by the multiplicative EM iteration

    X <- X / (G^T 1) * G^T ( Y / (G X) )

where ``G`` convolves with the GSF and crops to the frame and ``G^T`` is its adjoint (correlation
with the GSF, i.e. the conjugate spectrum, restricted to the frame). ``G^T 1`` accounts for the
light that leaves the frame (the lens hood): with it the iteration keeps ``X >= 0`` and conserves
flux, ``sum(G X) = sum(Y)`` over the frame after every step. Clipped pixels are used as they are
(no saturation handling), so RL is a linear-stage baseline like Wiener.
"""

from __future__ import annotations

import numpy as np

from deglare.methods.common import as_image, gsf_channel, irfft_crop, require_gsf, rfft_stack
from simgen.camera.convolve import kernel_spectrum

PARAMS = {"iterations": "number of EM iterations (default 20)",
          "eps": "floor of the predicted capture in the ratio, relative to its mean (default 1e-6)"}


def richardson_lucy(image, gsf, *, saturation=None, iterations: int = 20,
                    eps: float = 1e-6) -> np.ndarray:
    """Linear stage: ``iterations`` Richardson-Lucy steps from ``X0 = Y``; float32 out."""
    img = as_image(image, "richardson_lucy")
    H, W, C = img.shape
    require_gsf(gsf, "richardson_lucy", C)
    iterations = int(iterations)
    if iterations < 0:
        from simgen.errors import InputError

        raise InputError(f"richardson_lucy: iterations = {iterations} must be >= 0")
    y = np.maximum(img, 0.0)
    G = np.stack([kernel_spectrum(gsf, H, W, gsf_channel(gsf, c)) for c in range(C)])
    Gc = np.conj(G)
    norm = irfft_crop(rfft_stack(np.ones((H, W, C))) * Gc, H, W)  # G^T 1 on the frame
    norm = np.maximum(norm, 1e-12)
    floor = eps * max(float(y.mean()), 1e-300)
    x = y.copy()
    for _ in range(iterations):
        pred = irfft_crop(rfft_stack(x) * G, H, W)
        ratio = y / np.maximum(pred, floor)
        x *= irfft_crop(rfft_stack(ratio) * Gc, H, W) / norm
        np.maximum(x, 0.0, out=x)  # FFT round-off only
    return x.astype(np.float32)
