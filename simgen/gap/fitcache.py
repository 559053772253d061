"""The gap problem's caches and threads (:class:`simgen.gap.diagnose.GapProblem`'s mixin):
the bounded optics cache, its lock, and the map of independent candidate fits over threads."""

from __future__ import annotations

import threading

import numpy as np

_CACHE_LOCK = threading.Lock()  # the optics caches of problems whose fits run in threads


class FitCache:
    """Cache bounds and fit threads of a gap problem (the mixin's state lives in the
    problem's ``__dict__``)."""

    # the optics cache: at most OPT_CACHE_ENTRIES convolutions, or, where OPT_CACHE_BYTES is set
    # (a subclass with small images), as many as fit in that many bytes, and then also the
    # images with the irradiance-stage effects applied (the same values: every effect of
    # these stages is deterministic in its parameters, a seeded pattern's seed included)
    OPT_CACHE_ENTRIES = 4
    OPT_CACHE_BYTES: int | None = None
    # independent candidate fits (the single fits, a greedy step's trials, its joint refits)
    # run in this many threads (:meth:`_map_fits`); every fit is deterministic and writes only
    # caches of the same values, so the results are those of the sequential run
    FIT_THREADS = 1

    def _map_fits(self, fn, items) -> list:
        """``[fn(x) for x in items]``, in up to ``FIT_THREADS`` threads, results in order (the
        array work of a fit, NumPy's, SciPy's FFT and sparse products and OpenCV's filters,
        runs without the GIL, so two fits share two cores)."""
        items = list(items)
        if self.FIT_THREADS <= 1 or len(items) < 2:
            return [fn(x) for x in items]
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(min(self.FIT_THREADS, len(items))) as ex:
            return list(ex.map(fn, items))

    def _cache_get(self, cache: dict, key):
        with _CACHE_LOCK:
            return cache.get(key)

    def _cache_put(self, cache: dict, key, img: np.ndarray) -> None:
        with _CACHE_LOCK:
            if self.OPT_CACHE_BYTES is None:
                while len(cache) >= self.OPT_CACHE_ENTRIES:
                    cache.pop(next(iter(cache)))
            else:
                while cache and sum(v.nbytes for v in cache.values()) + img.nbytes > \
                        self.OPT_CACHE_BYTES:
                    cache.pop(next(iter(cache)))
            cache[key] = img
