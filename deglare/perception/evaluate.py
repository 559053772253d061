"""Evaluation of a detector against a generated dataset's exact labels (COCO AP50 by
pycocotools through :func:`deglare.metrics.detection.coco_ap`).

Ground truth: the labelled objects of each group at least ``min_height`` px tall. Smaller
objects are *ignored*, not missed: a detection of the same group that overlaps one of them by
IoU >= 0.5 is dropped before scoring (COCO's treatment of ignore regions), so a detector is
neither rewarded nor penalised for them.

:func:`glare_effect` pairs, capture by capture, the input (glare) image with its glare-free
counterpart on the same frames and reports ``AP50(glare) - AP50(glare-free)`` with a 95 %
percentile bootstrap interval over captures (resampled with replacement, paired).
"""

from __future__ import annotations

import numpy as np

from deglare.metrics.detection import as_boxes, box_iou, coco_ap
from deglare.perception.groups import GROUPS
from deglare.perception.train import frame_objects


def detections_by_group(detections) -> dict:
    out = {g: ([], []) for g in GROUPS}
    for d in detections:
        g = d.get("class_name")
        if g in out:
            out[g][0].append(d["bbox"])
            out[g][1].append(float(d["score"]))
    return {g: (as_boxes(b), np.asarray(s, float)) for g, (b, s) in out.items()}


def image_record(detections, objects, min_height: float = 12.0) -> dict:
    """Per group ``{"gt": boxes, "det": boxes, "scores": scores}`` of one image, with detections
    on ignored (small) objects removed."""
    dets = detections_by_group(detections)
    rec = {}
    for g in GROUPS:
        boxes = [b for gg, b, _ in objects if gg == g]
        gt = as_boxes([b for b in boxes if b[3] >= min_height])
        ign = as_boxes([b for b in boxes if b[3] < min_height])
        db, ds = dets[g]
        if len(ign) and len(db):
            keep = box_iou(db, ign).max(axis=1) < 0.5
            db, ds = db[keep], ds[keep]
        rec[g] = {"gt": gt, "det": db, "scores": ds}
    return rec


def ap50(records, group: str) -> tuple[float, int]:
    """COCO AP50 of ``group`` over image records, and the number of ground-truth boxes."""
    gts = [{"boxes": r[group]["gt"]} for r in records]
    dts = [{"boxes": r[group]["det"], "scores": r[group]["scores"]} for r in records]
    res = coco_ap(gts, dts)
    return res["AP50"], res["n_gt"]


def evaluation_captures(frames, glare_level=None):
    """The recommended-exposure captures of ``frames`` (optionally only those of a glare
    level)."""
    out = []
    for f in frames:
        for c in f.captures(recommended=True):
            if glare_level is None or c.glare_level == glare_level:
                out.append(c)
    return out


def run_detector(detector, captures, kind: str, min_height: float = 12.0) -> list:
    out = []
    for c in captures:
        objs = frame_objects(c.frame)
        out.append(image_record(detector(c.encoded(kind)), objs, min_height))
    return out


def summarise(records) -> dict:
    res = {}
    for g in GROUPS:
        a, n = ap50(records, g)
        res[g] = {"AP50": a, "n_gt": n}
    return res


def bootstrap_diff(rec_a, rec_b, group: str, n_boot: int = 200, seed: int = 0) -> dict:
    """``AP50(a) - AP50(b)`` on paired image records, with a 95 % percentile bootstrap interval
    over images."""
    rng = np.random.default_rng(seed)
    n = len(rec_a)
    d0 = ap50(rec_a, group)[0] - ap50(rec_b, group)[0]
    ds = []
    for _ in range(n_boot):
        idx = rng.integers(0, n, n)
        a = ap50([rec_a[i] for i in idx], group)[0]
        b = ap50([rec_b[i] for i in idx], group)[0]
        if np.isfinite(a) and np.isfinite(b):
            ds.append(a - b)
    lo, hi = (np.percentile(ds, [2.5, 97.5]) if ds else (np.nan, np.nan))
    return {"diff": float(d0), "ci95": [float(lo), float(hi)], "n_images": n,
            "n_boot": len(ds), "excludes_0": bool(len(ds) > 0 and (hi < 0 or lo > 0))}


def records_to_json(records, digits: int = 1) -> list:
    """Image records (:func:`image_record`) as JSON lists (boxes rounded to ``digits``)."""
    def arr(a, d):
        return np.round(np.asarray(a, float), d).tolist()

    return [{g: {"gt": arr(r[g]["gt"], digits), "det": arr(r[g]["det"], digits),
                 "scores": arr(r[g]["scores"], 5)} for g in GROUPS} for r in records]


def records_from_json(doc) -> list:
    """Inverse of :func:`records_to_json`."""
    return [{g: {"gt": as_boxes(r[g]["gt"]), "det": as_boxes(r[g]["det"]),
                 "scores": np.asarray(r[g]["scores"], float)} for g in GROUPS} for r in doc]


def evaluate(detector, frames, min_height: float = 12.0, n_boot: int = 200, seed: int = 0,
             glare_groups=("vehicle", "person", "traffic sign"), records: dict | None = None
             ) -> dict:
    """Held-out evaluation: glare-free AP50 per group at the recommended exposure, and the
    paired glare effect on the high-glare captures among them. A ``records`` dict receives the
    per-capture image records (``captures``, ``glare_free``, ``high``, ``glare``)."""
    caps = evaluation_captures(frames)
    free = run_detector(detector, caps, "glare_free", min_height)
    out = {"captures": len(caps), "frames": len(frames), "min_height_px": min_height,
           "glare_free": summarise(free)}
    hi = [i for i, c in enumerate(caps) if c.glare_level == "high"]
    if records is not None:
        records.update({"captures": [f"{c.frame.id} {c.camera} {c.tf} e{c.exposure_index}"
                                     for c in caps], "glare_free": free, "high": hi})
    if hi:
        glare = run_detector(detector, [caps[i] for i in hi], "glare", min_height)
        if records is not None:
            records["glare"] = glare
        free_hi = [free[i] for i in hi]
        out["high_glare"] = {"captures": len(hi), "glare": summarise(glare),
                             "glare_free": summarise(free_hi),
                             "effect": {g: bootstrap_diff(glare, free_hi, g, n_boot, seed)
                                        for g in glare_groups}}
    return out
