"""The report's section on spa's working (issue 9): per scored capture, the dark points and the
stray-light estimate used, the saturated components classed as glare sources or clipped
surfaces, the estimated against the true integrated radiance (where the dataset knows it) and
the solver status per channel; a scatter of estimated against true radiance over every
component; an overlay figure per gallery capture. The numbers come from each spa row's
``spa_working`` (:func:`deglare.methods.spa.working.collect`); the overlays from the gallery
items' :class:`~deglare.methods.spa.working.Working`. All figures are written atomically.
"""

from __future__ import annotations

import io
import textwrap
from pathlib import Path

import numpy as np

from simgen.io import atomic

RADIANCE_PLOT = "plots/spa_radiance.png"
MAX_COMPONENT_ROWS = 12  # per gallery capture, the brightest true components


def _captures(res) -> list[dict]:
    """One spa row per linear capture (the working does not depend on the transfer function)."""
    seen, out = set(), []
    for r in res.rows:
        w = r.get("spa_working")
        key = (r["frame_id"], r["camera"], r["exposure_index"])
        if r.get("method") == "spa" and isinstance(w, dict) and key not in seen:
            seen.add(key)
            out.append(r)
    return out


def _g(v, fmt="{:.3g}"):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    return fmt.format(v)


def _per_ch(chs, key, fmt="{:.2f}"):
    return " / ".join(_g(c.get(key), fmt) if c.get("saturated_px") else "-" for c in chs)


def _ratio_cell(part) -> str:
    if not part or not part.get("n"):
        return "n/a (n=0)"
    return f"{_g(part['median_ratio'])} (n={part['n']})"


def capture_table(res) -> tuple[list, list]:
    """(header, rows) of the per-capture working table."""
    hdr = ["capture", "level", "clipped %", "dark points", "scene share at D (true, R/G/B)",
           "spa's prior-outlier share (R/G/B)", "sources / surfaces (R, G, B)",
           "solver (R, G, B)", "max violation", "est / true: true sources (median)",
           "est / true: classed sources", "est / true: classed surfaces",
           "true src as src / as surf; surf as src / as surf", "sum est / sum true"]
    rows = []
    for r in _captures(res):
        w = r["spa_working"]
        cap = f"{r['frame_id']} {r['camera']} e{r['exposure_index']:02d}"
        clipped = _g(100 * w.get("saturated_fraction", float("nan")), "{:.1f}")
        chs = w.get("channels") or []
        if not chs:
            rows.append([cap, r["glare_level"], clipped, "-", "-", "-", "-",
                         w.get("note", "no source estimate"), "-", "-", "-", "-", "-", "-"])
            continue
        live = [c for c in chs if c.get("saturated_px")]
        rad = w.get("radiance") or {}
        conf = rad.get("confusion")
        conf_t = ("n/a" if not conf else
                  f"{conf['source_as_source']} / {conf['source_as_surface']}; "
                  f"{conf['surface_as_source']} / {conf['surface_as_surface']}")
        rows.append([
            cap, r["glare_level"], clipped, str(w.get("dark_points", "n/a")),
            _per_ch(chs, "dark_scene_share_true"), _per_ch(chs, "prior_outlier_share"),
            ", ".join(f"{c.get('sources')}/{c.get('surfaces')}" if c.get("saturated_px")
                      else "-" for c in chs),
            ", ".join(str(c.get("solver")) if c.get("saturated_px") else "-" for c in chs),
            _g(max((c.get("max_violation") or 0.0) for c in live) if live else None),
            _ratio_cell(rad.get("true_source")), _ratio_cell(rad.get("classed_source")),
            _ratio_cell(rad.get("classed_surface")), conf_t, _g(rad.get("total_ratio"))])
    return hdr, rows


