"""Scoring: per-capture metrics, pooled metrics (AP, MOTA / MOTP), aggregation per group and the
up / level / down summary table of the protocol (:mod:`deglare.protocol`, after Alam, Kaleem and
Kelouwani (2024)); :func:`score_samples` and :func:`score_dataset` tie them together into a
:class:`ScoreResult`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from deglare.dataset_samples import dataset_samples
from deglare.metrics import cdp as cdp_m
from deglare.metrics import depth as depth_m
from deglare.metrics import detection as det_m
from deglare.metrics import image as img_m
from deglare.metrics import lanes as lane_m
from deglare.perception.groups import GROUPS, label_group
from deglare.pooling import aggregate, summary_table, track_sequences
from deglare.protocol import (
    BOOT_SEED,
    N_BOOT,
    SIGNIFICANCE,
)
from deglare.runner import MethodEntry, MethodRunner, resolve_methods
from deglare.samples import IDEAL_KIND, Sample
from deglare.working import sample_working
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


def detector_for(opts: Options):
    """The detector ``opts.detector`` names (a callable is used as it is)."""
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


def noise_free_reference(s: Sample) -> tuple:
    """(linear DN, encoded) of the sample's noise-free glare-free reference (the expected DN of
    the glare-free capture), encoded as the camera writes a capture (:meth:`Sample.encode`), so
    an output equal to it scores PSNR = inf; (None, None) when the sample has none."""
    try:
        lin = s.load("linear", IDEAL_KIND, "")
    except KeyError:
        return None, None
    return lin, s.encode(lin)


def score_capture(s: Sample, methods: list[MethodEntry], runner: MethodRunner,
                  opts: Options, detector=None) -> list[dict]:
    """Rows (one per method) of per-capture metrics and the records needed for pooled metrics
    and the bootstrap (``_eval`` / ``_gt`` keys, removed before reporting)."""
    gf_lin = s.load("linear", "glare_free", "")
    gf_enc = s.load("encoded", "glare_free", "")
    glare_lin = s.load("linear", "glare", "")
    ideal_lin, ideal_enc = noise_free_reference(s)
    sat = s.saturated()
    unsat = ~sat
    dark = img_m.dark_region_mask(gf_lin, opts.dark_quantile, exclude=sat)
    shape = gf_enc.shape[:2]
    lab = s.labels
    objs = _group_objects(lab, opts.min_height_px)
    gt_lanes = lane_m.lane_points_from_polylines(lab.lanes) if lab and lab.lanes else None
    if opts.perception and detector is None:
        detector = detector_for(opts)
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
        detail = runner.detail(m, s, "glare")
        if detail is not None:  # spa: its working (dark points, classes, radiance, solver)
            row["spa_working"] = sample_working(s, detail, m.params).summary
        if ideal_lin is not None:  # the same image metrics against the noise-free reference
            row["psnr_db_ideal"] = img_m.psnr_encoded(out_enc, ideal_enc)
            row["ssim_ideal"] = (img_m.ssim_encoded(out_enc, ideal_enc) if min(shape) >= 7
                                 else math.nan)
            row["log_rmse_ideal"] = img_m.log_radiance_rmse(out_lin, ideal_lin, unsat,
                                                            floor=1e-3 * s.saturation_dn)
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


GALLERY_MAX_CLIPPED = 0.10  # an informative gallery capture clips at most this share


def gallery_score(sample: Sample, row: dict) -> tuple:
    """How informative a capture is for the gallery (larger is better; one capture is shown per
    sequence, camera and TF): a first frame, then at most ``GALLERY_MAX_CLIPPED`` of its pixels
    clipped, then the highest exposure among those (the most of the scene with little lost to
    saturation); when every capture clips more, the least clipped."""
    sat = row["saturated_fraction"]
    ok = sat <= GALLERY_MAX_CLIPPED
    return (sample.frame_index == 0, ok, sample.exposure_index if ok else -sat)


def score_samples(samples, methods: list[MethodEntry], opts: Options | None = None,
                  gallery_pick: Callable | None = None, source: str = "samples",
                  progress: Callable | None = None, executor: Callable | None = None
                  ) -> ScoreResult:
    """Score an iterable of :class:`Sample` with ``methods`` (see :func:`resolve_methods`).
    ``gallery_pick(sample, row) -> comparable``: which capture of each sequence, camera and TF
    the gallery shows (the largest; default :func:`gallery_score`). ``executor``: where
    :func:`score_capture` runs (e.g. :class:`deglare.parallel.RayScorer`; None: in-process)."""
    opts = opts or Options()
    runner = MethodRunner()
    detector = detector_for(opts) if opts.perception else None
    rows: list[dict] = []
    best: dict = {}  # (camera, tf) -> (score, sample id, images)
    n = 0
    scored = (((s, score_capture(s, methods, runner, opts, detector)) for s in samples)
              if executor is None else executor(samples, methods, opts, runner))
    for s, srows in scored:
        rows.extend(srows)
        n += 1
        if progress:
            progress(n, s)
        key = (s.sequence, s.camera, s.tf)
        score = (gallery_pick or gallery_score)(s, srows[0])
        if key not in best or score > best[key][0]:
            imgs = [("glare input", s.load("encoded", "glare", "")),
                    ("glare-free", s.load("encoded", "glare_free", "")),
                    ("uniform-light GT", s.load("encoded", "uniform_gt", ""))]
            extra = {}
            for m in methods:
                if m.stage != "none":
                    try:
                        imgs.append((m.name, runner.run(m, s, "glare")[1]))
                    except SimgenError:
                        imgs.append((f"{m.name} (failed)", np.zeros_like(imgs[0][1])))
                        continue
                    detail = runner.detail(m, s, "glare")
                    if detail is not None:  # the overlay of spa's working
                        extra["spa_working"] = sample_working(s, detail, m.params)
            best[key] = (score, f"{s.frame_id} {s.camera} e{s.exposure_index:02d} {s.tf} "
                                f"({s.glare_level} glare)", imgs, extra)
    if not rows:
        raise InputError(f"{source}: nothing to score (no capture matched)")
    frames = track_sequences(rows, opts) if opts.perception else []
    by_exp = aggregate(rows, frames, ("tf", "exposure_index", "method"))
    by_level = aggregate(rows, frames, ("glare_level", "method"))
    names = [m.name for m in methods]
    table = summary_table(rows, frames, names, n_boot=opts.n_boot, seed=opts.seed)
    timing = {k: float(np.median(v)) for k, v in runner.times_ms.items() if v}
    gallery = [{"title": t, "images": im, **ex} for (_s, t, im, ex) in best.values()]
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
