"""The chromatic form of the photo-pair starburst (:mod:`simgen.gap.streaks`): spikes whose
length and width grow with wavelength (:func:`fit_chromatic`).

Physics. The Fraunhofer pattern of an aperture scales as ``lambda / D`` (Born & Wolf,
*Principles of Optics*, sec. 8.5; Goodman, *Introduction to Fourier Optics*, 3rd ed.,
sec. 4.2): the spikes of channel ``c`` are those of green stretched by ``s_c = lambda_c /
lambda_G``, as in the registry's ``chromatic_starburst``
(:func:`simgen.camera.effects.optics._chromatic_starburst`): FWHM ``width_px * s_c`` and an
exponential length envelope ``exp(-along / (extent_px * s_c))`` on top of the spike's power-law
fall-off. A pure power law is scale-free (stretching it only changes its brightness, which the
colour gain already takes), so the colour of a spike changes along its length only through a
finite extent: the tip of a spike is red, its root white, the rainbow bars of a phone's
streaks. The wavelengths are the sensor's effective ones (``WAVELENGTH_NM``, the default
profile's).

Fit. On the spikes kept by the mono fit (their directions, offsets, width, fall-off and
amplitudes unchanged), ``extent_px`` on the grid ``EXTENTS`` (shares of the image's larger
side), per-channel gains by least squares on the thin part of the excess (the same weights as
the mono colour) and one common scale (``SCALES`` of :mod:`simgen.gap.streaks`), judged on the
fit tiles' log gap, the diagnosis's score. The chromatic form replaces the mono one only when
it lowers that log gap by more than the BIC penalty (Schwarz 1978) of its one extra parameter,
``log(n)`` on the ``n * log(gap / n)`` scale, against the better of the mono fit and the mono
fit with its colour and scale refitted the same way, *and* lowers it on both halves of the fit
tiles. The held-out tiles are never read here.
"""

from __future__ import annotations

import numpy as np

WAVELENGTH_NM = (610.0, 540.0, 465.0)  # effective R, G, B (the default sensor profile's)
EXTENTS = (0.05, 0.1, 0.2, 0.4, 0.8)  # the green spike's 1/e length, shares of max(H, W)
PERIODS = tuple(np.geomspace(0.03, 0.3, 12))  # the green orders' spacing, shares of max(H, W)
DEPTHS = (0.3, 0.6, 0.9)  # the raised cosine's depth


def envelope(along, form: str | None, s: float, a: float = 0.0, b: float = 0.0):
    """The chromatic factor along a spike of channel scale ``s``: 1 (``form`` None), the
    length envelope ``exp(-along / (a * s))`` (``"extent"``) or the grating's raised cosine
    ``1 + b * cos(2 pi along / (a * s))`` (``"grating"``: orders of channel ``c`` every
    ``a * s_c`` pixels, depth ``b``)."""
    if form is None:
        return 1.0
    if form == "extent":
        return np.exp(-np.maximum(along, 0.0) / (a * s))
    return 1.0 + b * np.cos(2.0 * np.pi * along / (a * s))


def channel_fields(geo, proj, core, amps, width, fall, form=None, a=0.0, b=0.0,
                   scales=(1.0, 1.0, 1.0)):
    """Per channel (n x 3): the sum of the spikes ``amps`` with geometry ``geo`` (along,
    across), width stretched by ``scales`` and times :func:`envelope` (``form``, ``a``, ``b``)."""
    from simgen.gap.streaks import _profile

    out = np.zeros((geo[0][0].shape[0], 3)) if geo else np.zeros((0, 3))
    for c, s in enumerate(scales):
        for (al, ac), pj, c0, amp in zip(geo, proj, core, amps):
            if amp > 0:
                out[:, c] += amp * _profile(al, ac, width * s, fall, pj, c0) * \
                    envelope(al, form, s, a, b)
    return out


def _best_scale(F, thin, w, lr, s0, sat, halves):
    """Per-channel gains of ``F`` on the weighted thin part, then the common scale with the
    lowest log gap: (log gap per half, gains (absolute))."""
    from simgen.gap.streaks import SCALES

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
    """The chromatic form (module docstring) of the kept spikes, or ``None`` when it does not
    win. ``g_mono``: the mono fit's log gap on the two halves of the fit tiles. Returns
    ``extent_px`` (green), ``gains`` (per channel, absolute: the field of channel ``c`` is
    ``gains[c] *`` the spikes stretched by ``s_c``), ``scales`` and ``log_gap`` (per half)."""
    from simgen.gap.streaks import _nnls_tall, _profile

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
    forms = [("extent", e * size_px, 0.0, 1) for e in EXTENTS] + \
        [("grating", p * size_px, d, 2) for p in PERIODS for d in DEPTHS]
    on = np.flatnonzero(amps > 0)
    colour = np.asarray(mono[1]) / max(float(np.mean(mono[1])), 1e-30)
    y3 = (thin * w[:, None]).ravel()
    best = None
    # an envelope takes over part of the decay: the fall-off is chosen again, with the
    # amplitudes (NNLS on the weighted thin part of all three channels)
    for fo in sorted({fall, 0.5 * fall, 0.0}):
        # per kept spike and channel: the stretched spike without its envelope
        base = [[_profile(geo[i][0], geo[i][1], width * s, fo, proj[i], core[i]) for s in sc]
                for i in on]
        for form, a, b, k in forms:
            cols = np.stack([np.stack([base[j][c] * envelope(geo[i][0], form, sc[c], a, b)
                                       for c in range(3)], axis=1)
                             for j, i in enumerate(on)], axis=2)  # n x 3 x k
            B = (cols * colour[None, :, None] * w[:, None, None]).reshape(-1, len(on))
            amp_k = _nnls_tall(B, y3)
            F = (cols * amp_k[None, None, :]).sum(axis=2)
            g, gains = _best_scale(F, thin, w, lr, s0, sat, halves)
            # BIC on the n * log(gap / n) scale: log(n) per extra parameter
            bic = n * np.log(max(g.sum(), 1e-300) / n) + k * np.log(n)
            if best is None or bic < best[0]:
                best = (bic, g, gains, form, a, b, k, fo, amp_k)
    bic, g, gains, form, a, b, k, fo, amp_k = best
    if bic >= n * np.log(max(ref.sum(), 1e-300) / n) or not np.all(g < ref):
        return refit
    new_amps = np.zeros_like(amps)
    new_amps[on] = amp_k
    return {"form": form, "extent_px" if form == "extent" else "period_px": float(a),
            **({"depth": float(b)} if form == "grating" else {}), "n_extra": int(k),
            "falloff": float(fo), "amps": new_amps,
            "gains": [float(x) for x in gains], "scales": [float(x) for x in sc],
            "log_gap": [float(x) for x in g], "wavelength_nm": list(WAVELENGTH_NM)}
