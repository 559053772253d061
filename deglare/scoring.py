"""Scoring: per-capture metrics, pooled metrics (AP, MOTA / MOTP), aggregation per group and the
up / level / down summary table of the protocol (:mod:`deglare.protocol`, after Alam, Kaleem and
Kelouwani (2024)); :func:`score_samples` and :func:`score_dataset` tie them together into a
:class:`ScoreResult`.
"""

from __future__ import annotations

import math
import time
import warnings
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from deglare.dataset_samples import dataset_samples
from deglare.metrics import bootstrap as boot
from deglare.metrics import cdp as cdp_m
from deglare.metrics import depth as depth_m
from deglare.metrics import detection as det_m
from deglare.metrics import image as img_m
from deglare.metrics import lanes as lane_m
from deglare.metrics import tracking as trk_m
from deglare.perception.groups import GROUPS, label_group
from deglare.protocol import (
    BASELINE,
    BOOT_SEED,
    GLARE_LEVELS,
    METRICS,
    MIN_UNITS,
    N_BOOT,
    POOLED,
    SIGNIFICANCE,
    TABLE_TASKS,
)
from deglare.runner import MethodEntry, MethodRunner, resolve_methods
from deglare.samples import Sample
from simgen.errors import InputError, SimgenError

# --------------------------------------------------------------------------------------------
# per-capture scoring


@dataclass
class Options:
    """What to compute. ``perception`` False limits scoring to the image metrics; ``detector`` is
    a name for :func:`deglare.perception.load_detector` or a callable detector; ``reference``
    also scores the paper's protocol (the same algorithms on the method's output for the
    uniform-light capture: twice the work)."""

    perception: bool = True
    detector: object = "default"
    reference: bool = True
    min_height_px: float = 12.0  # labelled objects smaller than this are ignored (not scored)
    det_score: float = 0.5  # detections at least this confident: union IoU, reference "labels"
    track_score: float = 0.5  # detections the tracker is given
    dark_quantile: float = 0.3
    sgbm_disparities: int = 64
    depth_max_m: float = 80.0  # depth RMSE over reference depths <= 80 m (the KITTI cap, Geiger
    # et al. CVPR 2012 / Eigen et al. NIPS 2014): far pixels have sub-pixel disparities
    track_iou: float = 0.3
    mot_iou: float = 0.5
    n_boot: int = N_BOOT
    seed: int = BOOT_SEED


def _slug(group: str) -> str:
    return group.replace(" ", "_")


def _group_objects(lab, min_height: float) -> dict:
    """Per detector group: labelled boxes to score, boxes to ignore (too small), track ids."""
    out = {g: {"gt": [], "ignore": [], "tracks": [], "ids": []} for g in GROUPS}
    if lab is None:
        return out
    for o in lab.objects:
        g = label_group(lab.classes.get(int(o["class_id"]), ""))
        if g is None:
            continue
        b = [float(v) for v in o["bbox"]]
        if b[3] >= min_height:
            out[g]["gt"].append(b)
            out[g]["tracks"].append((int(o.get("track_id", o.get("id", 0))), b))
            out[g]["ids"].append(int(o.get("id", 0)))
        else:
            out[g]["ignore"].append(b)
    return out


def _split(dets) -> dict:
    """Detector output -> per group (boxes, scores, masks or None)."""
    out = {}
    for g in GROUPS:
        ds = [d for d in dets if d["class_name"] == g]
        out[g] = (det_m.as_boxes([d["bbox"] for d in ds]),
                  np.asarray([d["score"] for d in ds], np.float64),
                  [d.get("mask") for d in ds])
    return out


def _drop_ignored(boxes, scores, ignore, iou=0.5):
    ign = det_m.as_boxes(ignore)
    if not len(ign) or not len(boxes):
        return boxes, scores
    keep = det_m.box_iou(boxes, ign).max(axis=1) < iou
    return boxes[keep], scores[keep]


