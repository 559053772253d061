"""The Ray driver: frame tasks on a local Ray cluster, one Mitsuba per worker process."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from simgen.dataset.frames import process_frame
from simgen.errors import SimgenError


class RayUnavailable(RuntimeError):
    """Ray could not start a local cluster (the caller falls back to in-process work)."""


def run_ray(tasks, out: Path, workers: int, on_done) -> None:
    """Run frame tasks on a local Ray cluster of ``workers`` CPUs (one Mitsuba per worker);
    ``on_done(record)`` is called with each finished frame's record. Raises
    :class:`RayUnavailable` (before any task ran) when Ray cannot start."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailable(f"ray not importable ({exc})") from None
    cpus = os.cpu_count() or 1
    threads = max(1, cpus // workers)
    env = {"SIMGEN_FFT_WORKERS": str(threads), "OMP_NUM_THREADS": str(threads)}
    try:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                 configure_logging=False, runtime_env={"env_vars": env})
    except Exception as exc:  # noqa: BLE001 - any start-up failure: fall back
        with contextlib.suppress(Exception):
            ray.shutdown()
        raise RayUnavailable(f"ray.init(num_cpus={workers}) failed ({exc})") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_frame)
        pending = [remote.remote(t, str(out), threads) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                on_done(ray.get(done[0]))
            except ray.exceptions.RayTaskError as exc:
                cause = getattr(exc, "cause", None)
                if isinstance(cause, SimgenError):
                    raise type(cause)(str(cause)) from None
                raise
    finally:
        ray.shutdown()


def _ray_frame(task, out, threads):
    with contextlib.suppress(Exception):
        import drjit as dr

        dr.set_thread_count(threads)
    return process_frame(task, out)
