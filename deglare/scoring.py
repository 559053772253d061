"""Scoring: per-capture metrics, pooled metrics (AP, MOTA / MOTP), aggregation per group and the
up / level / down summary table of the protocol (:mod:`deglare.protocol`, after Alam, Kaleem and
Kelouwani (2024)); :func:`score_samples` and :func:`score_dataset` tie them together into a
:class:`ScoreResult`.
"""

from __future__ import annotations

import math
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from deglare.dataset_samples import dataset_samples
from deglare.metrics import cdp as cdp_m
from deglare.metrics import depth as depth_m
from deglare.metrics import detection as det_m
from deglare.metrics import image as img_m
from deglare.metrics import lanes as lane_m
from deglare.metrics import tracking as trk_m
from deglare.protocol import BASELINE, GLARE_LEVELS, METRICS, TABLE_TASKS, trend
from deglare.runner import MethodEntry, MethodRunner, resolve_methods
from deglare.samples import Sample
from simgen.errors import InputError, SimgenError

# --------------------------------------------------------------------------------------------
# per-capture scoring


@dataclass
class Options:
    """What to compute. ``hog`` runs the HOG pedestrian detector (needs >= 128 px rows after
    ``hog_upscale``); ``perception`` False limits scoring to the image metrics."""

    perception: bool = True
    hog: bool = True
    hog_upscale: float | None = None  # None: enlarge small images to 160 rows (at most 2x;
    # images under 64 rows have no pedestrian HOG's 64x128 window can find: skipped)
    hog_scale: float = 1.2  # HOG pyramid step (OpenCV's default 1.05 is 3-4x slower)
    dark_quantile: float = 0.3
    sgbm_disparities: int = 64
    depth_max_m: float = 80.0  # depth RMSE over reference depths <= 80 m (the KITTI cap, Geiger
    # et al. CVPR 2012 / Eigen et al. NIPS 2014): far pixels have sub-pixel disparities
    track_iou: float = 0.3
    mot_iou: float = 0.5
    min_gt_area_px: float = 16.0  # labelled boxes smaller than this are not scored (a 1x1 px
    # distant tail light is no detection target); CDP uses every object with >= 16 pixels


def _hog(enc, opts: Options):
    h = enc.shape[0]
    up = opts.hog_upscale or min(2.0, max(1.0, 160.0 / h))
    if h * up < 128:
        return None
    b, sc = det_m.detect_pedestrians_hog(enc, upscale=up, scale=opts.hog_scale)
    return b, sc


def _detections(enc, sat_mask, opts: Options, hog: bool = True) -> dict:
    """Detector outputs on one encoded image."""
    out = {}
    out["od"] = det_m.detect_objects_mser(enc, exclude=sat_mask)
    if opts.hog and hog:
        r = _hog(enc, opts)
        if r is not None:
            out["ped"] = r
    out["lanes"] = lane_m.detect_lane_points(enc)
    out["lights"] = det_m.detect_lights(enc, threshold=0.9, min_area=1)
    return out


