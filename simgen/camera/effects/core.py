"""The effect registry's core: :class:`Param`, :class:`Effect`, :class:`EffectContext`, the
``EFFECTS`` table, :func:`register`, :func:`resolve` and :func:`parse_spec` (the effects themselves
live in :mod:`~simgen.camera.effects.optics`, :mod:`~simgen.camera.effects.sensor` and
:mod:`~simgen.camera.effects.flicker`; import everything from :mod:`simgen.camera.effects`).

Each :class:`Effect` has a ``stage`` telling the camera model where it acts:

* ``gsf``        -- transforms the GSF before the convolution (``apply(gsf, ctx, **p) -> GSF``);
* ``radiance``   -- on scene radiance before the GSF (``apply(img, ctx, **p) -> img``);
* ``irradiance`` -- on the optical image after the GSF (sensor-plane, radiance units);
* ``electrons``  -- on photo-electrons before the full-well clip (``ctx.full_well_e`` known):
  charge effects (blooming, the flicker of the light collected);
* ``readout``    -- on the electrons-equivalent signal after the full-well clip, the DSNU and
  the read noise, before the conversion gain, black level and ADC: the offsets and noise of
  the readout chain (row/column offsets, temporal row noise, read-noise and conversion-gain
  mismatch). EMVA 1288 Release 4.0 (2021), sec. 2.1-2.2: the full well is a limit of the
  charge in the pixel; the dark offsets and the read noise are added by the readout chain
  after it, and the overall system gain ``K`` converts that signal to DN. So a saturated pixel
  reads ``K (FW + offset)``, clipped by the ADC and the white level.

Parameters have a default and bounds (:class:`Param`); :func:`resolve` validates user values and
names the effect and field at fault.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from simgen.errors import InputError

STAGES = ("gsf", "radiance", "irradiance", "electrons", "readout")


@dataclass(frozen=True)
class Param:
    default: float
    lo: float
    hi: float
    doc: str = ""
    amplitude: bool = False  # the effect's output is affine in this parameter (e.g. a reflectance)
    px: bool = False  # a length in image pixels: scales with the image (a 2x2-binned image: / 2)


@dataclass(frozen=True)
class Effect:
    name: str
    stage: str
    params: dict
    apply: Callable
    doc: str = ""
    is_glare: bool = False  # stray light: removed in the glare-free (g = delta) capture
    # readout effects: ``margin(**params) -> (sigma_e, gain)``, the extra readout spread
    # (electrons rms) and conversion-gain factor a pixel at full well reads with, so that the
    # camera's white level stays below every saturated reading (Camera.white_level_dn)
    margin: Callable | None = None


@dataclass
class EffectContext:
    """What an effect may need to know about the camera and frame."""

    width: int
    height: int
    focal_length_px: float | None = None  # at this image's pixel grid
    wavelength_nm: tuple = (610.0, 540.0, 465.0)
    full_well_e: float = math.inf
    pixel_scale: float = 1.0  # sensor pixels per image pixel
    extra: dict = field(default_factory=dict)


EFFECTS: dict[str, Effect] = {}


def register(effect: Effect) -> Effect:
    if effect.stage not in STAGES:
        raise ValueError(f"effect {effect.name}: stage {effect.stage!r} not in {STAGES}")
    EFFECTS[effect.name] = effect
    return effect


def resolve(name: str, values: dict | None = None) -> tuple[Effect, dict]:
    """Look up an effect and validate its parameters (defaults filled in)."""
    if name not in EFFECTS:
        raise InputError(f"effect {name!r} unknown (one of {', '.join(sorted(EFFECTS))})")
    eff = EFFECTS[name]
    out = {k: p.default for k, p in eff.params.items()}
    for k, v in (values or {}).items():
        if k not in eff.params:
            raise InputError(f"effect {name}: unknown parameter {k!r} "
                             f"(has {', '.join(eff.params) or 'none'})")
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise InputError(f"effect {name}: parameter {k} = {v!r} is not a number") from None
        p = eff.params[k]
        if not (p.lo <= v <= p.hi) or not math.isfinite(v):
            raise InputError(f"effect {name}: parameter {k} = {v} out of range [{p.lo}, {p.hi}]")
        out[k] = v
    return eff, out


def parse_spec(spec: str) -> tuple[str, dict]:
    """Parse ``NAME[:key=value,...]`` (the ``--effect`` syntax)."""
    name, _, rest = spec.partition(":")
    values = {}
    if rest:
        for item in rest.split(","):
            k, eq, v = item.partition("=")
            if not eq or not k:
                raise InputError(f"--effect {spec!r}: expected NAME:key=value[,key=value...]")
            values[k.strip()] = v.strip()
    resolve(name.strip(), values)
    return name.strip(), values


