"""Frame tasks on Ray: a private local cluster (``workers``) or a running cluster (``address``).

:func:`ray_session` connects (or starts a private cluster) within a bounded time and raises
:class:`RayUnavailable` -- one line -- when it cannot; :func:`check_shared_storage` checks that
every node sees the output directory at the same path; :func:`run_ray` runs frame tasks, one
Mitsuba per worker process, retrying a task whose worker process died.

Where results go: every frame task writes its files into the output directory itself, so with a
cluster that directory must be on storage every node mounts at the same path (NFS, a cluster
file system; on one machine any local directory). The driver checks this before the first task
(a probe file it writes, read back by a task pinned to each node) and assembles the manifest
once, from the frame records the tasks return.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import signal
import socket
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

from simgen.errors import InputError, SimgenError

DEFAULT_CONNECT_TIMEOUT_S = 30.0
DEFAULT_MAX_RETRIES = 3  # re-runs of a frame task whose worker process died
# fault injection for tests: "kill-once:<marker file>" makes the first task that creates the
# marker SIGKILL its own worker process (Ray then retries the task)
FAULT_ENV = "SIMGEN_RAY_FAULT"
PROBE_PREFIX = ".simgen-ray-probe-"


class RayUnavailable(SimgenError):
    """Ray could not start, or the cluster at ``--address`` could not be reached."""


def resolve_address(address: str | None) -> str | None:
    """``address``, else ``$RAY_ADDRESS`` (as Ray's own tools), else None (no cluster)."""
    return address or os.environ.get("RAY_ADDRESS") or None


def _host_port(address: str) -> tuple[str, int] | None:
    a = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = a.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]") or "127.0.0.1", int(port)


def _probe_tcp(address: str, timeout_s: float) -> None:
    hp = _host_port(address)
    if hp is None:
        if address == "auto":
            return
        raise RayUnavailable(f"--address {address}: not HOST:PORT (or 'auto')")
    try:
        with socket.create_connection(hp, timeout=max(0.1, timeout_s)):
            pass
    except OSError as exc:
        raise RayUnavailable(f"Ray cluster at {address} unreachable "
                             f"({exc.strerror or exc.__class__.__name__})") from None


class _InitTimeout(Exception):
    pass


class _NoSigtermNote(logging.Filter):
    def filter(self, record):
        return "SIGTERM handler is not set" not in record.getMessage()


_NO_SIGTERM_NOTE = _NoSigtermNote()  # one instance: adding it again is a no-op


