"""Sim-to-real gap on real LDR photo pairs: a glare ("flare") shot against a clear shot of the
same view, e.g. ``../shared/data/real/flare7kpp_fork_pairs``. :func:`diagnose_pair` runs the
robust steps of :mod:`simgen.gap.photo` (registration, tone curve, scene change, measured floor)
and then the diagnosis; ``robust=False`` is the plain problem of :mod:`simgen.gap.pairbase`
(:class:`PairGapProblem`, :func:`load_pair`, re-exported here).
"""

from __future__ import annotations

import csv
from pathlib import Path

from simgen.errors import InputError
from simgen.gap.pairbase import (
    CLIP,
    SOURCE_LEVEL,
    PairGapProblem,
    _generic_profile,
    _split_options,
    load_pair,
)

__all__ = ["CLIP", "SOURCE_LEVEL", "PairGapProblem", "_generic_profile", "load_pair",
           "read_pairs", "diagnose_pair"]


def read_pairs(directory) -> list[tuple[Path, Path]]:
    """``pairs.csv`` (columns flare, clear) of a paired-photo folder."""
    directory = Path(directory)
    table = directory / "pairs.csv"
    if not table.is_file():
        raise InputError(f"{directory}: no pairs.csv (columns flare, clear)")
    with open(table, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or "flare" not in rows[0] or "clear" not in rows[0]:
        raise InputError(f"{table}: needs columns 'flare' and 'clear'")
    return [(directory / r["flare"], directory / r["clear"]) for r in rows]


def diagnose_pair(flare_path, clear_path, width: int = 200, candidates=("starburst",),
                  robust: bool = True, cross_fit: bool | None = None,
                  polar: bool | None = None) -> tuple[PairGapProblem, dict]:
    """Load and diagnose one photo pair at ``width`` pixels (at least 64); returns the problem and
    :meth:`GapProblem.diagnose`'s report with ``flare``, ``clear``, ``preprocessing`` (what the
    loading did) and ``spikes`` (:meth:`PairGapProblem.spike_directions`) added.

    ``robust`` (default): registration, tone-curve nuisance, scene change and the measured
    processing floor of :mod:`simgen.gap.photo` first (the report gains ``tone`` and
    ``scene_change``); ``robust=False``: the plain :func:`load_pair` and :class:`PairGapProblem`.
    ``cross_fit``: every fit on both colours of the tiles, each pixel scored by the fold that did
    not see it (:mod:`simgen.gap.crossfit`; False: one split, about 2.6x faster); ``polar``: the
    tiles polar about the sources (:mod:`simgen.gap.polar`; False: the square checkerboard);
    ``None``: the problem class's default (both on)."""
    if width < 64:
        raise InputError(f"--width {width}: at least 64")
    if robust:
        from simgen.gap.photo import diagnose_pair_robust

        return diagnose_pair_robust(flare_path, clear_path, width, candidates, cross_fit, polar)
    F, C, info = load_pair(flare_path, clear_path, width)
    prob = PairGapProblem(F, C)
    _split_options(prob, cross_fit, polar)
    rep = prob.diagnose(list(candidates))
    rep.update(flare=str(flare_path), clear=str(clear_path), preprocessing=info,
               spikes=prob.spike_directions())
    return prob, rep
