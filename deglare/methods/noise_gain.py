"""Keep the capture's noise: a deconvolution's correction weighted by the local signal-to-noise
ratio (local linear MMSE, Lee 1980).

A GSF ``g = g0 delta + T`` (``g0`` the centre value, ``T`` the tail) has ``|G(f)| ~ g0 < 1`` at
the high frequencies, where ``T``'s spectrum is ~0, and ``G(0)`` (the lens transmission) below 1:
a full inverse (Wiener with a small ``nsr``, :mod:`deglare.methods.wiener`) scales everything
there by ``1 / G``, the capture's noise included (IDS UI-3860CP at 400 px wide: ``g0`` 0.945,
a noise gain of 0.5 dB; Canon EOS 2000D: 0.85, 1.5 dB). Where nothing glares, that gain is all
the deconvolution does. Write the deconvolved image as the capture plus a *correction*,
``X' = Y + c`` with ``c = (delta - G) * X'`` (the stray light removed and the core's lost light
restored, both linear in the estimate). The correction computed from a noisy capture holds the
correction of its noise (and of the ISP's rectified noise floor: a dark pixel's value clipped
at 0 before the colour matrix is not light the lens spread). Weight it by the local linear MMSE
gain of Lee (1980, "Digital image enhancement and noise filtering by use of local statistics",
IEEE PAMI 2(2)):

* its smooth part ``c_lo = B * c`` (Gaussian ``B``, ``SMOOTH_PX``) by ``max(0, 1 - 2
  sigma^2(mu) / mu^2)``: ``mu`` the local mean of the capture (Gaussian window ``WINDOW_PX``)
  and ``sigma^2(mu)`` its noise variance at that level; Lee's gain ``s^2 / mu^2`` with the
  signal's power ``s^2 = mu^2 - FLOOR_POWER sigma^2``: pure noise, clipped at 0 by the ISP and
  colour-matrixed, has a local mean of power up to 1.3 sigma^2 (a GoPro night capture), so a
  level below ``sqrt(2) sigma`` carries no light to correct (with ``FLOOR_POWER`` 1 the demo's
  low-glare PSNR was 0.1 dB lower);
* its detail ``c - c_lo`` (where ``1 / g0`` amplifies the noise) in addition by ``max(0, 1 -
  sigma^2(mu) / v)`` with ``v`` the local variance of the capture (Lee's gain).

``sigma^2(mu)``, blind (the method receives no camera data): the capture's noise is signal
dependent (EMVA 1288 Release 4.0, eq. (9): ``sigma_y^2 = K^2 sigma_d^2 + K (mu_y - mu_y.dark)``,
then white balance and colour matrix), so per channel the pixels are binned by ``mu`` (equal
counts, ``BINS``) and a bin's noise is the lower quartile of its local variances divided by
that quartile's expectation for pure noise (the chi-square quantile ``chi2_{0.25}(nu) / nu``
with ``nu = 4 pi WINDOW_PX^2`` the window's effective sample count): edges and texture only
raise a bin's variances, so a quartile of flat windows suffices (a median mistook the texture
of a blocky scene for noise and left its glare in place), made non-decreasing in ``mu``,
linearly interpolated between the bins' median levels; a noise-free capture gets ~0 and the
deconvolution unchanged. Where the signal dominates (bright regions, the
glare of clipped sources), both gains are ~1 and the result is the deconvolution itself; where
the noise does, the capture itself, its noise at gain 1.
"""

from __future__ import annotations

import cv2
import numpy as np

from deglare.methods.common import map_channels

