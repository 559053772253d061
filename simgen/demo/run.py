"""``simgen demo``: the README's main job.

Generates ``datasets/demo.toml`` (a small tunnel and night-road set; exposure sweeps through two
camera profiles, glare / glare-free / uniform-light ground truth / linear raw for each capture)
into ``OUT/dataset``, verifies it, and writes a report to ``OUT``: ``contact_sheet.png`` (glare,
glare-free, uniform-light ground truth, labels overlaid; lowest, recommended and highest exposure
per scene and camera), ``sweep.png`` (saturation and glare energy versus exposure),
``report.md`` and ``report.html``, plus ``summary.json``.

The deglare stress test: :func:`stress_test_section` runs
:func:`deglare.stress.stress_test_markdown` on the demo dataset and puts the Markdown it returns
into the report (the figures it writes under ``out_dir`` are linked relative to it).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from simgen.dataset.generate import generate, load_recipe
from simgen.demo.report import (
    glare_map,
    md_table,
    overlay_labels,
    plot_radial_profiles,
    plot_sweeps,
    radial_profile,
    save_contact_sheet,
    write_report,
)
from simgen.errors import InputError
from simgen.io import atomic
from simgen.paths import DATASETS_DIR
from simgen.photometry import luminance

DEFAULT_OUT = Path("out/demo")
DEFAULT_RECIPE = DATASETS_DIR / "demo.toml"


def stress_test_section(dataset_dir, out_dir) -> str:
    """Markdown of the deglare stress test (:func:`deglare.stress.stress_test_markdown`)."""
    # imported here, not at the top: the other simgen commands do not need deglare loaded
    from deglare.stress import stress_test_markdown

    return str(stress_test_markdown(Path(dataset_dir), Path(out_dir)) or "")


def _dataset_dir_state(recipe_path: Path, ds_dir: Path) -> tuple[bool, bool]:
    """(resume, overwrite) for the demo's own dataset directory."""
    if not ds_dir.exists() or not any(ds_dir.iterdir()):
        return False, False
    old = ds_dir / "recipe.toml"
    if old.is_file() and old.read_bytes() == recipe_path.read_bytes():
        return True, False
    return False, True


def run_demo(out=DEFAULT_OUT, recipe=DEFAULT_RECIPE, workers: int = 1,
             progress: bool | None = None) -> dict:
    """Generate the demo set into ``out/dataset`` and write the report under ``out``.

    A rerun with the same recipe resumes (frames that verify are kept); a changed recipe
    replaces the demo's dataset. Returns the summary (also written to ``summary.json``).
    """
    t0 = time.perf_counter()
    out = Path(out)
    recipe_path = Path(recipe)
    rec = load_recipe(recipe_path)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    ds_dir = out / "dataset"
    resume, overwrite = _dataset_dir_state(recipe_path, ds_dir)
    res = generate(rec, ds_dir, workers=workers, resume=resume, overwrite=overwrite,
                   progress=progress)
    t_gen = time.perf_counter() - t0
    from simgen.dataset.reader import Dataset, verify_dataset

    rep = verify_dataset(ds_dir)
    if not rep.ok:
        raise InputError(f"demo dataset failed verification: {rep.reason()}")
    ds = Dataset(ds_dir)
    t1 = time.perf_counter()
    summary = build_report(ds, out, rec)
    t_report = time.perf_counter() - t1
    t1 = time.perf_counter()
    extra = stress_test_section(ds_dir, out)
    t_stress = time.perf_counter() - t1
    md = summary.pop("markdown")
    md += (f"\n## Run\n\nGenerated {res.frames} frames ({res.rendered} rendered, "
           f"{res.resumed} reused) and {res.captures} captures in {t_gen:.1f} s with "
           f"{workers} worker(s); `simgen verify` passed ({rep.files} files).\n")
    if extra:
        md += "\n" + extra.strip() + "\n"
    md_path, html_path = write_report(md, out / "report.md", out / "report.html",
                                      title="simgen demo")
    summary.update({"out": str(out), "dataset": str(ds_dir), "report_md": str(md_path),
                    "report_html": str(html_path), "frames": res.frames,
                    "rendered": res.rendered, "resumed": res.resumed,
                    "captures": res.captures, "files": rep.files,
                    "generate_s": round(t_gen, 2), "report_s": round(t_report, 2),
                    "stress_test_s": round(t_stress, 2), "verified": rep.ok,
                    "stress_test": bool(extra),
                    "seconds": round(time.perf_counter() - t0, 2)})
    atomic.write_json(out / "summary.json", summary)
    return summary


