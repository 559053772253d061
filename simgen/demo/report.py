"""Report building blocks: contact sheets (PNG), label overlays, sweep plots (matplotlib),
Markdown tables and a small Markdown -> HTML converter (no extra dependency).

Images handed in are encoded RGB (uint8, or float in [0, 1]); everything written goes through
:mod:`simgen.io.atomic` (PNG via OpenCV, deterministic bytes).
"""

from __future__ import annotations

import html
import math
import re
from pathlib import Path

import numpy as np

from simgen.io import atomic
from simgen.io.png import write_png

# BGR-free RGB colours per class name (others cycle through PALETTE)
CLASS_COLOURS = {
    "car": (255, 80, 80), "bus": (255, 170, 0), "truck": (255, 230, 0),
    "person": (0, 220, 255), "traffic light": (0, 255, 120), "traffic sign": (180, 120, 255),
    "tail light": (255, 0, 180), "street lamp": (255, 255, 255),
}
PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
           (145, 30, 180), (70, 240, 240), (240, 50, 230)]
LANE_COLOUR = (0, 255, 0)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Encoded image (uint8, uint16 codes or float in [0, 1]) -> uint8 RGB (H x W x 3)."""
    a = np.asarray(image)
    if a.dtype == np.uint8:
        out = a
    elif a.dtype == np.uint16:
        out = (a.astype(np.float64) / 65535.0 * 255.0 + 0.5).astype(np.uint8)
    else:
        out = (np.clip(np.nan_to_num(a.astype(np.float64)), 0, 1) * 255.0 + 0.5).astype(np.uint8)
    if out.ndim == 2:
        out = np.repeat(out[:, :, None], 3, axis=2)
    return np.ascontiguousarray(out[:, :, :3])


def class_colour(name: str, class_id: int = 0) -> tuple:
    return CLASS_COLOURS.get(name, PALETTE[class_id % len(PALETTE)])


def overlay_labels(image: np.ndarray, objects: list, lanes: list, classes: dict,
                   thickness: int = 1, text: bool = True) -> np.ndarray:
    """Draw COCO boxes (``bbox = [x, y, w, h]`` whole-pixel extents), class names and lane
    polylines on a copy of ``image`` (uint8 RGB)."""
    import cv2

    img = to_uint8(image).copy()
    for lane in lanes:
        pts = np.asarray(lane.get("points", []), np.float64)
        if len(pts) >= 2:
            cv2.polylines(img, [np.rint(pts).astype(np.int32).reshape(-1, 1, 2)], False,
                          LANE_COLOUR, thickness, cv2.LINE_AA)
    for o in objects:
        x, y, w, h = (float(v) for v in o["bbox"])
        cid = int(o.get("category_id", o.get("class_id", 0)))
        name = classes.get(cid, str(cid))
        col = class_colour(name, cid)
        p0 = (int(round(x)), int(round(y)))
        p1 = (int(round(x + w - 1)), int(round(y + h - 1)))
        cv2.rectangle(img, p0, p1, col, thickness)
        if text and w * h >= 30:
            cv2.putText(img, name, (p0[0], max(p0[1] - 2, 8)), cv2.FONT_HERSHEY_SIMPLEX, 0.3,
                        col, 1, cv2.LINE_AA)
    return img


def _fit(img: np.ndarray, width: int) -> np.ndarray:
    import cv2

    h, w = img.shape[:2]
    if w == width:
        return img
    height = max(1, int(round(h * width / w)))
    interp = cv2.INTER_AREA if width < w else cv2.INTER_NEAREST
    return cv2.resize(img, (width, height), interpolation=interp)


def contact_sheet(rows: list, columns: list, tile_width: int = 320, row_labels=None,
                  pad: int = 4, header_px: int = 18) -> np.ndarray:
    """Grid of images (uint8 RGB): ``rows`` is a list of lists of images (one per column),
    ``columns`` the column titles, ``row_labels`` one caption per row (drawn over its first
    tile). Returns the sheet as uint8 RGB."""
    import cv2

    tiles = [[_fit(to_uint8(im), tile_width) for im in row] for row in rows]
    th = max(t.shape[0] for row in tiles for t in row)
    n_cols = len(columns)
    W = pad + n_cols * (tile_width + pad)
    H = header_px + pad + len(rows) * (th + pad)
    sheet = np.full((H, W, 3), 24, np.uint8)
    for j, title in enumerate(columns):
        cv2.putText(sheet, title, (pad + j * (tile_width + pad), header_px - 5),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (235, 235, 235), 1, cv2.LINE_AA)
    for i, row in enumerate(tiles):
        y = header_px + pad + i * (th + pad)
        for j, t in enumerate(row):
            x = pad + j * (tile_width + pad)
            sheet[y:y + t.shape[0], x:x + t.shape[1]] = t
        if row_labels:
            label = row_labels[i]
            (tw, tht), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.38, 1)
            cv2.rectangle(sheet, (pad, y), (pad + tw + 4, y + tht + 6), (0, 0, 0), -1)
            cv2.putText(sheet, label, (pad + 2, y + tht + 2), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                        (255, 255, 0), 1, cv2.LINE_AA)
    return sheet


def save_contact_sheet(path, rows, columns, **kw) -> Path:
    return write_png(path, contact_sheet(rows, columns, **kw))


def glare_map(glare_dn: np.ndarray, lo_dn: float, hi_dn: float, bar_px: int = 14) -> np.ndarray:
    """The glare alone (``glare - glare-free`` linear DN, H x W, luminance-weighted) as a
    log-scale colour map (viridis) from ``lo_dn`` to ``hi_dn``, with a colour bar along the
    bottom labelled in DN at each decade (uint8 RGB, H x W x 3)."""
    import cv2
    from matplotlib import colormaps

    lo, hi = math.log10(lo_dn), math.log10(hi_dn)
    v = np.log10(np.clip(np.asarray(glare_dn, np.float64), lo_dn, hi_dn))
    t = (v - lo) / (hi - lo)
    cmap = colormaps["viridis"]
    img = (cmap(t)[..., :3] * 255.0 + 0.5).astype(np.uint8)
    h, w = img.shape[:2]
    bar_px = min(bar_px, max(4, h // 6))
    ramp = (cmap(np.linspace(0.0, 1.0, w))[:, :3] * 255.0 + 0.5).astype(np.uint8)
    img[h - bar_px:] = ramp[None, :, :]
    for dec in range(math.ceil(lo), math.floor(hi) + 1):
        x = int(round((dec - lo) / (hi - lo) * (w - 1)))
        img[h - bar_px:h - bar_px // 2, max(0, x - 0):x + 1] = 255
        cv2.putText(img, f"1e{dec}", (min(max(0, x + 2), w - 24), h - 3),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.28, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def radial_profile(image: np.ndarray, centre_yx, bin_px: float = 1.0) -> tuple:
    """Mean of ``image`` (H x W) in rings of width ``bin_px`` around ``centre_yx``: returns
    ``(r, mean)`` with ``r`` the ring centres in pixels (rings without pixels are dropped)."""
    h, w = image.shape
    yy, xx = np.indices((h, w))
    r = np.hypot(yy - centre_yx[0], xx - centre_yx[1])
    idx = (r / bin_px).astype(int)
    n = np.bincount(idx.ravel())
    total = np.bincount(idx.ravel(), weights=np.asarray(image, np.float64).ravel())
    keep = n > 0
    rings = (np.arange(n.size) + 0.5) * bin_px
    return rings[keep], total[keep] / n[keep]


def plot_radial_profiles(series: dict, path, title: str = "") -> Path:
    """Radial profiles of the glare around the brightest source: ``series`` maps a label to
    ``(r_px, glare_dn)``; log-log axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name, (r, g) in series.items():
        ok = g > 0
        ax.loglog(r[ok], g[ok], label=name)
    ax.set_xlabel("distance from the brightest source (px)")
    ax.set_ylabel("glare (glare - glare-free), DN")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    return save_figure(fig, path)


