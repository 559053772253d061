"""Light-group mixing: light transport is linear in emission, so a scene with any emitter weights
is ``sum_g w_g * group_g`` of the per-group renders (DESIGN.md, "Physics conventions")."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from simgen.errors import InputError


def mix_groups(group: Callable[[str], np.ndarray], names, weights: dict, where: str = "mix"
               ) -> np.ndarray:
    """``sum_g w_g * group(g)`` over ``weights`` (float32 H x W x 3 radiance, cd/m^2).

    ``group(name)`` returns one light group's radiance; ``names`` are the groups there are."""
    out = None
    for g, w in weights.items():
        if g not in names:
            raise InputError(f"{where}: unknown light group {g!r} (have {', '.join(names)})")
        term = np.float32(w) * group(g)
        out = term if out is None else out + term
    if out is None:
        raise InputError(f"{where}: no light group given")
    return out.astype(np.float32)