SMOOTH_PX = 1.5  # Gaussian sigma (px) splitting the correction into its smooth part and detail
WINDOW_PX = 2.0  # Gaussian sigma (px) of the local mean and variance
BINS = 24  # signal-level bins of the blind noise estimate
SAMPLES = 1 << 17  # the noise estimate reads about this many pixels (a regular subgrid)
# Immerkaer's (1996) second-difference operator at a stride of 2 px (demosaicing correlates the
# noise of neighbouring pixels; the 1-px operator read half the noise variance of a Bayer capture)
_SECOND_DIFF = np.zeros((5, 5))
_SECOND_DIFF[::2, ::2] = [[1.0, -2.0, 1.0], [-2.0, 4.0, -2.0], [1.0, -2.0, 1.0]]
QUANTILE = 0.25  # a bin's noise: this quantile of its local variances, over its chi2 expectation
# the local mean's power of pure noise after the ISP's clip at 0 and the colour matrix, in units
# of the noise variance: 0.6-1.3 on a GoPro HERO5 night capture (its dark floor); a level is
# signal above sqrt(FLOOR_POWER) sigma
FLOOR_POWER = 2.0
CHI2_1_Q25 = 0.10153104  # chi2.ppf(0.25, 1) = norm.ppf(0.625) ** 2 (a test checks it)


def _gauss(a: np.ndarray, sigma: float) -> np.ndarray:
    return cv2.GaussianBlur(a, (0, 0), sigmaX=float(sigma), sigmaY=float(sigma),
                            borderType=cv2.BORDER_REPLICATE).reshape(a.shape)


def noise_variance(mu: np.ndarray, var: np.ndarray, bins: int = BINS,
                   dtype=np.float64) -> np.ndarray:
    """``sigma^2(mu)`` at every pixel (module docstring): per equal-count bin of ``mu`` the lower
    quartile of ``var`` over its chi-square expectation, non-decreasing in ``mu``, interpolated
    at the bins' median levels (in float64, stored as ``dtype``; in slices of ``1 << 16``
    pixels, which keeps the interpolation's float64 temporaries in cache)."""
    step = max(1, int(np.ceil(np.sqrt(mu.size / SAMPLES))))
    m = mu[::step, ::step].ravel()
    v = var[::step, ::step].ravel()
    order = np.argsort(m, kind="stable")
    m, v = m[order], v[order]
    parts = np.array_split(np.arange(m.size), max(1, min(int(bins), m.size)))
    cen = np.array([np.median(m[p]) for p in parts if p.size])
    med = np.array([np.quantile(v[p], QUANTILE) for p in parts if p.size]) / CHI2_1_Q25
    med = np.maximum.accumulate(med)
    out = np.empty(mu.shape, dtype)
    flat, dst = mu.reshape(-1), out.reshape(-1)
    for i in range(0, flat.size, 1 << 16):
        dst[i:i + (1 << 16)] = np.interp(flat[i:i + (1 << 16)], cen, med)
    return out


def keep_noise(capture: np.ndarray, deconvolved: np.ndarray) -> np.ndarray:
    """``capture + w_lo (c_lo + w_hi (c - c_lo))`` with ``c = deconvolved - capture`` (module
    docstring); both ``H x W x C`` float, float64 out (the weights in float32). The channels
    are independent and run in threads (:func:`deglare.methods.common.map_channels`)."""
    cap = np.asarray(capture)
    x = np.asarray(deconvolved, np.float64)
    out = np.empty_like(x)
    tiny = np.float32(1e-30)

    def channel(k):
        yc = cap[:, :, k].astype(np.float64)
        c = x[:, :, k] - yc
        if not c.any():
            out[:, :, k] = yc
            return
        y32 = np.ascontiguousarray(cap[:, :, k], dtype=np.float32)
        mu = _gauss(y32, WINDOW_PX)
        d = y32 - mu
        var = _gauss(d * d, WINDOW_PX)  # the local variance about the local mean
        e = cv2.filter2D(y32, -1, _SECOND_DIFF, borderType=cv2.BORDER_REPLICATE)
        e *= e
        e *= np.float32(1.0 / 36.0)
        nv = noise_variance(mu, e, dtype=np.float32)
        w_lo = np.clip(1.0 - FLOOR_POWER * nv / np.maximum(mu * mu, tiny), 0.0, 1.0)
        w_hi = np.clip(1.0 - nv / np.maximum(var, tiny), 0.0, 1.0)
        c_lo = _gauss(c.astype(np.float32), SMOOTH_PX)
        # yc + w_lo (c_lo + w_hi (c - c_lo)), in place in c (the same float64 operations)
        c -= c_lo
        c *= w_hi
        c += c_lo
        c *= w_lo
        c += yc
        out[:, :, k] = c

    map_channels(channel, range(cap.shape[2]))
    return out
