"""Camera-model throughput at full size: a 1936 x 1096 RGB HDR radiance map through the
ids_ui3860cp profile (full-size GSF, noise, a transfer function, quantisation).

Reports, measured in the same run with the same FFT workers:

* ``ms_per_frame``: one warm capture (kernel spectrum cached, as in an exposure sweep) of the
  pipeline "full-size GSF, noise and a TF" with the profile's Bayer mosaic;
* ``ratio_to_fft_floor``: ``ms_per_frame`` over the FFT floor, one forward and one inverse float64
  real FFT per channel of the padded frame (``simgen.camera.convolve.padded_shape``, at least
  (2H-1) x (2W-1)). Frame and floor are timed interleaved (floor, frame, floor, frame, ...) and
  the ratio is the median over the repeats of each frame's time over the mean of the two floor
  runs around it, so that a change of machine load hits both (the spread, min-max, is printed;
  the same in process CPU time beside it);
* ``speedup_vs_fftconvolve``: ``scipy.signal.fftconvolve(mode="full")`` per channel, same data,
  same (2H-1) x (2W-1) kernel, over ``ms_per_frame`` (the whole frame, not only its convolution);
* ``peak_mb``: peak resident memory of the process after the headline frames (getrusage), with the
  traced numpy peak of one frame (tracemalloc) beside it;
* headline: the profile as it samples (RGGB mosaic, bilinear demosaic, white balance); extra
  lines: Menon 2007 demosaicing, and a 3-plane sensor without CFA.

Targets: ratio <= 1.5, speedup >= 3, peak <= 1.5 GB.

    python benchmarks/camera.py [--json] [--repeats N] [--no-fftconvolve] [--no-cfa]
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import os
import resource
import sys
import time
import tracemalloc

import numpy as np
import scipy.fft as sfft

from simgen.camera.convolve import WORKERS, padded_shape
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile

TARGETS = {"ratio_to_fft_floor": 1.5, "speedup_vs_fftconvolve": 3.0, "peak_mb": 1536.0}


def hdr_radiance(height=1096, width=1936, seed=0) -> np.ndarray:
    """A night-road-like HDR radiance map (float32, cd/m^2-scaled Rec.709): a dark textured scene
    (0.3-3 cd/m^2), a lit road band, street lamps (3e4), a pair of headlamps (1e6) and a tunnel
    exit (8e3): about 3e6:1."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width].astype(np.float32)
    base = 0.3 + 2.7 * rng.random((height, width), dtype=np.float32) ** 4
    base += (1.5 * np.exp(-((y - 0.75 * height) / (0.08 * height)) ** 2)).astype(np.float32)
    img = np.repeat(base[:, :, None], 3, axis=2) * np.array([0.9, 1.0, 1.15], np.float32)

    def disc(cy, cx, r, lum, tint=(1.0, 1.0, 1.0)):
        m = (y - cy) ** 2 + (x - cx) ** 2 <= r * r
        img[m] = lum * np.asarray(tint, np.float32)

    for i in range(6):
        disc(0.25 * height, (0.1 + 0.16 * i) * width, 5, 3e4, (1.0, 0.85, 0.6))
    disc(0.62 * height, 0.46 * width, 7, 1e6, (0.95, 1.0, 1.1))
    disc(0.62 * height, 0.54 * width, 7, 1e6, (0.95, 1.0, 1.1))
    img[int(0.35 * height):int(0.5 * height), int(0.8 * width):int(0.9 * width)] = 8e3
    return img


def timed(fn, repeats):
    """Wall-clock seconds (median, min) and process CPU seconds (min, all threads) of ``fn()``.

    CPU time is the contention-proof measure of work on a shared machine; wall time is what a
    user waits on an idle one."""
    walls, cpus = [], []
    for _ in range(repeats):
        gc.collect()
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), float(np.min(walls)), float(np.min(cpus))


