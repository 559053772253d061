"""Score glare-reduction methods on paired datasets (and on folders of real photos).

Protocol
--------
For every capture of a dataset (frame x camera x exposure x transfer function) and every method
(plus ``input``, the unprocessed glare capture, the baseline of every comparison):

* the method runs on the glare capture at its stage: ``linear`` methods (the paper's "glare
  reduction A") on the linear DN capture, with ``saturation`` = the clip level of each channel
  (``saturation_dn`` times the white-balance gain); their output is encoded with the capture's
  transfer function and quantised to its bits, as the camera would. ``encoded`` methods ("B") run
  on the encoded capture (``saturation = 1``); their output is decoded for the linear metrics.
  Linear-stage results do not depend on the TF, so they are computed once per exposure and
  encoded for every TF.
* **Image metrics** against the glare-free counterpart (same camera, exposure and noise seed,
  GSF = delta): PSNR and SSIM of the encoded images; log10-luminance RMSE on pixels unsaturated
  in the glare capture; residual glare (mean excess luminance left in the darkest 30 % of the
  glare-free capture, as a fraction of the input's excess).
* **Perception metrics**, each algorithm run on the method's output and scored two ways:
  with the exact labels, and with the paper's protocol, where the reference is the *same
  algorithm* run on the *same method's* output for the uniform-light ground-truth capture
  (Alam, Kaleem, Kelouwani 2024, Sec. V). Algorithms (all offline, CPU): the MSER object
  detector (category-agnostic) and OpenCV's HOG pedestrian detector (mean IoU of the union of
  boxes; COCO AP via pycocotools), classical lane detection (RMSE of lane points and the
  number of points), SGBM depth on stereo pairs (depth RMSE), a SORT tracker over each
  sequence (MOTA, MOTP), and the IEEE P2020 contrast detection probability of every labelled
  object against its surrounding ring (nominal contrast from the glare-free capture).

Pooled metrics (AP, MOTA, MOTP) are computed over the frames / sequences of a group; per-frame
metrics are averaged. Groups: per exposure (for the plots) and per glare level (for the summary
table: ``up`` / ``level`` / ``down`` of each method against ``input``).

Real photos (a folder of 8-bit images without ``manifest.json``): image-only scoring, the
no-reference statistics of :func:`deglare.metrics.image.no_reference_stats`; when the folder has
a ``pairs.csv`` (``flare,clear`` columns) the clear photo is the reference: PSNR/SSIM, and the
protocol's detection / lane comparisons with the clear photo run through the same method.
"""

from __future__ import annotations

import csv
import math
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from deglare.metrics import cdp as cdp_m
from deglare.metrics import depth as depth_m
from deglare.metrics import detection as det_m
from deglare.metrics import image as img_m
from deglare.metrics import lanes as lane_m
from deglare.metrics import tracking as trk_m
from simgen.errors import InputError, SimgenError
from simgen.io.png import read_png

BASELINE = "input"
KINDS = ("glare", "glare_free", "uniform_gt")
GLARE_LEVELS = ("low", "moderate", "high")
PEDESTRIAN_NAMES = ("pedestrian", "person", "people", "walker")
LIGHT_WORDS = ("light", "lamp", "headlamp", "headlight")  # class names containing these
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")

