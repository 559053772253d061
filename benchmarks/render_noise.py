"""Render-noise measurement (not a test; ``tests/test_render_noise.py`` checks the targets).

For each scene: two renders of frame 0 (layout seed 0) with sampler seeds 1 and 2 at the
given size and spp (the renderer's defaults: denoiser, light sampling), and the reference:

* ``--reference spatial`` (default): ``--ref-seeds`` K independent renders (seeds 101...) at
  ``--ref-spp`` with the spatial light sampling and no denoiser
  (:func:`simgen.render.regions.spatial_reference`: unbiased, about 10x less noisy per sample
  than Mitsuba's ``path``); each region's reference standard error is the spread of the K
  region means (:func:`~simgen.render.regions.reference_stats`);
* ``--reference path``: one render at ``--path-spp`` with Mitsuba's own ``path`` integrator
  and no denoiser (seed 3), as before. With the spatial reference that render is also the
  independent check of the reference's mean (``path_mean``: path over spatial reference, minus
  1; ``path_se``: its standard error, from its per-pixel deviation from the spatial
  reference's mean image over sqrt(N): the box filter and the independent sampler make its
  pixels independent).

For every scene part with at least ``--min-pixels`` *flat* pixels (:func:`flat`: the 3x3
interior without the light-pool boundaries and shadow edges, where the reference's smoothed
luminance changes by more than 5 % per pixel) it prints

* ``noise``: the relative render noise, ``sqrt(mean((Ya - Yb)^2) / 2) / mean((Ya + Yb) / 2)``
  (``Y``: luminance of glare + ambient, cd/m^2): the per-pixel std of one render over the mean,
  estimated from the difference of two independent renders; on the interior and (``flat_``) on
  the flat pixels;
* ``mean``: the mean of the two renders over the reference's mean, minus 1;
* ``flat_noise_ci95``: the 95 % interval of ``flat_noise`` (printed in brackets), a block
  bootstrap over 8 px tiles (:func:`simgen.render.regions.noise_interval`: the residual noise
  is correlated over a few pixels); None where the region spans fewer than 2 tiles;
* ``flat_noise_glare``, ``flat_noise_ambient``: each light group's own difference between the
  two renders, ``sqrt(mean((Ga - Gb)^2) / 2)``, over the same mean of the total (which group
  carries the noise; the two add in quadrature up to their correlation);
* ``flat_ref_se``: the reference's relative standard error on the flat pixels, and the
  verdicts of the rule (:mod:`simgen.render.regions`: noise <= 2 %; mean within 1 % where the
  reference's SE <= 0.25 %, else n/a).

It also prints the render seconds per frame, wall and process CPU (all threads), the mean
of the two renders after a warm-up render. ``--glare-spp-factor 1,2,3`` measures each factor
of the glare group's spp (``render_description(..., group_spp_factor={"glare": f})``; the
ambient group at ``--spp``) against the same reference, one result per factor; the renders
are interleaved (seed 1 at every factor, then seed 2 at every factor: A B C A B C), so that
the CPU times per frame are comparable under a changing load. Run from an older checkout (``PYTHONPATH``), it
measures that code (without the ``light_sampling`` argument). References are cached in
``--cache`` (keyed by scene, size, spp and seeds, and the spatial reference by the scene's
``render.glossy_selection``).

Usage: ``python benchmarks/render_noise.py [--scenes tunnel,night_road] [--size 400x225]
[--spp 8] [--reference spatial|path] [--ref-spp 36] [--ref-seeds 8] [--path-spp 256]
[--light-sampling spatial|global] [--denoiser auto|oidn|none] [--no-part-filter]
[--adaptive-spp 0.5] [--glare-spp-factor 1,2,3,4] [--no-glossy-selection | --glossy-selection]
[--min-pixels 100] [--pairs 1] [--json]``. ``--pairs K``: K independent pairs of renders
(seeds 1 ... 2K) instead of one; the noise, the mean and the interval are pooled over them
(:func:`simgen.render.regions.noise_interval` on the K stacked pairs: the (pair, tile) cells
resampled), ``flat_noise_first_pair`` keeps the first pair's number.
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

from simgen.render import regions as RG  # noqa: E402
from simgen.render.regions import flat, interior  # noqa: E402
from simgen.render.renderer import render_description, select_variant  # noqa: E402
from simgen.render.scenes import build_scene  # noqa: E402

YW = np.array([0.2126, 0.7152, 0.0722])
REF_SEED0 = 101


def _render(desc, w, h, spp, seed, variant, denoiser, light_sampling, part_filter=True,
            adaptive_spp=0.0, glare_factor=1.0, glossy_selection=None):
    """``render_description`` with ``light_sampling`` where this checkout has it (a checkout
    from before spatial light sampling renders with Mitsuba's path integrator)."""
    import inspect

    kw = {"denoiser": denoiser}
    if "light_sampling" in inspect.signature(render_description).parameters:
        kw["light_sampling"] = light_sampling
    if "part_filter" in inspect.signature(render_description).parameters:
        kw["part_filter"] = part_filter
    if adaptive_spp:
        kw["adaptive_spp"] = adaptive_spp
    if glare_factor != 1.0:
        kw["group_spp_factor"] = {"glare": glare_factor}
    if glossy_selection is not None:   # as the recipe's render.glossy_selection would: in the
        # groups of lights.GLOSSY_SELECTION (the renderer's override would set every group)
        import dataclasses

        desc = dataclasses.replace(desc, glossy_selection=bool(glossy_selection))
    return render_description(desc, w, h, spp, seed, 0, variant, **kw)


def reference(scene: str, w: int, h: int, spp: int, variant: str, cache: Path) -> dict:
    """Mitsuba's ``path`` integrator, one render at ``spp``, no denoiser (seed 3)."""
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


def spatial_reference(scene: str, w: int, h: int, spp: int, k: int, variant: str,
                      cache: Path) -> dict:
    """:func:`simgen.render.regions.spatial_reference`, seeds ``REF_SEED0 ... + k - 1``."""
    desc = build_scene(scene, 0, 0)
    # keyed by the scene's glossy emitter choice too: the reference is rendered with it
    f = cache / f"spref_{scene}_{w}x{h}_{spp}x{k}_g{int(bool(desc.glossy_selection))}.npz"
    if f.exists():
        z = np.load(f, allow_pickle=False)
        return {"Y": z["Y"], "part_index": z["part_index"], "names": list(z["names"])}
    out = RG.spatial_reference(desc, w, h, spp,
                               range(REF_SEED0, REF_SEED0 + k), variant)
    cache.mkdir(parents=True, exist_ok=True)
    np.savez(f, Y=out["Y"], part_index=out["part_index"], names=np.array(out["names"]))
    return out


def _path_check(yp: np.ndarray, ybar: np.ndarray, q: np.ndarray) -> tuple:
    """(path mean / spatial-reference mean - 1, its relative SE) on the pixels ``q``."""
    mp, ms = yp[q].mean(), ybar[q].mean()
    se = np.std(yp[q] - ybar[q], ddof=1) / np.sqrt(q.sum()) / ms
    return float(mp / ms - 1), float(se)


def measure(scene: str, w: int, h: int, spp: int, ref_spp: int, light_sampling: str,
            denoiser: str, cache: Path, min_pixels: int, part_filter: bool = True,
            ref_kind: str = "spatial", ref_seeds: int = 8, path_spp: int = 256,
            adaptive_spp: float = 0.0, glare_factors=(1.0,),
            glossy_selection: bool | None = None, pairs: int = 1) -> list:
    """One result per glare-spp factor (module docstring), the renders interleaved;
    ``pairs`` independent pairs of renders (seeds 1 ... 2 * pairs)."""
    v = select_variant()
    desc = build_scene(scene, 0, 0)
    for gf in glare_factors:  # warm-up: kernel compilation
        _render(desc, w, h, spp, 9, v, denoiser, light_sampling, part_filter, adaptive_spp, gf,
                glossy_selection)
    runs = {gf: {"frames": [], "groups": [], "secs": [], "cpu": [], "meta": None}
            for gf in glare_factors}
    for s in range(1, 2 * int(pairs) + 1):
        for gf in glare_factors:
            r = runs[gf]
            t0, c0 = time.perf_counter(), time.process_time()
            fr = _render(desc, w, h, spp, s, v, denoiser, light_sampling, part_filter,
                         adaptive_spp, gf, glossy_selection)
            r["secs"].append(time.perf_counter() - t0)
            r["cpu"].append(time.process_time() - c0)
            r["frames"].append(fr.glare_scene() @ YW)
            r["groups"].append({g: fr.groups[g] @ YW for g in ("glare", "ambient")})
            r["meta"] = fr.meta
    path = reference(scene, w, h, path_spp, v, cache)
    if ref_kind == "spatial":
        ref = spatial_reference(scene, w, h, ref_spp, ref_seeds, v, cache)
        ys = ref["Y"]
    else:
        ref, ys = path, path["Y"][None]
    ybar = ys.mean(axis=0)
    names = np.array(ref["names"] + ["<none>"])[ref["part_index"]]
    return [_result(scene, w, h, spp, ref_kind, ref_spp, ref_seeds, path_spp, light_sampling,
                    denoiser, part_filter, adaptive_spp, gf, runs[gf], ref, ys, ybar, names,
                    path, min_pixels, glossy_selection) for gf in glare_factors]


def _result(scene, w, h, spp, ref_kind, ref_spp, ref_seeds, path_spp, light_sampling,
            denoiser, part_filter, adaptive_spp, gf, run, ref, ys, ybar, names, path,
            min_pixels, glossy_selection=None) -> dict:
    fa, fb = np.stack(run["frames"][0::2]), np.stack(run["frames"][1::2])   # K pairs
    Ya, Yb = fa[0], fb[0]
    groups = run["groups"]
    parts = {}
    for p in sorted(set(ref["names"])):
        m = interior(names == p)
        f = flat(names == p, ybar)
        if f.sum() < min_pixels or ybar[m].mean() <= 0:
            continue
        row = {"pixels": int(m.sum()), "flat_pixels": int(f.sum()),
               "luminance_cd_m2": float(ybar[m].mean())}
        for tag, q in (("", m), ("flat_", f)):   # pooled over the pairs (one pair: as before)
            mean = 0.5 * (fa[:, q] + fb[:, q]).mean()
            row[tag + "noise"] = float(np.sqrt(np.mean((fa[:, q] - fb[:, q]) ** 2) / 2) / mean)
            row[tag + "mean"] = float(mean / ybar[q].mean() - 1)
        _, lo, hi = RG.noise_interval(fa, fb, f)
        row["flat_noise_ci95"] = [None if not np.isfinite(x) else x for x in (lo, hi)]
        rm, se = RG.reference_stats(ys, f)
        row["flat_ref_se"] = None if not np.isfinite(se) else se
        row["flat_noise_ok"] = bool(row["flat_noise"] <= RG.MAX_NOISE)
        tot = 0.5 * (Ya[f] + Yb[f]).mean()
        if len(fa) > 1:   # the first pair's noise alone (the one-pair benchmark's number)
            row["flat_noise_first_pair"] = float(np.sqrt(np.mean((Ya[f] - Yb[f]) ** 2) / 2) / tot)
        for g in ("glare", "ambient"):   # each group's share: its difference over the total
            ga, gb = groups[0][g][f], groups[1][g][f]
            row[f"flat_noise_{g}"] = float(np.sqrt(np.mean((ga - gb) ** 2) / 2) / tot)
        row["flat_mean_ok"] = RG.judge_mean(0.5 * (fa[:, f] + fb[:, f]).mean(), rm, se)
        if ref_kind == "spatial":
            row["flat_path_mean"], row["flat_path_se"] = _path_check(path["Y"], ybar, f)
        parts[p] = row
    return {"scene": scene, "size": f"{w}x{h}", "spp": spp, "reference": ref_kind,
            "ref_spp": ref_spp if ref_kind == "spatial" else path_spp,
            "ref_seeds": ref_seeds if ref_kind == "spatial" else 1, "path_spp": path_spp,
            "light_sampling": light_sampling, "denoiser": denoiser, "part_filter": part_filter,
            "adaptive_spp": adaptive_spp, "glare_spp_factor": gf,
            "glossy_selection": glossy_selection, "pairs": len(fa),
            "group_spp": (run["meta"] or {}).get("group_spp"),
            "render_s_per_frame": float(np.mean(run["secs"])), "render_cpu_s_per_frame":
            float(np.mean(run["cpu"])), "render_cpu_s": [float(c) for c in run["cpu"]],
            "parts": parts}


def _pct(x, fmt="{:+6.2f}"):
    return "   n/a" if x is None else fmt.format(100 * x)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", default="tunnel,night_road")
    ap.add_argument("--size", default="400x225")
    ap.add_argument("--spp", type=int, default=8)
    ap.add_argument("--reference", choices=("spatial", "path"), default="spatial")
    ap.add_argument("--ref-spp", type=int, default=36,
                    help="spp of each spatial reference render")
    ap.add_argument("--ref-seeds", type=int, default=8,
                    help="independent spatial reference renders (K)")
    ap.add_argument("--path-spp", type=int, default=256,
                    help="spp of the path-integrator render (the reference's check)")
    ap.add_argument("--light-sampling", default="auto")
    ap.add_argument("--denoiser", default="auto")
    ap.add_argument("--min-pixels", type=int, default=100, help="flat pixels of a part")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/simgen_render_noise"))
    ap.add_argument("--no-part-filter", action="store_true",
                    help="without the label-aware illumination filter after the denoiser")
    ap.add_argument("--adaptive-spp", type=float, default=0.0,
                    help="render_description's adaptive_spp (0: off)")
    ap.add_argument("--glare-spp-factor", default="1",
                    help="comma-separated factors of the glare group's spp (ambient at --spp)")
    gsel = ap.add_mutually_exclusive_group()
    gsel.add_argument("--no-glossy-selection", action="store_true",
                      help="without the BSDF-weighted emitter choice at glossy vertices (the "
                      "renders only, as the recipe's render.glossy_selection = false; the "
                      "reference keeps the scene's default)")
    gsel.add_argument("--glossy-selection", action="store_true",
                      help="with it in every scene (the renders only, as the recipe's "
                      "render.glossy_selection = true: in the groups of "
                      "simgen.render.lights.GLOSSY_SELECTION)")
    ap.add_argument("--pairs", type=int, default=1,
                    help="independent pairs of renders (seeds 1 ... 2K): noise, mean and the "
                    "interval pooled over them (regions.noise_interval on the stacks)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.pairs < 1:
        ap.error(f"--pairs: must be >= 1, got {a.pairs}")
    w, h = (int(x) for x in a.size.lower().split("x"))
    factors = tuple(float(x) for x in a.glare_spp_factor.split(","))
    gs = False if a.no_glossy_selection else True if a.glossy_selection else None
    if a.json:   # Mitsuba's warnings (e.g. a sample count rounded up) go to stdout
        import mitsuba as mi

        mi.set_variant(select_variant())
        mi.set_log_level(mi.LogLevel.Error)
    res = [r for s in a.scenes.split(",")
           for r in measure(s, w, h, a.spp, a.ref_spp, a.light_sampling, a.denoiser, a.cache,
                            a.min_pixels, not a.no_part_filter, a.reference, a.ref_seeds,
                            a.path_spp, a.adaptive_spp, factors, gs, a.pairs)]
    if a.json:
        print(json.dumps(res, indent=1))
        return 0
    for r in res:
        ref = (f"{r['ref_seeds']} x {r['ref_spp']} spp, spatial, no denoiser; check: path "
               f"{r['path_spp']} spp" if r["reference"] == "spatial"
               else f"{r['ref_spp']} spp, path, no denoiser")
        print(f"{r['scene']} {r['size']} {r['spp']} spp, light sampling {r['light_sampling']}, "
              f"denoiser {r['denoiser']}, part filter {'on' if r['part_filter'] else 'off'}, "
              f"adaptive spp {r['adaptive_spp']}, glare spp x{r['glare_spp_factor']:g} "
              f"(group spp {r['group_spp']}), glossy selection "
              f"{ {False: 'off', True: 'on', None: 'default'}[r['glossy_selection']]}, "
              f"{r['pairs']} pair(s) of renders: "
              f"{r['render_s_per_frame']:.2f} s/frame "
              f"({r['render_cpu_s_per_frame']:.2f} CPU s: "
              f"{' / '.join(f'{c:.2f}' for c in r['render_cpu_s'])}) (reference {ref})")
        for p, d in r["parts"].items():
            ok = {True: "ok", False: "FAIL", None: "n/a"}
            ci = d["flat_noise_ci95"]
            path = (f"  path {_pct(d['flat_path_mean'])} +- {_pct(d['flat_path_se'], '{:.2f}')} %"
                    if "flat_path_mean" in d else "")
            print(f"  {p:24s} flat {d['flat_pixels']:6d} px  noise "
                  f"{_pct(d['flat_noise'], '{:6.2f}')} % [{_pct(ci[0], '{:.2f}')}-"
                  f"{_pct(ci[1], '{:.2f}')}] ({ok[d['flat_noise_ok']]:4s}) "
                  f"mean {_pct(d['flat_mean'])} % ({ok[d['flat_mean_ok']]:4s}) ref SE "
                  f"{_pct(d['flat_ref_se'], '{:5.2f}')} %{path}  "
                  f"[glare / ambient {_pct(d['flat_noise_glare'], '{:.2f}')} / "
                  f"{_pct(d['flat_noise_ambient'], '{:.2f}')} %; "
                  f"interior {d['pixels']} px: {_pct(d['noise'], '{:.2f}')} / "
                  f"{_pct(d['mean'])} %]  (ref {d['luminance_cd_m2']:.3g} cd/m^2)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