def paired(frame_fn, floor_fn, repeats):
    """Interleaved ``floor, frame, floor, ..., frame, floor`` (``repeats`` frames): per-frame
    ratios to the mean of the neighbouring floor runs, wall and CPU, and the raw times."""
    fl, fr = [], []

    def one(fn):
        gc.collect()
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        return time.perf_counter() - t0, time.process_time() - c0

    fl.append(one(floor_fn))
    for _ in range(repeats):
        fr.append(one(frame_fn))
        fl.append(one(floor_fn))
    ratio = [f[0] / (0.5 * (a[0] + b[0])) for f, a, b in zip(fr, fl, fl[1:])]
    ratio_cpu = [f[1] / (0.5 * (a[1] + b[1])) for f, a, b in zip(fr, fl, fl[1:])]
    return {"frame": fr, "floor": fl, "ratio": ratio, "ratio_cpu": ratio_cpu}


def fft_floor(radiance, workers):
    H, W, C = radiance.shape
    P, Q = padded_shape(H, W)
    x = np.ascontiguousarray(np.moveaxis(radiance, 2, 0), dtype=np.float64)

    def run():
        X = sfft.rfft2(x, s=(P, Q), axes=(-2, -1), workers=workers)
        sfft.irfft2(X, s=(P, Q), axes=(-2, -1), workers=workers)

    return run


