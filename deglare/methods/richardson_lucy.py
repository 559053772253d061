"""Richardson-Lucy deconvolution by the GSF (Fourier domain, 2x zero padding, no wrap-around).

Richardson (1972, JOSA 62:55) and Lucy (1974, AJ 79:745): the maximum-likelihood estimate of a
Poisson image ``Y = crop(G * X)``, by the multiplicative EM iteration

    X <- X / (G^T 1) * G^T ( Y / (G X) )

where ``G`` convolves with the GSF and crops to the frame and ``G^T`` is its adjoint (correlation
with the GSF, i.e. the conjugate spectrum, restricted to the frame). ``G^T 1`` accounts for the
light that leaves the frame (the lens hood): with it the iteration keeps ``X >= 0`` and conserves
flux, ``sum(G X) = sum(Y)`` over the frame after every step (from any ``X >= 0``). Clipped pixels
are used as they are (no saturation handling), so RL is a linear-stage baseline like Wiener.

Start (default ``start="wiener"``): ``X0 = max(Wiener(Y), start_floor * Y)``, the Wiener estimate
of :mod:`deglare.methods.wiener` (one transform pair), floored at a fraction of the capture so that
it is positive wherever ``Y > 0`` (EM never leaves a zero). The EM fixed point does not depend on
the start; it only saves the slow early steps. ``start="capture"`` is the classical ``X0 = Y``.

Acceleration (default on): Biggs & Andrews (1997), "Acceleration of iterative image restoration
algorithms", Applied Optics 36(8):1766-1775, the first-order vector extrapolation of their
section 3 (as in MATLAB's ``deconvlucy``). Each EM step is applied to the predicted point
``P_k = max(X_k + a_k (X_k - X_{k-1}), 0)`` instead of ``X_k``, with
``a_k = <g_{k-1}, g_{k-2}> / <g_{k-2}, g_{k-2}>`` clipped to ``[0, 1]``, where
``g_k = EM(P_k) - P_k`` (``a = 0``, a plain step, for the first two).

``iterations`` counts EM steps (each at the extrapolated point when accelerated); the output is
the result of the last one, so flux conservation and non-negativity hold as for the plain
iteration (``iterations=0`` returns ``X0``). The default, 2 accelerated steps from the Wiener
start, reaches a higher Poisson log-likelihood than 20 plain steps from ``X0 = Y`` (the previous
default), tested in ``tests/test_deglare_rl_acceleration.py``.

Cost: each EM step is two pruned transform pairs (``G X`` and ``G^T`` of the ratio), i.e. about
two Wiener filterings; ``G^T 1`` and the kernel spectra are cached per GSF and frame size. The
back-projection is computed as ``X_new = P (1 + G^T (R - 1) / G^T 1)`` with ``R = Y / (G P)``,
equal to ``P G^T R / G^T 1`` because ``G^T 1`` is cached: near the fixed point ``R - 1`` is small
(rms about 1e-3 from the Wiener start), so its transform pair runs in float32 (about half the time
of float64) whenever the float32 round-off stays below the rounding of the float32 output. Rule:
the rms round-off of a float32 FFT convolution by a kernel with ``|G| <= 1`` is about
``u log2(P Q) rms(R - 1)`` with ``u = 2^-24`` (Higham, *Accuracy and Stability of Numerical
Algorithms*, 2nd ed., section 24.1: the FFT's relative error grows as ``u log2 N``), so float32 is
used when ``rms(R - 1) <= 1 / log2(P Q)`` (about 0.043 at 1936x1096) and float64 otherwise (e.g.
the first steps from ``start="capture"``). ``G X`` stays float64 (HDR content, see
:mod:`simgen.camera.convolve`). The default thus costs about 1 + 3 x 1.5 Wiener filterings;
tested against the all-float64 iteration in ``tests/test_deglare_rl_acceleration.py``.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np

from deglare.methods.common import as_image, gsf_channel, require_gsf, wiener_deconvolve
from simgen.camera.convolve import WORKERS, forward, inverse, kernel_spectrum, padded_shape

PARAMS = {"iterations": "number of EM steps (each at the extrapolated point when accelerated; "
                        "default 3)",
          "accelerate": "Biggs-Andrews (1997) vector extrapolation (default true; false: plain "
                        "EM steps)",
          "start": "'wiener' (default: the Wiener estimate, floored) or 'capture' (X0 = Y)",
          "start_floor": "floor of the Wiener start, relative to the capture (default 1e-3)",
          "eps": "floor of the predicted capture in the ratio, relative to its mean (default 1e-6)",
          "precision": "'mixed' (default: the ratio's transform in float32 where its round-off "
                       "stays below the output's rounding) or 'double' (all float64)"}

_ops: OrderedDict = OrderedDict()


def operators(gsf, H: int, W: int, C: int):
    """Per-channel spectra ``G``, ``conj(G)`` (complex128 and complex64) and ``1 / G^T 1`` on the
    frame (C, H, W) (cached)."""
    key = (gsf.cache_key(), H, W, C)
    hit = _ops.get(key)
    if hit is not None:
        _ops.move_to_end(key)
        return hit
    chans = [gsf_channel(gsf, c) for c in range(C)]
    uniq = {k: kernel_spectrum(gsf, H, W, k) for k in set(chans)}
    conj = {k: np.conj(s) for k, s in uniq.items()}
    conj32 = {k: s.astype(np.complex64) for k, s in conj.items()}
    G = [uniq[k] for k in chans]
    Gc = {np.float64: [conj[k] for k in chans], np.float32: [conj32[k] for k in chans]}
    ones = np.ones((C, H, W))
    spec = forward(np.moveaxis(ones, 0, 2), WORKERS)
    for c in range(C):
        spec[c] *= Gc[np.float64][c]
    norm = inverse(spec, H, W, WORKERS)
    inv_norm = 1.0 / np.maximum(norm, 1e-12)
    _ops[key] = (G, Gc, inv_norm)
    while len(_ops) > 2:
        _ops.popitem(last=False)
    return _ops[key]


def _apply(x: np.ndarray, spectra, H: int, W: int, dtype=np.float64) -> np.ndarray:
    """``crop(F^-1[spectra * F[x]])`` of a (C, H, W) array -> (C, H, W) ``dtype`` (a view)."""
    X = forward(np.moveaxis(x, 0, 2), WORKERS, dtype)
    for c in range(X.shape[0]):
        X[c] *= spectra[c]
    return inverse(X, H, W, WORKERS)


def ratio_dtype(q: np.ndarray, H: int, W: int):
    """float32 when the float32 round-off of ``G^T q`` (rms about ``2^-24 log2(P Q) rms(q)``)
    stays below the float32 output's rounding ``2^-24``, i.e. ``rms(q) <= 1 / log2(P Q)``;
    float64 otherwise (the module docstring's rule)."""
    P, Q = padded_shape(H, W)
    rms = np.sqrt(float(np.vdot(q, q)) / max(q.size, 1))
    return np.float32 if rms <= 1.0 / np.log2(P * Q) else np.float64


def richardson_lucy(image, gsf, *, saturation=None, iterations: int = 2,
                    accelerate: bool = True, eps: float = 1e-6, start: str = "wiener",
                    start_floor: float = 1e-3, precision: str = "mixed") -> np.ndarray:
    """Linear stage: ``iterations`` Richardson-Lucy EM steps from ``X0`` (the floored Wiener
    estimate, or ``Y`` with ``start="capture"``), Biggs-Andrews accelerated unless ``accelerate``
    is false; ``precision="double"`` keeps every transform float64; float32 out."""
    img = as_image(image, "richardson_lucy")
    H, W, C = img.shape
    require_gsf(gsf, "richardson_lucy", C)
    iterations = int(iterations)
    if iterations < 0:
        from simgen.errors import InputError

        raise InputError(f"richardson_lucy: iterations = {iterations} must be >= 0")
    accelerate = _as_bool(accelerate)
    if start not in ("wiener", "capture"):
        from simgen.errors import InputError

        raise InputError(f"richardson_lucy: start = {start!r} must be 'wiener' or 'capture'")
    if precision not in ("mixed", "double"):
        from simgen.errors import InputError

        raise InputError(f"richardson_lucy: precision = {precision!r} must be 'mixed' or 'double'")
    start_floor = float(start_floor)
    if not (0.0 < start_floor <= 1.0):
        from simgen.errors import InputError

        raise InputError(f"richardson_lucy: start_floor = {start_floor} must be in (0, 1]")
    y = np.ascontiguousarray(np.moveaxis(np.maximum(img, 0.0), 2, 0))  # (C, H, W)
    floor = eps * max(float(y.mean()), 1e-300)
    if start == "wiener":
        w = np.moveaxis(wiener_deconvolve(img, gsf, 1e-4), 2, 0)
        x = np.maximum(w, start_floor * y)  # strictly positive where Y > 0 (EM keeps zeros)
    else:
        x = y
    if iterations == 0:
        return np.moveaxis(x, 0, 2).astype(np.float32)
    G, Gc, inv_norm = operators(gsf, H, W, C)
    x_prev = None              # X_{k-1}; x is X_k, the current estimate
    g1 = g2 = None             # g_{k-1}, g_{k-2}
    for k in range(iterations):
        p = x
        if accelerate and g2 is not None:
            a = float(np.vdot(g1, g2)) / (float(np.vdot(g2, g2)) + 1e-300)
            a = min(max(a, 0.0), 1.0)
            if a > 0.0:
                p = x - x_prev
                p *= a
                p += x
                np.maximum(p, 0.0, out=p)
        pred = _apply(p, G, H, W)
        q = np.maximum(pred, floor)
        del pred
        np.divide(y, q, out=q)
        q -= 1.0  # R - 1: X_new = P (1 + G^T (R - 1) / G^T 1) = P G^T R / G^T 1
        dt = ratio_dtype(q, H, W) if precision == "mixed" else np.float64
        x_new = _apply(q, Gc[dt], H, W, dt) * inv_norm
        del q
        x_new += 1.0
        x_new *= p
        np.maximum(x_new, 0.0, out=x_new)  # FFT round-off only
        if accelerate and k < iterations - 1:
            g = x_new - p
            g2, g1 = g1, g
        x_prev, x = x, x_new
    return np.moveaxis(x, 0, 2).astype(np.float32)


def _as_bool(v) -> bool:
    if isinstance(v, str):
        s = v.strip().lower()
        if s in ("1", "true", "yes", "on"):
            return True
        if s in ("0", "false", "no", "off"):
            return False
        from simgen.errors import InputError

        raise InputError(f"richardson_lucy: accelerate = {v!r} must be true or false")
    return bool(v)
