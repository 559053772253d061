"""``simgen demo [--out DIR] [--json]``: the main job (see :mod:`simgen.demo.run`)."""

from __future__ import annotations

import json


def register(subparsers) -> None:
    from simgen.demo.run import DEFAULT_OUT, DEFAULT_RECIPE

    p = subparsers.add_parser(
        "demo", help="render a small tunnel and night-road set and write a report",
        description="Generate datasets/demo.toml (tunnel and night road, exposure sweeps through "
                    "two camera profiles) into OUT/dataset, verify it and write a report "
                    "(contact sheet PNG, sweep plot, Markdown and HTML) into OUT.")
    p.add_argument("--out", default=str(DEFAULT_OUT), help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--recipe", default=str(DEFAULT_RECIPE),
                   help="dataset recipe (default datasets/demo.toml)")
    p.add_argument("--workers", type=int, default=1, help="frame workers (> 1: Ray)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    from simgen.demo.run import run_demo

    s = run_demo(args.out, args.recipe, workers=args.workers,
                 progress=False if args.no_progress else None)
    if args.json:
        print(json.dumps(s, indent=2))
    else:
        print(f"demo: {s['frames']} frames, {s['captures']} captures in {s['seconds']:.1f} s; "
              f"dataset verified ({s['files']} files)")
        print(f"report: {s['report_html']} (and {s['report_md']}), contact sheet: "
              f"{s['contact_sheet']}")
    return 0
