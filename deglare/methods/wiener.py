"""Wiener deconvolution by the GSF, without any saturation handling (the baseline of the paper).

The paper: Alam, Kaleem and Kelouwani (2024), "How to deal with glare for improved perception of
autonomous vehicles".

``X' = F^-1[ conj(G) Y / (|G|^2 + nsr) ]`` on the 2x zero-padded Fourier grid of
:mod:`simgen.camera.convolve` (Wiener 1949; Gonzalez & Woods, *Digital Image Processing*, 4th ed.,
eq. 5-85, constant noise-to-signal power ratio). Clipped pixels are deconvolved as if their value
were the true capture, so the glare of saturated sources is underestimated.

Choice of ``nsr``: camera GSFs have a strong delta term ``p1`` and tails whose spectra are
positive (``exp(-a r^c)`` with ``0 < c <= 2`` is positive definite), so ``|G| >= p1`` and the
inverse is well conditioned; ``nsr`` only limits the gain where a measured kernel's spectrum
nearly vanishes. Default ``1e-4``: the bias factor ``nsr / (|G|^2 + nsr)`` stays below
``1e-4 / p1^2``. With white noise of variance ``sigma^2`` the noise part of the error has the
expected energy ``sigma^2 * H * W * mean_f |W_f|^2`` (Parseval), tested in
``tests/test_deglare_methods_wiener.py``.
"""

from __future__ import annotations

import numpy as np

from deglare.methods import noise_gain
from deglare.methods.common import as_image, check_nsr, require_gsf, wiener_deconvolve

PARAMS = {"nsr": "noise-to-signal power ratio of the Wiener filter (default 1e-4)",
          "refine": "residual-correction steps for the glare that left the frame (default 0)",
          "keep_noise": "weight the correction by the local signal-to-noise ratio, so the "
                        "capture's noise keeps gain 1 (deglare.methods.noise_gain; default "
                        "false: the plain filter)"}


def wiener(image, gsf, *, saturation=None, nsr: float = 1e-4, refine: int = 0,
           keep_noise: bool = False) -> np.ndarray:
    """Linear stage: Wiener-deconvolve ``image`` (H x W x C, linear) by ``gsf``; float32 out.
    ``keep_noise``: the correction weighted by the local signal-to-noise ratio
    (:func:`deglare.methods.noise_gain.keep_noise`)."""
    img = as_image(image, "wiener")
    require_gsf(gsf, "wiener", img.shape[2])
    nsr = check_nsr(nsr, "wiener")
    out = wiener_deconvolve(img, gsf, nsr, int(refine))
    if keep_noise:
        out = noise_gain.keep_noise(img, out)
    return out.astype(np.float32)
