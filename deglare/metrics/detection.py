"""Object detection metrics, and the classical detector of real-photo scoring.

Boxes are COCO ``[x, y, w, h]`` in pixels (float), arrays of shape ``(N, 4)``.

Metrics
-------
* :func:`union_iou` / :func:`mean_union_iou` -- the paper's object-detection score (Alam, Kaleem,
  Kelouwani, "How to deal with glare for improved perception of autonomous vehicles", 2024,
  Sec. V): the detections of one image are merged into the union of their boxes, and that region
  is compared by intersection over union with the union of the reference boxes (the same
  detector run on the uniform-light ground truth, or the exact labels). The paper gives the
  measure only in words; we rasterise each union on the pixel grid (a box covers the pixels
  ``round(x) <= col < round(x + w)``, likewise rows). The IoU of two empty unions is undefined
  (NaN): an image where neither side finds anything says nothing about the detector, and scoring
  it 1 made detectors that find nothing look perfect. The mean is over the images where it is
  defined.
* :func:`coco_ap` -- COCO detection AP (AP@[.5:.95], AP50, AP75, AR@100) via pycocotools (Lin et
  al., "Microsoft COCO: common objects in context", ECCV 2014; 101-point interpolated precision).
* :func:`match_image` and :func:`pooled_ap` -- the same AP split in two: the per-image greedy
  matching of COCOeval (detections by descending score, each to the unmatched ground-truth box of
  highest IoU >= the threshold, at most 100 detections per image), done once per image, and the
  accumulation over images with a weight per image. Pooling weighted records reproduces
  pycocotools' AP (the tests check it) and lets a bootstrap recompute AP on thousands of
  resamples of images without rematching.
* :func:`recognition_counts` -- the recognition score: each labelled object is matched
  (class-agnostic, IoU >= 0.5) to the highest-scoring detection that overlaps it; the class of
  that detection is right or wrong.

Detectors
---------
The scorer's detector is a trained one (:mod:`deglare.perception`, ``deglare score --detector``);
the HOG pedestrian, bright-blob light and Canny-blob object detectors that stood in for it are
gone. One classical detector is kept:

* :func:`detect_objects_mser` -- the category-agnostic classical object detector of real-photo
  scoring (:mod:`deglare.real`: photos without labels, where no class can be checked):
  maximally stable extremal regions (Matas, Chum, Urban, Pajdla, "Robust wide-baseline stereo
  from maximally stable extremal regions", BMVC 2002; ``cv2.MSER_create``) of the luminance,
  their bounding boxes, ranked by the region's contrast with its surroundings, with NMS.
"""

from __future__ import annotations

import contextlib
import io

import numpy as np

from deglare.metrics.image import luminance
from simgen.errors import InputError


