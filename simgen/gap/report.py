"""The written gap reports: residual and candidate plots, Markdown, and the report directories of
``simgen gap diagnose``, ``simgen gap validate`` and ``simgen gap pair``.

Each ``write_*`` function writes one report directory (created if missing): the Markdown report,
its plots where it has any, and the report dictionary as JSON (``gap.json`` /
``validation.json``), exactly as produced by :mod:`simgen.gap.diagnose` and
:mod:`simgen.gap.pairs`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgen.io.atomic import atomic_path, write_json, write_text


def plots(out: Path, prob, sim_after, report) -> list[str]:
    """``residual_maps.png`` (log(real/sim) before and after the best explanation) and, when
    there are candidates, ``candidates.png`` (the gap after each); returns the file names."""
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


def where_markdown(where) -> str:
    """Markdown of a :meth:`~simgen.gap.diagnose.GapProblem.localise` result."""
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


def diagnosis_markdown(rep: dict, camera_name: str, real, radiance, exposure_ms,
                       plot_names) -> str:
    """``report.md`` of one diagnosed capture (``rep``: :meth:`GapProblem.diagnose`)."""
    best = rep["best"]
    md = [f"# Sim-to-real gap: {camera_name}", "",
          f"Real `{real}` vs simulation of `{radiance}` at {exposure_ms} ms.",
          "", f"**Verdict: {rep['verdict']['text']}**", "",
          f"* gap (rms log ratio over {rep['valid_pixels']} valid samples): "
          f"**{rep['gap_before']:.4f}**; noise floor {rep['noise_floor']:.4f} (measured from the "
          f"simulator's own noisy captures; EMVA 1288 prediction "
          f"{rep.get('noise_floor_predicted', float('nan')):.4f})"]
    if best:
        md.append(f"* best single candidate **{best['effect']}** "
                  f"({', '.join(f'{k}={v:.4g}' for k, v in best['params'].items())}): gap "
                  f"{best['gap_after']:.4f}, shrinks {100 * best['shrink']:.1f} %, "
                  f"{100 * best['explained']:.0f} % of the excess over the noise floor")
    md += ["", "## Where the gap lies", "", where_markdown(rep["where_before"]), "",
           "## Candidates (fitted on half the tiles, ranked on the other half)", "",
           "| effect | gap after | shrink | explained | held-out explained | parameters |",
           "|---|---|---|---|---|---|"]
    md += [f"| {c['effect']} | {c['gap_after']:.4f} | {100 * c['shrink']:.1f} % | "
           f"{100 * c['explained']:.0f} % | {100 * c.get('explained_test', 0.0):.0f} % | "
           f"{', '.join(f'{k}={v:.3g}' for k, v in c['params'].items())} |"
           for c in rep["candidates"]]
    md += ["", *[f"![{p}]({p})" for p in plot_names], ""]
    return "\n".join(md)


def write_diagnosis_report(out, prob, rep: dict, camera_name: str, real, radiance,
                           exposure_ms) -> Path:
    """``out/``: ``residual_maps.png``, ``candidates.png``, ``report.md`` and ``gap.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = plots(out, prob, prob.best_sim, rep)
    write_text(out / "report.md",
               diagnosis_markdown(rep, camera_name, real, radiance, exposure_ms, names))
    write_json(out / "gap.json", rep)
    return out


