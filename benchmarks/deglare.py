"""Benchmark of the deglare methods: milliseconds per 1936x1096 frame, peak memory, and the time
ratio ``spa_over_wiener`` (spa against plain Wiener deconvolution measured in the same run;
target <= 5).

The frame is synthetic: a blocky night scene (0-5 cd/m^2, dark blocks) with 8 disk sources
(3e3-1e5), convolved with a realistic exp GSF (p1 0.95, 4 % glare) by :mod:`simgen.camera.convolve`
and clipped at 40: about 0.2 % of the pixels saturate. Linear-stage methods get the clipped linear
frame, encoded-stage ones its gamma encoding. Kernel spectra (and spa's sampled-GSF table, by one
untimed spa run) are computed once before timing (they are cached across frames of a sweep).
Peak memory: the process's peak resident set size while the method ran (the kernel's counter is
reset before each method; it includes the frame and the cached spectra, about the baseline of
every method).

``rl_over_wiener`` (when richardson_lucy is among the methods; target <= 10): Richardson-Lucy
(default parameters) over Wiener, in rounds "wiener, richardson_lucy, wiener" (at least 3): each
round's ratio is RL's time over the mean of the two Wiener runs around it, so that a change of
machine load hits both; the median over rounds is the headline, with the spread (min-max) and
the same ratios in process CPU time (all threads) beside it. RL's cached operators (kernel
spectra, ``G^T 1``) are built before timing, like the Wiener filter.

    python benchmarks/deglare.py [--json] [--size 1936x1096] [--methods spa,dehaze] [--repeat 1]

spa and wiener always run, interleaved (wiener, spa, wiener, ..., spa, wiener; ``max(2,
--repeat)`` spa runs): ``spa_over_wiener`` is the ratio of the best runs; beside it each spa
run over the mean of the two Wiener runs around it (``spa_over_wiener_rounds``, median
``spa_over_wiener_median``) and the same in process CPU time (``spa_over_wiener_cpu``), and the
best spa run's per-stage split (``spa_stages_ms``: wall and CPU ms per stage of
:func:`deglare.methods.spa.spa_estimate`; the per-channel stages run in threads, their CPU is
the thread's and their wall times are summed over the channels).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

# this script is named like the package: keep its folder off the import path
_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import numpy as np  # noqa: E402


def make_frame(H: int, W: int, seed: int = 0):
    from simgen.camera.convolve import convolve
    from simgen.camera.gsf import ParametricGSF

    rng = np.random.default_rng(seed)
    gsf = ParametricGSF.exp(0.95, 3e-4, 0.5, 0.6)
    base = rng.uniform(0, 1, (H // 8 + 1, W // 8 + 1, 3))
    base[base < 0.3] = 0.0
    X = np.kron(base, np.ones((8, 8, 1)))[:H, :W] * 5.0
    yy, xx = np.mgrid[:H, :W]
    m = max(8, min(H, W) // 10)
    for _ in range(8):
        cy, cx = rng.integers(m, H - m), rng.integers(m, W - m)
        r = rng.integers(2, 6)
        X[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = 10 ** rng.uniform(3.5, 5)
    sat = 40.0
    Y = np.minimum(convolve(X, gsf), sat).astype(np.float32)
    return Y, gsf, sat


def _reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter of this process (Linux ``clear_refs``, >= 4.0)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _peak_rss_mib() -> float:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def time_method(method, image, gsf, saturation, repeat: int):
    """Best wall time (ms) of ``repeat`` calls and the peak RSS (MiB) while they ran."""
    best = np.inf
    _reset_peak_rss()
    for _ in range(repeat):
        t0 = time.perf_counter()
        method(image, gsf, saturation=saturation)
        best = min(best, time.perf_counter() - t0)
    return best * 1e3, _peak_rss_mib()


def wall_cpu(method, image, gsf, saturation):
    """(wall s, process CPU s) of one call."""
    c0, t0 = time.process_time(), time.perf_counter()
    method(image, gsf, saturation=saturation)
    return time.perf_counter() - t0, time.process_time() - c0


def rl_rounds(Y, gsf, sat, rounds: int) -> dict:
    """``rl_over_wiener`` from ``rounds`` rounds "wiener, richardson_lucy, wiener" (wall and CPU)."""
    from deglare.methods import METHODS
    from deglare.methods.richardson_lucy import operators

    H, W, C = Y.shape
    operators(gsf, H, W, C)  # cached per GSF and frame size, as in a sweep
    wn, rl = METHODS["wiener"], METHODS["richardson_lucy"]
    wall, cpu, t_rl, t_w = [], [], [], []
    for _ in range(rounds):
        w0 = wall_cpu(wn, Y, gsf, sat)
        r = wall_cpu(rl, Y, gsf, sat)
        w1 = wall_cpu(wn, Y, gsf, sat)
        wall.append(r[0] / (0.5 * (w0[0] + w1[0])))
        cpu.append(r[1] / (0.5 * (w0[1] + w1[1])))
        t_rl.append(r[0])
        t_w += [w0[0], w1[0]]
    return {"rl_over_wiener": round(float(np.median(wall)), 2),
            "rl_over_wiener_rounds": [round(v, 2) for v in wall],
            "rl_over_wiener_cpu": round(float(np.median(cpu)), 2),
            "rl_over_wiener_cpu_rounds": [round(v, 2) for v in cpu],
            "rl_over_wiener_of_bests": round(min(t_rl) / min(t_w), 2),
            "rl_ms_per_frame_best": round(1e3 * min(t_rl), 1),
            "wiener_ms_per_frame_best_in_rl_rounds": round(1e3 * min(t_w), 1),
            "target_rl_over_wiener": 10.0}


def spa_rounds(Y, gsf, sat, rounds: int) -> dict:
    """spa against Wiener in ``rounds`` interleaved runs (wiener, spa, wiener, ..., spa,
    wiener): the best of each (``spa_over_wiener``, the headline: ratio of bests), each spa
    run over the mean of the Wiener runs around it (wall and process CPU, all threads), and
    spa's per-stage split (:class:`deglare.methods.spa.SpaResult` ``timing``) of its best run."""
    from deglare.methods import METHODS
    from deglare.methods.spa import spa_estimate

    wn = METHODS["wiener"]
    w, s, stages = [], [], []
    peak = {"wiener": 0.0, "spa": 0.0}

    def one(name, f):
        _reset_peak_rss()
        r = wall_cpu(f, Y, gsf, sat)
        peak[name] = max(peak[name], _peak_rss_mib())
        return r

    def spa_timed(img, g, saturation):
        stages.append(getattr(spa_estimate(img, g, saturation=saturation), "timing", {}))

    w.append(one("wiener", wn))
    for _ in range(rounds):
        s.append(one("spa", spa_timed))
        w.append(one("wiener", wn))
    wall = [s[i][0] / (0.5 * (w[i][0] + w[i + 1][0])) for i in range(rounds)]
    cpu = [s[i][1] / (0.5 * (w[i][1] + w[i + 1][1])) for i in range(rounds)]
    best = int(np.argmin([v[0] for v in s]))
    split = {k: {"wall_ms": round(1e3 * v["wall"], 1), "cpu_ms": round(1e3 * v["cpu"], 1)}
             for k, v in stages[best].items()}
    wb, sb = min(v[0] for v in w), min(v[0] for v in s)
    return {"spa_over_wiener_rounds": [round(v, 2) for v in wall],
            "spa_over_wiener_median": round(float(np.median(wall)), 2),
            "spa_over_wiener_cpu": round(float(np.median(cpu)), 2),
            "spa_over_wiener_cpu_rounds": [round(v, 2) for v in cpu],
            "spa_stages_ms": split,
            "_wiener_best_ms": round(1e3 * wb, 1), "_spa_best_ms": round(1e3 * sb, 1),
            "_wiener_peak_rss_mib": round(peak["wiener"], 1),
            "_spa_peak_rss_mib": round(peak["spa"], 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--size", default="1936x1096", help="WxH (default 1936x1096)")
    ap.add_argument("--methods", default="all", help="comma list or 'all'")
    ap.add_argument("--repeat", type=int, default=1, help="runs per method (best is reported)")
    args = ap.parse_args(argv)
    W, H = (int(v) for v in args.size.lower().split("x"))

    from deglare.methods import METHODS
    from deglare.methods.common import wiener_filter
    from simgen.camera.convolve import kernel_spectrum
    from simgen.camera.transfer import encode

    names = list(METHODS) if args.methods == "all" else args.methods.split(",")
    Y, gsf, sat = make_frame(H, W)
    enc = encode(Y / sat, "gamma").astype(np.float32)
    kernel_spectrum(gsf, H, W, 0)  # cached once per camera and size, as in a sweep
    wiener_filter(gsf, H, W, 0, 1e-4)
    METHODS["spa"](Y, gsf, saturation=sat)  # spa's sampled-GSF table, cached the same way
    rows = {}

    def record(n, repeat):
        m = METHODS[n]
        img = Y if m.stage == "linear" else enc
        ms, peak = time_method(m, img, gsf if m.needs_gsf else None,
                               sat if m.stage == "linear" else None, repeat)
        old = rows.get(n)
        if old is None or ms < old["ms_per_frame"]:
            rows[n] = {"stage": m.stage, "ms_per_frame": round(ms, 1),
                       "peak_rss_mib": round(max(peak, old["peak_rss_mib"] if old else 0.0), 1)}

    # the ratio pair is measured interleaved (wiener, spa, wiener, spa, ..., wiener) so that a
    # change of machine load hits both; the best of each is kept, and each spa run is also
    # compared with the mean of the two Wiener runs around it (wall and process CPU)
    sp = spa_rounds(Y, gsf, sat, max(2, args.repeat))
    for n in ("wiener", "spa"):
        rows[n] = {"stage": "linear", "ms_per_frame": sp.pop(f"_{n}_best_ms"),
                   "peak_rss_mib": sp.pop(f"_{n}_peak_rss_mib")}
    rl = {}
    for n in names:
        if n == "richardson_lucy":
            rl = rl_rounds(Y, gsf, sat, max(3, args.repeat))
            rows[n] = {"stage": "linear", "ms_per_frame": rl["rl_ms_per_frame_best"],
                       "peak_rss_mib": round(_peak_rss_mib(), 1)}
        elif n not in ("wiener", "spa"):
            record(n, args.repeat)
    if not args.json:
        for n, r in rows.items():
            print(f"{n:>16s} ({r['stage']:7s}): {r['ms_per_frame']:9.1f} ms/frame   "
                  f"peak RSS {r['peak_rss_mib']:7.1f} MiB")
    ratio = rows["spa"]["ms_per_frame"] / rows["wiener"]["ms_per_frame"]
    result = {"frame": f"{W}x{H}", "saturated_fraction": float((Y >= sat).any(axis=2).mean()),
              "methods": rows, "spa_over_wiener": round(ratio, 2), "target_spa_over_wiener": 5.0,
              "max_rss_mib": max(r["peak_rss_mib"] for r in rows.values())} | sp | rl
    if args.json:
        print(json.dumps(result))
    else:
        print(f"spa_over_wiener = {ratio:.2f} (target <= 5; ratio of bests); max RSS "
              f"{result['max_rss_mib']:.0f} MiB; {100 * result['saturated_fraction']:.2f} % "
              "of pixels saturated")
        r, c = sp["spa_over_wiener_rounds"], sp["spa_over_wiener_cpu_rounds"]
        print(f"spa over the Wiener runs around it: median {sp['spa_over_wiener_median']:.2f} "
              f"of {len(r)} rounds (spread {min(r):.2f}-{max(r):.2f}); CPU time "
              f"{sp['spa_over_wiener_cpu']:.2f} (spread {min(c):.2f}-{max(c):.2f}); load "
              f"average (1 min) {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        if sp["spa_stages_ms"]:
            print("spa stages, best run (wall / CPU ms): " + ", ".join(
                f"{k} {v['wall_ms']:.0f}/{v['cpu_ms']:.0f}"
                for k, v in sp["spa_stages_ms"].items()))
        if rl:
            r = rl["rl_over_wiener_rounds"]
            c = rl["rl_over_wiener_cpu_rounds"]
            print(f"rl_over_wiener = {rl['rl_over_wiener']:.2f} (target <= 10; median of {len(r)} "
                  f"rounds, spread {min(r):.2f}-{max(r):.2f}; ratio of bests "
                  f"{rl['rl_over_wiener_of_bests']:.2f}); CPU time {rl['rl_over_wiener_cpu']:.2f} "
                  f"(spread {min(c):.2f}-{max(c):.2f}); load average (1 min) "
                  f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