def fftconvolve_baseline(radiance, kernel, workers):
    from scipy.signal import fftconvolve

    H, W, C = radiance.shape

    def run():
        with sfft.set_workers(workers):
            for c in range(C):
                full = fftconvolve(radiance[:, :, c].astype(np.float64), kernel, mode="full")
                _ = full[H - 1:2 * H - 1, W - 1:2 * W - 1]

    return run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats (median)")
    ap.add_argument("--exposure-ms", type=float, default=10.0)
    ap.add_argument("--tf", default="gamma")
    ap.add_argument("--no-fftconvolve", action="store_true", help="skip the slow baseline")
    ap.add_argument("--no-cfa", action="store_true", help="skip the Menon and no-CFA lines")
    args = ap.parse_args(argv)

    prof = load_profile("ids_ui3860cp")
    H, W = prof.height, prof.width
    rad = hdr_radiance(H, W)
    # the headline is the camera as it samples: one Bayer plane (noise drawn once per photosite),
    # bilinear demosaic and white balance; Menon 2007 and a 3-plane (no CFA) sensor are extra lines
    headline = dataclasses.replace(prof, demosaic="bilinear")
    cam = Camera(headline, effects=[])
    t_ms = args.exposure_ms

    def frame(camera=cam, seed=0):
        return camera.expose(rad, t_ms, tf=args.tf, seed=seed)

    # cold: the first frame builds and caches the kernel spectrum
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    cap = frame()
    cold_s = time.perf_counter() - t0
    pr = paired(frame, fft_floor(rad, WORKERS), args.repeats)
    frame_s = float(np.median([w for w, _ in pr["frame"]]))
    frame_min_s = float(np.min([w for w, _ in pr["frame"]]))
    frame_cpu = float(np.min([c for _, c in pr["frame"]]))
    floor_s = float(np.median([w for w, _ in pr["floor"]]))
    floor_cpu = float(np.min([c for _, c in pr["floor"]]))
    # stages of the same frame
    opt_s, _, opt_cpu = timed(lambda: cam.optical_image(rad), args.repeats)
    optical = cam.optical_image(rad)
    capture_s, _, capture_cpu = timed(lambda o=optical: cam.capture(o, t_ms, tf=args.tf, seed=0),
                                      args.repeats)
    del optical
    gc.collect()
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    tracemalloc.start()
    frame()
    traced_peak_mb = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    gc.collect()

    res = {
        "benchmark": "camera",
        "frame": [H, W, 3],
        "profile": prof.id,
        "pipeline": "full-size GSF (float64 rFFT), shot/read/dark noise + DSNU/PRNU, full-well/ADC, "
                    f"{prof.sensor.cfa} mosaic, bilinear demosaic, white balance, "
                    f"tf {args.tf} {cap.meta['bits']}-bit",
        "padded_shape": list(padded_shape(H, W)),
        "fft_workers": WORKERS,
        "cpu_count": os.cpu_count(),
        "ms_per_frame": 1e3 * frame_s,
        "ms_per_frame_min": 1e3 * frame_min_s,
        "ms_first_frame_with_kernel_spectrum": 1e3 * cold_s,
        "ms_optics": 1e3 * opt_s,
        "ms_sensor_tf": 1e3 * capture_s,
        "ms_fft_floor": 1e3 * floor_s,
        "ratio_to_fft_floor": float(np.median(pr["ratio"])),
        "ratio_to_fft_floor_repeats": [round(v, 3) for v in pr["ratio"]],
        "ratio_to_fft_floor_cpu_repeats": [round(v, 3) for v in pr["ratio_cpu"]],
        "ratio_of_medians_to_fft_floor": frame_s / floor_s,
        "ratio_optics_to_fft_floor": opt_s / floor_s,
        "cpu_ms_per_frame": 1e3 * frame_cpu,
        "cpu_ms_optics": 1e3 * opt_cpu,
        "cpu_ms_sensor_tf": 1e3 * capture_cpu,
        "cpu_ms_fft_floor": 1e3 * floor_cpu,
        "ratio_to_fft_floor_cpu": float(np.median(pr["ratio_cpu"])),
        "ratio_optics_to_fft_floor_cpu": opt_cpu / floor_cpu,
        "peak_mb": peak_rss_mb,
        "peak_mb_traced_numpy": traced_peak_mb,
        "saturated_fraction": cap.meta["saturated_fraction"],
    }
    del cap
    if not args.no_fftconvolve:
        kernel = headline.gsf.kernel(H, W)
        fc_s, _, fc_cpu = timed(fftconvolve_baseline(rad, kernel, WORKERS), 1)
        del kernel
        res["ms_fftconvolve"] = 1e3 * fc_s
        res["speedup_vs_fftconvolve"] = fc_s / frame_s
        res["speedup_optics_vs_fftconvolve"] = fc_s / opt_s
        res["cpu_ms_fftconvolve"] = 1e3 * fc_cpu
        res["speedup_vs_fftconvolve_cpu"] = fc_cpu / frame_cpu
        res["speedup_optics_vs_fftconvolve_cpu"] = fc_cpu / opt_cpu
    if not args.no_cfa:
        cam_cfa = Camera(prof, effects=[])
        frame(cam_cfa)  # warm the spectrum cache
        cfa_s, _, cfa_cpu = timed(lambda: frame(cam_cfa), max(1, min(args.repeats, 2)))
        res["cfa"] = {"pipeline": f"as above with the profile's {prof.demosaic} demosaic",
                      "ms_per_frame": 1e3 * cfa_s, "ratio_to_fft_floor": cfa_s / floor_s,
                      "cpu_ms_per_frame": 1e3 * cfa_cpu,
                      "ratio_to_fft_floor_cpu": cfa_cpu / floor_cpu}
        # a 3-plane sensor (no CFA): three times the noise draws, no demosaic
        cam_3 = Camera(dataclasses.replace(prof, sensor=dataclasses.replace(prof.sensor, cfa=None)),
                       effects=[])
        frame(cam_3)
        n3_s, _, n3_cpu = timed(lambda: frame(cam_3), max(1, min(args.repeats, 2)))
        res["no_cfa"] = {"pipeline": "no CFA (noise on 3 full planes, no demosaic)",
                               "ms_per_frame": 1e3 * n3_s, "ratio_to_fft_floor": n3_s / floor_s,
                               "cpu_ms_per_frame": 1e3 * n3_cpu,
                               "ratio_to_fft_floor_cpu": n3_cpu / floor_cpu}
        if "ms_fftconvolve" in res:
            for key in ("cfa", "no_cfa"):
                res[key]["speedup_vs_fftconvolve"] = res["ms_fftconvolve"] / res[key]["ms_per_frame"]
    res["load_average_1min"] = [load0, os.getloadavg()[0]]
    res["targets"] = TARGETS
    res["meets_targets"] = bool(res["ratio_to_fft_floor"] <= TARGETS["ratio_to_fft_floor"]
                                and res.get("speedup_vs_fftconvolve", np.inf)
                                >= TARGETS["speedup_vs_fftconvolve"]
                                and res["peak_mb"] <= TARGETS["peak_mb"])
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"camera model, {W}x{H} RGB, profile {prof.id}, FFT workers {WORKERS}, "
              f"padded {res['padded_shape'][0]}x{res['padded_shape'][1]}")
        print(f"  headline ({res['pipeline']}):")
        print(f"    {res['ms_per_frame']:8.1f} ms/frame (optics {res['ms_optics']:.1f} + sensor/TF "
              f"{res['ms_sensor_tf']:.1f}; first frame {res['ms_first_frame_with_kernel_spectrum']:.1f})")
        rr, rc = res["ratio_to_fft_floor_repeats"], res["ratio_to_fft_floor_cpu_repeats"]
        print(f"    FFT floor {res['ms_fft_floor']:.1f} ms -> ratio {res['ratio_to_fft_floor']:.2f} "
              f"(target <= {TARGETS['ratio_to_fft_floor']}; median of {len(rr)} interleaved "
              f"repeats, spread {min(rr):.2f}-{max(rr):.2f}; CPU {res['ratio_to_fft_floor_cpu']:.2f}, "
              f"spread {min(rc):.2f}-{max(rc):.2f}); optics alone "
              f"{res['ratio_optics_to_fft_floor']:.2f}")
        if "ms_fftconvolve" in res:
            print(f"    fftconvolve(full) {res['ms_fftconvolve']:.1f} ms -> speedup "
                  f"{res['speedup_vs_fftconvolve']:.2f} (target >= "
                  f"{TARGETS['speedup_vs_fftconvolve']}); optics alone "
                  f"{res['speedup_optics_vs_fftconvolve']:.2f}")
        print(f"    CPU time (all threads): frame {res['cpu_ms_per_frame']:.0f} ms (optics "
              f"{res['cpu_ms_optics']:.0f} + sensor/TF {res['cpu_ms_sensor_tf']:.0f}), floor "
              f"{res['cpu_ms_fft_floor']:.0f} ms -> ratio {res['ratio_to_fft_floor_cpu']:.2f}"
              + (f", speedup vs fftconvolve {res['speedup_vs_fftconvolve_cpu']:.2f}"
                 if "speedup_vs_fftconvolve_cpu" in res else ""))
        print(f"    peak RSS {res['peak_mb']:.0f} MB (target <= {TARGETS['peak_mb']:.0f}); traced "
              f"numpy peak of one frame {res['peak_mb_traced_numpy']:.0f} MB")
        if "cfa" in res:
            c = res["cfa"]
            extra = (f", speedup {c['speedup_vs_fftconvolve']:.2f}" if "speedup_vs_fftconvolve" in c
                     else "")
            print(f"  {c['pipeline']}: {c['ms_per_frame']:.1f} ms/frame, ratio "
                  f"{c['ratio_to_fft_floor']:.2f}{extra}; CPU {c['cpu_ms_per_frame']:.0f} ms, "
                  f"ratio {c['ratio_to_fft_floor_cpu']:.2f}")
            b = res["no_cfa"]
            extra = (f", speedup {b['speedup_vs_fftconvolve']:.2f}" if "speedup_vs_fftconvolve" in b
                     else "")
            print(f"  {b['pipeline']}: {b['ms_per_frame']:.1f} ms/frame, ratio "
                  f"{b['ratio_to_fft_floor']:.2f}{extra}; CPU {b['cpu_ms_per_frame']:.0f} ms, "
                  f"ratio {b['ratio_to_fft_floor_cpu']:.2f}")
        print(f"  load average (1 min) before/after: {res['load_average_1min'][0]:.1f} / "
              f"{res['load_average_1min'][1]:.1f} on {os.cpu_count()} CPUs")
        print(f"  meets targets (wall): {res['meets_targets']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