# metric name -> (task, higher_is_better, absolute tolerance of "level", description)
METRICS = {
    "psnr_db": ("image", True, 0.1, "PSNR vs glare-free, encoded (dB)"),
    "ssim": ("image", True, 0.005, "SSIM vs glare-free, encoded"),
    "log_rmse": ("image", False, 0.005, "log10-luminance RMSE on unsaturated pixels (decades)"),
    "residual_glare": ("image", False, 0.01, "residual glare fraction in dark regions"),
    "od_union_iou_ref": ("detection", True, 0.01,
                         "objects: mean IoU of box unions vs uniform-light reference"),
    "od_union_iou_gt": ("detection", True, 0.01, "objects: mean IoU of box unions vs labels"),
    "od_ap_gt": ("detection", True, 0.01, "objects: COCO AP@[.5:.95] vs labels"),
    "od_ap50_gt": ("detection", True, 0.01, "objects: COCO AP50 vs labels"),
    "od_ap_ref": ("detection", True, 0.01, "objects: COCO AP vs uniform-light reference"),
    "ped_union_iou_ref": ("pedestrians", True, 0.01,
                          "HOG pedestrians: mean IoU of box unions vs reference"),
    "ped_ap_gt": ("pedestrians", True, 0.01, "HOG pedestrians: COCO AP vs labels"),
    "lights_ap50_gt": ("lights", True, 0.01,
                       "bright-blob light detector: COCO AP50 vs labelled lamps/lights"),
    "lane_rmse_ref": ("lanes", False, 0.05, "lane points RMSE vs reference (px)"),
    "lane_rmse_gt": ("lanes", False, 0.05, "lane points RMSE vs labels (px)"),
    "lane_points": ("lanes", True, 0.5, "number of detected lane points"),
    "depth_rmse_ref": ("depth", False, 0.01, "SGBM depth RMSE vs reference (m)"),
    "depth_rmse_gt": ("depth", False, 0.01, "SGBM depth RMSE vs labels (m)"),
    "mota_ref": ("tracking", True, 0.01, "SORT MOTA vs reference tracks"),
    "motp_ref": ("tracking", True, 0.01, "SORT MOTP (mean IoU) vs reference tracks"),
    "mota_gt": ("tracking", True, 0.01, "SORT MOTA vs labelled tracks"),
    "cdp": ("cdp", True, 0.01, "IEEE P2020 CDP of labelled objects"),
    # real photos without reference
    "dark_channel_mean": ("no-reference", False, 0.002, "mean dark channel (veil)"),
    "black_level": ("no-reference", False, 0.002, "1st percentile luminance"),
    "rms_contrast": ("no-reference", True, 0.01, "RMS contrast"),
    "mean_gradient": ("no-reference", True, 0.0005, "mean gradient magnitude"),
    "clipped_fraction": ("no-reference", False, 0.0005, "clipped pixel fraction"),
}

# the primary metric of each task in the summary table (paper's Table III)
TABLE_TASKS = (
    ("image (PSNR)", "psnr_db"),
    ("image (log RMSE)", "log_rmse"),
    ("OD (union IoU)", "od_union_iou_ref"),
    ("OD (AP)", "od_ap_gt"),
    ("pedestrians (IoU)", "ped_union_iou_ref"),
    ("OT (MOTA)", "mota_ref"),
    ("DE (depth RMSE)", "depth_rmse_ref"),
    ("LD (lane RMSE)", "lane_rmse_ref"),
    ("CDP", "cdp"),
)
REAL_TABLE_TASKS = (
    ("PSNR vs clear", "psnr_db"),
    ("SSIM vs clear", "ssim"),
    ("OD (union IoU)", "od_union_iou_ref"),
    ("LD (lane RMSE)", "lane_rmse_ref"),
    ("veil (dark channel)", "dark_channel_mean"),
    ("RMS contrast", "rms_contrast"),
)


# --------------------------------------------------------------------------------------------
# data model


@dataclass
class Labels:
    """Exact labels of one frame (left camera)."""

    objects: list  # [{"id", "track_id", "class_id", "bbox": [x, y, w, h]}]
    classes: dict  # {class_id(int): name}
    instance: np.ndarray | None = None  # H x W int
    depth_m: np.ndarray | None = None  # H x W, inf = no hit
    lanes: list = field(default_factory=list)  # [{"id", "points": [[x, y], ...]}]
    focal_px: float | None = None
    baseline_m: float | None = None

    def pedestrian_ids(self) -> set:
        return {int(k) for k, v in self.classes.items()
                if str(v).lower() in PEDESTRIAN_NAMES}

    def light_ids(self) -> set:
        return {int(k) for k, v in self.classes.items()
                if any(w in str(v).lower() for w in LIGHT_WORDS)}


@dataclass
class Sample:
    """One capture to score. ``load(domain, kind, view)`` returns an ``H x W x 3`` float array:
    ``domain`` "linear" (DN above black) or "encoded" ([0, 1]), ``kind`` in :data:`KINDS`,
    ``view`` "" (left) or "_right" (stereo). Missing data raises ``KeyError``."""

    frame_id: str
    sequence: str
    frame_index: int
    camera: str
    exposure_index: int
    exposure_ms: float
    exposure_stops: float | None
    tf: str
    tf_params: dict
    bits: int
    glare_level: str
    saturation_dn: float
    wb_gains: tuple = (1.0, 1.0, 1.0)
    gsf: object = None
    labels: Labels | None = None
    stereo: bool = False
    load: Callable | None = None
    saturated_loader: Callable | None = None

    @property
    def linear_key(self):
        return (self.frame_id, self.camera, self.exposure_index)

    def saturated(self) -> np.ndarray:
        if self.saturated_loader is not None:
            return self.saturated_loader()
        lin = self.load("linear", "glare", "")
        lv = self.saturation_dn * np.asarray(self.wb_gains, np.float64)
        return (lin >= lv[None, None, :] * (1 - 1e-4)).any(axis=2)


