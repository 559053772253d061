"""Render-noise measurement (not a test; ``tests/test_render_noise.py`` checks the targets).

For each scene: two renders of frame 0 (layout seed 0) with sampler seeds 1 and 2 at the
given size and spp (the renderer's defaults: denoiser, light sampling), and one reference
render at ``--ref-spp`` with Mitsuba's own ``path`` integrator and no denoiser (seed 3). For
every scene part with at least ``--min-pixels`` 3x3-interior pixels it prints

* ``noise``: the relative render noise, ``sqrt(mean((Ya - Yb)^2) / 2) / mean((Ya + Yb) / 2)``
  on the part's interior pixels (``Y``: luminance of glare + ambient, cd/m^2): the per-pixel
  std of one render over the mean, estimated from the difference of two independent renders;
* ``mean``: the mean of the two renders over the reference's mean, minus 1;
* the same on the part's *flat* pixels (:func:`flat`: the interior without the light-pool
  boundaries and shadow edges, where the reference's smoothed luminance changes by more than
  5 % per pixel).

It also prints the render seconds per frame, wall and process CPU (all threads), the mean
of the two renders after a warm-up render. Run from an older checkout (``PYTHONPATH``), it
measures that code (without the ``light_sampling`` argument). The reference is cached in
``--cache`` (keyed by scene, size and spp).

Usage: ``python benchmarks/render_noise.py [--scenes tunnel,night_road] [--size 400x225]
[--spp 8] [--ref-spp 256] [--light-sampling spatial|global] [--denoiser auto|oidn|none]
[--no-part-filter] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from simgen.render.regions import flat, interior  # noqa: E402
from simgen.render.renderer import render_description, select_variant  # noqa: E402
from simgen.render.scenes import build_scene  # noqa: E402

YW = np.array([0.2126, 0.7152, 0.0722])


def _render(desc, w, h, spp, seed, variant, denoiser, light_sampling, part_filter=True):
    """``render_description`` with ``light_sampling`` where this checkout has it (a checkout
    from before spatial light sampling renders with Mitsuba's path integrator)."""
    import inspect

    kw = {"denoiser": denoiser}
    if "light_sampling" in inspect.signature(render_description).parameters:
        kw["light_sampling"] = light_sampling
    if "part_filter" in inspect.signature(render_description).parameters:
        kw["part_filter"] = part_filter
    return render_description(desc, w, h, spp, seed, 0, variant, **kw)


def reference(scene: str, w: int, h: int, spp: int, variant: str, cache: Path) -> dict:
    f = cache / f"ref_{scene}_{w}x{h}_{spp}.npz"
    if f.exists():
        z = np.load(f, allow_pickle=False)
        return {"Y": z["Y"], "part_index": z["part_index"], "names": list(z["names"])}
    desc = build_scene(scene, 0, 0)
    r = _render(desc, w, h, spp, 3, variant, "none", "global")
    out = {"Y": r.glare_scene() @ YW, "part_index": r.part_index, "names": r.part_names}
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(f, Y=out["Y"], part_index=out["part_index"], names=np.array(out["names"]))
    return out


def measure(scene: str, w: int, h: int, spp: int, ref_spp: int, light_sampling: str,
            denoiser: str, cache: Path, min_pixels: int, part_filter: bool = True) -> dict:
    v = select_variant()
    desc = build_scene(scene, 0, 0)
    _render(desc, w, h, spp, 9, v, denoiser, light_sampling, part_filter)  # warm-up: kernel compilation
    frames, secs, cpu = [], [], []
    for s in (1, 2):
        t0, c0 = time.perf_counter(), time.process_time()
        fr = _render(desc, w, h, spp, s, v, denoiser, light_sampling, part_filter)
        secs.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        frames.append(fr.glare_scene() @ YW)
    ref = reference(scene, w, h, ref_spp, v, cache)
    names = np.array(ref["names"] + ["<none>"])[ref["part_index"]]
    Ya, Yb = frames
    parts = {}
    for p in sorted(set(ref["names"])):
        m = interior(names == p)
        if m.sum() < min_pixels or ref["Y"][m].mean() <= 0:
            continue
        f = flat(names == p, ref["Y"])
        row = {"pixels": int(m.sum()), "flat_pixels": int(f.sum()),
               "luminance_cd_m2": float(ref["Y"][m].mean())}
        for tag, q in (("", m), ("flat_", f)):
            if q.sum() < 50:
                row[tag + "noise"] = row[tag + "mean"] = None
                continue
            mean = 0.5 * (Ya[q] + Yb[q]).mean()
            row[tag + "noise"] = float(np.sqrt(np.mean((Ya[q] - Yb[q]) ** 2) / 2) / mean)
            row[tag + "mean"] = float(mean / ref["Y"][q].mean() - 1)
        parts[p] = row
    return {"scene": scene, "size": f"{w}x{h}", "spp": spp, "ref_spp": ref_spp,
            "light_sampling": light_sampling, "denoiser": denoiser, "part_filter": part_filter,
            "render_s_per_frame": float(np.mean(secs)), "render_cpu_s_per_frame":
            float(np.mean(cpu)), "parts": parts}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="tunnel,night_road")
    ap.add_argument("--size", default="400x225")
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--light-sampling", default="auto")
    ap.add_argument("--denoiser", default="auto")
    ap.add_argument("--min-pixels", type=int, default=300)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/simgen_render_noise"))
    ap.add_argument("--no-part-filter", action="store_true",
                    help="without the label-aware illumination filter after the denoiser")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.size.lower().split("x"))
    res = [measure(s, w, h, a.spp, a.ref_spp, a.light_sampling, a.denoiser, a.cache,
                   a.min_pixels, not a.no_part_filter) for s in a.scenes.split(",")]
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    for r in res:
        print(f"{r['scene']} {r['size']} {r['spp']} spp, light sampling {r['light_sampling']}, "
              f"denoiser {r['denoiser']}, part filter {'on' if r['part_filter'] else 'off'}: "
              f"{r['render_s_per_frame']:.2f} s/frame "
              f"({r['render_cpu_s_per_frame']:.2f} CPU s) "
              f"(reference {r['ref_spp']} spp, path, no denoiser)")
        for p, d in r["parts"].items():
            fl = ("  flat: n/a" if d["flat_noise"] is None else
                  f"  flat {d['flat_pixels']:6d} px  noise {100 * d['flat_noise']:6.2f} %  "
                  f"mean {100 * d['flat_mean']:+6.2f} %")
            print(f"  {p:24s} {d['pixels']:6d} px  noise {100 * d['noise']:6.2f} %  "
                  f"mean {100 * d['mean']:+6.2f} %{fl}  (ref {d['luminance_cd_m2']:.3g} cd/m^2)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