def score_capture(s: Sample, methods: list[MethodEntry], runner: MethodRunner,
                  opts: Options) -> list[dict]:
    """Rows (one per method) of per-capture metrics and the raw detections needed for pooled
    metrics (``_dets`` keys, removed before reporting)."""
    gf_lin = s.load("linear", "glare_free", "")
    gf_enc = s.load("encoded", "glare_free", "")
    glare_lin = s.load("linear", "glare", "")
    sat = s.saturated()
    unsat = ~sat
    dark = img_m.dark_region_mask(gf_lin, opts.dark_quantile, exclude=sat)
    shape = gf_enc.shape[:2]
    lab = s.labels
    objs = [o for o in lab.objects if o["bbox"][2] * o["bbox"][3] >= opts.min_gt_area_px] \
        if lab else []
    gt_boxes = det_m.as_boxes([o["bbox"] for o in objs])
    ped_ids = lab.pedestrian_ids() if lab else set()
    gt_ped = det_m.as_boxes([o["bbox"] for o in objs if int(o["class_id"]) in ped_ids])
    light_ids = lab.light_ids() if lab else set()
    gt_lights = det_m.as_boxes([o["bbox"] for o in (lab.objects if lab else [])
                                if int(o["class_id"]) in light_ids])
    gt_lanes = lane_m.lane_points_from_polylines(lab.lanes) if lab and lab.lanes else None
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
        try:
            out_lin, out_enc = runner.run(m, s, "glare")
        except SimgenError as exc:  # the method refused this input: recorded, not fatal
            row["error"] = str(exc)
            row["_dets"] = {}
            row["_gt"] = {}
            rows.append(row)
            continue
        row["psnr_db"] = img_m.psnr_encoded(out_enc, gf_enc)
        row["ssim"] = img_m.ssim_encoded(out_enc, gf_enc) if min(shape) >= 7 else math.nan
        row["log_rmse"] = img_m.log_radiance_rmse(out_lin, gf_lin, unsat,
                                                  floor=1e-3 * s.saturation_dn)
        row["residual_glare"] = img_m.residual_glare(out_lin, gf_lin, glare_lin, dark)["fraction"]
        dets = {}
        try:
            ref_enc = runner.run(m, s, "uniform_gt")[1] if opts.perception else None
        except SimgenError as exc:
            row["error"] = f"on the uniform-light reference: {exc}"
            ref_enc = None
        if ref_enc is not None:
            # HOG only where a pedestrian could be found: frames without labels, or with a
            # labelled pedestrian (it is the slowest detector; elsewhere both sides are empty)
            hog = lab is None or bool(ped_ids & {int(o["class_id"]) for o in lab.objects})
            d_test = _detections(out_enc, sat, opts, hog)
            d_ref = _detections(ref_enc, None, opts, hog)
            dets = {"test": d_test, "ref": d_ref}
            row["od_union_iou_ref"] = det_m.union_iou(d_test["od"][0], d_ref["od"][0], shape)
            if lab is not None:
                row["od_union_iou_gt"] = det_m.union_iou(d_test["od"][0], gt_boxes, shape)
            if "ped" in d_test:
                row["ped_union_iou_ref"] = det_m.union_iou(d_test["ped"][0], d_ref["ped"][0],
                                                           shape)
            lr = lane_m.lane_point_rmse(d_test["lanes"], d_ref["lanes"])
            row["lane_rmse_ref"] = lr["rmse_px"]
            row["lane_points"] = lr["n_detected"]
            row["lane_points_ref"] = lr["n_reference"]
            if gt_lanes is not None and len(gt_lanes):
                row["lane_rmse_gt"] = lane_m.lane_point_rmse(d_test["lanes"], gt_lanes)["rmse_px"]
            if s.stereo and lab is not None and lab.focal_px and lab.baseline_m:
                try:
                    _, r_enc = runner.run(m, s, "glare", "_right")
                    _, rr_enc = runner.run(m, s, "uniform_gt", "_right")
                except (KeyError, SimgenError):
                    r_enc = None
                if r_enc is not None:
                    nd = min(opts.sgbm_disparities, max(16, (shape[1] // 3) // 16 * 16))
                    z = depth_m.depth_from_disparity(
                        depth_m.stereo_disparity(out_enc, r_enc, nd), lab.focal_px,
                        lab.baseline_m)
                    zr = depth_m.depth_from_disparity(
                        depth_m.stereo_disparity(ref_enc, rr_enc, nd), lab.focal_px,
                        lab.baseline_m)
                    row["depth_rmse_ref"] = depth_m.depth_rmse(
                        z, zr, max_depth_m=opts.depth_max_m)["rmse_m"]
                    if lab.depth_m is not None:
                        row["depth_rmse_gt"] = depth_m.depth_rmse(
                            z, lab.depth_m, max_depth_m=opts.depth_max_m)["rmse_m"]
            if patches:
                y = img_m.luminance(out_lin)
                vals = [cdp_m.cdp(y[om], y[bm], nominal_contrast=c0) for om, bm, c0 in patches]
                vals = [v for v in vals if np.isfinite(v)]
                row["cdp"] = float(np.mean(vals)) if vals else math.nan
        row["time_ms"] = (time.perf_counter() - t0) * 1e3
        row["_dets"] = dets
        row["_gt"] = {"boxes": gt_boxes, "ped": gt_ped, "lights": gt_lights,
                      "tracks": [(int(o["track_id"]), o["bbox"]) for o in objs]}
        rows.append(row)
    return rows


# --------------------------------------------------------------------------------------------
# pooled metrics and aggregation


def _coco_pair(rows, det_key, gt_key):
    gts, dts, refs = [], [], []
    for r in rows:
        d = r["_dets"]
        if det_key not in d.get("test", {}):
            continue
        b, sc = d["test"][det_key]
        dts.append({"boxes": b, "scores": sc})
        rb, _ = d["ref"][det_key]
        refs.append({"boxes": rb})
        gts.append({"boxes": r["_gt"][gt_key]})
    return gts, dts, refs


def pooled_metrics(rows: list[dict], seq_results: list[dict]) -> dict:
    """AP over the frames in ``rows``; MOTA / MOTP pooled over ``seq_results``."""
    out = {}
    if any(r.get("_dets") for r in rows):
        gts, dts, refs = _coco_pair(rows, "od", "boxes")
        if dts:
            g = det_m.coco_ap(gts, dts)
            out["od_ap_gt"], out["od_ap50_gt"] = g["AP"], g["AP50"]
            out["od_ap_ref"] = det_m.coco_ap(refs, dts)["AP"]
        gts, dts, _ = _coco_pair(rows, "ped", "ped")
        if dts:
            out["ped_ap_gt"] = det_m.coco_ap(gts, dts)["AP"]
        gts, dts, _ = _coco_pair(rows, "lights", "lights")
        if dts:
            out["lights_ap50_gt"] = det_m.coco_ap(gts, dts)["AP50"]
    for key in ("ref", "gt"):
        res = [sr[key] for sr in seq_results if sr.get(key)]
        n_gt = sum(r["n_gt"] for r in res)
        if n_gt:
            err = sum(r["misses"] + r["false_positives"] + r["id_switches"] for r in res)
            out[f"mota_{key}"] = 1.0 - err / n_gt
            nm = sum(r["matches"] for r in res)
            out[f"motp_{key}"] = (sum(r["motp"] * r["matches"] for r in res if r["matches"])
                                  / nm) if nm else math.nan
    out.pop("motp_gt", None)
    return out


def track_sequences(rows: list[dict], opts: Options) -> list[dict]:
    """SORT over each (sequence, camera, tf, exposure, method) of the object detections; CLEAR
    MOT against the reference tracks (same tracker on the uniform-light outputs) and the labels.
    """
    groups = defaultdict(list)
    for r in rows:
        if r.get("_dets"):
            groups[(r["sequence"], r["camera"], r["tf"], r["exposure_index"],
                    r["method"])].append(r)
    out = []
    for (seq, cam, tf, ei, meth), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["frame_index"])
        if len(rs) < 2:
            continue
        hyp = trk_m.track_sequence([r["_dets"]["test"]["od"][0] for r in rs],
                                   iou_threshold=opts.track_iou)
        ref = trk_m.track_sequence([r["_dets"]["ref"]["od"][0] for r in rs],
                                   iou_threshold=opts.track_iou)
        res = {"sequence": seq, "camera": cam, "tf": tf, "exposure_index": ei, "method": meth,
               "glare_level": max((r["glare_level"] for r in rs), key=_level_rank),
               "ref": trk_m.clear_mot(ref, hyp, opts.mot_iou)}
        gt = [r["_gt"]["tracks"] for r in rs]
        if any(gt):
            res["gt"] = trk_m.clear_mot(gt, hyp, opts.mot_iou)
        out.append(res)
    return out


def _level_rank(level):
    return GLARE_LEVELS.index(level) if level in GLARE_LEVELS else -1


def _mean(vals):
    v = [float(x) for x in vals if x is not None and not np.isnan(x)]
    return float(np.mean(v)) if v else math.nan


def aggregate(rows: list[dict], seq_results: list[dict], keys: tuple) -> list[dict]:
    """Mean of the per-capture metrics and the pooled metrics per group of ``keys``."""
    groups = defaultdict(list)
    for r in rows:
        groups[tuple(r[k] for k in keys)].append(r)
    sgroups = defaultdict(list)
    for sr in seq_results:
        if all(k in sr for k in keys):
            sgroups[tuple(sr[k] for k in keys)].append(sr)
    out = []
    for gk, rs in groups.items():
        a = dict(zip(keys, gk))
        a["n"] = len(rs)
        a["failed"] = sum(1 for r in rs if "error" in r)
        for name in METRICS:
            vals = [r[name] for r in rs if name in r]
            if vals:
                a[name] = _mean(vals)
        for extra in ("exposure_ms", "exposure_stops", "time_ms", "saturated_fraction"):
            vals = [r.get(extra) for r in rs if r.get(extra) is not None]
            if vals:
                a[extra] = _mean(vals)
        a.update(pooled_metrics(rs, sgroups.get(gk, [])))
        out.append(a)
    return out


def summary_table(by_level: list[dict], methods: list[str], tasks=TABLE_TASKS) -> dict:
    """``{glare_level: {method: {task: trend}}}`` against the ``input`` baseline."""
    idx = {(a["glare_level"], a["method"]): a for a in by_level}
    table = {}
    for level in GLARE_LEVELS:
        base = idx.get((level, BASELINE))
        if base is None:
            continue
        table[level] = {}
        for m in methods:
            if m == BASELINE or (level, m) not in idx:
                continue
            a = idx[(level, m)]
            table[level][m] = {t: trend(a.get(k), base.get(k), k) for t, k in tasks}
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
    seq_results: list = field(default_factory=list)
    gallery: list = field(default_factory=list)  # [{"title", "images": [(label, encoded)]}]
    timing_ms: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)

    def to_json(self) -> dict:
        from simgen.io.atomic import to_jsonable

        return _finite(to_jsonable({
            "kind": self.kind, "source": self.source, "methods": self.methods,
            "table": self.table, "by_level": self.by_level, "by_exposure": self.by_exposure,
            "rows": self.rows, "tracking": self.seq_results, "timing_ms": self.timing_ms,
            "notes": self.notes}))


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
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def score_samples(samples, methods: list[MethodEntry], opts: Options | None = None,
                  gallery_pick: Callable | None = None, source: str = "samples",
                  progress: Callable | None = None, executor: Callable | None = None
                  ) -> ScoreResult:
    """Score an iterable of :class:`Sample` with ``methods`` (see :func:`resolve_methods`).
    ``executor``: where :func:`score_capture` runs (e.g. :class:`deglare.parallel.RayScorer`;
    None: in-process)."""
    opts = opts or Options()
    runner = MethodRunner()
    rows: list[dict] = []
    best: dict = {}  # (camera, tf) -> (score, sample id, images)
    n = 0
    scored = (((s, score_capture(s, methods, runner, opts)) for s in samples)
              if executor is None else executor(samples, methods, opts, runner))
    for s, srows in scored:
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
    seq = track_sequences(rows, opts) if opts.perception else []
    by_exp = aggregate(rows, seq, ("tf", "exposure_index", "method"))
    by_level = aggregate(rows, seq, ("glare_level", "method"))
    names = [m.name for m in methods]
    table = summary_table(by_level, names)
    timing = {k: float(np.median(v)) for k, v in runner.times_ms.items() if v}
    gallery = [{"title": t, "images": im} for (_s, t, im) in best.values()]
    return ScoreResult("dataset", source, names, _strip(rows), by_exp, by_level, table, seq,
                       gallery, timing)


def score_dataset(root, methods="all", cameras=None, tfs=None, gsf=None,
                  opts: Options | None = None, exposures=None, progress=None,
                  frames_per_sequence: int | None = None, executor=None) -> ScoreResult:
    """Score a generated dataset directory (see :func:`dataset_samples`; ``executor``: see
    :func:`score_samples`)."""
    entries = resolve_methods(methods)
    samples = dataset_samples(root, cameras, tfs, gsf, exposures, frames_per_sequence)
    res = score_samples(samples, entries, opts, source=str(root), progress=progress,
                        executor=executor)
    if gsf is None:
        res.notes.append("methods used each camera profile's own GSF (perfect calibration)")
    return res


