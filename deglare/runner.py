"""Methods as the scorer runs them: :class:`MethodEntry`, :func:`resolve_methods` (registry names
and plug-ins, always led by the ``input`` baseline) and :class:`MethodRunner`, which runs a method
on a :class:`~deglare.samples.Sample` through the stage dispatch of
:func:`deglare.methods.dispatch.run_stage`, caching linear-stage outputs across transfer
functions and timing each method call.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from deglare.methods.dispatch import StageInput, run_stage
from deglare.methods.spa.working import estimator_for
from deglare.protocol import BASELINE
from deglare.samples import Sample
from simgen.errors import InputError


@dataclass
class MethodEntry:
    name: str
    func: Callable | None  # None for the baseline
    stage: str  # "linear" | "encoded" | "none"
    params: dict = field(default_factory=dict)  # keyword values passed to func
    needs_gsf: bool = False


def resolve_methods(spec) -> list[MethodEntry]:
    """``"all"``, a comma-separated string or a list of registry names / ``module:function``
    plug-ins -> method entries, always starting with the ``input`` baseline."""
    from deglare import methods as M

    if spec is None or spec == "all" or spec == ["all"]:
        names = list(M.METHODS)
    elif isinstance(spec, str):
        names = [s.strip() for s in spec.split(",") if s.strip()]
    else:
        names = [s.strip() for item in spec for s in str(item).split(",") if s.strip()]
    if "all" in names:
        rest = [n for n in names if n != "all"]
        names = list(M.METHODS) + [n for n in rest if n not in M.METHODS]
    out = [MethodEntry(BASELINE, None, "none")]
    seen = {BASELINE}
    for n in names:
        if n in seen:
            continue
        seen.add(n)
        m = M.get_method(n)
        func = getattr(m, "func", None) or getattr(m, "function", None) or m
        stage = getattr(m, "stage", None) or getattr(func, "stage", None) or "linear"
        if stage not in ("linear", "encoded"):
            raise InputError(f"--methods: method {n!r} declares stage {stage!r} "
                             "(linear or encoded)")
        out.append(MethodEntry(n, func, stage, needs_gsf=bool(getattr(m, "needs_gsf", False))))
    return out


class MethodRunner:
    """Runs methods on samples; caches linear-stage outputs across transfer functions."""

    def __init__(self, max_cached: int = 64):
        self._cache: dict = {}
        self._order: list = []
        self.max_cached = max_cached
        self.times_ms: dict = defaultdict(list)
        # a method's result with its working (e.g. spa's SpaResult), for the report; the same
        # keys and eviction as the linear-output cache
        self.details: dict = {}

    def run(self, m: MethodEntry, s: Sample, kind: str, view: str = ""
            ) -> tuple[np.ndarray, np.ndarray]:
        """(linear DN, encoded) output of method ``m`` on ``kind`` of sample ``s``."""
        if m.stage == "linear":
            key = (m.name, kind, view, *s.linear_key)
            lin = self._cache.get(key)
            if lin is not None:
                return lin, s.encode(lin)
        detail_key = key if m.stage == "linear" else None
        lin, enc = run_stage(self._timed(m, detail_key), m.stage, self._input(s, kind, view),
                             s.gsf, m.params)
        if m.stage == "linear":
            self._put(key, lin)
        return lin, enc

    def detail(self, m: MethodEntry, s: Sample, kind: str, view: str = ""):
        """The result with its working of the last :meth:`run` of ``m`` on this input (a
        :class:`~deglare.methods.spa.estimate.SpaResult` for spa), or None: a method without
        one, or not run (or evicted)."""
        return self.details.get((m.name, kind, view, *s.linear_key))

    @staticmethod
    def _input(s: Sample, kind: str, view: str) -> StageInput:
        def linear():
            try:
                return s.load("linear", kind, view)
            except KeyError:
                return s.decode(s.load("encoded", kind, view))

        return StageInput(linear=linear, encoded=lambda: s.load("encoded", kind, view),
                          decode=s.decode, encode=s.encode,
                          saturation=s.linear_saturation,
                          encoded_saturation=1.0, clip_encoded=True)

    def _timed(self, m: MethodEntry, detail_key=None) -> Callable | None:
        """``m.func`` recording the duration of each call in :attr:`times_ms`; with
        ``detail_key``, a method with a working estimator (spa) runs that instead (the same
        computation) and its result is kept in :attr:`details` under the key."""
        if m.func is None:
            return None
        est = estimator_for(m.func) if detail_key is not None else None

        def call(*args, **kwargs):
            t0 = time.perf_counter()
            if est is None:
                out = m.func(*args, **kwargs)
            else:
                res = est(*args, **kwargs)
                self.details[detail_key] = res
                out = res.output
            self.times_ms[m.name].append((time.perf_counter() - t0) * 1e3)
            return out

        return call

    def _put(self, key, value):
        self._cache[key] = value
        self._order.append(key)
        while len(self._order) > self.max_cached:
            old = self._order.pop(0)
            self._cache.pop(old, None)
            self.details.pop(old, None)