def _seg_iou(split, objs, lab):
    """(sum of mask IoUs, matches) of the detections with masks against the instance masks."""
    if lab is None or lab.instance is None:
        return None
    tot, n, any_mask = 0.0, 0, False
    for g in GROUPS:
        b, sc, masks = split[g]
        if not any(m is not None for m in masks) or not objs[g]["gt"]:
            continue
        any_mask = True
        iou = det_m.box_iou(b, objs[g]["gt"])
        taken = set()
        for i in np.argsort(-sc, kind="mergesort"):
            cand = [(iou[i, j], j) for j in range(iou.shape[1]) if j not in taken]
            if not cand or masks[i] is None:
                continue
            v, j = max(cand)
            if v < 0.5:
                continue
            taken.add(j)
            gm = lab.instance == objs[g]["ids"][j]
            dm = np.asarray(masks[i], bool)
            u = np.count_nonzero(gm | dm)
            tot += np.count_nonzero(gm & dm) / u if u else 0.0
            n += 1
    return (tot, n) if any_mask else None


def _perception(dets, ref, objs, shape, lab, opts: Options) -> tuple[dict, dict]:
    """Per-capture values and pooled records of one method's detections (``ref``: the
    reference's detections, or None)."""
    row, ev = {}, {"od": {}, "od_ref": {}, "tracks": {}}
    sp = _split(dets)
    for g in GROUPS:
        b, sc, _ = sp[g]
        ev["od"][g] = det_m.match_image(b, sc, objs[g]["gt"], objs[g]["ignore"],
                                        det_m.COCO_IOU_THRESHOLDS)
        tb, ts = _drop_ignored(b[sc >= opts.track_score], sc[sc >= opts.track_score],
                               objs[g]["ignore"])
        ev["tracks"][g] = tb
    gt_all = [(g, bb) for g in GROUPS for bb in objs[g]["gt"]]
    ign_all = [bb for g in GROUPS for bb in objs[g]["ignore"]]
    # recognition: detections on ignored objects are left out, as in OD
    keep = [d for d in dets if not ign_all or det_m.box_iou([d["bbox"]], ign_all).max() < 0.5]
    rc = det_m.recognition_counts([d["bbox"] for d in keep], [d["score"] for d in keep],
                                  [d["class_name"] for d in keep], [bb for _, bb in gt_all],
                                  [g for g, _ in gt_all])
    ev["or"] = rc
    row["or_matched"] = rc["matched"]
    seg = _seg_iou(sp, objs, lab)
    if seg is not None:
        ev["seg"] = {"sum": seg[0], "n": seg[1]}
    if ref is not None:
        rp = _split(ref)
        for g in GROUPS:
            b, sc, _ = sp[g]
            rb, rs, _ = rp[g]
            ev["od_ref"][g] = det_m.match_image(b, sc, rb[rs >= opts.det_score],
                                                iou_thresholds=(0.5,))
            rtb, _ = _drop_ignored(rb[rs >= opts.track_score], rs[rs >= opts.track_score],
                                   objs[g]["ignore"])
            ev["tracks"].setdefault("ref", {})[g] = rtb
        conf = [d["bbox"] for d in dets if d["score"] >= opts.det_score]
        rconf = [d["bbox"] for d in ref if d["score"] >= opts.det_score]
        row["od_union_iou_ref"] = det_m.union_iou(conf, rconf, shape)
    return row, ev


def _load_detector(opts: Options):
    if callable(opts.detector):
        return opts.detector
    from deglare.perception import load_detector

    return load_detector(str(opts.detector))


def detector_name(detector, opts: Options) -> str:
    """A stable name of the detector (its ``name``, a function's qualified name, or the name it
    was loaded by): no memory address, so ``results.json`` does not change between runs."""
    name = getattr(detector, "name", None)
    if name:
        return str(name)
    if not callable(opts.detector):
        return str(opts.detector)
    mod, qn = getattr(detector, "__module__", None), getattr(detector, "__qualname__", None)
    return f"{mod}:{qn}" if mod and qn else type(detector).__name__


def _detect(detector, image, name) -> list:
    from deglare.perception import check_detections

    dets = detector(image)
    if dets and isinstance(dets[0], dict) and any("mask" in d for d in dets):
        masks = [d.get("mask") for d in dets]
        out = check_detections(dets, name)
        for d, m in zip(out, masks):
            d["mask"] = m
        return out
    return check_detections(dets, name)


