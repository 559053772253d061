"""The chromatic form of the photo-pair starburst (:mod:`simgen.gap.streaks`): spikes that
stretch with wavelength (:func:`fit_chromatic`).

Physics. The Fraunhofer pattern of an aperture scales as ``lambda / D`` (Born & Wolf,
*Principles of Optics*, sec. 8.5; Goodman, *Introduction to Fourier Optics*, 3rd ed.,
sec. 4.2): the spikes of channel ``c`` are those of green stretched by ``s_c = lambda_c /
lambda_G`` (FWHM ``width_px * s_c``), as in the registry's ``chromatic_starburst``
(:func:`simgen.camera.effects.optics._chromatic_starburst`). A pure power-law fall-off is
scale-free (stretching it only changes its brightness, which the colour gain already takes),
so a spike's colour changes along its length only through a finite scale along it: the
registry's length envelope ``exp(-along / (extent_px * s_c))`` (:func:`simgen.gap.spikes.
envelope`: red tips, white roots); one extra parameter. (A grating's orders along the spike,
a raised cosine of period proportional to lambda, for the rainbow bars of some pairs, was
tried on 2026-12-21: it won on the fit tiles of a pair it then lowered held out, and did not
win on the rainbow pairs; not kept.) The wavelengths are the sensor's effective ones
(``WAVELENGTH_NM``, the default profile's).

Fit. On the spikes kept by the mono fit (their directions, offsets and width unchanged): first
the mono fit's colour (3 gains) and common scale refitted on them (no new parameter; taken when
it lowers the fit tiles' log gap on both halves). Then every extent on the grid ``EXTENTS``
(shares of the image's larger side), with the fall-off chosen again from ``fall``, ``fall /
2`` and 0 (an envelope takes over part of the decay) and the amplitudes by NNLS on the
weighted thin part of the three channels, then the per-channel gains and one common scale
(``SCALES`` of :mod:`simgen.gap.spikes`) on the fit tiles' log gap, the diagnosis's score. The
chromatic form replaces the mono one only when its BIC (Schwarz 1978) on the fit tiles' log
gap, ``n * log(gap / n) + log(n)`` for its extra parameter, is below the mono fit's *and* it
lowers the log gap on both halves of the fit tiles. The held-out tiles are never read here.
"""

from __future__ import annotations

import numpy as np

from simgen.gap.spikes import SCALES, _nnls_tall, _profile, envelope

WAVELENGTH_NM = (610.0, 540.0, 465.0)  # effective R, G, B (the default sensor profile's)
EXTENTS = (0.05, 0.1, 0.2, 0.4, 0.8)  # the green spike's 1/e length, shares of max(H, W)


def _per_spike(width, amps) -> np.ndarray:
    """The spikes' widths: one for all (a number) or one per spike."""
    return np.broadcast_to(np.asarray(width, float), (len(amps),))


def channel_fields(geo, proj, core, amps, width, fall, extent=None, scales=(1.0, 1.0, 1.0)):
    """Per channel (n x 3): the sum of the spikes ``amps`` with geometry ``geo`` (along,
    across), width (one, or one per spike) stretched by ``scales`` and times :func:`envelope` (``extent``)."""
    out = np.zeros((geo[0][0].shape[0], 3)) if geo else np.zeros((0, 3))
    for c, s in enumerate(scales):
        for (al, ac), pj, c0, amp, wd in zip(geo, proj, core, amps, _per_spike(width, amps)):
            if amp > 0:
                out[:, c] += amp * _profile(al, ac, wd * s, fall, pj, c0) * \
                    envelope(al, extent, s)
    return out


