"""Benchmark of dataset generation on Ray: frames per minute with 1 and 2 workers (not a test).

Every worker -- the in-process run and each Ray worker process -- is limited to one thread
(renderer: ``drjit.set_thread_count(1)``; FFTs: ``SIMGEN_FFT_WORKERS=1``; BLAS / OpenMP /
OpenCV: their thread variables = 1). The same frame tasks (``--frames`` frames of a tunnel
sequence at ``--size``, one camera, one TF; the real :func:`simgen.dataset.frames.
process_frame`, writing to a scratch directory) are timed three ways, interleaved in
``--rounds`` rounds (so that drifting load on a shared machine hits all three alike; the best
round of each counts, the median is reported too):

* ``in_process``: one after the other in this process;
* ``ray_1``: on a private local Ray cluster (2 CPUs), one task in flight at a time, i.e. one
  busy Ray worker process (the frame tasks of :func:`simgen.dataset.parallel.run_ray`);
* ``ray_2``: on the same cluster, all tasks submitted at once: two worker processes.

The cluster start-up and one warm-up frame per process (imports, Mitsuba JIT, camera caches) are
reported apart (``startup_s``, ``warmup_s``), not in the throughput: they are paid once per run.

Reported: ``frames_per_minute`` of each, ``scaling_efficiency`` = 2-worker throughput / (2 x
1-worker throughput) (target >= 0.8) and ``ray_overhead`` = 1-worker Ray time / in-process time
(target <= 1.10), all measured in the same run. On a 2-core machine the driver, the raylet and
any other work share the two cores with the two workers: ``load_average`` and, per run,
``cores_used`` (CPU seconds of the frame work / wall seconds) say how much the workers got;
``scaling_efficiency_per_core_used`` rescales the efficiency by the cores actually obtained
(a diagnostic, not the target).

Usage: ``python benchmarks/scale.py [--json] [--frames N] [--size WxH] [--spp N] [--rounds R]``.
"""

from __future__ import annotations

import os

THREAD_VARS = ("SIMGEN_FFT_WORKERS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
               "OPENCV_FOR_THREADS_NUM", "NUMEXPR_NUM_THREADS")
os.environ.update({k: "1" for k in THREAD_VARS})  # before numpy / scipy / cv2 are imported

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ["PYTHONPATH"] = os.pathsep.join(  # the Ray workers import this tree
    [str(REPO)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])

from simgen.dataset.frames import frame_tasks, process_frame  # noqa: E402
from simgen.dataset.parallel import _ray_frame, ray_session  # noqa: E402
from simgen.dataset.recipe import parse_recipe  # noqa: E402

RECIPE = """name = "scale"
seed = 5
width = {w}
height = {h}
spp = {spp}
cameras = ["ids_ui3860cp"]
tfs = ["gamma"]
bits = 8
[[scenes]]
name = "tunnel"
sequences = 1
frames = {n}
[exposure]
mode = "auto"
count = 5
over_stops = 2.0
headroom = 0.5
"""


def _limit_this_process() -> None:
    import cv2
    import drjit as dr
    from threadpoolctl import threadpool_limits

    dr.set_thread_count(1)
    cv2.setNumThreads(1)
    threadpool_limits(1)


def _timed_frame(task, root, threads):
    """:func:`_ray_frame` and the CPU seconds this worker process spent on it."""
    c0 = time.process_time()
    _record, pid, _node = _ray_frame(task, root, threads)
    return pid, time.process_time() - c0


