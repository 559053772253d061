"""``deglare train-detector DATASET --out MODEL_DIR [--seed N] [--holdout-every K] [--json]``.

Trains the default detector (:mod:`deglare.perception.train`) on a generated dataset's exact
labels, holding out every K-th sequence of each scene, evaluates it on the held-out sequences
(:mod:`deglare.perception.evaluate`) and writes ``MODEL_DIR/model.json`` (configuration, seed,
recipe, split, metrics), ``MODEL_DIR/model.npz`` (weights) and ``MODEL_DIR/heldout.json.gz``
(the held-out image records behind the metrics). Bad input: one line, exit 2.
"""

from __future__ import annotations

import json
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train-detector", help="train the default object detector on a generated dataset",
        description="Train the ACF detector on the labels of a generated dataset, evaluate it "
                    "on held-out sequences, and write the model folder.")
    p.add_argument("dataset", help="dataset folder (simgen generate; e.g. datasets/detector.toml)")
    p.add_argument("--out", required=True, help="model folder to write")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--holdout-every", type=int, default=4,
                   help="hold out every K-th sequence of each scene (default 4)")
    p.add_argument("--negative-images", type=int, default=64,
                   help="images mined for stage-1 negatives (default 64)")
    p.add_argument("--rounds", type=int, default=2, help="hard-negative rounds (default 2)")
    p.add_argument("--mine-images", type=int, default=600,
                   help="glare-free images whose stage-1 candidates train stage 2 (default 600)")
    p.add_argument("--brighter", type=float, default=2.0,
                   help="also train on glare-free captures up to this many stops over the "
                        "recommended exposure (default 2; 0: recommended only)")
    p.add_argument("--trees", type=int, default=384,
                   help="boosted trees of each stage-2 classifier (default 384)")
    p.add_argument("--bootstrap", type=int, default=200,
                   help="bootstrap resamples of the glare effect (default 200)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)


HELDOUT_NAME = "heldout.json.gz"


def write_heldout(out_dir, recs: dict, metrics: dict) -> None:
    """``MODEL_DIR/heldout.json.gz``: the per-capture held-out image records (labels and
    detections per group) the metrics were computed from, so a test can recompute them."""
    import gzip
    from pathlib import Path

    from deglare.perception.evaluate import records_to_json
    from simgen.io.atomic import write_bytes

    doc = {"captures": recs["captures"], "high": recs.get("high", []),
           "glare_free": records_to_json(recs["glare_free"]),
           "glare": records_to_json(recs.get("glare", [])), "metrics": metrics}
    write_bytes(Path(out_dir) / HELDOUT_NAME,
                gzip.compress(json.dumps(doc, separators=(",", ":")).encode(), mtime=0))


def run(args) -> int:
    import time

    from deglare.perception.evaluate import evaluate
    from deglare.perception.train import split_frames, train_detector
    from simgen.dataset import Dataset

    ds = Dataset(args.dataset)
    train, held = split_frames(ds, args.holdout_every)
    log = (lambda s: print(s, file=sys.stderr)) if args.json else print
    t0 = time.perf_counter()
    det = train_detector(train, seed=args.seed, rounds=args.rounds,
                         negative_images=args.negative_images, mine_images=args.mine_images,
                         n_trees=args.trees, brighter=args.brighter, log=log)
    train_s = time.perf_counter() - t0
    recs: dict = {}
    metrics = (evaluate(det, held, n_boot=args.bootstrap, seed=args.seed, records=recs)
               if held else {})
    det.record.update({
        "dataset": str(ds.root), "dataset_name": ds.name,
        "recipe": ds.manifest.get("recipe"), "dataset_seed": ds.manifest.get("recipe", {}).get(
            "seed"),
        "holdout_every": args.holdout_every,
        "train_sequences": sorted({f.sequence for f in train}),
        "heldout_sequences": sorted({f.sequence for f in held}),
        "train_seconds": round(train_s, 1), "metrics": metrics})
    det.save(args.out)
    if recs:
        write_heldout(args.out, recs, metrics)
    summary = {"out": args.out, "seed": args.seed, "train_seconds": round(train_s, 1),
               "train_frames": len(train), "heldout_frames": len(held), "metrics": metrics}
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"trained in {train_s:.0f} s on {len(train)} frames; model -> {args.out}")
    for g, v in metrics.get("glare_free", {}).items():
        print(f"  held-out glare-free AP50 {g}: {v['AP50']:.3f} (n_gt {v['n_gt']})")
    for g, v in metrics.get("high_glare", {}).get("effect", {}).items():
        lo, hi = v["ci95"]
        print(f"  high glare - glare-free AP50 {g}: {v['diff']:+.3f} [{lo:+.3f}, {hi:+.3f}] "
              f"(n {v['n_images']})")
    return 0
