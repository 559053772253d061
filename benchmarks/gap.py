"""Gap-diagnosis speed: one 960x540 capture against all default candidates, and one
real photo pair, each with a same-run baseline.

* ``capture``: :class:`simgen.gap.diagnose.GapProblem` on the analytic night scene at 960x540
  with a withheld ghost, ``diagnose()`` over ``DEFAULT_CANDIDATES``; the baseline is one
  simulation of the camera at that size (``optical_image`` + ``mean_linear``), so
  ``ratio_to_one_simulation`` says how many simulations the diagnosis costs;
* ``pair``: :func:`simgen.gap.pairs.diagnose_pair` on the first pair of
  ``../shared/data/real/flare7kpp_fork_pairs`` (skipped when absent) at ``--pair-width``, with
  the robust steps of :mod:`simgen.gap.photo` (the default); baselines in the same run: loading
  and registering the pair alone (``load_register_s``) and the plain path without the robust
  steps (``plain_s``, ``robust=False``), and the robust path scored on one split instead of
  cross-fitted (``one_split_s``, ``ratio_to_one_split``; :mod:`simgen.gap.crossfit`).

Targets: capture <= 60 s, pair <= 10 s on 2 cores (``seconds``: wall; ``cpu_s``: the CPU time
of this process over the same span, which other jobs on the machine inflate less;
``load_average``: the 1-minute load average at the end).

    python benchmarks/gap.py [--json] [--size 960x540] [--pair-width 200] [--no-pair]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.gap.diagnose import DEFAULT_CANDIDATES, GapProblem
from simgen.render.analytic import night_scene

PAIRS = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "real" / \
    "flare7kpp_fork_pairs"


def bench_capture(width: int, height: int) -> dict:
    prof = load_profile("ids_ui3860cp")
    rad = night_scene(width, height, seed=3)
    real = Camera(prof, effects=[("ghosts", {"reflectance": 2e-3, "blur_px": 6.0})]).expose(
        rad, 30.0, seed=1, white_balance="none").linear
    cam = Camera(prof, effects=[])
    t0 = time.perf_counter()
    cam.mean_linear(cam.optical_image(rad), 30.0)
    one = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    prob = GapProblem(rad, real, Camera(prof, effects=[]), 30.0)
    rep = prob.diagnose(list(DEFAULT_CANDIDATES))
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"size": [width, height], "candidates": len(DEFAULT_CANDIDATES), "seconds": dt,
            "cpu_s": cpu, "load_average": os.getloadavg()[0],
            "one_simulation_s": one, "ratio_to_one_simulation": dt / one,
            "verdict": rep["verdict"]["text"], "target_s": 60.0, "met": dt <= 60.0}


def bench_pair(width: int) -> dict | None:
    from simgen.gap.pairs import diagnose_pair, read_pairs
    from simgen.gap.photo import load_pair_robust

    if not PAIRS.is_dir():
        return None
    flare, clear = read_pairs(PAIRS)[0]
    cands = ("starburst", "extra_glare", "ghosts")
    load_pair_robust(flare, clear, width)  # warm-up: imports, the sRGB table
    t0 = time.perf_counter()
    load_pair_robust(flare, clear, width)
    base = time.perf_counter() - t0
    t0 = time.perf_counter()
    diagnose_pair(flare, clear, width, cands, robust=False)
    plain = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    diagnose_pair(flare, clear, width, cands, cross_fit=False)
    one, one_cpu = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    _, rep = diagnose_pair(flare, clear, width, cands)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"pair": str(flare.name), "width": width, "seconds": dt, "cpu_s": cpu,
            "load_average": os.getloadavg()[0], "load_register_s": base,
            "ratio_to_loading": dt / base, "plain_s": plain, "ratio_to_plain": dt / plain,
            "one_split_s": one, "one_split_cpu_s": one_cpu, "ratio_to_one_split": dt / one,
            "verdict": rep["verdict"]["text"], "target_s": 10.0, "met": dt <= 10.0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--size", default="960x540")
    ap.add_argument("--pair-width", type=int, default=200)
    ap.add_argument("--no-pair", action="store_true")
    ap.add_argument("--no-capture", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.size.lower().split("x"))
    out = {"capture": None if a.no_capture else bench_capture(w, h),
           "pair": None if a.no_pair else bench_pair(a.pair_width)}
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        for k, v in out.items():
            if v is None and k == "pair" and not a.no_pair:
                print(f"pair: skipped (no photo pairs at {PAIRS})")
            if v:
                print(f"{k}: {v['seconds']:.1f} s wall, {v['cpu_s']:.1f} s CPU, load "
                      f"{v['load_average']:.1f} (target {v['target_s']:.0f} s, "
                      f"{'met' if v['met'] else 'MISSED'}); {v['verdict']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
