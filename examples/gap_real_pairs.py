"""Diagnose every real photo pair of ``../shared/data/real/flare7kpp_fork_pairs`` (or ``--pairs``)
with ``simgen gap pair``'s robust path (:mod:`simgen.gap.photo`: registration, tone curve,
scene change, measured processing floor) and print the per-pair table: verdict, held-out
explained share (once the tone nuisance and scene changes are set aside) and scene-change area.

    python examples/gap_real_pairs.py [--pairs DIR] [--width 200] [--limit N] [--json OUT.json]
        [--lines | --no-lines] [--stack | --no-stack] [--second-split | --no-second-split] [--blind-only]
        [--reentry | --no-reentry]
        [--bright-sources N] [--line-owners | --no-line-owners]
        [--frame-lines | --no-frame-lines] [--wide-select | --no-wide-select]
        [--per-spike-width | --no-per-spike-width] [--only 20.jpg,44.jpg]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from simgen.gap.pairs import diagnose_pair, read_pairs
from simgen.io.atomic import write_json

PAIRS = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "real" / \
    "flare7kpp_fork_pairs"


# the rule switches: (flag, module of simgen.gap, attribute, help with, help without or None)
SWITCHES = (
    ("lines", "streaks", "LINE_DETECT", "add the thin-line directions (simgen.gap.lines) to the "
     "starburst's candidates (streaks.LINE_DETECT, the default)",
     "without them (the run before simgen.gap.lines)"),
    ("stack", "lines", "STACK_DETECT", "add the stacked (parallel) lines beside each thin line as "
     "candidates (simgen.gap.lines.STACK_DETECT, the default)", "without them"),
    ("second-split", "streaks", "SECOND_SPLIT", "a spike may also pass the selection on the "
     "second split of the fit tiles if it is a line (streaks.SECOND_SPLIT, the default)",
     "the first split only (the rule before)"),
    ("blind-only", "streaks", "BLIND_ONLY", "the second split admits a spike only where the "
     "first split is blind to it (streaks.BLIND_ONLY; off by default)", None),
    ("reentry", "streaks", "REENTRY", "offer the candidates again that a spike dropped by the "
     "backward elimination had pushed out (streaks.REENTRY, the default)",
     "one pass of selection and elimination (the rule before)"),
    ("line-owners", "emitters", "LINE_OWNERS", "hand a candidate line through two sources to "
     "the one it brightens towards (simgen.gap.emitters.LINE_OWNERS)",
     "without (the rule before)"),
    ("wide-select", "streaks", "WIDE_SELECT", "wide candidates also selected on the part of the "
     "excess that keeps them (streaks.WIDE_SELECT; off by default)", "on the thin part only (the default)"),
    ("per-spike-width", "streaks", "PER_SPIKE_WIDTH", "each kept spike may take its own width "
     "(streaks.PER_SPIKE_WIDTH, the default)", "one width for all spikes (the rule before)"),
    ("frame-lines", "lines", "FRAME_LINES", "add an emitter for each straight line of the frame "
     "that no candidate covers (simgen.gap.lines.FRAME_LINES; off by default)",
     "without them (the default)"),
)


def _one(job) -> dict:
    flare, clear, width, cands, settings = job
    import importlib

    for (mod, attr), value in settings.items():  # in this worker process
        setattr(importlib.import_module(f"simgen.gap.{mod}"), attr, value)
    _, rep = diagnose_pair(flare, clear, width, cands)
    v = rep["verdict"]
    return {"pair": f"{flare.name} / {clear.name}", "verdict": v["kind"],
            "effects": v.get("effects") or [], "explained_test": v["explained_test"],
            "scene_change_area": rep["scene_change"]["area_fraction"], "text": v["text"]}


def _print(row: dict) -> None:
    print(f"| {row['pair']} | {row['verdict']} {' + '.join(row['effects'])} | "
          f"{row['explained_test']:.2f} | {100 * row['scene_change_area']:.1f} % |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pairs", default=str(PAIRS))
    ap.add_argument("--width", type=int, default=200)
    ap.add_argument("--limit", type=int, default=0, help="first N pairs only (0: all)")
    ap.add_argument("--candidates", default="starburst,extra_glare,ghosts")
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--json", help="write the table as JSON here")
    for flag, mod, attr, on, off in SWITCHES:
        ap.add_argument(f"--{flag}", dest=f"{mod}.{attr}", action="store_true", default=None,
                        help=on)
        if off:
            ap.add_argument(f"--no-{flag}", dest=f"{mod}.{attr}", action="store_false", help=off)
    ap.add_argument("--bright-sources", dest="emitters.BRIGHT_SOURCES", type=int, default=None,
                    metavar="N",
                    help="free emitters offered to this many brightest (largest) clipped "
                         "regions besides the sharpest (simgen.gap.emitters.BRIGHT_SOURCES; "
                         "0: the rule before)")
    ap.add_argument("--only", default="", help="comma-separated flare names only (e.g. 20.jpg)")
    a = ap.parse_args(argv)
    pairs = read_pairs(a.pairs)[: a.limit or None]
    if a.only:
        names = set(a.only.split(","))
        pairs = [(f, c) for f, c in pairs if f.name in names]
    cands = [c for c in a.candidates.split(",") if c]
    rows = []
    print("| pair | verdict | explained (held-out) | scene change |\n|---|---|---|---|")
    settings = {tuple(k.split(".")): v for k, v in vars(a).items() if "." in k and v is not None}
    jobs = [(f, c, a.width, cands, settings) for f, c in pairs]
    if a.workers > 1:
        from multiprocessing import Pool

        with Pool(a.workers) as pool:
            results = pool.imap(_one, jobs)
            for row in results:
                rows.append(row)
                _print(row)
    else:
        for job in jobs:
            rows.append(_one(job))
            _print(rows[-1])
    star = [any("starburst" in e for e in r["effects"]) for r in rows]
    summary = {"pairs": len(rows), "starburst_share": float(np.mean(star)) if rows else None,
               "median_explained": float(np.median([r["explained_test"] for r in rows]))
               if rows else None}
    print(json.dumps(summary))
    if a.json:
        write_json(a.json, {"summary": summary, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
