"""Benchmark of the default detector: inference milliseconds per frame, against two baselines
measured in the same run: the old MSER object detector
(:func:`deglare.metrics.detection.detect_objects_mser`, ``acf_over_mser``) and the shipped
model's linear stage 1 alone (the previous, single-stage detector design,
``acf_over_stage1``); and the training time recorded with the shipped model (or measured anew
with ``--train DATASET``).

    python benchmarks/detector.py [--json] [--size 480x270] [--repeat 3] [--train DATASET]

The frame is synthetic: blocky night-scene texture with a few bright blobs, encoded in [0, 1].
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

import numpy as np  # noqa: E402


def make_frame(H: int, W: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 0.4, (H // 8 + 1, W // 8 + 1, 3))
    img = np.kron(base, np.ones((8, 8, 1)))[:H, :W]
    yy, xx = np.mgrid[:H, :W]
    for _ in range(6):
        cy, cx, r = rng.integers(0, H), rng.integers(0, W), rng.integers(2, 6)
        img[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = 1.0
    return img.astype(np.float32)


def _time(fn, img, repeat):
    fn(img)
    best = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(img)
        best.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(best))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--size", default="480x270")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--train", help="dataset to time a training run on (minutes)")
    args = ap.parse_args(argv)
    from deglare.metrics.detection import detect_objects_mser
    from deglare.perception import load_detector

    W, H = (int(v) for v in args.size.lower().split("x"))
    img = make_frame(H, W)
    det = load_detector("default")
    acf_ms = _time(det, img, args.repeat)
    mser_ms = _time(detect_objects_mser, img, args.repeat)
    lin = load_detector("default")
    for m in lin.models:
        m.stage2 = m.boxreg = None
    lin_ms = _time(lin, img, args.repeat)
    res = {"size": f"{W}x{H}", "acf_ms_per_frame": round(acf_ms, 1),
           "stage1_ms_per_frame": round(lin_ms, 1), "mser_ms_per_frame": round(mser_ms, 1),
           "acf_over_stage1": round(acf_ms / lin_ms, 2),
           "acf_over_mser": round(acf_ms / mser_ms, 2),
           "train_seconds_recorded": det.record.get("train_seconds"),
           "training_images_recorded": det.record.get("training_images")}
    if args.train:
        from deglare.perception.train import split_frames, train_detector
        from simgen.dataset import Dataset

        train, _ = split_frames(Dataset(args.train))
        t0 = time.perf_counter()
        train_detector(train, seed=0)
        res["train_seconds"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