def _init_bounded(ray, kwargs: dict, timeout_s: float, what: str, in_thread: bool) -> None:
    """``ray.init(**kwargs)``, given up after ``timeout_s``: in a helper thread (connecting to a
    cluster: nothing is spawned, and a hung connection attempt is simply abandoned), or in this
    thread under a SIGALRM timer (starting a local cluster: its processes must not be children of
    a thread that ends, Ray ties them to it)."""
    box: dict = {}

    def target():
        try:
            ray.init(**kwargs)
        except BaseException as exc:  # noqa: BLE001 - reported to the caller below
            box["error"] = exc

    if in_thread:
        # ray.init off the main thread only skips its SIGTERM handler (the default one ends the
        # process as well): not worth a warning line
        logging.getLogger("ray._private.worker").addFilter(_NO_SIGTERM_NOTE)
        th = threading.Thread(target=target, name="simgen-ray-init", daemon=True)
        th.start()
        th.join(timeout_s)
        if th.is_alive():
            raise RayUnavailable(f"{what}: no answer within {timeout_s:g} s")
    elif threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
        def on_alarm(signum, frame):
            box["fired"] = True
            raise _InitTimeout

        old = signal.signal(signal.SIGALRM, on_alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
        try:
            target()
        except _InitTimeout:
            pass
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
        if box.get("fired"):  # whatever ray.init made of the interruption
            with contextlib.suppress(Exception):
                ray.shutdown()
            raise RayUnavailable(f"{what}: no answer within {timeout_s:g} s")
    else:
        target()
    if "error" in box:
        exc = box["error"]
        with contextlib.suppress(Exception):
            ray.shutdown()
        msg = " ".join(str(exc).split())[:300] or exc.__class__.__name__
        raise RayUnavailable(f"{what} failed ({msg})")


@contextlib.contextmanager
def ray_session(address: str | None = None, workers: int = 1, env: dict | None = None,
                timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> Iterator:
    """Yield the ``ray`` module connected to the cluster at ``address`` (``host:port`` of its
    GCS, or ``auto``), or to a private local cluster of ``workers`` CPUs when ``address`` is
    None; ``env``: environment variables of the worker processes. Shuts the connection (or the
    private cluster) down on exit. Raises :class:`RayUnavailable` within about ``timeout_s``."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailable(f"ray not importable ({exc})") from None
    kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False,
              "runtime_env": {"env_vars": dict(env or {})}}
    if address:
        _probe_tcp(address, timeout_s)
        what = f"connecting to the Ray cluster at {address}"
        kwargs["address"] = address
        kwargs.pop("include_dashboard")
    else:
        what = f"starting a local Ray cluster (ray.init(num_cpus={workers}))"
        kwargs.update(address="local", num_cpus=workers)
    if ray.is_initialized():
        ray.shutdown()
    _init_bounded(ray, kwargs, timeout_s, what, in_thread=bool(address))
    try:
        yield ray
    finally:
        ray.shutdown()


def check_shared_storage(ray, out: Path, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S) -> int:
    """Check that every alive node with CPUs sees ``out`` at the same path: the driver writes a
    probe file there and a task pinned to each node reads it back. Returns the number of nodes;
    raises :class:`InputError` naming the first node that cannot see it."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    token = secrets.token_hex(16)
    probe = out / f"{PROBE_PREFIX}{token}"
    probe.write_text(token)
    try:
        nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU")]
        if not nodes:
            raise RayUnavailable("the Ray cluster has no alive node with CPUs")
        read = ray.remote(num_cpus=0, max_retries=0)(_read_probe)
        refs = [read.options(scheduling_strategy=NodeAffinitySchedulingStrategy(
            n["NodeID"], soft=False)).remote(str(probe)) for n in nodes]
        try:
            seen = ray.get(refs, timeout=timeout_s)
        except ray.exceptions.GetTimeoutError:
            raise RayUnavailable(f"shared-storage probe of {out}: no answer from the cluster "
                                 f"within {timeout_s:g} s") from None
        for n, got in zip(nodes, seen):
            if got != token:
                raise InputError(
                    f"--out {out}: not visible at the same path from Ray node "
                    f"{n.get('NodeManagerAddress')} ({got or 'different content'}); every node "
                    f"must mount the output directory at the same path (shared storage)")
        return len(nodes)
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


def _read_probe(path: str) -> str:
    try:
        return Path(path).read_text()
    except OSError as exc:
        return f"cannot read the probe file: {exc.strerror or exc}"


def get_result(ray, ref, what: str, max_retries: int):
    """``ray.get(ref)`` of one task: a :class:`SimgenError` raised in the task is raised again
    as itself (bad input stays a one-line error); a task that died past its retries (worker or
    node lost) becomes :class:`RayUnavailable`."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        cause = getattr(exc, "cause", None)
        if isinstance(cause, SimgenError):
            raise type(cause)(str(cause)) from None
        raise
    except ray.exceptions.RayError as exc:  # worker / node died past the retries
        raise RayUnavailable(f"a {what} task failed on Ray after {max_retries} retries "
                             f"({exc.__class__.__name__})") from None


def run_ray(tasks, out: Path, workers: int, on_done: Callable, address: str | None = None,
            threads: int | None = None, timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
            max_retries: int = DEFAULT_MAX_RETRIES) -> dict:
    """Run frame tasks on Ray; ``on_done(record)`` is called with each finished frame's record.

    Without ``address``: a private local cluster of ``workers`` CPUs, each worker process using
    ``cpu_count // workers`` threads (renderer and FFTs). With ``address``: the running cluster
    there, ``threads`` per task (default 1, matching the one CPU each task reserves), after
    checking the output directory is shared (:func:`check_shared_storage`). A task whose worker
    process dies is re-run up to ``max_retries`` times (each frame task starts by emptying its
    frame directory). Raises :class:`RayUnavailable` (before any task ran) when Ray cannot start
    or connect. Returns ``{"pids": [...], "nodes": [...]}`` of the processes that ran frames.
    """
    out = Path(out).resolve()  # worker processes have other working directories
    if threads is None:
        threads = 1 if address else max(1, (os.cpu_count() or 1) // workers)
    env = {"SIMGEN_FFT_WORKERS": str(threads), "OMP_NUM_THREADS": str(threads)}
    if os.environ.get(FAULT_ENV):
        env[FAULT_ENV] = os.environ[FAULT_ENV]
    pids, nodes = set(), set()
    with ray_session(address, workers, env, timeout_s) as ray:
        if address:
            check_shared_storage(ray, out, timeout_s)
        remote = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(
            _ray_frame)
        pending = [remote.remote(t, str(out), threads) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            record, pid, node = get_result(ray, done[0], "frame", max_retries)
            pids.add(pid)
            nodes.add(node)
            on_done(record)
    return {"pids": sorted(pids), "nodes": sorted(nodes)}


def _fault_hook() -> None:
    """``SIMGEN_RAY_FAULT=kill-once:MARKER`` (tests): the first task to create ``MARKER`` kills
    its own worker process with SIGKILL right after writing its first capture files, i.e. mid-
    task with a partial frame directory on disk."""
    spec = os.environ.get(FAULT_ENV, "")
    if not spec.startswith("kill-once:"):
        return
    try:
        fd = os.open(spec.split(":", 1)[1], os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    from simgen.dataset import writer

    original = writer.write_raw_captures

    def write_then_die(*args, **kwargs):
        original(*args, **kwargs)
        os.kill(os.getpid(), signal.SIGKILL)

    writer.write_raw_captures = write_then_die


def _ray_frame(task, out, threads):
    import ray

    from simgen.dataset.frames import process_frame

    with contextlib.suppress(Exception):
        import drjit as dr

        dr.set_thread_count(threads)
    _fault_hook()
    record = process_frame(task, out)
    return record, os.getpid(), ray.get_runtime_context().get_node_id()
