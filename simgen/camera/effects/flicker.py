"""PWM flicker of LED sources (:mod:`simgen.camera.effects`).

LED lamps (traffic lights, signs, headlamps, LED street lighting) are dimmed by pulse-width
modulation: on for ``duty * period``, off for the rest, at 90 Hz to a few kHz. A capture
integrates the light over its exposure window, so the share of an LED's mean output it records
depends on the exposure time against the PWM period and on where the window falls in the cycle
(the phase): a long exposure averages the pulses (factor 1), a short one records a full pulse
(``1 / duty``), part of one, or nothing. This is the LED flicker that automotive imaging
standards measure (IEEE P2020 Automotive Imaging White Paper, 2018, "LED flicker"; IEEE
P2020 LED flicker mitigation probability, which depends on exposure time, PWM frequency and
duty cycle). In a sequence the phase advances by ``frame_interval_ms / period_ms`` per frame,
so a lamp blinks or beats from frame to frame.
"""

from __future__ import annotations

import math

from simgen.camera.effects.core import Effect, EffectContext, Param, register
from simgen.errors import InputError


def pwm_on_time(t0_ms: float, t1_ms: float, period_ms: float, duty: float) -> float:
    """On-time of a PWM signal (on during ``[k P, k P + duty P)``) within ``[t0, t1]``, in ms:
    ``F(t1) - F(t0)`` with ``F(t) = floor(t / P) duty P + min(t mod P, duty P)``."""
    def F(t):
        k = math.floor(t / period_ms)
        return k * duty * period_ms + min(t - k * period_ms, duty * period_ms)

    return F(t1_ms) - F(t0_ms)


def pwm_captured_fraction(exposure_ms: float, period_ms: float, duty: float, phase: float
                          ) -> float:
    """The light an exposure of ``exposure_ms`` starting at ``phase`` periods after a rising edge
    records from a PWM source, relative to its mean output (``duty`` of the peak): 1 for a
    continuous source or a long exposure; between 0 and ``1 / duty`` for a short one."""
    if not (period_ms > 0 and 0 < duty <= 1 and exposure_ms > 0):
        raise InputError(f"PWM flicker: period_ms {period_ms}, duty {duty} and exposure "
                         f"{exposure_ms} ms must be positive (duty <= 1)")
    t0 = (phase % 1.0) * period_ms
    return pwm_on_time(t0, t0 + exposure_ms, period_ms, duty) / (duty * exposure_ms)


def _led_flicker(e, ctx: EffectContext, share, period_ms, duty, phase, frame_interval_ms):
    """Scales the photo-electrons by ``(1 - share) + share * f``: ``share`` of the light comes
    from PWM-driven LEDs and ``f`` is :func:`pwm_captured_fraction` for this capture's exposure
    (``ctx.extra["exposure_ms"]``) at phase ``phase + frame * frame_interval_ms / period_ms``
    (``ctx.extra["frame"]``, 0 for a single capture). It acts on the mean as well as on a noisy
    capture (it changes the light, not the noise); applied to the electrons, the shot noise is
    scaled with the signal instead of with its square root, which is exact for ``f = 1`` and a
    small error for the factors of a long exposure."""
    if share == 0:
        return e
    t_ms = ctx.extra.get("exposure_ms")
    if t_ms is None:
        raise InputError("effect led_flicker: needs the exposure time (use it through "
                         "simgen.camera.model.Camera)")
    ph = phase + int(ctx.extra.get("frame", 0)) * frame_interval_ms / period_ms
    f = pwm_captured_fraction(float(t_ms), period_ms, duty, ph)
    return e * ((1.0 - share) + share * f)


register(Effect("led_flicker", "electrons",
                {"share": Param(1.0, 0.0, 1.0, "share of the light from PWM-driven LEDs",
                                amplitude=True),
                 "period_ms": Param(5.0, 0.1, 20.0, "PWM period (ms; 200 Hz default)"),
                 "duty": Param(0.3, 0.01, 1.0, "PWM duty cycle"),
                 "phase": Param(0.0, 0.0, 1.0, "exposure start after a rising edge (periods)"),
                 "frame_interval_ms": Param(1000 / 30, 1.0, 1000.0,
                                            "time between frames of a sequence (ms)")},
                _led_flicker, "PWM flicker of LED light (exposure time vs PWM period)"))

