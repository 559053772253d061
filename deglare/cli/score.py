"""``deglare score DATASET --methods all [--cameras ...] --out REPORT [--json]``.

DATASET is a generated paired dataset (a directory with ``manifest.json``) or a folder of real
8-bit photos (image-only scoring; with a ``pairs.csv`` of ``flare,clear`` the clear photos are
the reference). Writes ``REPORT/report.md``, ``report.html``, ``results.json``, ``plots/`` and
``gallery/``.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from deglare import parallel
from simgen.cli.options import add_ray_arguments
from simgen.dataset.parallel import DEFAULT_CONNECT_TIMEOUT_S, resolve_address
from simgen.errors import InputError


def register(subparsers):
    p = subparsers.add_parser(
        "score", help="score glare-reduction methods on a paired dataset or real photos",
        description="Score glare-reduction methods on a paired dataset (image and perception "
                    "metrics, the protocol of Alam, Kaleem and Kelouwani 2024) or on a folder "
                    "of real photos.")
    p.add_argument("dataset", help="dataset directory (manifest.json) or a folder of photos")
    p.add_argument("--methods", nargs="+", default=["all"],
                   help="method names, 'all' (default), or module:function plug-ins")
    p.add_argument("--cameras", nargs="+", default=None, help="only these camera ids")
    p.add_argument("--tfs", nargs="+", default=None, help="only these transfer functions")
    p.add_argument("--exposures", nargs="+", type=int, default=None,
                   help="only these exposure indices")
    p.add_argument("--gsf", default=None,
                   help="GSF file, or a camera profile id / file whose [gsf] the methods use "
                        "(default: each camera profile's own GSF; real photos: the methods "
                        "that need a GSF are skipped without it)")
    p.add_argument("--out", required=True, help="report directory")
    p.add_argument("--no-perception", action="store_true",
                   help="image metrics only (skip detection, lanes, depth, tracking, CDP)")
    p.add_argument("--detector", default="default",
                   help="object detector: default (the shipped model), acf:MODEL_DIR, "
                        "onnx:PATH.onnx, ultralytics:PATH.pt or module:function")
    p.add_argument("--no-reference", action="store_true",
                   help="score against the labels only (skip the paper's uniform-light "
                        "reference comparisons: half the work)")
    p.add_argument("--tf", default="srgb",
                   help="real photos: transfer function that linearises them (default srgb)")
    p.add_argument("--max-side", type=int, default=512,
                   help="real photos: downscale to at most this many pixels (0 = keep)")
    p.add_argument("--limit", type=int, default=None, help="real photos: score the first N")
    p.add_argument("--no-figures", action="store_true",
                   help="write the tables and results.json only (no plots, no gallery)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    add_ray_options(p)  # --workers, --address, --fallback-local, --connect-timeout
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from deglare.real import score_real_folder
    from deglare.report import write_report
    from deglare.scoring import Options, score_dataset
    from simgen.dataset import is_dataset

    src = Path(args.dataset)
    if not src.is_dir():
        raise InputError(f"{src}: no such dataset directory")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    gsf = _load_gsf_arg(args.gsf) if args.gsf else None
    opts = Options(perception=not args.no_perception, detector=args.detector,
                   reference=not args.no_reference)
    if opts.perception and is_dataset(src):
        from deglare.perception import load_detector

        opts.detector = load_detector(args.detector)  # a bad name: one-line error, nothing run
    quiet = args.json or not sys.stderr.isatty()

    def progress(n, s):
        if not quiet:
            print(f"\rscored {n} captures ({s.frame_id})", end="", file=sys.stderr, flush=True)

    if is_dataset(src):
        res = score_dataset(src, args.methods, args.cameras, args.tfs, gsf, opts,
                            set(args.exposures) if args.exposures else None, progress,
                            executor=ray_executor(args))
    else:
        if args.max_side is not None and args.max_side < 0:
            raise InputError(f"--max-side {args.max_side}: must be >= 0")
        res = score_real_folder(src, args.methods, gsf, args.tf, args.max_side or None,
                                args.limit, opts, progress)
    if not quiet:
        print(file=sys.stderr)
    paths = write_report(res, out, figures=not args.no_figures)
    if args.json:
        doc = res.to_json()
        doc["report"] = {k: str(v) for k, v in paths.items() if ":" not in k}
        print(json.dumps(doc))
        return 0
    print(f"scored {len(res.rows)} (capture, method) pairs from {src} ({res.kind})")
    for level, per_m in res.table.items():
        print(f"glare level {level}:")
        for m, cells in per_m.items():
            print(f"  {m:>16}: " + ", ".join(
                f"{t} {v if isinstance(v, str) else v['trend']}" for t, v in cells.items()))
    for n in res.notes:
        print(f"note: {n}")
    print(f"report: {paths['markdown']} and {paths['html']}")
    return 0


def _load_gsf_arg(value: str):
    """A GSF file (``load_gsf``), else a camera profile (id or file) whose GSF is used."""
    from simgen.camera.gsf import load_gsf
    from simgen.camera.profile import load_profile
    from simgen.errors import SimgenError

    p = Path(value)
    if p.is_file():
        try:
            return load_gsf(p)
        except SimgenError as exc:
            try:
                return load_profile(p).gsf
            except SimgenError:
                raise exc from None
    try:
        return load_profile(value).gsf
    except SimgenError as exc:
        raise InputError(f"--gsf {value}: neither a GSF file nor a camera profile ({exc})"
                         ) from None


def add_ray_options(p) -> None:
    """``--workers``, ``--address``, ``--fallback-local``, ``--connect-timeout`` of a parser."""
    p.add_argument("--workers", type=int, default=1,
                   help="score on a local Ray cluster of N workers when N > 1 (default 1: "
                        "in-process; ignored with --address)")
    add_ray_arguments(p)


def ray_executor(args):
    """A :class:`deglare.parallel.RayScorer` when ``args`` ask for Ray (``--address`` / ``$RAY_ADDRESS`` or
    ``--workers > 1``), else None (in-process)."""
    address = resolve_address(getattr(args, "address", None))
    workers = getattr(args, "workers", 1) or 1
    if workers < 1:
        raise InputError(f"--workers {workers}: must be >= 1")
    if not address and workers <= 1:
        return None
    dataset = {"root": os.path.abspath(args.dataset), "cameras": args.cameras, "tfs": args.tfs,
               "exposures": set(args.exposures) if args.exposures else None}
    return parallel.RayScorer(address=address, workers=workers, dataset=dataset,
                              fallback_local=getattr(args, "fallback_local", False),
                              connect_timeout_s=getattr(args, "connect_timeout",
                                                        DEFAULT_CONNECT_TIMEOUT_S))
