"""Scoring on real photos: a folder of 8-bit images without ``manifest.json``.

Image-only scoring (the no-reference statistics of
:func:`deglare.metrics.image.no_reference_stats`); when the folder has a ``pairs.csv``
(``flare,clear`` columns) the clear photo is the reference: PSNR/SSIM, and the detection / lane
comparisons of the protocol of Alam, Kaleem and Kelouwani (2024) with the clear photo run
through the same method (see :mod:`deglare.protocol`).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from deglare.metrics import detection as det_m
from deglare.metrics import image as img_m
from deglare.metrics import lanes as lane_m
from deglare.pooling import aggregate
from deglare.protocol import BASELINE, REAL_TABLE_TASKS, trend
from deglare.runner import MethodRunner, resolve_methods
from deglare.samples import Sample
from deglare.scoring import Options, ScoreResult
from simgen.errors import InputError
from simgen.io.png import read_png

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def _read_photo(path: Path, max_side: int | None) -> np.ndarray:
    import cv2

    img = read_png(path)  # RGB order, alpha dropped, one-line error on a bad file
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    scale = 255.0 if img.dtype == np.uint8 else 65535.0
    if max_side and max(img.shape[:2]) > max_side:
        f = max_side / max(img.shape[:2])
        img = cv2.resize(img, (max(1, round(img.shape[1] * f)), max(1, round(img.shape[0] * f))),
                         interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img.astype(np.float32) / scale)


def real_photo_pairs(folder) -> list[tuple[Path, Path | None]]:
    """``[(photo, clear_or_None)]``: from ``pairs.csv`` (columns ``flare``, ``clear``) when the
    folder has one, else every image file in the folder (sorted, no reference)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a directory")
    pc = folder / "pairs.csv"
    if pc.is_file():
        with pc.open(newline="") as fh:
            rd = csv.DictReader(fh)
            if not rd.fieldnames or "flare" not in rd.fieldnames or "clear" not in rd.fieldnames:
                raise InputError(f"{pc}: needs columns 'flare' and 'clear'")
            return [(folder / r["flare"], folder / r["clear"]) for r in rd]
    photos = sorted(p for p in folder.iterdir()
                    if p.is_file() and p.suffix.lower() in IMAGE_EXTS)
    if not photos:
        raise InputError(f"{folder}: no images ({', '.join(IMAGE_EXTS)}) and no manifest.json")
    return [(p, None) for p in photos]


def score_real_folder(folder, methods="all", gsf=None, tf: str = "srgb",
                      max_side: int | None = 512, limit: int | None = None,
                      opts: Options | None = None, progress=None) -> ScoreResult:
    """Image-only scoring of real 8-bit photos (see the module docstring).

    Linear-stage methods get ``decode(photo, tf)`` with saturation 1 (the clip level of the
    normalised signal) and ``gsf``; without a GSF the methods that need one are skipped (noted
    in the result).
    """
    opts = opts or Options()
    entries = resolve_methods(methods)
    notes = []
    if gsf is None:
        skipped = [m.name for m in entries if m.needs_gsf]
        entries = [m for m in entries if not m.needs_gsf]
        if skipped:
            notes.append(f"no --gsf given: methods that need a GSF skipped ({', '.join(skipped)})")
    pairs = real_photo_pairs(folder)
    if any(c is not None for _, c in pairs):
        notes.append("pairs.csv: each photo's clear counterpart is the glare-free reference of "
                     "the image metrics and, through the same method, the perception reference")
    if limit:
        pairs = pairs[:limit]
    runner = MethodRunner(max_cached=8)
    rows, gallery = [], []
    for n, (photo, clear) in enumerate(pairs, start=1):
        enc = _read_photo(photo, max_side)
        ref = None
        if clear is not None:
            ref = _read_photo(clear, None)
            if ref.shape != enc.shape:
                import cv2

                ref = cv2.resize(ref, (enc.shape[1], enc.shape[0]), interpolation=cv2.INTER_AREA)
        imgs = {"glare": enc}
        if ref is not None:
            imgs["uniform_gt"] = ref
            imgs["glare_free"] = ref
        s = _photo_sample(photo, imgs, tf, gsf)
        sat = (enc >= 250 / 255).any(axis=2)
        g_items = [("photo", enc)] + ([("clear", ref)] if ref is not None else [])
        for m in entries:
            _lin, out = runner.run(m, s, "glare")
            row = {"frame_id": photo.name, "sequence": "real", "frame_index": n - 1,
                   "camera": "real", "exposure_index": 0, "exposure_ms": None,
                   "exposure_stops": None, "tf": tf, "glare_level": "real", "method": m.name,
                   "stage": m.stage, "saturated_fraction": float(sat.mean())}
            row.update(img_m.no_reference_stats(out))
            if ref is not None:
                row["psnr_db"] = img_m.psnr_encoded(out, ref)
                row["ssim"] = img_m.ssim_encoded(out, ref)
                if opts.perception:
                    _l, ref_out = runner.run(m, s, "uniform_gt")
                    shape = out.shape[:2]
                    row["od_union_iou_ref"] = det_m.union_iou(
                        det_m.detect_objects_mser(out, exclude=sat)[0],
                        det_m.detect_objects_mser(ref_out)[0], shape)
                    lr = lane_m.lane_point_rmse(lane_m.detect_lane_points(out),
                                                lane_m.detect_lane_points(ref_out))
                    row["lane_rmse_ref"] = lr["rmse_px"]
                    row["lane_points"] = lr["n_detected"]
            else:
                b, _ = det_m.detect_objects_mser(out, exclude=sat)
                row["od_count"] = int(len(b))
            if n <= 3 and m.stage != "none":
                g_items.append((m.name, out))
            rows.append(row)
        if n <= 3:
            gallery.append({"title": photo.name, "images": g_items})
        if progress:
            progress(n, s)
    names = [m.name for m in entries]
    by_level = aggregate(rows, [], ("glare_level", "method"))
    # one table row per method against the unprocessed photo
    idx = {a["method"]: a for a in by_level}
    table = {"real": {m: {t: trend(idx[m].get(k), idx[BASELINE].get(k), k)
                          for t, k in REAL_TABLE_TASKS}
                      for m in names if m != BASELINE}}
    timing = {k: float(np.median(v)) for k, v in runner.times_ms.items() if v}
    if max_side:
        notes.append(f"photos downscaled to at most {max_side} px on the long side")
    return ScoreResult("real", str(folder), names, rows, [], by_level, table, [], gallery,
                       timing, notes)


def _photo_sample(path: Path, imgs: dict, tf: str, gsf) -> Sample:
    from simgen.camera.transfer import decode

    def load(domain, kind, view):
        if view or kind not in imgs:
            raise KeyError(kind)
        if domain == "encoded":
            return imgs[kind]
        return decode(imgs[kind].astype(np.float64), tf).astype(np.float32)

    return Sample(frame_id=path.name, sequence="real", frame_index=0, camera="real",
                  exposure_index=0, exposure_ms=math.nan, exposure_stops=None, tf=tf,
                  tf_params={}, bits=8, glare_level="real", saturation_dn=1.0, gsf=gsf,
                  load=load)