def save_figure(fig, path) -> Path:
    """Save a matplotlib figure as PNG atomically, without time-stamped metadata."""
    path = Path(path)
    with atomic.atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100, metadata={"Software": None})
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def plot_sweeps(series: dict, path, title: str = "", thresholds: dict | None = None) -> Path:
    """Saturated fraction and glare energy versus exposure (stops from the recommended one).

    ``series``: ``{label: {"stops": [...], "saturated_fraction": [...], "glare_energy": [...]}}``;
    ``thresholds``: the glare-level thresholds (``simgen.dataset.generate.DEFAULT_GLARE_LEVELS`` keys),
    drawn as dotted lines.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for label, s in series.items():
        axes[0].plot(s["stops"], np.maximum(np.asarray(s["saturated_fraction"]), 1e-6), "o-",
                     label=label, ms=3)
        axes[1].plot(s["stops"], np.maximum(np.asarray(s["glare_energy"]), 1e-4), "o-",
                     label=label, ms=3)
    for ax, q in zip(axes, ("saturated_fraction", "glare_energy")):
        ax.set_yscale("log")
        for level, style in (("moderate", ":"), ("high", "--")):
            v = (thresholds or {}).get(f"{level}_{q}")
            if v:
                ax.axhline(v, color="k", lw=0.8, ls=style, alpha=0.6)
                ax.text(ax.get_xlim()[0], v, f" {level}", fontsize=7, va="bottom")
    axes[0].set_ylabel("saturated pixel fraction (floor 1e-6)")
    axes[1].set_ylabel("glare energy E (noise-free DN, floor 1e-4)")
    for ax in axes:
        ax.set_xlabel("exposure, stops from the recommended exposure")
        ax.axvline(0.0, color="grey", lw=0.8, ls="--")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


def md_table(headers: list, rows: list) -> str:
    """A GitHub-flavoured Markdown pipe table."""
    def cell(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v).replace("|", "\\|")

    out = ["| " + " | ".join(cell(h) for h in headers) + " |",
           "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


_INLINE = [
    (re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)"), r'<img alt="\1" src="\2">'),
    (re.compile(r"\[([^\]]+)\]\(([^)\s]+)\)"), r'<a href="\2">\1</a>'),
    (re.compile(r"\*\*([^*]+)\*\*"), r"<strong>\1</strong>"),
    (re.compile(r"(?<![\w*])\*([^*\s][^*]*)\*(?![\w*])"), r"<em>\1</em>"),
]


def _inline(text: str) -> str:
    parts = re.split(r"(`[^`]*`)", text)
    out = []
    for p in parts:
        if p.startswith("`") and p.endswith("`") and len(p) >= 2:
            out.append(f"<code>{html.escape(p[1:-1])}</code>")
            continue
        s = html.escape(p, quote=False)
        for rx, rep in _INLINE:
            s = rx.sub(rep, s)
        out.append(s)
    return "".join(out)


def markdown_to_html(md: str, title: str = "report") -> str:
    """Convert the Markdown subset the reports use (ATX headings, paragraphs, pipe tables,
    bullet/numbered lists, fenced code, images, links, bold/italic/code spans) to a standalone
    HTML page."""
    lines = md.splitlines()
    out, i = [], 0
    para: list = []

    def flush():
        if para:
            out.append("<p>" + _inline(" ".join(para)) + "</p>")
            para.clear()

    while i < len(lines):
        line = lines[i]
        s = line.strip()
        if s.startswith("```"):
            flush()
            j = i + 1
            block = []
            while j < len(lines) and not lines[j].strip().startswith("```"):
                block.append(lines[j])
                j += 1
            out.append("<pre><code>" + html.escape("\n".join(block)) + "</code></pre>")
            i = j + 1
            continue
        m = re.match(r"^(#{1,6})\s+(.*)$", s)
        if m:
            flush()
            n = len(m.group(1))
            out.append(f"<h{n}>{_inline(m.group(2))}</h{n}>")
            i += 1
            continue
        if s.startswith("|") and i + 1 < len(lines) and re.match(r"^\|?\s*:?-{3,}", lines[i + 1]
                                                                   .strip()):
            flush()
            rows = []
            while i < len(lines) and lines[i].strip().startswith("|"):
                rows.append(lines[i].strip())
                i += 1

            def cells(r):
                r = r.strip().strip("|")
                return [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", r)]

            head, body = cells(rows[0]), [cells(r) for r in rows[2:]]
            t = ["<table>", "<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>"]
            t += ["<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in body]
            out.append("\n".join(t + ["</table>"]))
            continue
        if re.match(r"^([-*]|\d+\.)\s+", s):
            flush()
            ordered = bool(re.match(r"^\d+\.", s))
            tag = "ol" if ordered else "ul"
            items = []
            while i < len(lines) and re.match(r"^([-*]|\d+\.)\s+", lines[i].strip()):
                items.append(re.sub(r"^([-*]|\d+\.)\s+", "", lines[i].strip()))
                i += 1
                while (i < len(lines) and lines[i].startswith("  ") and lines[i].strip()
                       and not re.match(r"^([-*]|\d+\.)\s+", lines[i].strip())):
                    items[-1] += " " + lines[i].strip()
                    i += 1
            out.append(f"<{tag}>" + "".join(f"<li>{_inline(t)}</li>" for t in items)
                       + f"</{tag}>")
            continue
        if not s:
            flush()
        else:
            para.append(s)
        i += 1
    flush()
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;"
             "line-height:1.45}table{border-collapse:collapse;margin:1em 0;font-size:90%}"
             "td,th{border:1px solid #bbb;padding:3px 7px;text-align:right}th{background:#eee}"
             "img{max-width:100%}code{background:#f3f3f3;padding:0 3px}pre{background:#f3f3f3;"
             "padding:.6em;overflow:auto}")
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>"
            + html.escape(title) + f"</title><style>{style}</style></head><body>\n"
            + "\n".join(out) + "\n</body></html>\n")


def write_report(md: str, md_path, html_path=None, title: str = "report") -> tuple:
    """Write the Markdown and its HTML rendering (atomic)."""
    md_path = Path(md_path)
    atomic.write_text(md_path, md)
    html_path = Path(html_path) if html_path else md_path.with_suffix(".html")
    atomic.write_text(html_path, markdown_to_html(md, title))
    return md_path, html_path