def _pick_frames(ds) -> list:
    """The first frame of each scene."""
    seen, out = set(), []
    for f in ds.frames:
        if f.scene not in seen:
            seen.add(f.scene)
            out.append(f)
    return out


SHEET_MAX_CLIPPED = 0.10  # an informative capture clips at most this share of its pixels


def _sheet_rows(caps: list) -> list:
    """The informative exposures of a sweep (sorted by exposure): the recommended one, the
    highest with at most ``SHEET_MAX_CLIPPED`` of its pixels clipped (the most of the scene with
    little lost to saturation; it may lie below the recommended one when that one clips more),
    and the one halfway between them. The black lowest and the washed-out highest exposures
    appear only when nothing else qualifies."""
    rec = next((c for c in caps if c.recommended), caps[len(caps) // 2])
    ok = [c for c in caps if c.record["saturated_fraction"] <= SHEET_MAX_CLIPPED]
    top = ok[-1] if ok else rec
    lo, hi = sorted((rec.exposure_index, top.exposure_index))
    between = [c for c in caps if lo < c.exposure_index < hi]
    picks = [rec, top] + ([between[len(between) // 2]] if between else [])
    return sorted({c.exposure_index: c for c in picks}.values(), key=lambda c: c.exposure_index)


def _glare_alone(cap) -> np.ndarray:
    """Luminance-weighted glare of a capture: ``glare - glare-free`` linear DN (H x W, >= 0)."""
    return np.clip(luminance(cap.raw("glare")) - luminance(cap.raw("glare_free")), 0.0, None)


def build_report(ds, out: Path, recipe) -> dict:
    """Contact sheet, sweep plot and the Markdown body of the demo report."""
    out.mkdir(parents=True, exist_ok=True)
    tf = ds.tfs[0]
    classes = ds.classes
    rows, labels = [], []
    series, sweep_rows, level_counts, profiles = {}, [], {}, {}
    for c in ds.captures():
        key = (c.camera, c.tf, c.glare_level)
        level_counts[key] = level_counts.get(key, 0) + 1
    for fr in _pick_frames(ds):
        for cam in ds.cameras:
            caps = fr.captures(camera=cam, tf=tf)
            if not caps:
                continue
            caps.sort(key=lambda c: c.exposure_index)
            rec = next(c for c in caps if c.recommended)
            gt = rec.uniform_gt()
            gt_labels = overlay_labels(gt, fr.objects, fr.lanes, classes)
            for c in _sheet_rows(caps):
                sat = float(c.saturation_dn)
                rows.append([c.glare(), c.glare_free(), glare_map(_glare_alone(c), 1e-3 * sat, sat),
                             gt, gt_labels])
                labels.append(f"{fr.scene} | {cam} | {c.exposure_ms:g} ms | {c.glare_level}")
            g = _glare_alone(rec)
            src = luminance(rec.raw("glare_free"))
            centre = np.unravel_index(int(np.argmax(src)), src.shape)
            profiles[f"{fr.scene} / {cam} ({rec.exposure_ms:g} ms)"] = radial_profile(g, centre)
            series[f"{fr.scene} / {cam}"] = {
                "stops": [c.record["exposure_stops"] for c in caps],
                "saturated_fraction": [c.record["saturated_fraction"] for c in caps],
                "glare_energy": [c.record["glare_energy"] for c in caps]}
            for c in caps:
                sweep_rows.append([fr.scene, cam, c.exposure_index, c.exposure_ms,
                                   c.record["exposure_stops"], c.record["saturated_fraction"],
                                   c.record["glare_energy"],
                                   c.record["uniform_gt_saturated_fraction"], c.glare_level,
                                   "yes" if c.recommended else ""])
    save_contact_sheet(out / "contact_sheet.png", rows,
                       ["glare", "glare-free (g = delta)", "glare alone (log DN, 1e-3..1 x sat)",
                        "uniform-light GT (recommended exposure)", "labels on the GT"],
                       row_labels=labels)
    plot_radial_profiles(profiles, out / "radial_profile.png",
                         title="glare around the brightest source (recommended exposure)")
    plot_sweeps(series, out / "sweep.png", title=f"exposure sweeps ({tf})",
                thresholds=ds.manifest["glare_level_rule"]["thresholds"])

    lum_rows = []
    for fr in _pick_frames(ds):
        for g in fr.group_names:
            y = luminance(fr.group(g))
            pos = y[y > 0]
            lum_rows.append([fr.scene, g, float(pos.min()) if pos.size else 0.0,
                             float(np.median(y)), float(y.max())])
    man = ds.manifest
    rule = man["glare_level_rule"]
    md = [f"# simgen demo: {ds.name}\n",
          f"{len(ds.frames)} frames of {', '.join(sorted({f.scene for f in ds.frames}))} at "
          f"{man['size']['width']}x{man['size']['height']} px, {man['spp']} spp; cameras "
          f"{', '.join(ds.cameras)}; transfer functions {', '.join(ds.tfs)} at {man['bits']} "
          f"bits. Each capture comes with its glare-free counterpart (g = delta, same noise "
          f"seed), the uniform-light ground truth and the linear raw.\n",
          "## Contact sheet\n",
          "Rows: the informative exposures of each scene's sweep per camera: the recommended "
          f"one, the highest with at most {SHEET_MAX_CLIPPED:.0%} of its pixels clipped, and "
          "one between; columns: glare capture, its glare-free counterpart, the glare alone "
          "(glare minus glare-free, linear DN, log scale from 1e-3 to 1 times the clip level, "
          "colour bar at the bottom), the uniform-light ground truth at the recommended exposure "
          "(no saturated pixel), and the labels (boxes, classes, lanes) drawn on it.\n",
          "![contact sheet](contact_sheet.png)\n",
          "## Glare around the brightest source\n",
          "Radial profile of the glare alone (glare minus glare-free, luminance-weighted DN) "
          "around the brightest pixel of the glare-free capture, at the recommended exposure.\n",
          "![radial profile](radial_profile.png)\n",
          "## Exposure sweeps\n",
          "![sweeps](sweep.png)\n",
          md_table(["scene", "camera", "#", "exposure ms", "stops", "saturated", "glare energy",
                    "GT saturated", "level", "recommended"], sweep_rows),
          "## Glare levels\n",
          f"Rule: {rule['rule']}. Thresholds: "
          + ", ".join(f"{k} = {v:g}" for k, v in rule["thresholds"].items()) + ".\n",
          md_table(["camera", "tf", "level", "captures"],
                   [[k[0], k[1], k[2], v] for k, v in sorted(level_counts.items())]),
          "## Scene luminance (first frame of each scene)\n",
          md_table(["scene", "light group", "min > 0 cd/m^2", "median cd/m^2", "max cd/m^2"],
                   lum_rows)]
    return {"markdown": "\n".join(md), "contact_sheet": str(out / "contact_sheet.png"),
            "sweep_plot": str(out / "sweep.png"),
            "radial_profile": str(out / "radial_profile.png"),
            "glare_levels": {f"{k[0]}/{k[1]}/{k[2]}": v for k, v in sorted(level_counts.items())}}
