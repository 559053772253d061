"""Reports of a :class:`deglare.scoring.ScoreResult`: Markdown + HTML with matplotlib plots.

Contents: the summary table (``up`` / ``level`` / ``down`` of every method against the
unprocessed input, per task and glare level, as Table III of Alam, Kaleem and Kelouwani (2024),
"the paper"), the mean metric values per glare level, plots of every metric versus exposure per
method (one panel per transfer function, as the paper's figures), a gallery of inputs and
outputs, method timings, and ``results.json`` with every number. All files are written atomically.
"""

from __future__ import annotations

import html
import io
import math
from pathlib import Path

import numpy as np

from deglare import report_spa
from deglare.protocol import (
    BASELINE,
    GLARE_LEVELS,
    METRICS,
    REAL_TABLE_TASKS,
    REFERENCES,
    TABLE_TASKS,
)
from deglare.scoring import ScoreResult
from simgen.io import atomic

SYMBOL = {"up": "↑ up", "level": "→ level", "down": "↓ down", "n/a": "n/a"}


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if not np.isfinite(v):
        return "inf" if v == math.inf else "n/a"
    if v != 0 and (abs(v) >= 1e4 or abs(v) < 1e-3):
        return f"{v:.3g}"
    return f"{v:.4g}"


def _trend(cell) -> str:
    return cell if isinstance(cell, str) else cell.get("trend", "n/a")


def _signed(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, float) and math.isinf(v):
        return "+inf" if v > 0 else "-inf"
    return f"{v:+.3g}" if v != 0 else "0"


def cell_text(cell) -> str:
    """A summary cell: the call, the difference (method - input), its 95 % interval and the
    number of paired units (captures or frames) it rests on."""
    if isinstance(cell, str):
        return SYMBOL[cell]
    t = cell.get("trend", "n/a")
    n = cell.get("n", 0)
    unit = cell.get("unit", "captures")
    if t == "n/a" and (cell.get("diff") is None or _nan(cell.get("diff"))):
        return f"n/a (n={n})"
    lo, hi = cell.get("ci95", [None, None])
    what = {"captures": "", "frames": " frames"}.get(unit, f" {unit}")
    count = cell.get("count")
    extra = f", {count} obj" if count is not None and count != n else ""
    return f"{SYMBOL[t]} {_signed(cell.get('diff'))} [{_signed(lo)}, {_signed(hi)}] n={n}{what}{extra}"