def score_capture(s: Sample, methods: list[MethodEntry], runner: MethodRunner,
                  opts: Options, detector=None) -> list[dict]:
    """Rows (one per method) of per-capture metrics and the records needed for pooled metrics
    and the bootstrap (``_eval`` / ``_gt`` keys, removed before reporting)."""
    gf_lin = s.load("linear", "glare_free", "")
    gf_enc = s.load("encoded", "glare_free", "")
    glare_lin = s.load("linear", "glare", "")
    sat = s.saturated()
    unsat = ~sat
    dark = img_m.dark_region_mask(gf_lin, opts.dark_quantile, exclude=sat)
    shape = gf_enc.shape[:2]
    lab = s.labels
    objs = _group_objects(lab, opts.min_height_px)
    gt_lanes = lane_m.lane_points_from_polylines(lab.lanes) if lab and lab.lanes else None
    if opts.perception and detector is None:
        detector = _load_detector(opts)
    det_name = detector_name(detector, opts) if opts.perception else ""
    patches = []
    if opts.perception and lab is not None and lab.instance is not None:
        y_gf = img_m.luminance(gf_lin)
        for _ob, om, bm in cdp_m.object_patches(lab.instance, lab.objects, exclude=sat):
            c0 = cdp_m.contrast(y_gf[om].mean(), max(y_gf[bm].mean(), 1e-9))
            patches.append((om, bm, float(c0)))
    rows = []
    for m in methods:
        t0 = time.perf_counter()
        row = {"frame_id": s.frame_id, "sequence": s.sequence, "frame_index": s.frame_index,
               "camera": s.camera, "exposure_index": s.exposure_index,
               "exposure_ms": s.exposure_ms, "exposure_stops": s.exposure_stops, "tf": s.tf,
               "glare_level": s.glare_level, "method": m.name, "stage": m.stage,
               "saturated_fraction": float(sat.mean())}
        gt = {"tracks": {g: objs[g]["tracks"] for g in GROUPS}}
        try:
            out_lin, out_enc = runner.run(m, s, "glare")
        except SimgenError as exc:  # the method refused this input: recorded, not fatal
            row["error"] = str(exc)
            row["_eval"] = {}
            row["_gt"] = gt
            rows.append(row)
            continue
        row["psnr_db"] = img_m.psnr_encoded(out_enc, gf_enc)
        row["ssim"] = img_m.ssim_encoded(out_enc, gf_enc) if min(shape) >= 7 else math.nan
        row["log_rmse"] = img_m.log_radiance_rmse(out_lin, gf_lin, unsat,
                                                  floor=1e-3 * s.saturation_dn)
        row["residual_glare"] = img_m.residual_glare(out_lin, gf_lin, glare_lin, dark)["fraction"]
        ev = {}
        if opts.perception:
            ref_enc = None
            if opts.reference:
                try:
                    ref_enc = runner.run(m, s, "uniform_gt")[1]
                except SimgenError as exc:
                    row["error"] = f"on the uniform-light reference: {exc}"
            dets = _detect(detector, out_enc, det_name)
            ref = _detect(detector, ref_enc, det_name) if ref_enc is not None else None
            prow, ev = _perception(dets, ref, objs, shape, lab, opts)
            row.update(prow)
            lanes = lane_m.detect_lane_points(out_enc)
            row["lane_points"] = int(len(lanes))
            if gt_lanes is not None and len(gt_lanes):
                row["lane_rmse_gt"] = lane_m.lane_point_rmse(lanes, gt_lanes)["rmse_px"]
            if ref_enc is not None:
                row["lane_rmse_ref"] = lane_m.lane_point_rmse(
                    lanes, lane_m.detect_lane_points(ref_enc))["rmse_px"]
            if s.stereo and lab is not None and lab.focal_px and lab.baseline_m:
                row.update(_depth(m, s, runner, out_enc, ref_enc, lab, shape, opts))
            if patches:
                y = img_m.luminance(out_lin)
                vals = [cdp_m.cdp(y[om], y[bm], nominal_contrast=c0) for om, bm, c0 in patches]
                vals = [v for v in vals if np.isfinite(v)]
                row["cdp"] = float(np.mean(vals)) if vals else math.nan
        row["time_ms"] = (time.perf_counter() - t0) * 1e3
        row["_eval"] = ev
        row["_gt"] = gt
        rows.append(row)
    return rows