def _batch(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def measure(warm: list, timed: list, root: Path, rounds: int) -> dict:
    _limit_this_process()
    out = {"in_process": {}, "ray_1": {}, "ray_2": {}}
    out["in_process"]["warmup_s"] = _batch(lambda: process_frame(warm[0], root / "warm"))
    t0 = time.perf_counter()
    with ray_session(None, 2, {k: "1" for k in THREAD_VARS}) as ray:
        startup = time.perf_counter() - t0
        remote = ray.remote(num_cpus=1, max_retries=0)(_timed_frame)
        pids: dict = {"ray_1": set(), "ray_2": set()}
        cpu: dict = {k: [] for k in out}

        def seq():  # one task in flight: one busy worker
            c = 0.0
            for t in timed:
                pid, dt = ray.get(remote.remote(t, str(root / "ray_1"), 1))
                pids["ray_1"].add(pid)
                c += dt
            cpu["ray_1"].append(c)

        def par():  # all at once: both workers
            refs = [remote.remote(t, str(root / "ray_2"), 1) for t in timed]
            got = ray.get(refs)
            pids["ray_2"].update(p for p, _ in got)
            cpu["ray_2"].append(sum(dt for _, dt in got))

        def local():
            c0 = time.process_time()
            for t in timed:
                process_frame(t, root / "in_process")
            cpu["in_process"].append(time.process_time() - c0)

        # one warm-up frame per worker process, concurrently (each task takes one CPU)
        warm_s = _batch(lambda: ray.get([remote.remote(t, str(root / "warm"), 1)
                                         for t in warm[:2]]))
        times: dict = {k: [] for k in out}
        for _ in range(rounds):
            times["in_process"].append(_batch(local))
            times["ray_1"].append(_batch(seq))
            times["ray_2"].append(_batch(par))
    for k in ("ray_1", "ray_2"):
        out[k].update(startup_s=startup, warmup_s=warm_s, worker_pids=sorted(pids[k]))
    for k, ts in times.items():
        best = min(range(len(ts)), key=ts.__getitem__)
        # cores_used: CPU seconds of the frame work / wall seconds of the best round (2 workers
        # on an otherwise idle 2-core machine: close to 2; less: other work took the cores)
        out[k].update(seconds=ts[best], median_s=float(sorted(ts)[len(ts) // 2]),
                      rounds_s=[round(t, 3) for t in ts], cpu_s=round(cpu[k][best], 3),
                      cores_used=round(cpu[k][best] / ts[best], 2))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8, help="timed frames (default 8)")
    ap.add_argument("--size", default="192x108", help="frame size WxH (default 192x108)")
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    w, h = (int(v) for v in a.size.lower().split("x"))
    n_warm = 2
    text = RECIPE.format(w=w, h=h, spp=a.spp, n=a.frames + n_warm)
    tasks = frame_tasks(parse_recipe(text.encode(), "scale.toml", REPO / "datasets"))
    warm, timed = tasks[:n_warm], tasks[n_warm:]
    res = {"frames": len(timed), "size": [w, h], "spp": a.spp, "rounds": a.rounds,
           "cpu_count": os.cpu_count(), "threads_per_worker": 1,
           "load_average_before": [round(v, 2) for v in os.getloadavg()]}
    with tempfile.TemporaryDirectory(prefix="simgen-scale-") as tmp:
        res.update(measure(warm, timed, Path(tmp), max(1, a.rounds)))
    for k in ("in_process", "ray_1", "ray_2"):
        r = res[k]
        r["frames_per_minute"] = round(60.0 * len(timed) / r["seconds"], 2)
        for f in ("seconds", "median_s", "startup_s", "warmup_s"):
            if f in r:
                r[f] = round(r[f], 3)
    f1, f2 = res["ray_1"]["frames_per_minute"], res["ray_2"]["frames_per_minute"]
    res["scaling_efficiency"] = round(f2 / (2 * f1), 3)
    res["ray_overhead"] = round(res["ray_1"]["seconds"] / res["in_process"]["seconds"], 3)
    # the same ratio on CPU seconds of the frame work (insensitive to other load on the machine)
    res["ray_overhead_cpu"] = round(res["ray_1"]["cpu_s"] / res["in_process"]["cpu_s"], 3)
    # the 2-worker efficiency if the cores the workers actually got had been theirs alone
    res["scaling_efficiency_per_core_used"] = round(
        res["scaling_efficiency"] * 2 * res["ray_1"]["cores_used"] / res["ray_2"]["cores_used"],
        3)
    res["targets"] = {"scaling_efficiency": ">= 0.8", "ray_overhead": "<= 1.10"}
    res["meets_targets"] = res["scaling_efficiency"] >= 0.8 and res["ray_overhead"] <= 1.10
    res["load_average_after"] = [round(v, 2) for v in os.getloadavg()]
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"{len(timed)} frames {w}x{h} spp {a.spp}, one thread per worker "
              f"({os.cpu_count()} CPUs, load {res['load_average_before'][0]} -> "
              f"{res['load_average_after'][0]}), best of {a.rounds} interleaved rounds")
        for k in ("in_process", "ray_1", "ray_2"):
            r = res[k]
            extra = (f" (cluster start {r['startup_s']:.1f} s, warm-up {r['warmup_s']:.1f} s)"
                     if "startup_s" in r else f" (warm-up {r['warmup_s']:.1f} s)")
            print(f"  {k:>10}: {r['frames_per_minute']:7.1f} frames/min, {r['seconds']:.2f} s "
                  f"(median {r['median_s']:.2f} s, {r['cores_used']} cores used){extra}")
        print(f"  scaling_efficiency {res['scaling_efficiency']} (target >= 0.8), "
              f"ray_overhead {res['ray_overhead']} (target <= 1.10; on CPU seconds "
              f"{res['ray_overhead_cpu']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