@dataclass
class MethodEntry:
    name: str
    func: Callable | None  # None for the baseline
    stage: str  # "linear" | "encoded" | "none"
    params: dict = field(default_factory=dict)  # keyword values passed to func
    needs_gsf: bool = False


# --------------------------------------------------------------------------------------------
# methods


def resolve_methods(spec) -> list[MethodEntry]:
    """``"all"``, a comma-separated string or a list of registry names / ``module:function``
    plug-ins -> method entries, always starting with the ``input`` baseline."""
    from deglare import methods as M

    if spec is None or spec == "all" or spec == ["all"]:
        names = list(M.METHODS)
    elif isinstance(spec, str):
        names = [s.strip() for s in spec.split(",") if s.strip()]
    else:
        names = [s.strip() for item in spec for s in str(item).split(",") if s.strip()]
    if "all" in names:
        rest = [n for n in names if n != "all"]
        names = list(M.METHODS) + [n for n in rest if n not in M.METHODS]
    out = [MethodEntry(BASELINE, None, "none")]
    seen = {BASELINE}
    for n in names:
        if n in seen:
            continue
        seen.add(n)
        m = M.get_method(n)
        func = getattr(m, "func", None) or getattr(m, "function", None) or m
        stage = getattr(m, "stage", None) or getattr(func, "stage", None) or "linear"
        if stage not in ("linear", "encoded"):
            raise InputError(f"--methods: method {n!r} declares stage {stage!r} "
                             "(linear or encoded)")
        out.append(MethodEntry(n, func, stage, needs_gsf=bool(getattr(m, "needs_gsf", False))))
    return out


def _encode(sample: Sample, linear_dn: np.ndarray) -> np.ndarray:
    """Encoded values (float32 in [0, 1]) of a linear DN image as the sample's camera writes them:
    quantised codes, except for the linear TF (stored unquantised)."""
    from simgen.camera.transfer import dequantise, encode_codes, encode_dn

    lin = np.asarray(linear_dn, np.float64)
    if sample.tf == "linear":
        enc = encode_dn(lin, sample.saturation_dn, sample.tf, **sample.tf_params)
        return np.clip(enc, 0.0, 1.0).astype(np.float32)
    codes = encode_codes(lin, sample.saturation_dn, sample.tf, sample.bits, **sample.tf_params)
    return dequantise(codes, sample.bits).astype(np.float32)


def _decode(sample: Sample, encoded: np.ndarray) -> np.ndarray:
    from simgen.camera.transfer import decode_dn

    return decode_dn(encoded, sample.saturation_dn, sample.tf, **sample.tf_params).astype(np.float32)


class MethodRunner:
    """Runs methods on samples; caches linear-stage outputs across transfer functions."""

    def __init__(self, max_cached: int = 64):
        self._cache: dict = {}
        self._order: list = []
        self.max_cached = max_cached
        self.times_ms: dict = defaultdict(list)

    def run(self, m: MethodEntry, s: Sample, kind: str, view: str = ""
            ) -> tuple[np.ndarray, np.ndarray]:
        """(linear DN, encoded) output of method ``m`` on ``kind`` of sample ``s``."""
        if m.stage == "none":
            enc = s.load("encoded", kind, view)
            try:
                lin = s.load("linear", kind, view)
            except KeyError:
                lin = _decode(s, enc)
            return lin, enc
        if m.stage == "linear":
            key = (m.name, kind, view, *s.linear_key)
            lin = self._cache.get(key)
            if lin is None:
                try:
                    x = s.load("linear", kind, view)
                except KeyError:
                    x = _decode(s, s.load("encoded", kind, view))
                sat = s.saturation_dn * np.asarray(s.wb_gains, np.float64)
                t0 = time.perf_counter()
                lin = np.asarray(m.func(x, s.gsf, saturation=sat, **m.params), np.float32)
                self.times_ms[m.name].append((time.perf_counter() - t0) * 1e3)
                self._put(key, lin)
            return lin, _encode(s, lin)
        x = s.load("encoded", kind, view)
        t0 = time.perf_counter()
        enc = np.clip(np.asarray(m.func(x, s.gsf, saturation=1.0, **m.params), np.float32),
                      0.0, 1.0)
        self.times_ms[m.name].append((time.perf_counter() - t0) * 1e3)
        return _decode(s, enc), enc

    def _put(self, key, value):
        self._cache[key] = value
        self._order.append(key)
        while len(self._order) > self.max_cached:
            self._cache.pop(self._order.pop(0), None)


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


