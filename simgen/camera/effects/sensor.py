"""Sensor effects of the registry (:mod:`simgen.camera.effects`): blooming (``electrons`` stage:
charge above the full well, before the clip) and the readout effects (``readout`` stage: after
the full-well clip, DSNU and read noise, before the conversion gain and ADC; see
:mod:`simgen.camera.effects.core`): row and column fixed-pattern noise, temporal row noise, and
gain and read-noise mismatch."""

from __future__ import annotations

import math

import numpy as np

from simgen.camera.effects.core import Effect, EffectContext, Param, register

# ---------------------------------------------------------------------------------------------
# blooming


def _blooming(e, ctx: EffectContext, fraction, passes):
    """Charge above the full well spills into vertical neighbours (CCD/CMOS blooming; Janesick,
    *Photon Transfer*, SPIE 2007, sec. 9): ``fraction`` of the excess moves half up, half down,
    repeated ``passes`` times."""
    fw = ctx.full_well_e
    if not math.isfinite(fw) or fraction == 0:
        return e
    e = np.array(e, dtype=np.float64, copy=True)
    full = e > fw
    if not full.any():
        return e
    # charge moves one row per pass and never across columns: only the columns holding a full
    # pixel change, within ``passes`` rows of the full ones
    lines = full.reshape(full.shape[0], full.shape[1], -1)
    rows, cols = np.flatnonzero(lines.any(axis=(1, 2))), np.flatnonzero(lines.any(axis=(0, 2)))
    n = int(passes)
    win = e[max(rows[0] - n, 0):rows[-1] + n + 1, cols[0]:cols[-1] + 1]
    for _ in range(n):
        excess = np.clip(win - fw, 0.0, None) * fraction
        if not excess.any():
            break
        win -= excess
        win[1:] += 0.5 * excess[:-1]
        win[:-1] += 0.5 * excess[1:]
    return e


register(Effect("blooming", "electrons",
                {"fraction": Param(0.5, 0.0, 1.0, "share of the excess charge that spills"),
                 "passes": Param(8, 1, 256, "spill iterations")},
                _blooming, "vertical charge blooming above the full well"))


# ---------------------------------------------------------------------------------------------
# row and column fixed-pattern noise


def _line_fpn(e, ctx: EffectContext, sigma_e, seed, axis):
    """A fixed offset per row (``axis=0``) or column (``axis=1``), Gaussian with ``sigma_e``
    electrons, seeded: the row/column FPN of CMOS sensors with per-column amplifiers and ADCs
    or row-wise reset (EMVA 1288 Release 4.0, sec. 8.3, "spatial variances of rows and
    columns"; El Gamal & Eltoukhy, "CMOS image sensors", IEEE Circuits & Devices 21(3), 2005)."""
    if sigma_e == 0:
        return e
    n = e.shape[axis]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1288, axis]))
    off = sigma_e * rng.standard_normal(n)
    shape = [1] * e.ndim
    shape[axis] = n
    return e + off.reshape(shape).astype(e.dtype if np.issubdtype(e.dtype, np.floating)
                                         else np.float64)


def _row_fpn(e, ctx, sigma_e, seed):
    return _line_fpn(e, ctx, sigma_e, seed, 0)


def _column_fpn(e, ctx, sigma_e, seed):
    return _line_fpn(e, ctx, sigma_e, seed, 1)


for _name, _fn, _what in (("row_fpn", _row_fpn, "row"), ("column_fpn", _column_fpn, "column")):
    register(Effect(_name, "readout",
                    {"sigma_e": Param(1.0, 0.0, 100.0, f"std of the {_what} offsets (electrons)",
                                      amplitude=True),
                     "seed": Param(0, 0, 1e6, "seed of the pattern (not fitted)")},
                    _fn, f"{_what} fixed-pattern offset noise",
                    margin=lambda sigma_e, seed: (sigma_e, 1.0)))


# ---------------------------------------------------------------------------------------------
# temporal row noise


def _frame_rng(ctx: EffectContext, seed, salt: int) -> np.random.Generator:
    """A generator that differs per capture (``ctx.extra`` ``seed`` and ``frame``) and per effect
    seed: temporal noise is drawn anew for every frame."""
    x = ctx.extra
    return np.random.default_rng(np.random.SeedSequence(
        [int(seed), salt, int(x.get("seed", 0)) & 0xFFFFFFFF, int(x.get("frame", 0)),
         int(round(float(x.get("exposure_ms", 0.0)) * 1e6))]))


