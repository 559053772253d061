"""``simgen generate RECIPE.toml --out DIR`` and ``simgen verify DIR``."""

from __future__ import annotations

import json
import sys

from simgen.cli.options import add_ray_arguments


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "generate", help="generate a paired glare dataset from a recipe",
        description="Render a dataset recipe (datasets/*.toml): light groups, exact labels and "
                    "camera captures (glare, glare-free, uniform-light ground truth, linear raw) "
                    "over exposure sweeps, with manifest.json.")
    p.add_argument("recipe", help="dataset recipe TOML (e.g. datasets/ci.toml)")
    p.add_argument("--out", required=True, help="output dataset directory")
    p.add_argument("--workers", type=int, default=1,
                   help="parallel frame workers; > 1 starts a local Ray cluster (default 1; "
                        "ignored with --address)")
    add_ray_arguments(p)
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run: keep frames whose files verify")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing dataset in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run_generate)

    v = subparsers.add_parser(
        "verify", help="verify a dataset against its manifest and label consistency",
        description="Check every file's presence and sha256 against manifest.json, and label "
                    "consistency (boxes inside the image and equal to instance-mask extents, "
                    "ids and classes consistent, track ids stable, gt.txt).")
    v.add_argument("dataset", help="dataset directory")
    v.add_argument("--no-labels", action="store_true", help="checksums and presence only")
    v.add_argument("--json", action="store_true", help="print a JSON report")
    v.set_defaults(func=run_verify)


def run_generate(args) -> int:
    from simgen.dataset.generate import generate
    from simgen.dataset.parallel import resolve_address

    res = generate(args.recipe, args.out, workers=args.workers, resume=args.resume,
                   overwrite=args.overwrite, progress=False if args.no_progress else None,
                   address=resolve_address(args.address), fallback_local=args.fallback_local,
                   connect_timeout_s=args.connect_timeout)
    if args.json:
        print(json.dumps(res.as_dict(), indent=2))
    else:
        print(f"{res.out}: {res.frames} frames ({res.rendered} rendered, {res.resumed} resumed), "
              f"{res.captures} captures, {res.files} files in {res.seconds:.1f} s "
              f"({_ran_on(res)})")
    return 0


def _ran_on(res) -> str:
    if res.executor != "ray":
        return "in-process"
    where = f"Ray cluster {res.address}" if res.address else f"local Ray, workers {res.workers}"
    return f"{where}: {len(res.worker_pids)} worker processes on {len(res.nodes)} nodes"


def run_verify(args) -> int:
    from simgen.dataset.reader import verify_dataset

    rep = verify_dataset(args.dataset, labels=not args.no_labels)
    if args.json:
        print(json.dumps(rep.as_dict(), indent=2))
    if rep.ok:
        if not args.json:
            print(rep.reason())
        return 0
    print(f"error: {rep.reason()}", file=sys.stderr)
    return 1