def trend(value, baseline, metric: str, rel_tol: float = 0.01) -> str:
    """``up`` (better than the baseline), ``level`` or ``down`` for ``metric``; ``n/a`` when
    either is missing. Level: ``|delta| <= max(abs_tol, rel_tol * |baseline|)``."""
    if value is None or baseline is None or np.isnan(value) or np.isnan(baseline):
        return "n/a"
    _task, higher, abs_tol, _ = METRICS[metric]
    if value == baseline:  # also inf == inf (e.g. PSNR of two exact outputs)
        return "level"
    d = value - baseline
    if np.isfinite(d) and abs(d) <= max(abs_tol, rel_tol * abs(baseline) if np.isfinite(
            baseline) else 0.0):
        return "level"
    return "up" if (d > 0) == higher else "down"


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
# dataset reading (the layout of simgen.dataset.generate)


def _read_encoded(path: Path, bits: int, saturation_dn: float) -> np.ndarray:
    if path.suffix.lower() == ".exr":
        from simgen.io.exr import read_exr

        return np.clip(read_exr(path) / saturation_dn, 0, 1).astype(np.float32)
    from simgen.io.png import from_png_codes, read_png

    codes = from_png_codes(read_png(path), bits)
    return (codes.astype(np.float64) / (2 ** bits - 1)).astype(np.float32)


def _frame_labels(frame) -> Labels:
    """:class:`Labels` of a :class:`simgen.dataset.reader.Frame` (objects from its frame record)."""
    rec = frame.record
    base = frame.base / "labels"
    inst = frame.instance() if (base / "instance.png").is_file() else None
    depth = frame.depth() if (base / "depth.exr").is_file() else None
    lanes = frame.lanes if (base / "lanes.json").is_file() else []
    focal = baseline = None
    if (base / "camera.json").is_file():
        focal = float(frame.intrinsics[0, 0])
        baseline = frame.camera.get("stereo_baseline_m")
    if (base / "coco.json").is_file():  # the per-frame COCO annotations (visible extents)
        objects = [{"id": int(a.get("instance_id", a["id"])),
                    "track_id": int(a.get("track_id", a.get("instance_id", a["id"]))),
                    "class_id": int(a["category_id"]), "bbox": [float(v) for v in a["bbox"]]}
                   for a in frame.objects]
    else:
        objects = [dict(o, class_id=int(o.get("class_id", 0))) for o in rec.get("objects", [])]
    if (base / "classes.json").is_file():
        classes = dict(frame.classes)
    else:
        classes = {int(k): v for k, v in rec.get("classes", {}).items()}
    return Labels(objects=objects, classes=classes, instance=inst, depth_m=depth, lanes=lanes,
                  focal_px=focal, baseline_m=baseline)


def _profile_gsf(camera: str, cache: dict):
    """The camera profile's GSF; None when the profile cannot be loaded (the methods that need a
    GSF then fail on these captures, which the report lists)."""
    if camera not in cache:
        from simgen.camera.profile import load_profile

        try:
            cache[camera] = load_profile(camera).gsf
        except SimgenError:
            cache[camera] = None
    return cache[camera]


def dataset_samples(root, cameras=None, tfs=None, gsf=None, exposures=None,
                    frames_per_sequence: int | None = None):
    """Yield :class:`Sample` objects of a generated dataset, read with
    :class:`simgen.dataset.reader.Dataset`.

    ``gsf``: the GSF the methods use (a :class:`simgen.camera.gsf.GSF`); default each camera profile's
    own GSF (the simulator's, i.e. a perfectly calibrated camera). ``cameras`` / ``tfs`` /
    ``exposures``: optional lists of camera ids, transfer functions, exposure indices to keep;
    ``frames_per_sequence``: keep only the first N frames of each sequence.
    """
    from simgen.dataset.reader import Dataset

    ds = Dataset(root)
    if not ds.frames:
        raise InputError(f"{root}: dataset has no frames")
    gsf_cache: dict = {}
    for fr in ds.frames:
        if frames_per_sequence is not None and fr.index >= frames_per_sequence:
            continue
        labels = None
        for cap in fr.captures(camera=list(cameras) if cameras else None,
                               tf=list(tfs) if tfs else None,
                               exposure_index=sorted(exposures) if exposures else None):
            if labels is None:
                labels = _frame_labels(fr)
            yield _sample_from_capture(fr, cap, labels,
                                       gsf or _profile_gsf(cap.camera, gsf_cache))