def _depth(m, s, runner, out_enc, ref_enc, lab, shape, opts) -> dict:
    out = {}
    try:
        _, r_enc = runner.run(m, s, "glare", "_right")
        rr_enc = runner.run(m, s, "uniform_gt", "_right")[1] if ref_enc is not None else None
    except (KeyError, SimgenError):
        return out
    nd = min(opts.sgbm_disparities, max(16, (shape[1] // 3) // 16 * 16))
    z = depth_m.depth_from_disparity(depth_m.stereo_disparity(out_enc, r_enc, nd),
                                     lab.focal_px, lab.baseline_m)
    if lab.depth_m is not None:
        out["depth_rmse_gt"] = depth_m.depth_rmse(z, lab.depth_m,
                                                  max_depth_m=opts.depth_max_m)["rmse_m"]
    if rr_enc is not None:
        zr = depth_m.depth_from_disparity(depth_m.stereo_disparity(ref_enc, rr_enc, nd),
                                          lab.focal_px, lab.baseline_m)
        out["depth_rmse_ref"] = depth_m.depth_rmse(z, zr, max_depth_m=opts.depth_max_m)["rmse_m"]
    return out


# --------------------------------------------------------------------------------------------
# pooled metrics: statistics of weighted units (see deglare.metrics.bootstrap)

_OD_KEYS = {f"od_ap50_{_slug(g)}": g for g in GROUPS}


def _map_stat(groups, key="od", threshold_index=0):
    """mAP over ``groups`` of capture units (the ``_eval`` of rows); groups without a labelled
    object in a resample are left out of that resample's mean."""

    def stat(units, w):
        vals = []
        for g in groups:
            recs = [u[key][g] for u in units]
            vals.append(det_m.pooled_ap(recs, w, threshold_index))
        v = np.asarray(vals)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmean(v, axis=0) if len(v) else np.full(len(w), np.nan)

    return stat


def _or_stat(units, w):
    return boot.ratio_stat("correct", "matched")([u["or"] for u in units], w)


def _seg_stat(units, w):
    return boot.ratio_stat("sum", "n")([u.get("seg", {"sum": 0.0, "n": 0}) for u in units], w)


def _mota_stat(units, w):
    err = np.asarray([u["misses"] + u["false_positives"] + u["id_switches"] for u in units],
                     np.float64)
    ngt = np.asarray([u["n_gt"] for u in units], np.float64)
    e, n = w @ err, w @ ngt
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, 1.0 - e / np.where(n > 0, n, 1.0), np.nan)


def _idf1_stat(units, w):
    idtp = np.asarray([u["idtp"] for u in units], np.float64)
    den = np.asarray([u["n_gt"] + u["n_hyp"] for u in units], np.float64)
    a, d = w @ idtp, w @ den
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(d > 0, 2.0 * a / np.where(d > 0, d, 1.0), np.nan)


def _groups_with_gt(units, key="od"):
    return [g for g in GROUPS if sum(u[key][g]["n_gt"] for u in units) > 0]


def capture_statistic(metric: str, units: list):
    """``(stat, count)`` of a pooled per-capture metric over capture units (``_eval`` dicts);
    ``count`` is what the value rests on (labelled objects, matches)."""
    units = [u for u in units if u]
    if not units:
        return None, 0
    if metric in ("od_map50_gt", "od_map_gt"):
        gs = _groups_with_gt(units)
        return _map_stat(gs, "od", 0 if metric == "od_map50_gt" else None), \
            sum(u["od"][g]["n_gt"] for u in units for g in gs)
    if metric in _OD_KEYS:
        g = _OD_KEYS[metric]
        return _map_stat([g], "od", 0), sum(u["od"][g]["n_gt"] for u in units)
    if metric == "od_ap50_ref":
        if not all(u.get("od_ref") for u in units):
            return None, 0
        gs = _groups_with_gt(units, "od_ref")
        return _map_stat(gs, "od_ref", 0), sum(u["od_ref"][g]["n_gt"] for u in units
                                                 for g in gs)
    if metric == "or_accuracy":
        return _or_stat, sum(u["or"]["matched"] for u in units)
    if metric == "seg_mask_iou":
        if not any("seg" in u for u in units):
            return None, 0
        return _seg_stat, sum(u.get("seg", {"n": 0})["n"] for u in units)
    raise KeyError(metric)


def frame_statistic(metric: str):
    return {"mota_gt": _mota_stat, "idf1_gt": _idf1_stat, "mota_ref": _mota_stat}[metric]


def _value(stat, units) -> float:
    if stat is None or not units:
        return math.nan
    return float(stat(units, np.ones((1, len(units))))[0])


def pooled_metrics(rows: list[dict], frame_units: list[dict]) -> dict:
    """Pooled metrics of the captures in ``rows`` and the tracked frames ``frame_units`` (see
    :func:`track_sequences`), each with its count ``n_<metric>``."""
    out = {}
    units = [r["_eval"] for r in rows if r.get("_eval")]
    if units:
        for k in ("od_map50_gt", "od_map_gt", *_OD_KEYS, "od_ap50_ref", "or_accuracy",
                  "seg_mask_iou"):
            stat, n = capture_statistic(k, units)
            if stat is not None:
                out[k], out[f"n_{k}"] = _value(stat, units), n
    for k in ("mota_gt", "idf1_gt", "mota_ref"):
        fu = [f[k] for f in frame_units if k in f]
        if fu:
            out[k] = _value(frame_statistic(k), fu)
            out[f"n_{k}"] = int(sum(u["n_gt"] for u in fu))
    gtu = [f["mota_gt"] for f in frame_units if "mota_gt" in f]
    nm = sum(u["matches"] for u in gtu)
    if nm:
        out["motp_gt"] = sum(u["overlap"] for u in gtu) / nm
        out["n_motp_gt"] = int(nm)
    return out


def track_sequences(rows: list[dict], opts: Options) -> list[dict]:
    """SORT over each (sequence, camera, tf, exposure, method) of the detector's confident boxes,
    per group; CLEAR MOT and IDF1 against the labelled tracks (and, with a reference, against the
    same tracker on the uniform-light outputs). Returns one unit per tracked frame:
    ``{"key": capture key, "method", "glare_level", "mota_gt": counts, "idf1_gt": counts,
    "mota_ref": counts}`` (counts summed over the groups)."""
    groups = defaultdict(list)
    for r in rows:
        if r.get("_eval"):
            groups[(r["sequence"], r["camera"], r["tf"], r["exposure_index"],
                    r["method"])].append(r)
    out = []
    for (_seq, _cam, _tf, _ei, meth), rs in sorted(groups.items(), key=lambda kv: kv[0]):
        rs = sorted(rs, key=lambda r: r["frame_index"])
        if len(rs) < 2:
            continue
        units = [{"key": _key(r), "method": meth, "glare_level": r["glare_level"]} for r in rs]
        acc = [defaultdict(float) for _ in rs]
        acc_i = [defaultdict(float) for _ in rs]
        acc_r = [defaultdict(float) for _ in rs]
        has_ref = all("ref" in r["_eval"]["tracks"] for r in rs)
        for g in GROUPS:
            hyp = _track([r["_eval"]["tracks"][g] for r in rs], opts)
            gt = [r["_gt"]["tracks"][g] for r in rs]
            mot = trk_m.clear_mot(gt, hyp, opts.mot_iou)
            idf = trk_m.idf1(gt, hyp, opts.mot_iou)
            for i, pf in enumerate(mot["per_frame"]):
                for k, v in pf.items():
                    acc[i][k] += v
                acc_i[i]["idtp"] += idf["per_frame_idtp"][i]
                acc_i[i]["n_gt"] += pf["n_gt"]
                acc_i[i]["n_hyp"] += pf["n_hyp"]
            if has_ref:
                ref = _track([r["_eval"]["tracks"]["ref"][g] for r in rs], opts)
                mr = trk_m.clear_mot(ref, hyp, opts.mot_iou)
                for i, pf in enumerate(mr["per_frame"]):
                    for k, v in pf.items():
                        acc_r[i][k] += v
        for i, u in enumerate(units):
            u["mota_gt"] = dict(acc[i])
            u["idf1_gt"] = dict(acc_i[i])
            if has_ref:
                u["mota_ref"] = dict(acc_r[i])
        out.extend(units)
    return out


def _track(frames, opts):
    return trk_m.track_sequence(frames, iou_threshold=opts.track_iou)


def _key(r) -> tuple:
    return (r["frame_id"], r["camera"], r["exposure_index"], r["tf"])


def _level_rank(level):
    return GLARE_LEVELS.index(level) if level in GLARE_LEVELS else -1


def _mean(vals):
    v = [float(x) for x in vals if x is not None and not np.isnan(x)]
    return float(np.mean(v)) if v else math.nan


def aggregate(rows: list[dict], frame_units: list[dict], keys: tuple) -> list[dict]:
    """Mean of the per-capture metrics and the pooled metrics per group of ``keys``, with the
    count of each (``n_<metric>``: captures where the metric is defined, or what a pooled metric
    rests on)."""
    groups = defaultdict(list)
    for r in rows:
        groups[tuple(r[k] for k in keys)].append(r)
    fgroups = defaultdict(list)
    if frame_units:
        rkey = {(_key(r), r["method"]): r for r in rows}
        for f in frame_units:
            r = rkey.get((f["key"], f["method"]))
            if r is not None:
                fgroups[tuple(r[k] for k in keys)].append(f)
    out = []
    for gk, rs in groups.items():
        a = dict(zip(keys, gk))
        a["n"] = len(rs)
        a["failed"] = sum(1 for r in rs if "error" in r)
        for name in METRICS:
            if name in POOLED:
                continue
            vals = [r[name] for r in rs if name in r]
            if vals:
                a[name] = _mean(vals)
                a[f"n_{name}"] = sum(1 for v in vals if v is not None and not np.isnan(v))
        for extra in ("exposure_ms", "exposure_stops", "saturated_fraction"):
            vals = [r.get(extra) for r in rs if r.get(extra) is not None]
            if vals:
                a[extra] = _mean(vals)
        a.update(pooled_metrics(rs, fgroups.get(gk, [])))
        out.append(a)
    return out


def compare(metric: str, rows_m: list, rows_b: list, frames_m: list, frames_b: list,
            n_boot: int = N_BOOT, seed: int = 0) -> dict:
    """Paired bootstrap of ``metric`` (method rows / frames against the baseline's) over the
    units both have: captures (per-capture metrics, AP, OR) or tracked frames (MOTA, IDF1).
    Returns the :func:`deglare.metrics.bootstrap.paired_bootstrap` result plus ``unit``,
    ``count`` (what the pooled values rest on) and ``trend``."""
    higher = METRICS[metric][1]
    if POOLED.get(metric) == "frames":  # counts: labelled boxes in the frames
        fb = {f["key"]: f for f in frames_b if metric in f}
        pairs = [(f[metric], fb[f["key"]][metric]) for f in frames_m
                 if metric in f and f["key"] in fb]
        ua, ub = [p[0] for p in pairs], [p[1] for p in pairs]
        stat, unit = frame_statistic(metric), "frames"
        count = int(sum(u["n_gt"] for u in ub))
    elif metric in POOLED:
        rb = {_key(r): r for r in rows_b if r.get("_eval")}
        pairs = [(r["_eval"], rb[_key(r)]["_eval"]) for r in rows_m
                 if r.get("_eval") and _key(r) in rb]
        ua, ub = [p[0] for p in pairs], [p[1] for p in pairs]
        stat, count = capture_statistic(metric, ub)
        unit = "captures"
        if stat is None:
            ua = ub = []
    else:
        rb = {_key(r): r.get(metric) for r in rows_b}
        pairs = [(r[metric], rb[_key(r)]) for r in rows_m
                 if _finite_or_inf(r.get(metric)) and _finite_or_inf(rb.get(_key(r)))]
        ua, ub = [p[0] for p in pairs], [p[1] for p in pairs]
        stat, unit, count = boot.mean_stat, "captures", len(pairs)
    res = boot.paired_bootstrap(stat, ua, ub, n_boot, seed) if ua else \
        boot.paired_bootstrap(boot.mean_stat, [], [], n_boot, seed)
    res.update(unit=unit, count=int(count), metric=metric,
               trend=boot.call(res, higher, MIN_UNITS))
    return res


def _finite_or_inf(v) -> bool:
    return v is not None and not (isinstance(v, float) and math.isnan(v))


def summary_table(rows: list[dict], frame_units: list[dict], methods: list[str],
                  tasks=TABLE_TASKS, n_boot: int = N_BOOT, seed: int = BOOT_SEED) -> dict:
    """``{glare_level: {method: {task: cell}}}``: each cell the paired bootstrap comparison of
    :func:`compare` of the method with the ``input`` baseline on that level's units."""
    by_lm = defaultdict(list)
    for r in rows:
        by_lm[(r["glare_level"], r["method"])].append(r)
    fr_lm = defaultdict(list)
    lvl = {(_key(r), r["method"]): r["glare_level"] for r in rows}
    for f in frame_units:
        lv = lvl.get((f["key"], f["method"]))
        if lv is not None:
            fr_lm[(lv, f["method"])].append(f)
    table = {}
    for level in GLARE_LEVELS:
        if (level, BASELINE) not in by_lm:
            continue
        table[level] = {}
        for m in methods:
            if m == BASELINE or (level, m) not in by_lm:
                continue
            table[level][m] = {
                t: compare(k, by_lm[(level, m)], by_lm[(level, BASELINE)], fr_lm[(level, m)],
                           fr_lm[(level, BASELINE)], n_boot,
                           boot.cell_seed(seed, level, m, k))
                for t, k in tasks}
    return table


def _strip(rows):
    return [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]


# --------------------------------------------------------------------------------------------
# top level


@dataclass
class ScoreResult:
    kind: str  # "dataset" | "real"
    source: str
    methods: list
    rows: list  # per capture and method (no private keys)
    by_exposure: list
    by_level: list
    table: dict
    seq_results: list = field(default_factory=list)  # tracked frames (counts per frame)
    gallery: list = field(default_factory=list)  # [{"title", "images": [(label, encoded)]}]
    timing_ms: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    detector: str | None = None
    run_notes: list = field(default_factory=list)  # notes with wall-clock times (not in JSON)
    timing_n: dict = field(default_factory=dict)  # method -> number of timed calls

    def to_json(self) -> dict:
        """Every number, without wall-clock times (those are in :meth:`timing_json`): the same
        data and options give the same document byte for byte."""
        from simgen.io.atomic import to_jsonable

        rows = [{k: v for k, v in r.items() if k != "time_ms"} for r in self.rows]
        return _finite(to_jsonable({
            "kind": self.kind, "source": self.source, "methods": self.methods,
            "detector": self.detector, "significance": SIGNIFICANCE,
            "table": self.table, "by_level": self.by_level, "by_exposure": self.by_exposure,
            "rows": rows, "tracking": self.seq_results, "notes": self.notes}))

    def timing_json(self) -> dict:
        from simgen.io.atomic import to_jsonable

        return _finite(to_jsonable({
            "method_median_ms": self.timing_ms, "method_calls": self.timing_n,
            "notes": self.run_notes,
            "rows": [{k: r.get(k) for k in ("frame_id", "camera", "exposure_index", "tf",
                                             "method", "time_ms")} for r in self.rows]}))


def _finite(obj):
    """JSON-safe copy: NaN -> None, +-inf -> "inf" / "-inf"."""
    if isinstance(obj, float):
        if math.isnan(obj):
            return None
        if math.isinf(obj):
            return "inf" if obj > 0 else "-inf"
        return obj
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def score_samples(samples, methods: list[MethodEntry], opts: Options | None = None,
                  gallery_pick: Callable | None = None, source: str = "samples",
                  progress: Callable | None = None) -> ScoreResult:
    """Score an iterable of :class:`Sample` with ``methods`` (see :func:`resolve_methods`)."""
    opts = opts or Options()
    runner = MethodRunner()
    detector = _load_detector(opts) if opts.perception else None
    rows: list[dict] = []
    best: dict = {}  # (camera, tf) -> (score, sample id, images)
    n = 0
    for s in samples:
        srows = score_capture(s, methods, runner, opts, detector)
        rows.extend(srows)
        n += 1
        if progress:
            progress(n, s)
        key = (s.camera, s.tf)
        # gallery: per camera and TF, the most saturated capture of a first frame
        score = (s.frame_index == 0, srows[0]["saturated_fraction"])
        if key not in best or score > best[key][0]:
            imgs = [("glare input", s.load("encoded", "glare", "")),
                    ("glare-free", s.load("encoded", "glare_free", "")),
                    ("uniform-light GT", s.load("encoded", "uniform_gt", ""))]
            for m in methods:
                if m.stage != "none":
                    try:
                        imgs.append((m.name, runner.run(m, s, "glare")[1]))
                    except SimgenError:
                        imgs.append((f"{m.name} (failed)", np.zeros_like(imgs[0][1])))
            best[key] = (score, f"{s.frame_id} {s.camera} e{s.exposure_index:02d} {s.tf} "
                                f"({s.glare_level} glare)", imgs)
    if not rows:
        raise InputError(f"{source}: nothing to score (no capture matched)")
    frames = track_sequences(rows, opts) if opts.perception else []
    by_exp = aggregate(rows, frames, ("tf", "exposure_index", "method"))
    by_level = aggregate(rows, frames, ("glare_level", "method"))
    names = [m.name for m in methods]
    table = summary_table(rows, frames, names, n_boot=opts.n_boot, seed=opts.seed)
    timing = {k: float(np.median(v)) for k, v in runner.times_ms.items() if v}
    gallery = [{"title": t, "images": im} for (_s, t, im) in best.values()]
    notes = []
    det_name = None
    if opts.perception:
        det_name = detector_name(detector, opts)
        notes.append(f"detector: {det_name}; labelled objects under {opts.min_height_px:g} px "
                     f"tall are ignored; the tracker takes detections with score >= "
                     f"{opts.track_score:g}")
        if not any(r.get("_eval", {}).get("seg") for r in rows):
            notes.append("segmentation (SEG): n/a, the detector gives no masks")
        if not opts.reference:
            notes.append("reference comparisons (the paper's protocol: the same algorithm on the "
                         "method's output for the uniform-light capture) not scored")
    res = ScoreResult("dataset", source, names, _strip(rows), by_exp, by_level, table,
                      [_strip_frame(f) for f in frames], gallery, timing, notes, det_name,
                      timing_n={k: len(v) for k, v in runner.times_ms.items() if v})
    return res


def _strip_frame(f):
    return {"frame_id": f["key"][0], "camera": f["key"][1], "exposure_index": f["key"][2],
            "tf": f["key"][3], "method": f["method"], "glare_level": f["glare_level"],
            **{k: f[k] for k in ("mota_gt", "idf1_gt", "mota_ref") if k in f}}


def score_dataset(root, methods="all", cameras=None, tfs=None, gsf=None,
                  opts: Options | None = None, exposures=None, progress=None,
                  frames_per_sequence: int | None = None) -> ScoreResult:
    """Score a generated dataset directory (see :func:`dataset_samples`)."""
    entries = resolve_methods(methods)
    samples = dataset_samples(root, cameras, tfs, gsf, exposures, frames_per_sequence)
    res = score_samples(samples, entries, opts, source=str(root), progress=progress)
    if gsf is None:
        res.notes.append("methods used each camera profile's own GSF (perfect calibration)")
    return res