def _best_scale(F, thin, w, lr, s0, sat, halves):
    """Per-channel gains of ``F`` on the weighted thin part, then the common scale with the
    lowest log gap: (log gap per half, gains (absolute))."""
    Fw = F * w[:, None]
    gains = np.clip((thin * w[:, None] * Fw).sum(0) / ((Fw * Fw).sum(0) + 1e-30), 0.0, None)
    best = None
    for k in SCALES:
        q = ((lr - np.log(np.clip(s0 + k * F * gains[None, :], 1e-12, sat))) ** 2).sum(axis=1)
        g = np.array([q[halves].sum(), q[~halves].sum()])
        if best is None or g.sum() < best[0].sum():
            best = (g, k * gains)
    return best


def fit_chromatic(geo, proj, core, amps, width, fall, w, thin, lr, s0, sat, halves,
                  g_mono, size_px) -> dict | None:
    """The chromatic form (module docstring) of the kept spikes ``amps``, the mono colour refit
    (``form`` None) when only that wins, or ``None``. ``g_mono``: the mono fit's log gap on the
    two halves of the fit tiles. Returns ``form`` (``"extent"`` or None), ``extent_px``
    (green), ``n_extra``, ``falloff``, ``amps``, ``gains`` (per channel, absolute:
    the field of channel ``c`` is ``gains[c] *`` the spikes ``amps`` stretched by ``s_c``),
    ``scales`` and ``log_gap`` (per half)."""
    if not np.any(amps > 0):
        return None
    n = lr.size
    ref = np.asarray(g_mono, float)
    mono = _best_scale(channel_fields(geo, proj, core, amps, width, fall, None), thin, w, lr,
                       s0, sat, halves)
    refit = None
    if mono[0].sum() < ref.sum() and np.all(mono[0] < ref):
        ref = mono[0]
        refit = {"form": None, "n_extra": 0, "falloff": float(fall), "amps": amps,
                 "gains": [float(x) for x in mono[1]],
                 "scales": [1.0, 1.0, 1.0], "log_gap": [float(x) for x in mono[0]],
                 "wavelength_nm": list(WAVELENGTH_NM)}
    sc = tuple(lam / WAVELENGTH_NM[1] for lam in WAVELENGTH_NM)
    on, wds = np.flatnonzero(amps > 0), _per_spike(width, amps)
    colour = np.asarray(mono[1]) / max(float(np.mean(mono[1])), 1e-30)
    y3 = (thin * w[:, None]).ravel()
    best = None
    # an envelope takes over part of the decay: the fall-off is chosen again, with the
    # amplitudes (NNLS on the weighted thin part of all three channels)
    for fo in sorted({fall, 0.5 * fall, 0.0}):
        # per kept spike and channel: the stretched spike without its envelope
        base = [[_profile(geo[i][0], geo[i][1], wds[i] * s, fo, proj[i], core[i]) for s in sc]
                for i in on]
        for ext in EXTENTS:
            cols = np.stack([np.stack([base[j][c] * envelope(geo[i][0], ext * size_px, sc[c])
                                       for c in range(3)], axis=1)
                             for j, i in enumerate(on)], axis=2)  # n x 3 x k
            B = (cols * colour[None, :, None] * w[:, None, None]).reshape(-1, len(on))
            amp_k = _nnls_tall(B, y3)
            F = (cols * amp_k[None, None, :]).sum(axis=2)
            g, gains = _best_scale(F, thin, w, lr, s0, sat, halves)
            if best is None or g.sum() < best[0].sum():
                best = (g, gains, ext * size_px, fo, amp_k)
    g, gains, ext, fo, amp_k = best
    # BIC on the n * log(gap / n) scale: log(n) for the extra parameter
    bic = n * np.log(max(g.sum(), 1e-300) / n) + np.log(n)
    if bic >= n * np.log(max(ref.sum(), 1e-300) / n) or not np.all(g < ref):
        return refit
    new_amps = np.zeros_like(amps)
    new_amps[on] = amp_k
    return {"form": "extent", "extent_px": float(ext), "n_extra": 1,
            "falloff": float(fo), "amps": new_amps,
            "gains": [float(x) for x in gains], "scales": [float(x) for x in sc],
            "log_gap": [float(x) for x in g], "wavelength_nm": list(WAVELENGTH_NM)}