def _sample_from_capture(frame, capture, labels, gsf) -> Sample:
    rec, cap = frame.record, capture.record
    paths = capture.paths
    sat = float(cap["saturation_dn"])
    bits = int(cap.get("bits", 8))
    black = cap.get("black_level_dn")
    tfp = dict(cap.get("tf_params") or {})
    cache: dict = {}

    def load(domain, kind, view):
        key = (domain, kind, view)
        if key in cache:
            return cache[key]
        name = f"raw_{kind}{view}" if domain == "linear" else f"{kind}{view}"
        if name not in paths:
            raise KeyError(name)
        if domain == "linear":
            from simgen.io.exr import read_exr

            arr = read_exr(paths[name]).astype(np.float32)
        else:
            arr = _read_encoded(paths[name], bits, sat)
        cache[key] = arr
        return arr

    def saturated():
        if "raw_mosaic_glare" in paths and black is not None:
            raw = capture.raw_mosaic().astype(np.float64)
            m = (raw - float(black)) >= sat
            return m.any(axis=2) if m.ndim == 3 else m
        lin = load("linear", "glare", "")
        lv = sat * np.asarray(cap.get("white_balance_gains", (1, 1, 1)), np.float64)
        return (lin >= lv[None, None, :] * (1 - 1e-4)).any(axis=2)

    return Sample(frame_id=frame.id, sequence=frame.sequence, frame_index=int(frame.index),
                  camera=capture.camera, exposure_index=capture.exposure_index,
                  exposure_ms=capture.exposure_ms, exposure_stops=cap.get("exposure_stops"),
                  tf=capture.tf, tf_params=tfp, bits=bits, glare_level=capture.glare_level,
                  saturation_dn=sat,
                  wb_gains=tuple(cap.get("white_balance_gains", (1.0, 1.0, 1.0))), gsf=gsf,
                  labels=labels, stereo=bool(rec.get("stereo")) and "glare_right" in paths,
                  load=load, saturated_loader=saturated)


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
                  progress: Callable | None = None) -> ScoreResult:
    """Score an iterable of :class:`Sample` with ``methods`` (see :func:`resolve_methods`)."""
    opts = opts or Options()
    runner = MethodRunner()
    rows: list[dict] = []
    best: dict = {}  # (camera, tf) -> (score, sample id, images)
    n = 0
    for s in samples:
        srows = score_capture(s, methods, runner, opts)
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
                  frames_per_sequence: int | None = None) -> ScoreResult:
    """Score a generated dataset directory (see :func:`dataset_samples`)."""
    entries = resolve_methods(methods)
    samples = dataset_samples(root, cameras, tfs, gsf, exposures, frames_per_sequence)
    res = score_samples(samples, entries, opts, source=str(root), progress=progress)
    if gsf is None:
        res.notes.append("methods used each camera profile's own GSF (perfect calibration)")
    return res


# --------------------------------------------------------------------------------------------
# real photos


def is_dataset(path) -> bool:
    return (Path(path) / "manifest.json").is_file()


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


# --------------------------------------------------------------------------------------------
# the demo's stress test


def stress_test_markdown(dataset_dir, out_dir, methods="all", cameras=None, tfs=None,
                         frames_per_sequence: int | None = 1, perception: bool = True,
                         gsf=None) -> str:
    """Score every method across the exposure sweep of ``dataset_dir``, write the plots, the
    gallery and a full report under ``out_dir/deglare/`` and return a Markdown section for the
    demo report (links relative to ``out_dir``).

    To keep the demo short it scores, by default, the dataset's first camera, every transfer
    function, every exposure, and the first ``frames_per_sequence`` frame(s) of each sequence
    (tracking needs at least 2); pass ``cameras`` / ``frames_per_sequence=None`` for all.
    """
    from deglare.report import markdown_section, write_report
    from simgen.dataset.reader import Dataset

    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    if cameras is None:
        ds = Dataset(dataset_dir)
        cams = ds.cameras or sorted({c.camera for f in ds.frames for c in f.captures()})
        cameras = cams[:1]
    res = score_dataset(dataset_dir, methods, cameras=cameras, tfs=tfs, gsf=gsf,
                        opts=Options(perception=perception),
                        frames_per_sequence=frames_per_sequence)
    res.notes.append(f"stress test subset: cameras {', '.join(cameras)}; "
                     + (f"first {frames_per_sequence} frames per sequence; "
                        if frames_per_sequence else "")
                     + f"scored in {time.perf_counter() - t0:.1f} s")
    sub = out_dir / "deglare"
    write_report(res, sub, title="deglare stress test")
    return markdown_section(res, sub, link_prefix="deglare/")