def validation_markdown(res: dict, camera_name: str) -> str:
    """``validation.md`` of :func:`simgen.gap.validation.validate_trials`."""
    md = [f"# Gap diagnosis validation ({camera_name})", "",
          f"{res['n_cases']} trials ({res['trials']} per registry effect and null case): random "
          "parameters, scenes and exposures; out-of-registry effects written outside the "
          "registry; pairs. See `simgen.gap.validation`.", ""]
    for k in ("top1_accuracy", "verdict_accuracy", "median_explained", "null_correct",
              "unexplained_correct", "pair_recall"):
        v = res.get(k)
        md.append(f"* {k}: " + ("n/a" if v is None else f"**{v:.2f}**"))
    if res.get("untestable"):
        md.append(f"* untestable (the withheld effect stayed invisible; not in the measures): "
                  f"{res['untestable']}")
    keys = ("top1_accuracy", "median_explained", "null_correct", "unexplained_correct",
            "pair_recall")
    if res.get("per_scene"):
        md += ["", "## Per scene", "", "| scene | cases | " + " | ".join(keys) + " |",
               "|---|---|" + "---|" * len(keys)]
        for sc, m in res["per_scene"].items():
            md.append(f"| {sc} | {m['n_cases']} | " + " | ".join(
                "n/a" if m[k] is None else f"{m[k]:.2f}" for k in keys) + " |")
    md += ["", "## Confusion (withheld case -> verdict)", "", "| case | verdicts |", "|---|---|"]
    md += [f"| {case} | {', '.join(f'{k}: {v}' for k, v in sorted(row.items()))} |"
           for case, row in res["confusion"].items()]
    md += ["", "## Trials", "", "| case | scene | truth | verdict | held-out explained |",
           "|---|---|---|---|---|"]
    for r in res["rows"]:
        truth = "; ".join(", ".join(f"{k}={v:.3g}" if isinstance(v, float) else str(v)
                                    for k, v in t.items()) for t in r["truth"]) or "-"
        ex = r.get("explained_test")
        md.append(f"| {r['case']} | {r.get('scene', 'analytic')} | {truth} | {r['verdict_text']} | "
                  f"{'-' if ex is None else f'{100 * ex:.0f} %'} |")
    return "\n".join(md) + "\n"


def write_validation_report(out, res: dict, camera_name: str) -> Path:
    """``out/``: ``validation.md`` and ``validation.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "validation.md", validation_markdown(res, camera_name))
    write_json(out / "validation.json", res)
    return out


def pair_markdown(rep: dict, flare, clear, plot_names) -> str:
    """``report.md`` of a diagnosed photo pair (``rep``: :func:`simgen.gap.pairs.diagnose_pair`)."""
    best = rep["best"]
    info = rep["preprocessing"]
    sp = rep["spikes"]
    md = [f"# Sim-to-real gap: `{flare}` vs `{clear}`", "",
          f"Registered by phase correlation (shift {info['shift_px'][0]:+.2f}, "
          f"{info['shift_px'][1]:+.2f} px), exposure ratio {info['exposure_ratio']:.3f}, "
          f"{100 * info['source_fraction']:.3f} % clipped source pixels.", "",
          f"**Verdict: {rep['verdict']['text']}**", "",
          f"* gap {rep['gap_before']:.4f} (noise floor {rep['noise_floor']:.4f})",
          f"* streaks: {sp['spikes']} spikes at {sp['rotation_deg']:.0f} deg "
          f"(comb contrast {sp['contrast']:.2f})"]
    if best:
        md.append(f"* best candidate **{best['effect']}**: gap {best['gap_after']:.4f} "
                  f"({100 * best['shrink']:.1f} % smaller, {100 * best['explained']:.0f} % of "
                  "the excess over the noise floor)")
    sc = rep.get("scene_change")
    if sc is not None:  # the robust steps of simgen.gap.photo
        md.append(f"* tone-curve nuisance: {rep['tone']['model']}, fitted away from the sources; "
                  f"scene change set aside: {100 * sc['area_fraction']:.2f} % of the frame in "
                  f"{sc['regions']} region(s) (`scene_change.png`)")
    md += ["", "## Where the gap lies", "", where_markdown(rep["where_before"]), "",
           *[f"![{p}]({p})" for p in plot_names], ""]
    return "\n".join(md)


def write_pair_report(out, prob, rep: dict, flare, clear) -> Path:
    """``out/``: ``residual_maps.png``, ``candidates.png``, ``report.md`` and ``gap.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names = plots(out, prob, prob.best_sim, rep)
    if getattr(prob, "scene_change", None) is not None:
        from simgen.io.png import write_png

        write_png(out / "scene_change.png", prob.scene_change.astype(np.uint8) * 255)
    write_text(out / "report.md", pair_markdown(rep, flare, clear, names))
    write_json(out / "gap.json", rep)
    return out