def _row_temporal(e, ctx: EffectContext, sigma_e, seed):
    """Temporal row noise: a random offset per row, Gaussian with ``sigma_e`` electrons, drawn
    anew for **every frame** (unlike :func:`_row_fpn`'s fixed offsets): the row-wise correlated
    part of the temporal noise of a rolling-shutter CMOS sensor, whose pixels of one row share
    the reset and the column-amplifier reference sampled at that row's readout time (EMVA 1288
    Release 4.0, 2021, sec. 4.2 and 8.3: the variance of a sequence of images split into row,
    column and pixel parts; El Gamal & Eltoukhy, "CMOS image sensors", IEEE Circuits & Devices
    21(3), 2005). It has mean 0, so the noise-free mean (``ctx.extra["noisy"]`` false) is
    unchanged; in one capture it looks like row FPN, and only a sequence tells them apart."""
    if sigma_e == 0 or not ctx.extra.get("noisy", False):
        return e
    off = sigma_e * _frame_rng(ctx, seed, 1289).standard_normal(e.shape[0])
    shape = [1] * e.ndim
    shape[0] = e.shape[0]
    return e + off.reshape(shape).astype(e.dtype if np.issubdtype(e.dtype, np.floating)
                                         else np.float64)


register(Effect("row_temporal", "readout",
                {"sigma_e": Param(1.0, 0.0, 100.0, "std of the per-frame row offsets (electrons)",
                                  amplitude=True),
                 "seed": Param(0, 0, 1e6, "seed mixed with the capture's (not fitted)")},
                _row_temporal, "temporal row noise (new row offsets every frame)",
                margin=lambda sigma_e, seed: (sigma_e, 1.0)))


# ---------------------------------------------------------------------------------------------
# gain and read-noise mismatch


def _noise_mismatch(e, ctx: EffectContext, gain_ratio, read_noise_e, seed):
    """The real sensor's conversion gain is ``gain_ratio`` times the profile's and its read noise
    has ``read_noise_e`` electrons (rms) more, added in quadrature. The photon-transfer relation
    (EMVA 1288 Release 4.0, eq. (9); Janesick, *Photon Transfer*, SPIE 2007, ch. 4) gives
    ``sigma_y^2 = K^2 sigma_d^2 + K mu_y``: a gain ratio ``g`` scales the signal and its noise
    (``mu_y`` and the slope of variance against mean both by ``g``), extra read noise raises the
    intercept ``K^2 sigma_d^2``. A readout effect (after the full-well clip): the conversion gain
    ``K`` is the readout chain's (sense node, amplifier, ADC; EMVA 1288 sec. 2.1-2.2), not a
    property of the charge well nor a per-pixel photo-response (PRNU, which scales ``eta``
    before shot noise, :func:`simgen.camera.sensor.fixed_patterns`). So the signal after the
    read noise becomes ``g (e + n_x)``: exactly a camera with ``K' = g K`` and read noise
    ``hypot(sigma_d, sigma_x)``, whose full well holds the same charge (a saturated pixel reads
    ``g K FW``, clipped by the ADC and the white level). The extra read noise has mean 0 and is
    drawn only in noisy captures (``ctx.extra["noisy"]``), anew for every frame. Estimated from
    the noise-versus-signal statistics of flat regions by :func:`simgen.gap.ptc.compare_noise`."""
    out = e
    if read_noise_e > 0 and ctx.extra.get("noisy", False):
        n = read_noise_e * _frame_rng(ctx, seed, 1290).standard_normal(e.shape)
        out = out + n.astype(e.dtype if np.issubdtype(e.dtype, np.floating) else np.float64)
    return out * gain_ratio if gain_ratio != 1.0 else out


register(Effect("noise_mismatch", "readout",
                {"gain_ratio": Param(1.0, 0.25, 4.0, "real conversion gain / the profile's"),
                 "read_noise_e": Param(0.0, 0.0, 100.0, "extra read noise (electrons rms, in "
                                       "quadrature)"),
                 "seed": Param(0, 0, 1e6, "seed mixed with the capture's (not fitted)")},
                _noise_mismatch, "gain and read-noise mismatch (photon transfer)",
                margin=lambda gain_ratio, read_noise_e, seed: (read_noise_e, gain_ratio)))