def as_boxes(boxes) -> np.ndarray:
    """``(N, 4)`` float64 array of ``[x, y, w, h]`` boxes (an empty input gives ``(0, 4)``)."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.size == 0:
        return np.zeros((0, 4))
    b = b.reshape(-1, 4)
    if (b[:, 2:] < 0).any() or not np.isfinite(b).all():
        raise InputError(f"boxes: negative width/height or non-finite value in {b.tolist()}")
    return b


def box_iou(a, b) -> np.ndarray:
    """Pairwise IoU of two sets of ``[x, y, w, h]`` boxes, ``(N, M)`` (continuous coordinates)."""
    a, b = as_boxes(a), as_boxes(b)
    ax1, ay1 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3]
    bx1, by1 = b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    iw = np.minimum(ax1[:, None], bx1[None]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(ay1[:, None], by1[None]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = np.clip(iw, 0, None) * np.clip(ih, 0, None)
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def union_mask(boxes, shape) -> np.ndarray:
    """H x W bool mask of the union of boxes (pixel ``(r, c)`` is inside a box when
    ``round(x) <= c < round(x + w)`` and ``round(y) <= r < round(y + h)``)."""
    h, w = int(shape[0]), int(shape[1])
    m = np.zeros((h, w), dtype=bool)
    for x, y, bw, bh in as_boxes(boxes):
        c0, c1 = int(np.clip(round(x), 0, w)), int(np.clip(round(x + bw), 0, w))
        r0, r1 = int(np.clip(round(y), 0, h)), int(np.clip(round(y + bh), 0, h))
        m[r0:r1, c0:c1] = True
    return m


def union_iou(boxes_test, boxes_ref, shape) -> float:
    """IoU of the union of ``boxes_test`` with the union of ``boxes_ref`` on an ``shape`` grid;
    ``nan`` when both are empty."""
    a = union_mask(boxes_test, shape)
    b = union_mask(boxes_ref, shape)
    u = np.count_nonzero(a | b)
    if u == 0:
        return float("nan")  # neither side found anything: not a score (never 1.0)
    return float(np.count_nonzero(a & b) / u)


def mean_union_iou(pairs, shape) -> float:
    """Mean over images of :func:`union_iou`; ``pairs`` is a sequence of ``(boxes_test,
    boxes_ref)``; images where both are empty are left out; ``nan`` when none is left."""
    vals = [v for v in (union_iou(t, r, shape) for t, r in pairs) if not np.isnan(v)]
    return float(np.mean(vals)) if vals else float("nan")


def coco_ap(ground_truth, detections, shape=None, categories=None) -> dict:
    """COCO bbox AP with pycocotools.

    ``ground_truth``: a list (one entry per image) of ``{"boxes": (N,4), "labels": (N,)}``
    (``labels`` optional: one category); ``detections``: the same with ``"scores"``. Returns
    ``{"AP", "AP50", "AP75", "AR100", "n_gt", "n_det"}``; the AP values are ``nan`` when there is
    no ground-truth box (COCO reports -1 there).
    """
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    if len(ground_truth) != len(detections):
        raise InputError(f"coco_ap: {len(ground_truth)} ground-truth images but "
                         f"{len(detections)} detection images")
    h, w = (1, 1) if shape is None else (int(shape[0]), int(shape[1]))
    images, anns, dets = [], [], []
    cats = set()
    for i, (g, d) in enumerate(zip(ground_truth, detections), start=1):
        images.append({"id": i, "width": w, "height": h})
        gb = as_boxes(g.get("boxes", []))
        gl = np.asarray(g.get("labels", np.ones(len(gb))), dtype=int).reshape(-1)
        for b, lab in zip(gb, gl):
            anns.append({"id": len(anns) + 1, "image_id": i, "category_id": int(lab),
                         "bbox": [float(v) for v in b], "area": float(b[2] * b[3]),
                         "iscrowd": 0})
            cats.add(int(lab))
        db = as_boxes(d.get("boxes", []))
        ds = np.asarray(d.get("scores", np.ones(len(db))), dtype=float).reshape(-1)
        dl = np.asarray(d.get("labels", np.ones(len(db))), dtype=int).reshape(-1)
        if not (len(ds) == len(dl) == len(db)):
            raise InputError(f"coco_ap: image {i}: {len(db)} boxes, {len(ds)} scores, "
                             f"{len(dl)} labels")
        for b, s, lab in zip(db, ds, dl):
            dets.append({"image_id": i, "category_id": int(lab),
                         "bbox": [float(v) for v in b], "score": float(s)})
            cats.add(int(lab))
    if categories is None:
        categories = sorted(cats) or [1]
    out = {"n_gt": len(anns), "n_det": len(dets)}
    nan = float("nan")
    if not anns:
        out.update(AP=nan, AP50=nan, AP75=nan, AR100=nan)
        return out
    coco = COCO()
    coco.dataset = {"images": images, "annotations": anns,
                    "categories": [{"id": int(c), "name": str(c)} for c in categories]}
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
        if not dets:
            out.update(AP=0.0, AP50=0.0, AP75=0.0, AR100=0.0)
            return out
        res = coco.loadRes(dets)
        ev = COCOeval(coco, res, "bbox")
        # only the "all" area range and maxDets 100: the numbers COCOeval.summarize() reports
        # as AP, AP50, AP75 and AR@100, without the per-size evaluations
        ev.params.areaRng = [ev.params.areaRng[0]]
        ev.params.areaRngLbl = ["all"]
        ev.params.maxDets = [100]
        ev.evaluate()
        ev.accumulate()
    prec = ev.eval["precision"][:, :, :, 0, 0]  # T x R x K
    rec = ev.eval["recall"][:, :, 0, 0]  # T x K
    iou = np.asarray(ev.params.iouThrs)

    def _m(a):
        a = a[a > -1]
        return float(a.mean()) if a.size else nan

    out.update(AP=_m(prec), AP50=_m(prec[np.isclose(iou, 0.5)]),
               AP75=_m(prec[np.isclose(iou, 0.75)]), AR100=_m(rec))
    return out


COCO_IOU_THRESHOLDS = tuple(np.round(np.linspace(0.5, 0.95, 10), 2))
COCO_RECALL_THRESHOLDS = np.linspace(0.0, 1.0, 101)


def match_image(det_boxes, det_scores, gt_boxes, ignore_boxes=(), iou_thresholds=(0.5,),
                ignore_iou: float = 0.5, max_det: int = 100) -> dict:
    """COCOeval's matching of one image and one category.

    Detections overlapping an ignored box (``IoU >= ignore_iou``; e.g. objects too small to
    score) are removed first, then the ``max_det`` highest-scoring ones are matched greedily, in
    descending score order, each to the not yet matched ground-truth box of highest IoU (at least
    the threshold), separately for every threshold. Returns ``{"scores": (D,), "tp": (D, T) bool,
    "n_gt": int}`` (detections sorted by descending score).
    """
    db, gb = as_boxes(det_boxes), as_boxes(gt_boxes)
    ds = np.asarray(det_scores, np.float64).reshape(-1)
    ign = as_boxes(ignore_boxes)
    if len(ign) and len(db):
        keep = box_iou(db, ign).max(axis=1) < ignore_iou
        db, ds = db[keep], ds[keep]
    order = np.argsort(-ds, kind="mergesort")[:max_det]
    db, ds = db[order], ds[order]
    thr = np.asarray(iou_thresholds, np.float64)
    tp = np.zeros((len(db), len(thr)), bool)
    if len(db) and len(gb):
        iou = box_iou(db, gb)
        for t, th in enumerate(thr):
            taken = np.zeros(len(gb), bool)
            for i in range(len(db)):
                cand = np.where(taken, -1.0, iou[i])
                j = int(np.argmax(cand))
                if cand[j] >= min(th, 1 - 1e-10):
                    taken[j] = True
                    tp[i, t] = True
    return {"scores": ds, "tp": tp, "n_gt": int(len(gb))}


def pooled_ap(records, weights=None, threshold_index=None) -> np.ndarray:
    """COCO AP of :func:`match_image` records pooled over images, with image weights.

    ``weights``: ``B x n`` (one row per weighting of the ``n`` images, e.g. bootstrap counts;
    default one row of ones). ``threshold_index``: the IoU thresholds (columns of the records'
    ``tp``) to average; default all. Returns ``(B,)``: the mean over thresholds of the 101-point
    interpolated precision, ``nan`` where the weighted number of ground-truth boxes is 0.
    """
    n = len(records)
    w = np.ones((1, n)) if weights is None else np.atleast_2d(np.asarray(weights, np.float64))
    n_gt = np.asarray([r["n_gt"] for r in records], np.float64)
    npos = w @ n_gt if n else np.zeros(len(w))
    out = np.full(len(w), np.nan)
    if not n:
        return out
    scores = np.concatenate([r["scores"] for r in records])
    n_thr = records[0]["tp"].shape[1]
    tps = np.concatenate([r["tp"].reshape(-1, n_thr) for r in records], axis=0)
    img = np.repeat(np.arange(n), [len(r["scores"]) for r in records])
    cols = range(n_thr) if threshold_index is None else np.atleast_1d(threshold_index)
    has = npos > 0
    if scores.size == 0:
        out[has] = 0.0
        return out
    order = np.argsort(-scores, kind="mergesort")
    tps, img = tps[order], img[order]
    wd = w[:, img]
    acc = np.zeros(len(w))
    for t in cols:
        tpc = np.cumsum(wd * tps[:, t], axis=1)
        fpc = np.cumsum(wd * ~tps[:, t], axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            rec = tpc / np.where(has, npos, 1.0)[:, None]
            tot = tpc + fpc
            prec = np.where(tot > 0, tpc / np.where(tot > 0, tot, 1.0), 0.0)
        env = np.maximum.accumulate(prec[:, ::-1], axis=1)[:, ::-1]
        d = env.shape[1]
        for b in range(len(w)):
            idx = np.searchsorted(rec[b], COCO_RECALL_THRESHOLDS, side="left")
            acc[b] += np.where(idx < d, env[b, np.minimum(idx, d - 1)], 0.0).mean()
    out[has] = acc[has] / len(cols)
    return out


def recognition_counts(det_boxes, det_scores, det_classes, gt_boxes, gt_classes,
                       iou_threshold: float = 0.5) -> dict:
    """Class accuracy on matched detections: each labelled object, in turn, takes the
    highest-scoring detection of any class not yet taken that overlaps it by ``IoU >=
    iou_threshold`` (greedy over detections by descending score, as :func:`match_image` but
    class-agnostic). Returns ``{"matched", "correct"}`` counts."""
    db, gb = as_boxes(det_boxes), as_boxes(gt_boxes)
    if not len(db) or not len(gb):
        return {"matched": 0, "correct": 0}
    ds = np.asarray(det_scores, np.float64).reshape(-1)
    dc, gc = list(det_classes), list(gt_classes)
    iou = box_iou(db, gb)
    taken = np.zeros(len(gb), bool)
    matched = correct = 0
    for i in np.argsort(-ds, kind="mergesort"):
        cand = np.where(taken, -1.0, iou[i])
        j = int(np.argmax(cand))
        if cand[j] >= iou_threshold:
            taken[j] = True
            matched += 1
            correct += int(dc[i] == gc[j])
    return {"matched": matched, "correct": correct}


def to_uint8(encoded) -> np.ndarray:
    """Encoded image in [0, 1] (float) or uint8 -> uint8, same channel layout."""
    a = np.asarray(encoded)
    if a.dtype == np.uint8:
        return a
    if a.dtype == np.uint16:
        return (a >> 8).astype(np.uint8)
    return np.clip(np.rint(np.nan_to_num(a.astype(np.float64)) * 255.0), 0, 255).astype(np.uint8)


def nms(boxes, scores, iou_threshold: float = 0.4) -> np.ndarray:
    """Greedy non-maximum suppression; indices of kept boxes, highest score first."""
    b = as_boxes(boxes)
    s = np.asarray(scores, dtype=float).reshape(-1)
    order = np.argsort(-s, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(int(i))
        if order.size == 1:
            break
        ious = box_iou(b[i:i + 1], b[order[1:]])[0]
        order = order[1:][ious <= iou_threshold]
    return np.asarray(keep, dtype=int)


def detect_objects_mser(encoded, delta: int = 5, min_area_frac: float = 3e-4,
                        max_area_frac: float = 0.08, blur: int = 5, nms_iou: float = 0.5,
                        exclude=None) -> tuple[np.ndarray, np.ndarray]:
    """MSER object proposals on the luminance of an encoded image in [0, 1].

    ``delta``: MSER's stability step in 8-bit grey levels; regions of ``min_area_frac`` ..
    ``max_area_frac`` of the image. The luminance is pre-smoothed with a ``blur`` x ``blur``
    Gaussian against sensor noise. Score = ``|mean(region) - mean(surround)| / 255``, the
    surround being the region's box grown by 2 px minus the region. Regions with more than half
    of their pixels in ``exclude`` (e.g. clipped light sources) are dropped. Returns
    ``(boxes, scores)`` after NMS at ``nms_iou``.
    """
    import cv2

    y = luminance(np.asarray(encoded, dtype=np.float64))
    y8 = np.clip(np.rint(np.nan_to_num(y) * 255.0), 0, 255).astype(np.uint8)
    if blur and blur > 1:
        y8 = cv2.GaussianBlur(y8, (blur, blur), 0)
    h, w = y8.shape
    n = h * w
    mser = cv2.MSER_create(int(delta), max(5, int(min_area_frac * n)),
                           max(10, int(max_area_frac * n)))
    regions, bbs = mser.detectRegions(y8)
    if len(bbs) == 0:
        return np.zeros((0, 4)), np.zeros(0)
    integ = cv2.integral(y8.astype(np.float64))
    ex = None if exclude is None else np.asarray(exclude, dtype=bool)
    boxes, scores = [], []
    for pts, (x, yy, bw, bh) in zip(regions, bbs):
        xs, ys = pts[:, 0], pts[:, 1]
        if ex is not None and ex[ys, xs].mean() > 0.5:
            continue
        s_in = float(y8[ys, xs].astype(np.float64).sum())
        x0, y0 = max(0, x - 2), max(0, yy - 2)
        x1, y1 = min(w, x + bw + 2), min(h, yy + bh + 2)
        s_box = integ[y1, x1] - integ[y0, x1] - integ[y1, x0] + integ[y0, x0]
        n_out = (x1 - x0) * (y1 - y0) - len(pts)
        if n_out <= 0:
            continue
        c = abs(s_in / len(pts) - (s_box - s_in) / n_out) / 255.0
        boxes.append([x, yy, bw, bh])
        scores.append(c)
    if not boxes:
        return np.zeros((0, 4)), np.zeros(0)
    b, sc = as_boxes(boxes), np.asarray(scores, dtype=float)
    keep = nms(b, sc, nms_iou)
    return b[keep], sc[keep]
