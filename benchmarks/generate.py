"""Benchmark of the dataset generator's two stages (not a test).

For each size (the demo's, from datasets/demo.toml, and the IMX290's full 1936x1096):

* render seconds per frame and per light group (``render_frame`` of the tunnel scene after a
  warm-up render, spp stated; per-group times from the renderer's own timers);
* captures per second of the camera stage (``Camera.capture`` on a precomputed optical image:
  exposure, noise, CFA + demosaic, white balance, TF, quantisation);
* ``sweep_cost_ratio`` = time of a 20-capture exposure sweep (``Camera.sweep``: one GSF
  convolution, 20 sensor captures) / time of rendering that frame, both measured in this run.
  Target: at most 0.25 (the camera model is cheap next to the render it reuses). For a Bayer
  profile the same sweep is also timed with bilinear instead of the profile's demosaicing
  (``sweep_cost_ratio_bilinear``): what Menon 2007 adds to the camera stage.
* the same ratios in process CPU time (all threads: the renderer's, the FFT's, the noise
  draw's), ``sweep_cost_ratio_cpu`` and ``sweep_cost_ratio_bilinear_cpu``: on a machine shared
  with other jobs, wall time depends on when each stage ran, CPU time much less.

The full size renders at ``--full-spp``, by default the demo's spp (datasets/demo.toml), and
both sizes with the demo's ``group_spp_factor`` (the glare group's samples per pixel as a
multiple of spp; ``--glare-spp-factor F`` overrides it): the settings at which the
render-noise target is stated (with the denoiser; README, "Render noise").

Usage: ``python benchmarks/generate.py [--json] [--spp N] [--full-spp N] [--camera ID]
[--glare-spp-factor F] [--sizes demo,full]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from simgen.camera.model import Camera  # noqa: E402
from simgen.camera.profile import load_profile  # noqa: E402
from simgen.render.renderer import render_frame, select_variant  # noqa: E402

N_SWEEP = 20


def bench_size(scene: str, width: int, height: int, spp: int, cam: Camera, seed: int = 3,
               cam_alt: Camera | None = None, group_spp_factor: dict | None = None) -> dict:
    c0, t0 = time.process_time(), time.perf_counter()
    fr = render_frame(scene, 0, seed, width, height, spp, group_spp_factor=group_spp_factor)
    render_s = time.perf_counter() - t0
    render_cpu = time.process_time() - c0
    timers = fr.meta.get("render_seconds", {})
    groups = {g: round(float(timers.get(f"{g}_s", float("nan"))), 3) for g in fr.groups}
    radiance = fr.glare_scene()
    optical = cam.optical_image(radiance)
    # exposure series spanning no saturation .. heavy saturation (log-spaced)
    k1 = float(np.max(cam.raw_mean(optical, 1.0)))
    sat = cam.profile.sensor.saturation_dn
    exposures = np.geomspace(0.5 * sat / k1, 1e4 * sat / k1, N_SWEEP)
    cam.capture(optical, float(exposures[0]), tf="gamma", seed=1)  # warm: fixed patterns, imports
    if cam_alt is not None:
        cam_alt.capture(cam_alt.optical_image(radiance), float(exposures[0]), tf="gamma", seed=1)
    t0 = time.perf_counter()
    for t in exposures[:5]:
        cam.capture(optical, float(t), tf="gamma", seed=1)
    cap_s = (time.perf_counter() - t0) / 5
    c0, t0 = time.process_time(), time.perf_counter()
    caps = cam.sweep(radiance, [float(t) for t in exposures], tf="gamma", seed=1)
    sweep_s = time.perf_counter() - t0
    sweep_cpu = time.process_time() - c0
    sat_frac = [float(c.saturated.mean()) for c in caps]
    alt = {}
    if cam_alt is not None:
        c0, t0 = time.process_time(), time.perf_counter()
        cam_alt.sweep(radiance, [float(t) for t in exposures], tf="gamma", seed=1)
        alt_s = time.perf_counter() - t0
        alt_cpu = time.process_time() - c0
        alt = {"sweep_s_bilinear": round(alt_s, 3),
               "sweep_cost_ratio_bilinear": round(alt_s / render_s, 4),
               "sweep_cpu_s_bilinear": round(alt_cpu, 3),
               "sweep_cost_ratio_bilinear_cpu": round(alt_cpu / render_cpu, 4)}
    return alt | {"scene": scene, "width": width, "height": height, "spp": spp,
            "group_spp": fr.meta.get("group_spp"),
            "render_s_per_frame": round(render_s, 3), "render_s_per_group": groups,
            "render_other_s": {k: round(float(v), 3) for k, v in timers.items()
                               if k[:-2] not in fr.groups},
            "camera_captures_per_s": round(1.0 / cap_s, 2), "capture_ms": round(cap_s * 1e3, 1),
            "sweep_captures": N_SWEEP, "sweep_s": round(sweep_s, 3),
            "sweep_cost_ratio": round(sweep_s / render_s, 4),
            "render_cpu_s_per_frame": round(render_cpu, 3), "sweep_cpu_s": round(sweep_cpu, 3),
            "sweep_cost_ratio_cpu": round(sweep_cpu / render_cpu, 4),
            "load_average_1min": round(os.getloadavg()[0], 2),
            "sweep_saturated_fraction": [sat_frac[0], sat_frac[-1]]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--scene", default="tunnel")
    ap.add_argument("--camera", default="ids_ui3860cp")
    ap.add_argument("--spp", type=int, default=None, help="spp at the demo size (default: "
                    "datasets/demo.toml's)")
    ap.add_argument("--full-spp", type=int, default=None, help="spp at 1936x1096 (default: "
                    "datasets/demo.toml's, where the render-noise target holds)")
    ap.add_argument("--glare-spp-factor", type=float, default=None,
                    help="the glare group's spp / spp (default: datasets/demo.toml's "
                    "group_spp_factor, else 1)")
    ap.add_argument("--sizes", default="demo,full")
    args = ap.parse_args(argv)
    demo = tomllib.loads((REPO / "datasets" / "demo.toml").read_text())
    prof = load_profile(args.camera)
    cam = Camera(prof)
    cam_alt = None
    if prof.sensor.cfa and prof.demosaic != "bilinear":  # same sweep with bilinear demosaicing
        cam_alt = Camera(dataclasses.replace(prof, demosaic="bilinear"))
    variant = select_variant()
    t0 = time.perf_counter()
    render_frame(args.scene, 0, 1, 64, 36, 2)  # warm-up: imports, JIT compilation
    warm = time.perf_counter() - t0
    factor = dict(demo.get("group_spp_factor", {}))
    if args.glare_spp_factor is not None:
        factor["glare"] = args.glare_spp_factor
    sizes = {"demo": (demo["width"], demo["height"], args.spp or demo["spp"]),
             "full": (1936, 1096, args.full_spp or demo["spp"])}
    out = {"variant": variant, "camera": args.camera, "warmup_render_s": round(warm, 2),
           "results": []}
    for name in args.sizes.split(","):
        w, h, spp = sizes[name]
        r = bench_size(args.scene, w, h, spp, cam, cam_alt=cam_alt, group_spp_factor=factor)
        r["size"] = name
        out["results"].append(r)
        if not args.json:
            print(f"[{name}] {w}x{h} {args.scene} spp={spp} (group spp {r['group_spp']}): "
                  f"render {r['render_s_per_frame']:.2f} s/frame (groups {r['render_s_per_group']}); camera "
                  f"{r['camera_captures_per_s']:.2f} captures/s ({r['capture_ms']:.0f} ms); "
                  f"{N_SWEEP}-capture sweep {r['sweep_s']:.2f} s -> sweep_cost_ratio "
                  f"{r['sweep_cost_ratio']:.3f} (target <= 0.25)"
                  + (f"; with bilinear demosaicing {r['sweep_s_bilinear']:.2f} s -> "
                     f"{r['sweep_cost_ratio_bilinear']:.3f}" if "sweep_s_bilinear" in r else "")
                  + f"; CPU time: render {r['render_cpu_s_per_frame']:.1f} s, sweep "
                  f"{r['sweep_cpu_s']:.1f} s -> {r['sweep_cost_ratio_cpu']:.3f}"
                  + (f" (bilinear {r['sweep_cost_ratio_bilinear_cpu']:.3f})"
                     if "sweep_s_bilinear" in r else "")
                  + f"; load average {r['load_average_1min']:.1f}",
                  flush=True)
    full = [r for r in out["results"] if r["size"] == "full"]
    out["sweep_cost_ratio"] = (full or out["results"])[-1]["sweep_cost_ratio"]
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