def blocks(res, link_prefix: str = "", heading: int = 2, figures: bool = True) -> list:
    """The section's report blocks (see :func:`deglare.report._blocks`); empty without spa."""
    caps = _captures(res)
    if not caps:
        return []
    h = heading
    b = [("h", h, "spa's working"),
         ("p", "Per scored capture (one row per frame, camera and exposure: spa runs before the "
               "transfer function). `dark points`: the number of dark pixels D spa used (step 1, "
               "dark channel prior). `scene share at D (true)`: g(0) x the sum over D of the noise-"
               "free glare-free reference / the sum of the capture, per channel: the share of the "
               "light at D that is the scene's own, not stray light (0 when the prior holds; noise "
               "can take it above 1 in dark channels). `prior-outlier share`: spa's own measure, the"
               " share of D whose light its fit leaves to the scene. `sources / surfaces`: saturated"
               " components classed as glare sources / clipped surfaces (held at s / g(0)). `est / "
               "true`: estimated / true integrated radiance of a component (true: the renders "
               "through the camera profile, unclipped, summed over the component's footprint); a "
               "component is truly a source when its true radiance is at least 2 x its clip-level "
               "content |F| s / g(0), spa's own criterion. `solver`: the status of each channel's "
               "constrained solve; `max violation`: its largest scaled constraint violation.")]
    estimates = sorted({c.get("stray_estimate") for r in caps
                        for c in r["spa_working"].get("channels") or [] if c.get("saturated_px")}
                       - {None})
    if estimates:
        b.append(("p", "Stray-light estimate used: " + "; ".join(f"`{e}`" for e in estimates)
                  + "."))
    hdr, rows = capture_table(res)
    b.append(("table", hdr, rows))
    if figures and any(d.get("ratio") is not None for r in caps
                       for d in r["spa_working"].get("components") or []):
        b.append(("p", "Left: estimated against true integrated radiance of every saturated "
                       "component of every capture (log-log; the diagonal is exact; colour: "
                       "spa's class, marker: the true class). Right: the distribution of "
                       "estimated / true over the true sources, its median and the +-25 % "
                       "band of issue 9's acceptance rule."))
        b.append(("img", f"{link_prefix}{RADIANCE_PLOT}", "spa: estimated vs true radiance"))
    for i, g in enumerate(getattr(res, "gallery", []) or []):
        wk = g.get("spa_working")
        if wk is None:
            continue
        b.append(("h", h + 1, f"spa's working: {g['title']}"))
        if figures:
            b.append(("img", f"{link_prefix}gallery/spa_{i:02d}.png", f"spa working {i}"))
        comps = [d for d in wk.components if d.get("true") is not None]
        comps = sorted(comps, key=lambda d: -d["true"])[:MAX_COMPONENT_ROWS]
        if comps:
            b.append(("p", f"The {len(comps)} brightest (true) saturated components."))
            b.append(("table", ["channel", "centroid (y, x)", "area px", "class", "true class",
                                "estimated", "true", "est / true", "clip content"],
                      [[str(d["channel"]), f"{d['centroid_yx'][0]:.0f}, "
                        f"{d['centroid_yx'][1]:.0f}", str(d["area_px"]), d["class"],
                        d.get("true_class", "n/a"), _g(d["estimated"]), _g(d["true"]),
                        _g(d.get("ratio")), _g(d["clip_content"])] for d in comps]))
    return b


def _save(fig, path: Path):
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    atomic.write_bytes(path, buf.getvalue())


