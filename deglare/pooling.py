"""Pooling and significance: metrics pooled over captures (AP per group, recognition,
segmentation, MOTA / IDF1 over tracked sequences), their aggregation per glare level, and the
paired bootstrap comparison of each method against the input that calls every up / level / down
cell of the summary table (the rule: :data:`deglare.protocol.SIGNIFICANCE`)."""

from __future__ import annotations

import math
import warnings
from collections import defaultdict

import numpy as np

from deglare.metrics import bootstrap as boot
from deglare.metrics import detection as det_m
from deglare.metrics import tracking as trk_m
from deglare.perception.groups import GROUPS
from deglare.protocol import (
    BASELINE,
    BOOT_SEED,
    GLARE_LEVELS,
    METRICS,
    MIN_UNITS,
    N_BOOT,
    POOLED,
    TABLE_TASKS,
)


def _slug(group: str) -> str:
    return group.replace(" ", "_")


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


def track_sequences(rows: list[dict], opts) -> list[dict]:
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
