"""``simgen gap``: sim-to-real gap diagnosis (``diagnose``) and its validation (``validate``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from simgen.camera.effects import parse_spec
from simgen.camera.gsf import load_gsf
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.errors import InputError
from simgen.gap.diagnose import DEFAULT_CANDIDATES, WITHHELD, GapProblem, validate
from simgen.io.atomic import atomic_path, write_json, write_text
from simgen.io.exr import read_exr, validate_radiance


def register(sub) -> None:
    p = sub.add_parser("gap", help="sim-to-real gap diagnosis",
                       description="Where a gap between a real and a simulated capture lies, which "
                       "unmodelled effect explains it, and how far it shrinks once it is added.")
    g = p.add_subparsers(dest="gap_command", required=True)
    d = g.add_parser("diagnose", help="diagnose one real capture against the simulator")
    d.add_argument("--radiance", required=True, help="scene radiance EXR (what the camera saw)")
    d.add_argument("--real", required=True,
                   help="real capture: linear EXR in DN above black (e.g. simgen expose --tf linear)")
    d.add_argument("--camera", required=True, help="camera profile (path or id)")
    d.add_argument("--exposure-ms", type=float, required=True)
    d.add_argument("--gsf", help="GSF TOML replacing the profile's")
    d.add_argument("--effect", action="append", default=[],
                   help="effect already in the simulator (NAME[:key=value,...]); repeatable")
    d.add_argument("--candidates", default=",".join(DEFAULT_CANDIDATES),
                   help="comma-separated candidate effects (default: all)")
    d.add_argument("--wb-gains", help="white-balance gains applied to the real capture, R,G,B")
    d.add_argument("--out", help="report directory (report.md, plots, gap.json)")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=run_diagnose)

    v = g.add_parser("validate", help="diagnose captures whose effect was withheld from the simulator")
    v.add_argument("--camera", default="ids_ui3860cp")
    v.add_argument("--effects", default=",".join(WITHHELD), help="effects to withhold")
    v.add_argument("--size", default="160x96", help="WxH of the analytic test scene")
    v.add_argument("--exposure-ms", type=float, default=30.0)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--out", help="report directory")
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=run_validate)
    register_pair(g)


def _size(text):
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size {text!r}: expected WxH, e.g. 160x96") from None
    if w < 32 or h < 32:
        raise InputError(f"--size {text!r}: at least 32x32")
    return w, h


def _plots(out: Path, prob: GapProblem, sim_after, report) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    d0 = prob.residual(prob.base_sim).mean(axis=2)
    d1 = prob.residual(sim_after).mean(axis=2) if sim_after is not None else None
    lim = float(np.quantile(np.abs(d0[prob.mask.any(axis=2)]), 0.99)) if prob.mask.any() else 1.0
    fig, axes = plt.subplots(1, 2 if d1 is not None else 1, figsize=(10, 3.4), squeeze=False)
    for ax, d, title in zip(axes[0], (d0, d1), ("before", "after: + " + (report["best"] or {})
                                                .get("effect", ""))):
        if d is None:
            continue
        im = ax.imshow(d, cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.set_title(f"log(real/sim) {title}")
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.03)
    fig.tight_layout()
    with atomic_path(out / "residual_maps.png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    names.append("residual_maps.png")
    cands = report["candidates"]
    if cands:
        fig, ax = plt.subplots(figsize=(6, 3))
        ax.barh([c["effect"] for c in cands][::-1], [c["gap_after"] for c in cands][::-1])
        ax.axvline(report["gap_before"], color="k", ls="--", label="before")
        ax.axvline(report["noise_floor"], color="g", ls=":", label="noise floor")
        ax.set_xlabel("rms log residual after adding the effect")
        ax.legend(fontsize=8)
        fig.tight_layout()
        with atomic_path(out / "candidates.png") as tmp:
            fig.savefig(tmp, dpi=100)
        plt.close(fig)
        names.append("candidates.png")
    return names


def _where_md(where) -> str:
    lines = []
    s = where.get("summary")
    if s:
        lines.append(f"Most concentrated: **{s['breakdown']} / {s['bin']}** "
                     f"({100 * s['share_of_gap']:.0f} % of the squared gap on "
                     f"{s['pixels']} pixels, {s['concentration']:.1f}x its pixel share).")
    for key in ("distance_from_sources", "signal_level", "region"):
        rows = where.get(key) or []
        if rows:
            lines.append(f"\n| {key.replace('_', ' ')} | share of gap | concentration | rms log |")
            lines.append("|---|---|---|---|")
            lines += [f"| {r['bin']} | {100 * r['share_of_gap']:.1f} % | {r['concentration']:.2f} "
                      f"| {r['rms_log']:.3f} |" for r in rows]
    if "azimuthal_anisotropy" in where:
        lines.append(f"\nAzimuthal anisotropy around the brightest source: "
                     f"{where['azimuthal_anisotropy']:.2f} (0 = isotropic).")
    ch = where.get("channel") or []
    if ch:
        lines.append("\nPer channel mean log ratio: " + ", ".join(
            f"{c['channel']} {c['mean_log_ratio']:+.3f}" for c in ch))
    return "\n".join(lines)


def run_diagnose(args) -> int:
    prof = load_profile(args.camera)
    gsf = load_gsf(args.gsf) if args.gsf else None
    radiance = validate_radiance(read_exr(args.radiance), args.radiance, channels=3)
    real = read_exr(args.real)
    if real.shape[2] == 1:
        real = np.repeat(real, 3, axis=2)
    gains = None
    if args.wb_gains:
        try:
            gains = [float(x) for x in args.wb_gains.split(",")]
        except ValueError:
            raise InputError(f"--wb-gains {args.wb_gains!r}: expected R,G,B") from None
        if len(gains) != 3:
            raise InputError(f"--wb-gains {args.wb_gains!r}: expected 3 numbers")
    effects = list(prof.effects) + [parse_spec(s) for s in args.effect]
    cam = Camera(prof, gsf=gsf, effects=effects)
    prob = GapProblem(radiance, real, cam, args.exposure_ms, white_balance_gains=gains)
    cands = [c.strip() for c in args.candidates.split(",") if c.strip()]
    rep = prob.diagnose(cands)
    rep.update(camera=prof.id, radiance=str(args.radiance), real=str(args.real),
               exposure_ms=args.exposure_ms)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        best = rep["best"]
        plots = _plots(out, prob, prob.best_sim, rep)
        md = [f"# Sim-to-real gap: {prof.name}", "",
              f"Real `{args.real}` vs simulation of `{args.radiance}` at {args.exposure_ms} ms.",
              "", f"* gap (rms log ratio over {rep['valid_pixels']} valid samples): "
              f"**{rep['gap_before']:.4f}**; noise floor {rep['noise_floor']:.4f}"]
        if best:
            md.append(f"* explained by **{best['effect']}** "
                      f"({', '.join(f'{k}={v:.4g}' for k, v in best['params'].items())}): gap "
                      f"{best['gap_after']:.4f}, shrinks {100 * best['shrink']:.1f} %, "
                      f"{100 * best['explained']:.0f} % of the excess over the noise floor")
        md += ["", "## Where the gap lies", "", _where_md(rep["where_before"]), "",
               "## Candidates", "", "| effect | gap after | shrink | explained | parameters |",
               "|---|---|---|---|---|"]
        md += [f"| {c['effect']} | {c['gap_after']:.4f} | {100 * c['shrink']:.1f} % | "
               f"{100 * c['explained']:.0f} % | "
               f"{', '.join(f'{k}={v:.3g}' for k, v in c['params'].items())} |"
               for c in rep["candidates"]]
        md += ["", *[f"![{p}]({p})" for p in plots], ""]
        write_text(out / "report.md", "\n".join(md))
        write_json(out / "gap.json", rep)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        b = rep["best"]
        print(f"gap {rep['gap_before']:.4f} (noise floor {rep['noise_floor']:.4f})"
              + (f"; best explanation: {b['effect']} -> {b['gap_after']:.4f} "
                 f"({100 * b['shrink']:.1f} % smaller)" if b else ""))
    return 0


def run_validate(args) -> int:
    prof = load_profile(args.camera)
    w, h = _size(args.size)
    names = [e.strip() for e in args.effects.split(",") if e.strip()]
    for n in names:
        if n not in WITHHELD:
            raise InputError(f"--effects: {n!r} has no validation case (one of {', '.join(WITHHELD)})")
    res = validate(prof, names, w, h, args.exposure_ms, args.seed, progress=not args.json)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        md = [f"# Gap diagnosis validation ({prof.name})", "",
              f"Analytic night scene {w}x{h}, {args.exposure_ms} ms. Each 'real' capture is "
              "simulated with noise, CFA and the withheld effect at known parameters; the "
              "simulator lacks the effect.", "",
              f"**{res['identified']} / {res['total']} withheld effects identified.**", "",
              "| withheld | identified | gap before | after | noise floor | explained | truth | fitted |",
              "|---|---|---|---|---|---|---|---|"]
        for r in res["rows"]:
            md.append(f"| {r['withheld']} | {r['identified']} | {r['gap_before']:.4f} | "
                      f"{r['gap_after']:.4f} | {r['noise_floor']:.4f} | "
                      f"{100 * r['explained']:.0f} % | "
                      f"{', '.join(f'{k}={v:.3g}' for k, v in r['truth'].items())} | "
                      f"{', '.join(f'{k}={v:.3g}' for k, v in r['fitted'].items())} |")
        write_text(out / "validation.md", "\n".join(md) + "\n")
        write_json(out / "validation.json", res)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for r in res["rows"]:
            print(f"{r['withheld']:14s} -> {r['identified']:14s} gap {r['gap_before']:.4f} -> "
                  f"{r['gap_after']:.4f} (floor {r['noise_floor']:.4f})")
        print(f"{res['identified']}/{res['total']} identified")
    return 0 if res["identified"] == res["total"] else 1


def register_pair(g) -> None:
    p = g.add_parser("pair", help="diagnose a real glare photo against a clear shot of the same view")
    p.add_argument("flare", help="8-bit photo with glare (JPEG/PNG, sRGB)")
    p.add_argument("clear", help="8-bit photo of the same view without glare")
    p.add_argument("--width", type=int, default=200, help="analysis width in pixels (default 200)")
    p.add_argument("--candidates", default="starburst,extra_glare,ghosts")
    p.add_argument("--out", help="report directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_pair)


def run_pair(args) -> int:
    from simgen.gap.pairs import PairGapProblem, load_pair

    if args.width < 64:
        raise InputError(f"--width {args.width}: at least 64")
    F, C, info = load_pair(args.flare, args.clear, args.width)
    prob = PairGapProblem(F, C)
    cands = [c.strip() for c in args.candidates.split(",") if c.strip()]
    rep = prob.diagnose(cands)
    rep.update(flare=str(args.flare), clear=str(args.clear), preprocessing=info,
               spikes=prob.spike_directions())
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        best = rep["best"]
        plots = _plots(out, prob, prob.best_sim, rep)
        sp = rep["spikes"]
        md = [f"# Sim-to-real gap: `{args.flare}` vs `{args.clear}`", "",
              f"Registered by phase correlation (shift {info['shift_px'][0]:+.2f}, "
              f"{info['shift_px'][1]:+.2f} px), exposure ratio {info['exposure_ratio']:.3f}, "
              f"{100 * info['source_fraction']:.3f} % clipped source pixels.", "",
              f"* gap {rep['gap_before']:.4f} (noise floor {rep['noise_floor']:.4f})",
              f"* streaks: {sp['spikes']} spikes at {sp['rotation_deg']:.0f} deg "
              f"(comb contrast {sp['contrast']:.2f})"]
        if best:
            md.append(f"* best candidate **{best['effect']}**: gap {best['gap_after']:.4f} "
                      f"({100 * best['shrink']:.1f} % smaller, {100 * best['explained']:.0f} % of "
                      "the excess over the noise floor)")
        md += ["", "## Where the gap lies", "", _where_md(rep["where_before"]), "",
               *[f"![{p}]({p})" for p in plots], ""]
        write_text(out / "report.md", "\n".join(md))
        write_json(out / "gap.json", rep)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        b = rep["best"]
        print(f"gap {rep['gap_before']:.4f} (floor {rep['noise_floor']:.4f}); "
              f"{rep['spikes']['spikes']} streaks at {rep['spikes']['rotation_deg']:.0f} deg"
              + (f"; best: {b['effect']} -> {b['gap_after']:.4f} ({100 * b['shrink']:.1f} %)"
                 if b else ""))
    return 0
