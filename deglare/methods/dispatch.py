"""Stage dispatch: how a method of any stage is run on one image, the one place that knows it.

Used by both :class:`deglare.runner.MethodRunner` (``deglare score``) and
:func:`deglare.apply.apply_method` (``deglare apply``). The caller describes the image with a
:class:`StageInput` (lazy getters of the linear and encoded input, the encode / decode that go
with them, the ``saturation`` each stage receives); :func:`run_stage` does the rest:

* ``"none"`` (the unprocessed baseline): the input itself, linear and encoded;
* ``"linear"`` (before the transfer function: "glare reduction A" of Alam, Kaleem and Kelouwani
  (2024)): ``func(linear, gsf, saturation=<clip level per channel>, **params)`` as float32, then
  ``encode`` for the encoded result;
* ``"encoded"`` (after it: "B"): ``func(encoded, gsf, saturation=<encoded_saturation>,
  **params)``, optionally clipped to [0, 1] as float32, then ``decode`` for the linear result.

Caching and timing are the caller's (wrap ``func`` to time the method call alone).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from simgen.errors import InputError

DISPATCH_STAGES = ("none", "linear", "encoded")


@dataclass
class StageInput:
    """One image as every stage sees it.

    ``linear`` / ``encoded``: zero-argument getters of the input (called only when the stage
    needs it). ``encode``: linear output -> encoded (None: the caller wants the linear result
    only). ``decode``: encoded output -> linear. ``saturation``: the ``saturation`` argument of a
    linear-stage method (clip level, one value or one per channel, or None);
    ``encoded_saturation``: that of an encoded-stage method. ``clip_encoded``: an encoded-stage
    output is made float32 and clipped to [0, 1] before it is decoded (else passed on as
    returned).
    """

    linear: Callable[[], np.ndarray]
    encoded: Callable[[], np.ndarray]
    decode: Callable[[np.ndarray], np.ndarray]
    encode: Callable[[np.ndarray], np.ndarray] | None = None
    saturation: object = None
    encoded_saturation: float | None = 1.0
    clip_encoded: bool = True


def run_stage(func: Callable | None, stage: str, image: StageInput, gsf=None,
              params: dict | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(linear, encoded)`` result of ``func`` run at ``stage`` on ``image`` (see the module
    docstring); ``encoded`` is None for a linear-stage method when ``image.encode`` is None."""
    params = params or {}
    if stage == "none":
        enc = image.encoded()
        return image.linear(), enc
    if stage == "linear":
        lin = np.asarray(func(image.linear(), gsf, saturation=image.saturation, **params),
                         np.float32)
        return lin, (image.encode(lin) if image.encode is not None else None)
    if stage == "encoded":
        out = func(image.encoded(), gsf, saturation=image.encoded_saturation, **params)
        if image.clip_encoded:
            out = np.clip(np.asarray(out, np.float32), 0.0, 1.0)
        return image.decode(out), out
    raise InputError(f"stage {stage!r}: one of {', '.join(DISPATCH_STAGES)}")