def write_figures(res, out_dir) -> dict:
    """The radiance scatter and one overlay per gallery capture with spa's working; returns the
    paths written."""
    out = Path(out_dir)
    paths = {}
    comps = [d for r in _captures(res) for d in r["spa_working"].get("components") or []
             if d.get("ratio") is not None]
    if comps:
        p = out / RADIANCE_PLOT
        radiance_plot(comps, p)
        paths["plot:spa_radiance"] = p
    for i, g in enumerate(getattr(res, "gallery", []) or []):
        if g.get("spa_working") is not None:
            p = out / "gallery" / f"spa_{i:02d}.png"
            overlay_figure(g, p)
            paths[f"gallery:spa_{i}"] = p
    return paths


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _scatter(ax, comps):
    colour = {"source": "tab:red", "surface": "tab:blue"}
    marker = {"source": "o", "surface": "s"}
    lo, hi = np.inf, 0.0
    for cls in ("source", "surface"):
        for tc in ("source", "surface"):
            ds = [d for d in comps if d["class"] == cls and d.get("true_class") == tc]
            if not ds:
                continue
            t = np.asarray([d["true"] for d in ds])
            e = np.maximum(np.asarray([d["estimated"] for d in ds]), 1e-30)
            ax.scatter(t, e, s=12, c=colour[cls], marker=marker[tc], alpha=0.6,
                       label=f"classed {cls}, truly {tc} ({len(ds)})")
            lo, hi = min(lo, t.min(), e.min()), max(hi, t.max(), e.max())
    if np.isfinite(lo) and hi > 0:
        lo = max(lo, hi * 1e-8)
        ax.plot([lo, hi], [lo, hi], "k--", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("true integrated radiance (DN x px)", fontsize=8)
    ax.set_ylabel("spa's estimate (DN x px)", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6)


def radiance_plot(comps: list, path: Path):
    """Scatter of estimated vs true radiance; histogram of ``est / true`` of the true sources
    (issue 9's acceptance: within 25 % median), with the median and the +-25 % band."""
    plt = _plt()
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    _scatter(ax, comps)
    ax.set_title("spa: estimated vs true radiance of the saturated components", fontsize=9)
    r = np.asarray([d["ratio"] for d in comps if d.get("true_class") == "source"], float)
    r = r[np.isfinite(r) & (r > 0)]
    if r.size:
        lr = np.log10(r)
        ax2.hist(lr, bins=min(40, max(5, r.size // 3)), color="tab:red", alpha=0.7)
        med = float(np.median(r))
        ax2.axvline(np.log10(med), color="k", lw=1.5, label=f"median {med:.3g}")
        ax2.axvspan(np.log10(0.75), np.log10(1.25), color="tab:green", alpha=0.2,
                    label="within 25 %")
        ax2.legend(fontsize=7)
    ax2.set_xlabel("log10(estimated / true), true sources", fontsize=8)
    ax2.set_ylabel("components", fontsize=8)
    ax2.tick_params(labelsize=7)
    ax2.set_title(f"true sources (n = {r.size}): est / true", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def overlay_figure(item: dict, path: Path):
    """Input with the dark points; the components classed as sources (red) or surfaces (blue);
    this capture's estimated vs true radiance; the solver status per channel."""
    plt = _plt()
    wk = item["spa_working"]
    img = np.clip(np.asarray(item["images"][0][1], np.float32), 0, 1)
    fig, axes = plt.subplots(1, 3, figsize=(14, 5.0))
    dy, dx = wk.dark_yx
    ax = axes[0]
    ax.imshow(img, interpolation="nearest")
    ax.scatter(dx, dy, s=6, c="cyan", marker="+", linewidths=0.6)
    chs = [c for c in wk.summary.get("channels") or [] if c.get("saturated_px")]
    est = chs[0].get("stray_estimate", "") if chs else wk.summary.get("note", "")
    ax.set_title(f"input and the {dy.size} dark points D (+)\n"
                 + "\n".join(textwrap.wrap(f"stray light: {est}", 60)), fontsize=7)
    ax = axes[1]
    grey = img.mean(axis=2)
    ov = np.repeat(grey[:, :, None] * 0.6, 3, axis=2)
    cls = wk.classes if wk.classes is not None else np.zeros(grey.shape, np.int8)
    ov[cls == 1] = (0.15, 0.35, 1.0)
    ov[cls == 2] = (1.0, 0.15, 0.1)
    ax.imshow(ov, interpolation="nearest")
    n_src = sum(c.get("sources") or 0 for c in chs)
    n_surf = sum(c.get("surfaces") or 0 for c in chs)
    ax.set_title(f"clipped components: sources (red) vs surfaces (blue)\n"
                 f"{n_src} sources, {n_surf} surfaces over the channels", fontsize=7)
    for a in axes[:2]:
        a.axis("off")
    comps = [d for d in wk.components if d.get("ratio") is not None]
    ax = axes[2]
    if comps:
        _scatter(ax, comps)
    else:
        ax.axis("off")
        ax.text(0.5, 0.5, "no true radiance known", ha="center", va="center", fontsize=8)
    status = "\n".join(f"solver ch {c['channel']}: {c.get('solver')}, {c.get('iterations')} "
                        f"iterations, max violation {_g(c.get('max_violation'))}" for c in chs)
    ax.set_title(f"estimated vs true radiance\n{status or 'solver not run'}", fontsize=7)
    fig.suptitle(item["title"], fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