def _nan(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def _tasks(res: ScoreResult):
    return REAL_TABLE_TASKS if res.kind == "real" else TABLE_TASKS


def _blocks(res: ScoreResult, link_prefix: str = "", heading: int = 2) -> list:
    """Report content as blocks: ("h", level, text), ("p", text), ("table", header, rows),
    ("img", path, alt)."""
    h = heading
    b = [("p", f"Source: `{res.source}`. Methods: {', '.join(res.methods)} "
               f"(`{BASELINE}` = the unprocessed capture, the baseline). "
               f"{len(res.rows)} scored (capture, method) pairs.")]
    if res.detector:
        b.append(("p", f"Detector: `{res.detector}`."))
    for n in res.notes + res.run_notes:
        b.append(("p", f"Note: {n}."))
    tasks = _tasks(res)
    b.append(("h", h, "Summary: up / level / down against the input"))
    if res.kind == "real":
        b.append(("p", "Each cell compares a method's mean score with the unprocessed input's on "
                       "the same photos: up = better, down = worse, level = within max(metric "
                       "tolerance, 1 % of the input's value); n/a = not measurable."))
    else:
        b.append(("p", "Each cell compares a method with the unprocessed input on the same "
                       "captures of that glare level (tracking: the same frames): the "
                       "difference method - input, its 95 % paired bootstrap interval "
                       "(1000 resamples of the captures or frames, the pooled metrics "
                       "recomputed on each) and n, the number of paired units. up / down: the "
                       "interval excludes 0 (better / worse; for RMSE lower is better), level: "
                       "it contains 0, n/a: nothing to measure (no labelled object, no "
                       "detection, no stereo pair, fewer than 3 units) -- never a perfect "
                       "score from empty sets."))
    if res.kind != "real":
        b.append(("p", "References of the image columns: `image (PSNR)` and `image (log RMSE)` "
                       "(keys `psnr_db`, `ssim`, `log_rmse`, `residual_glare`) are against "
                       f"{REFERENCES['']}; `image (PSNR vs noise-free)` and `image (log RMSE "
                       "vs noise-free)` (keys `psnr_db_ideal`, `ssim_ideal`, `log_rmse_ideal`) "
                       f"against {REFERENCES['_ideal']}. The shared noise of the first favours "
                       "leaving the input untouched; the second does not."))
    shown = [t for t, _ in tasks
             if any(_trend(c.get(t, "n/a")) != "n/a" for per_m in res.table.values()
                    for c in per_m.values())]
    hidden = [t for t, _ in tasks if t not in shown]
    if hidden:
        b.append(("p", f"Not measurable on this data (all n/a): {', '.join(hidden)}."))
    for level, per_m in res.table.items():
        if not per_m or not shown:
            continue
        b.append(("h", h + 1, f"Glare level: {level}"))
        hdr = ["method"] + shown
        rows = [[m] + [cell_text(per_m[m].get(t, "n/a")) for t in shown] for m in per_m]
        b.append(("table", hdr, rows))
    b.append(("h", h, "Mean scores per glare level"))
    keys = [k for _, k in tasks]
    extra = [k for k in ("ssim", "ssim_ideal", "residual_glare", "od_map_gt", "od_ap50_vehicle",
                         "od_ap50_person", "od_ap50_traffic_sign", "od_ap50_traffic_light",
                         "od_ap50_ref", "od_union_iou_ref", "seg_mask_iou", "motp_gt",
                         "mota_ref", "depth_rmse_ref", "lane_rmse_ref", "lane_points")
             if k not in keys and any(k in a for a in res.by_level)]
    keys = keys + extra
    keys = [k for k in keys if any(k in a for a in res.by_level)]
    levels = [lv for lv in (*GLARE_LEVELS, "real") if any(a["glare_level"] == lv
                                                         for a in res.by_level)]
    hdr = ["glare level", "method", "n", "failed"] + keys
    rows = []
    for lv in levels:
        for m in res.methods:
            for a in res.by_level:
                if a["glare_level"] == lv and a["method"] == m:
                    rows.append([lv, m, str(a["n"]), str(a.get("failed", 0))]
                                + [_with_n(a, k) for k in keys])
    b.append(("table", hdr, rows))
    b.append(("p", "Each value is followed by the count it rests on: captures where it is "
                   "defined (per-capture means), labelled objects (AP), matched objects (OR), "
                   "labelled boxes in the tracked frames (MOTA, IDF1), matches (MOTP)."))
    b.append(("p", "Metrics: " + "; ".join(f"`{k}` = {METRICS[k][3]} "
                                          f"({'higher' if METRICS[k][1] else 'lower'} is better)"
                                          for k in keys) + "."))
    if res.by_exposure:
        b.append(("h", h, "Metrics versus exposure"))
        b.append(("p", "Means over frames and cameras (pooled for AP and MOTA) per exposure; "
                       "one panel per transfer function."))
        for task, ks in _plot_groups(res).items():
            b.append(("p", f"{task}: " + "; ".join(f"`{k}` = {METRICS[k][3]}" for k in ks)))
            b.append(("img", f"{link_prefix}plots/{_slug(task)}.png", task))
    if res.gallery:
        b.append(("h", h, "Gallery"))
        for i, g in enumerate(res.gallery):
            b.append(("p", g["title"]))
            b.append(("img", f"{link_prefix}gallery/{i:02d}.png", g["title"]))
    b.extend(report_spa.blocks(res, link_prefix, h, figures=bool(res.gallery or res.by_exposure)))
    errs = {}
    for r in res.rows:
        if "error" in r:
            errs.setdefault(r["method"], []).append(r)
    if errs:
        b.append(("h", h, "Failures"))
        b.append(("p", "Captures a method refused (its error message); their metrics are left "
                       "out of the means above."))
        b.append(("table", ["method", "failed", "first error (capture)"],
                  [[m, str(len(rs)), f"{rs[0]['error']} ({rs[0]['frame_id']} {rs[0]['camera']} "
                                     f"e{rs[0]['exposure_index']:02d} {rs[0]['tf']})"]
                   for m, rs in errs.items()]))
    if res.timing_ms:
        b.append(("h", h, "Method run time"))
        b.append(("table", ["method", "median ms per image", "n (calls)"],
                  [[m, _fmt(v), str(res.timing_n.get(m, "n/a"))]
                   for m, v in sorted(res.timing_ms.items())]))
    return b


def _with_n(a: dict, k: str) -> str:
    v = _fmt(a.get(k))
    n = a.get(f"n_{k}")
    return v if n is None else f"{v} ({n})"


def _plot_metrics(res: ScoreResult) -> list[str]:
    return [k for k in METRICS
            if any(k in a and a[k] is not None and np.isfinite(a[k]) for a in res.by_exposure)]


def to_markdown(blocks) -> str:
    out = []
    for blk in blocks:
        if blk[0] == "h":
            out.append("#" * blk[1] + " " + blk[2])
        elif blk[0] == "p":
            out.append(blk[1])
        elif blk[0] == "table":
            hdr, rows = blk[1], blk[2]
            out.append("| " + " | ".join(hdr) + " |")
            out.append("|" + "|".join("---" for _ in hdr) + "|")
            out.extend("| " + " | ".join(r) + " |" for r in rows)
        elif blk[0] == "img":
            out.append(f"![{blk[2]}]({blk[1]})")
        out.append("")
    return "\n".join(out)


def to_html(blocks, title: str) -> str:
    import re

    def inline(t):
        t = html.escape(t)
        return re.sub(r"`([^`]+)`", r"<code>\1</code>", t)

    parts = ["<!DOCTYPE html>", "<html><head><meta charset='utf-8'>",
             f"<title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;max-width:1200px;margin:auto}"
             "table{border-collapse:collapse;font-size:90%}td,th{border:1px solid #ccc;"
             "padding:2px 6px}img{max-width:100%}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"]
    for blk in blocks:
        if blk[0] == "h":
            parts.append(f"<h{blk[1]}>{inline(blk[2])}</h{blk[1]}>")
        elif blk[0] == "p":
            parts.append(f"<p>{inline(blk[1])}</p>")
        elif blk[0] == "table":
            parts.append("<table><tr>" + "".join(f"<th>{inline(c)}</th>" for c in blk[1])
                         + "</tr>")
            for r in blk[2]:
                parts.append("<tr>" + "".join(f"<td>{inline(c)}</td>" for c in r) + "</tr>")
            parts.append("</table>")
        elif blk[0] == "img":
            parts.append(f"<p><img src='{html.escape(blk[1])}' alt='{html.escape(blk[2])}'>"
                         "</p>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text.lower()).strip("_")


def _save_fig(fig, path: Path):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    atomic.write_bytes(path, buf.getvalue())


def _plot_groups(res: ScoreResult) -> dict:
    """``{task: [metric, ...]}`` of the metrics with data, in :data:`METRICS` order."""
    groups: dict = {}
    for k in _plot_metrics(res):
        groups.setdefault(METRICS[k][0], []).append(k)
    return groups


def plot_vs_exposure(res: ScoreResult, metrics: list, path: Path, title: str = ""):
    """A grid: one row per metric, one column per transfer function; each panel is the metric
    versus exposure (stops relative to the recommended exposure, else the exposure index), one
    line per method (the unprocessed input dashed black)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tfs = sorted({a["tf"] for a in res.by_exposure})
    has_stops = any(a.get("exposure_stops") is not None for a in res.by_exposure)
    nr, nc = len(metrics), len(tfs)
    fig, axes = plt.subplots(nr, nc, figsize=(3.6 * nc + 1.6, 2.5 * nr + 0.6), squeeze=False)
    for i, metric in enumerate(metrics):
        for j, tf in enumerate(tfs):
            ax = axes[i][j]
            for m in res.methods:
                pts = sorted((a["exposure_index"], a.get("exposure_stops"), a.get(metric))
                             for a in res.by_exposure if a["tf"] == tf and a["method"] == m)
                xs = [st if st is not None and np.isfinite(st) else ei for ei, st, _ in pts]
                ys = np.asarray([v if v is not None else np.nan for *_, v in pts], float)
                ys[np.isinf(ys)] = np.nan  # e.g. PSNR of an exact output
                if not np.isfinite(ys).any():
                    continue
                style = dict(color="k", lw=1.5, ls="--", zorder=10) if m == BASELINE else {}
                ax.plot(xs, ys, marker="o", ms=3, label=m, **style)
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            if i == 0:
                ax.set_title(f"tf = {tf}", fontsize=9)
            if j == 0:
                ax.set_ylabel(metric, fontsize=8)
            if i == nr - 1:
                ax.set_xlabel("exposure (stops vs recommended)" if has_stops
                              else "exposure index", fontsize=8)
    handles, labels = [], []
    for ax in axes.ravel():
        for hd, lb in zip(*ax.get_legend_handles_labels()):
            if lb not in labels:
                handles.append(hd)
                labels.append(lb)
    if handles:
        fig.legend(handles, labels, loc="center right", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.subplots_adjust(left=0.1, right=1 - 1.5 / (3.6 * nc + 1.6), bottom=0.12 / nr ** 0.5,
                        top=1 - 0.25 / nr, hspace=0.35, wspace=0.3)
    _save_fig(fig, path)
    plt.close(fig)


def gallery_figure(item: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ims = item["images"]
    n = len(ims)
    cols = min(4, n)
    rows = int(math.ceil(n / cols))
    h, w = ims[0][1].shape[:2]
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * cols * h / w * rows / cols
                                                  + 0.4 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (label, im) in zip(axes.ravel(), ims):
        ax.imshow(np.clip(np.asarray(im, np.float32), 0, 1), interpolation="nearest")
        ax.set_title(label, fontsize=8)
    fig.suptitle(item["title"], fontsize=8)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=0.9, wspace=0.05, hspace=0.2)
    _save_fig(fig, path)
    plt.close(fig)


def write_report(res: ScoreResult, out_dir, title: str | None = None,
                 figures: bool = True) -> dict:
    """Write ``report.md``, ``report.html``, ``results.json``, ``plots/``, ``gallery/`` under
    ``out_dir`` (``figures=False``: no plots or gallery, the tables only); returns the paths
    written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    title = title or ("deglare score: real photos" if res.kind == "real"
                      else "deglare score: glare reduction on paired captures")
    shown = res if figures else _without_figures(res)
    paths = {}
    if shown.by_exposure:
        for task, ks in _plot_groups(shown).items():
            p = out / "plots" / f"{_slug(task)}.png"
            plot_vs_exposure(shown, ks, p, title=task)
            paths[f"plot:{task}"] = p
    for i, g in enumerate(shown.gallery):
        p = out / "gallery" / f"{i:02d}.png"
        gallery_figure(g, p)
        paths[f"gallery:{i}"] = p
    if figures:
        paths.update(report_spa.write_figures(shown, out))
    blocks = _blocks(shown)
    atomic.write_text(out / "report.md", f"# {title}\n\n" + to_markdown(blocks))
    atomic.write_text(out / "report.html", to_html(blocks, title))
    atomic.write_json(out / "results.json", res.to_json())
    paths.update(markdown=out / "report.md", html=out / "report.html",
                 json=out / "results.json")
    if hasattr(res, "timing_json"):
        atomic.write_json(out / "timing.json", res.timing_json())
        paths["timing"] = out / "timing.json"
    return paths


def _without_figures(res: ScoreResult) -> ScoreResult:
    import dataclasses

    return dataclasses.replace(res, by_exposure=[], gallery=[],
                               notes=res.notes + ["figures not written (--no-figures)"],
                               rows=res.rows)


def markdown_section(res: ScoreResult, out_dir, link_prefix: str = "", heading: int = 2) -> str:
    """A Markdown section (for another report, e.g. ``simgen demo``) with the summary table,
    the mean scores, links to the plots and gallery (paths prefixed by ``link_prefix``)."""
    body = to_markdown(_blocks(res, link_prefix=link_prefix, heading=heading + 1))
    return ("#" * heading + " deglare stress test: every method across the exposure sweep\n\n"
            + body + f"\nFull report: [{link_prefix}report.md]({link_prefix}report.md)\n")
