"""Two-fold cross-fitting of a gap diagnosis (the photo pairs' held-out score).

One split of the pixels into fit and held-out tiles (:meth:`GapProblem.tile_split`, a
checkerboard) scores a candidate on half of the data, and on a photo pair that half decides
the verdict by chance: a streak's excess lies in the two or three tiles next to its source,
and a streak at 35-56 degrees steps from tile to tile along the checkerboard's diagonal, so it
lies mostly on one colour. Measured on the 52 shared pairs (2026-12-22, ``examples/
gap_real_pairs.py``): with the fit and held-out tiles swapped, ``starburst`` left or entered
the verdict of 16 pairs (``59.jpg``: held-out share 0.05 with the first split, 0.52 with the
other), and was in it for 39 pairs under one split or the other, 33 and 30 under each.

**Cross-fitting** (two-fold cross-validation, Stone 1974, *Cross-validatory choice and
assessment of statistical predictions*, JRSS B 36; the cross-fitting of Chernozhukov et al.
2018, *Double/debiased machine learning*, sec. 3) uses both halves: every fit is made twice,
on each colour of the checkerboard (fold 0 on the fit tiles, fold 1 on the held-out ones), and
each pixel is scored with the fit that did not see it. The held-out simulation is the
composite ``where(held-out tiles, fold 0's simulation, fold 1's)``, and every score of the
diagnosis (explained share, no-gap test, paired improvement test) is taken over *all* valid
pixels of that composite: still held out everywhere, on twice the pixels. The combination and
the verdict are those of :meth:`GapProblem.diagnose`, made on these scores; the effects are
chosen once for both folds, each fold keeps its own parameters (:class:`FoldParams`; the
reports show fold 0's).

For problems whose floor is the base simulation's (photo pairs: :meth:`measure_floor` keeps
it), so that a composite needs no floor of its own.
"""

from __future__ import annotations

import copy

import numpy as np


class FoldParams(dict):
    """An effect's parameters in a cross-fitted diagnosis: the dict holds fold 0's values (what
    reports show), ``folds`` both folds' dicts."""

    folds: tuple = ()


def fold_params(p0: dict, p1: dict) -> FoldParams:
    fp = FoldParams(p0)
    fp.folds = (p0, p1)
    return fp


class CrossCamera:
    """The simulators of both folds; ``effects`` pairs their effects' parameters
    (:class:`FoldParams`), so a combination's code can pass them on as a base."""

    def __init__(self, c0, c1):
        self.cams = (c0, c1)
        self.effects = [(e, fold_params(p, q)) for (e, p), (_, q) in zip(c0.effects, c1.effects)]
        self.profile, self.gsf, self.convolver = c0.profile, c0.gsf, c0.convolver


class CrossFit:
    """A gap problem seen through two-fold cross-fitting (module docstring): the fitting and
    scoring methods the diagnosis and :mod:`simgen.gap.combo` call; everything else is fold 0's
    problem."""

    def __init__(self, prob):
        prob.__dict__.setdefault("_opt_cache", {})  # the optics caches: shared by both folds
        if prob.OPT_CACHE_BYTES is not None:
            prob.__dict__.setdefault("_post_cache", {})
        prob.noise_sq()  # the floor: the same for both folds
        other = copy.copy(prob)
        other.split_phase = 1 - prob.split_phase
        for k in ("_emitters", "_coarse", "_spike_cache", "_spike_fields"):
            other.__dict__.pop(k, None)  # what a fit learnt from its own tiles
        self.folds = (prob, other)
        self.held = prob.tile_split("test")  # fold 0's held-out tiles: fold 1's fit tiles

    def __getattr__(self, name):
        return getattr(self.folds[0], name)

    @staticmethod
    def _map_fits(fn, items) -> list:
        """In turn: the threads (``FIT_THREADS``) run each fit's two folds (:meth:`fit_effect`),
        which cost about the same, instead of the candidates, of which ``starburst`` costs most."""
        return [fn(x) for x in items]

    @staticmethod
    def _fold_base(base, k):
        if base is None:
            return None
        return [(e, p.folds[k] if isinstance(p, FoldParams) else p) for e, p in base]

    def composite(self, sim0: np.ndarray, sim1: np.ndarray) -> np.ndarray:
        """Each pixel from the fold that was not fitted on it."""
        return np.where(self.held, sim0, sim1)

    def fit_effect(self, name: str, sweeps=None, grid=None, base=None, start=None) -> dict:
        """The effect fitted in both folds (each on its own fit tiles); the result of fold 0
        with the composite simulation (``sim``), both folds' parameters and cameras, and the
        scores of the composite (``gap_test`` over all valid pixels, held out everywhere)."""
        rs = self.folds[0]._map_fits(
            lambda k: self.folds[k].fit_effect(name, sweeps, grid, base=self._fold_base(base, k)),
            [0, 1])
        for f, r in zip(self.folds, rs):
            if r.get("sim") is None:
                r["sim"] = f.simulate(r["camera"])
        out = dict(rs[0])
        out["params"] = fold_params(rs[0]["params"], rs[1]["params"])
        out["camera"] = CrossCamera(rs[0]["camera"], rs[1]["camera"])
        out["sim"] = self.composite(rs[0]["sim"], rs[1]["sim"])
        out["gap_after"] = self.folds[0].gap(out["sim"])
        out["gap_test"] = out["gap_after"]
        out["gap_fit"] = float(np.sqrt(np.mean([r["gap_fit"] ** 2 for r in rs])))
        out["n_params"] = max(int(r.get("n_params", len(r["params"]))) for r in rs)
        out["folds"] = [{"params": dict(r["params"]), "gap_fit": r["gap_fit"],
                         "gap_test": r["gap_test"]} for r in rs]
        return out

    def simulate(self, camera) -> np.ndarray:
        if isinstance(camera, CrossCamera):
            return self.composite(*(f.simulate(c) for f, c in zip(self.folds, camera.cams)))
        return self.folds[0].simulate(camera)

    def measure_floor(self, camera, sim) -> None:
        if not isinstance(camera, CrossCamera):
            self.folds[0].measure_floor(camera, sim)

    def _next_effect(self, pool, base, every: bool = False):
        """:meth:`GapProblem._next_effect` in both folds (no pyramid: photo pairs have none)."""
        trials = self._map_fits(lambda c: self.fit_effect(c, base=base), list(pool))
        for r in trials:
            r["explained_test"] = self.explained_share(r["sim"], "test")
        trials.sort(key=lambda r: -r["explained_test"])
        return trials if every else trials[0]

    # the scores: a composite is held out on every valid pixel
    @staticmethod
    def _part(part: str) -> str:
        return "all" if part == "test" else part

    def gap(self, sim, part: str = "all") -> float:
        return self.folds[0].gap(sim, self._part(part))

    def noise_floor(self, part: str = "all", sim=None) -> float:
        return self.folds[0].noise_floor(self._part(part), sim)

    def explained_share(self, sim, part: str = "test", base=None) -> float:
        return self.folds[0].explained_share(sim, self._part(part), base)

    def excess_test(self, sim, part: str = "all") -> dict:
        return self.folds[0].excess_test(sim, self._part(part))

    def improvement_test(self, sim_before, sim_after, part: str = "test") -> dict:
        return self.folds[0].improvement_test(sim_before, sim_after, self._part(part))
