"""The effect registry: named, parameterised camera stages shared by the simulator and the gap
diagnosis (DESIGN.md, "The effect registry"). Nothing is implemented twice.

Each :class:`Effect` has a ``stage`` telling the camera model where it acts:

* ``gsf``        -- transforms the GSF before the convolution (``apply(gsf, ctx, **p) -> GSF``);
* ``radiance``   -- on scene radiance before the GSF (``apply(img, ctx, **p) -> img``);
* ``irradiance`` -- on the optical image after the GSF (sensor-plane, radiance units);
* ``electrons``  -- on photo-electrons before the full-well clip (``ctx.full_well_e`` known;
  ``ctx.extra`` holds ``exposure_ms``, ``noisy`` (a noisy capture, not the noise-free mean),
  ``seed`` and ``frame``, set by :class:`simgen.camera.model.Camera`).

Parameters have a default and bounds (:class:`Param`); :func:`resolve` validates user values and
names the effect and field at fault. The effects live in :mod:`.optics` (optical),
:mod:`.sensor` (photo-electrons) and :mod:`.flicker` (PWM-driven LED light); this package is the
one import path.
"""

from simgen.camera.effects import flicker, optics, sensor  # noqa: F401  (registers the effects)
from simgen.camera.effects.core import (
    EFFECTS,
    STAGES,
    Effect,
    EffectContext,
    Param,
    parse_spec,
    register,
    resolve,
)
from simgen.camera.effects.flicker import pwm_captured_fraction
from simgen.camera.effects.optics import pillbox_kernel, starburst_kernel, vignetting_falloff

__all__ = ["EFFECTS", "STAGES", "Effect", "EffectContext", "Param", "parse_spec", "register",
           "resolve", "pillbox_kernel", "starburst_kernel", "vignetting_falloff",
           "pwm_captured_fraction"]
