"""Object detection: detectors that run offline on a CPU and the metrics that score them.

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
* :func:`detect_pedestrians_hog` -- OpenCV's pretrained HOG + linear SVM people detector (Dalal
  and Triggs, "Histograms of oriented gradients for human detection", CVPR 2005;
  ``cv2.HOGDescriptor_getDefaultPeopleDetector``, a 64x128 window), with non-maximum suppression.
* :func:`detect_lights` -- bright-blob detector for light sources (lamps, headlamps, the tunnel
  exit): luminance threshold + 8-connected components (the first stage of classical night-time
  vehicle-lamp detectors, e.g. O'Malley, Jones, Glavin, "Rear-lamp vehicle detection and tracking
  in low-exposure color video for night conditions", IEEE T-ITS 11(2), 2010).
* :func:`detect_objects_mser` -- the category-agnostic classical object detector the scorer
  uses: maximally stable extremal regions (Matas, Chum, Urban, Pajdla, "Robust wide-baseline
  stereo from maximally stable extremal regions", BMVC 2002; ``cv2.MSER_create``) of the
  luminance, their bounding boxes, ranked by the region's contrast with its surroundings, with
  NMS. Vehicles, signs, poles and pedestrians at night are regions brighter or darker than their
  surround; a glare veil compresses that contrast below MSER's stability step and they vanish.
* :func:`detect_objects_edges` -- an alternative category-agnostic detector: Canny edges
  (Canny, IEEE PAMI 8(6), 1986) closed morphologically into blobs whose bounding boxes are the
  detections, scored by edge density. Veiling glare lowers local contrast and so removes edges:
  the detector is as glare-sensitive as the task it stands for. Lights are not objects here:
  pixels of the ``exclude`` mask (e.g. clipped sources) are removed first.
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


_HOG = None


def _hog():
    global _HOG
    if _HOG is None:
        import cv2

        _HOG = cv2.HOGDescriptor()
        _HOG.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
    return _HOG


def detect_pedestrians_hog(encoded, upscale: float = 1.0, hit_threshold: float = 0.0,
                           win_stride: int = 8, scale: float = 1.05,
                           nms_iou: float = 0.4) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV's default HOG people detector on an encoded RGB image in [0, 1] (or uint8).

    ``upscale`` > 1 enlarges the image first so that people smaller than the 64x128 window are
    found (boxes are returned in the original pixel coordinates). Returns ``(boxes (N,4),
    scores (N,))`` after NMS at ``nms_iou``.
    """
    import cv2

    img = to_uint8(encoded)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    elif img.ndim == 3:
        img = img[..., 0]
    if upscale != 1.0:
        img = cv2.resize(img, None, fx=upscale, fy=upscale, interpolation=cv2.INTER_LINEAR)
    if img.shape[0] < 128 or img.shape[1] < 64:
        return np.zeros((0, 4)), np.zeros(0)
    rects, weights = _hog().detectMultiScale(img, hitThreshold=hit_threshold,
                                             winStride=(win_stride, win_stride),
                                             padding=(8, 8), scale=scale)
    rects = np.asarray(rects, dtype=np.float64).reshape(-1, 4) / upscale
    weights = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(rects) == 0:
        return np.zeros((0, 4)), np.zeros(0)
    keep = nms(rects, weights, nms_iou)
    return rects[keep], weights[keep]


def detect_lights(encoded, threshold: float = 0.9, min_area: int = 4
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Bright blobs (luminance >= ``threshold`` of the encoded range) as boxes; scores are the
    blob areas in pixels. Returns ``(boxes, scores)``."""
    import cv2

    y = luminance(np.asarray(encoded, dtype=np.float64))
    m = (y >= threshold).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    boxes, scores = [], []
    for i in range(1, n):
        x, yy, w, h, area = stats[i]
        if area >= min_area:
            boxes.append([x, yy, w, h])
            scores.append(float(area))
    return as_boxes(boxes), np.asarray(scores, dtype=float)


def detect_objects_edges(encoded, low: float = 0.08, high: float = 0.2, close_px: int = 5,
                         min_area_frac: float = 5e-4, max_area_frac: float = 0.25,
                         min_outline: float = 0.5, exclude=None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Category-agnostic classical detector: Canny edges -> morphological closing with a
    ``close_px`` square -> connected components -> bounding boxes.

    ``low``/``high`` are the Canny hysteresis thresholds as fractions of the encoded range (the
    luminance is pre-smoothed with a 5x5 Gaussian against sensor noise). Components whose box
    covers less than ``min_area_frac`` or more than ``max_area_frac`` of the image, or whose
    outline coverage (edge pixels of the component / box perimeter ``2 (w + h)``) is below
    ``min_outline``, are dropped: an object's silhouette has about one edge pixel per perimeter
    pixel, a cluster of noise edges far fewer. ``exclude`` (H x W bool) masks pixels (e.g.
    clipped lights) before edge detection. Returns ``(boxes, scores)`` with the outline coverage
    as the score.
    """
    import cv2

    y = luminance(np.asarray(encoded, dtype=np.float64))
    y8 = np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)
    y8 = cv2.GaussianBlur(y8, (5, 5), 0)
    edges = cv2.Canny(y8, int(low * 255), int(high * 255), L2gradient=True) > 0
    if exclude is not None:
        ex = cv2.dilate(np.asarray(exclude, np.uint8), np.ones((5, 5), np.uint8)) > 0
        edges &= ~ex
    k = np.ones((close_px, close_px), np.uint8)
    blobs = cv2.morphologyEx(edges.astype(np.uint8), cv2.MORPH_CLOSE, k)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(blobs, connectivity=8)
    total = y.shape[0] * y.shape[1]
    boxes, scores = [], []
    for i in range(1, n):
        x, yy, w, h, _area = stats[i]
        a = w * h
        if not (min_area_frac * total <= a <= max_area_frac * total):
            continue
        n_edge = np.count_nonzero(edges[yy:yy + h, x:x + w] & (lab[yy:yy + h, x:x + w] == i))
        cover = n_edge / (2.0 * (w + h))
        if cover < min_outline:
            continue
        boxes.append([x, yy, w, h])
        scores.append(float(min(cover, 1.0)))
    return as_boxes(boxes), np.asarray(scores, dtype=float)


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
