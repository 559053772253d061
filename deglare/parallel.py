"""``deglare score`` on Ray: the per-capture scoring (:func:`deglare.scoring.score_capture`) of
each capture as a Ray task, on a private local cluster (``workers > 1``) or a running cluster
(``address``); everything else -- pooled metrics, tracking, aggregation, the gallery and the
report -- stays in the driver, which consumes the rows in the samples' order. The numbers are
the ones of the in-process run; only the wall-clock fields (``time_ms`` per row and
``timing_ms``) differ between any two runs.

One task per (frame, camera, exposure): the captures of one exposure through every transfer
function share their linear-stage method outputs (:class:`deglare.runner.MethodRunner`'s cache),
as in-process. For a dataset (``dataset=``, as ``deglare score`` passes it) a task receives the
captures' keys and each worker process opens the dataset once (:func:`dataset_samples`, the
same selection as the driver's); other samples travel to the tasks pickled (cloudpickle), with
their loaders. Either way the data must be readable at the same path on every node (shared
storage); a relative path is read relative to the driver's working directory (each task runs
there). Plug-in methods (``module:function``) must be importable on every node.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from simgen.dataset.parallel import (
    DEFAULT_CONNECT_TIMEOUT_S,
    DEFAULT_MAX_RETRIES,
    RayUnavailable,
    get_result,
    ray_session,
)


class RayScorer:
    """An ``executor`` of :func:`deglare.scoring.score_samples`: called with ``(samples,
    methods, opts, runner)``, it yields ``(sample, rows)`` in the samples' order, the rows
    computed by Ray tasks (the tasks' method timings are added to ``runner.times_ms``).
    ``executor`` afterwards says which ran ("ray" or "in-process"), ``pids`` / ``nodes`` the
    worker processes and nodes that scored. ``dataset``: ``{"root", "cameras", "tfs",
    "exposures"}`` of :func:`deglare.dataset_samples.dataset_samples` when the samples are that
    dataset's (the tasks then open it themselves; the GSF is taken from the samples)."""

    def __init__(self, address: str | None = None, workers: int = 2, dataset: dict | None = None,
                 fallback_local: bool = False,
                 connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
                 max_retries: int = DEFAULT_MAX_RETRIES, threads: int | None = None):
        self.address, self.workers = address, workers
        self.fallback_local, self.connect_timeout_s = fallback_local, connect_timeout_s
        self.max_retries, self.threads, self.dataset = max_retries, threads, dataset
        self.executor, self.pids, self.nodes = None, [], []

    def __call__(self, samples, methods, opts, runner) -> Iterator:
        groups: list[list] = []
        for s in samples:
            if groups and groups[-1][0].linear_key == s.linear_key:
                groups[-1].append(s)
            else:
                groups.append([s])
        threads = self.threads or (1 if self.address else
                                   max(1, (os.cpu_count() or 1) // max(1, self.workers)))
        env = {"SIMGEN_FFT_WORKERS": str(threads), "OMP_NUM_THREADS": str(threads)}
        try:
            session = ray_session(self.address, min(self.workers, max(1, len(groups))), env,
                                  self.connect_timeout_s)
            ray = session.__enter__()
        except RayUnavailable as exc:
            if not self.fallback_local:
                raise RayUnavailable(f"{exc} (--fallback-local: score in-process instead)"
                                     ) from None
            import sys

            from deglare.scoring import detector_for, score_capture

            print(f"warning: {exc}; scoring in-process (--fallback-local)", file=sys.stderr)
            self.executor = "in-process"
            detector = detector_for(opts) if opts.perception else None
            for g in groups:
                for s in g:
                    yield s, score_capture(s, methods, runner, opts, detector)
            return
        try:
            self.executor = "ray"
            remote = ray.remote(num_cpus=1, max_retries=self.max_retries,
                                retry_exceptions=False)(_score_group)
            mref, oref = ray.put(methods), ray.put(opts)
            cwd = os.getcwd()
            if self.dataset is not None:  # keys only; each worker opens the dataset once
                import secrets

                spec = ray.put(dict(self.dataset, token=secrets.token_hex(8),
                                    gsf=groups[0][0].gsf if groups else None,
                                    same_gsf=len({id(s.gsf) for g in groups for s in g}) <= 1))
                refs = [remote.remote([_key(s) for s in g], mref, oref, cwd, threads, spec)
                        for g in groups]
            else:
                refs = [remote.remote(g, mref, oref, cwd, threads) for g in groups]
            pids, nodes = set(), set()
            for g, ref in zip(groups, refs):
                rows, times, pid, node = get_result(ray, ref, "scoring", self.max_retries)
                pids.add(pid)
                nodes.add(node)
                for name, ts in times.items():
                    runner.times_ms[name].extend(ts)
                yield from zip(g, rows)
            self.pids, self.nodes = sorted(pids), sorted(nodes)
        finally:
            session.__exit__(None, None, None)


def _key(s) -> tuple:
    return (s.frame_id, s.camera, s.exposure_index, s.tf)


_DATASETS: dict = {}  # token -> {sample key: Sample} (per worker process)


def _dataset_samples(spec: dict) -> dict:
    if spec["token"] not in _DATASETS:
        from deglare.dataset_samples import dataset_samples

        # the driver's GSF when every sample had the same one (--gsf), else each profile's own
        gsf = spec["gsf"] if spec["same_gsf"] else None
        _DATASETS.clear()
        _DATASETS[spec["token"]] = {_key(s): s for s in dataset_samples(
            spec["root"], spec["cameras"], spec["tfs"], gsf, spec["exposures"])}
    return _DATASETS[spec["token"]]


_DETECTORS: dict = {}  # per worker process: the detector each name loads to, loaded once


def _worker_detector(opts):
    from deglare.scoring import detector_for

    key = opts.detector if isinstance(opts.detector, str) else id(opts.detector)
    if key not in _DETECTORS:
        _DETECTORS[key] = detector_for(opts)
    return _DETECTORS[key]


def _score_group(samples, methods, opts, cwd, threads, dataset=None):
    """Score the samples of one (frame, camera, exposure) in a Ray worker (``samples``: keys
    into ``dataset`` when given)."""
    import ray

    from deglare.runner import MethodRunner
    from deglare.scoring import score_capture

    with contextlib.suppress(Exception):
        from threadpoolctl import threadpool_limits

        threadpool_limits(threads)
    with contextlib.suppress(Exception):
        import cv2

        cv2.setNumThreads(threads)
    here = os.getcwd()
    with contextlib.suppress(OSError):
        os.chdir(cwd)
    try:
        if dataset is not None:
            index = _dataset_samples(dataset)
            samples = [index[k] for k in samples]
        runner = MethodRunner()
        detector = _worker_detector(opts) if opts.perception else None
        rows = [score_capture(s, methods, runner, opts, detector) for s in samples]
    finally:
        with contextlib.suppress(OSError):
            os.chdir(here)
    return (rows, {k: list(v) for k, v in runner.times_ms.items()}, os.getpid(),
            ray.get_runtime_context().get_node_id())
