"""The scoring protocol: the metric catalogue, the summary-table tasks and the significance rule.

Protocol (after Alam, Kaleem and Kelouwani (2024), "the paper" below)
------------------------------------------------------------------------
For every capture of a dataset (frame x camera x exposure x transfer function) and every method
(plus ``input``, the unprocessed glare capture, the baseline of every comparison):

* the method runs on the glare capture at its stage: ``linear`` methods (the paper's "glare
  reduction A") on the linear DN capture, with ``saturation`` = the clip level of each channel
  (the capture's ``linear_white_dn``; older datasets: ``saturation_dn`` times the white-balance
  gain); their output is encoded with the capture's transfer function and quantised to its
  bits, as the camera would. ``encoded`` methods ("B") run
  on the encoded capture (``saturation = 1``); their output is decoded for the linear metrics.
  Linear-stage results do not depend on the TF, so they are computed once per exposure and
  encoded for every TF (:class:`deglare.runner.MethodRunner`).
* **Image metrics** against two references. (1) The glare-free counterpart (same camera,
  exposure and noise seed, GSF = delta): PSNR and SSIM of the encoded images; log10-luminance
  RMSE on pixels unsaturated in the glare capture; residual glare (mean excess luminance left in
  the darkest 30 % of the glare-free capture, as a fraction of the input's excess). (2) The
  noise-free glare-free reference (the expected DN of the glare-free capture, no noise, fixed
  pattern, CFA or quantisation; :data:`REFERENCES`): the same PSNR, SSIM and log-RMSE, keys
  ``*_ideal``, the reference encoded and quantised as the camera writes a capture. The shared
  noise of (1) favours leaving the input untouched (deconvolution amplifies noise the reference
  shares); (2) does not. Datasets without the noise-free file give no ``*_ideal`` keys.
* **Perception metrics** of one detector (``deglare score --detector NAME``, resolved by
  :func:`deglare.perception.load_detector`; default ``default``, the model trained on the
  generator's exact labels) run on the method's output, scored against the exact labels:

  - **OD**: COCO AP50 and AP@[.5:.95] per detector group (vehicle, person, traffic sign,
    traffic light: :data:`deglare.perception.GROUPS`; label classes mapped by
    :func:`deglare.perception.label_group`), pooled over the captures of a group; labelled
    objects under ``min_height_px`` = 12 px tall are *ignored* (a detection on one is neither a
    hit nor a false positive). ``od_map50_gt`` is the mean over the groups with a labelled
    object.
  - **OR** (recognition): class accuracy on matched detections -- each labelled object takes the
    highest-scoring detection of any class overlapping it by IoU >= 0.5; the share of those whose
    class is the object's group (:func:`deglare.metrics.detection.recognition_counts`).
    Per-class AP is the OD table above.
  - **SEG**: mean mask IoU of matched detections with the instance masks, where the detector
    gives masks (a ``mask`` entry per detection); otherwise n/a, and the report says why.
  - **OT**: a SORT tracker over each sequence of the detector's boxes (score >=
    ``track_score``, per group), CLEAR MOT MOTA and IDF1 against the labelled tracks
    (:mod:`deglare.metrics.tracking`).
  - **DE**: SGBM depth on the stereo pair (the method run on both views), depth RMSE against
    the labelled depth (<= 80 m).
  - **LD**: classical lane points (Canny + Hough), RMSE against the labelled lane polylines.
  - **CDP**: the IEEE P2020 contrast detection probability of every labelled object against its
    surrounding ring (nominal contrast from the glare-free capture).

  With ``reference`` on (the CLI default; ``--no-reference`` skips it), the paper's protocol is
  scored too: the reference is the *same algorithm* run on the *same method's* output for the
  uniform-light ground-truth capture (Sec. V of the paper): ``od_ap50_ref`` (the reference's
  detections with score >= ``det_score`` as ground truth), ``od_union_iou_ref``,
  ``lane_rmse_ref``, ``depth_rmse_ref``, ``mota_ref``.

No vacuous scores: a metric that has nothing to measure is undefined (NaN, shown n/a), never a
perfect score. Union IoU of two empty box sets, AP of a class without a labelled object, the
accuracy of no match, MOTA without a labelled track, a lane RMSE without a lane point are n/a;
each mean or pooled value carries the count it rests on (``n_<metric>``: captures, labelled
objects, matches or frames), and every table shows it.

Pooled metrics (AP, OR accuracy, MOTA, IDF1) are computed over the captures / frames of a group;
per-capture metrics are averaged. Groups: per exposure (for the plots) and per glare level (for
the summary table). Per-capture scoring and pooling: :mod:`deglare.scoring`.

Significance (the summary table, :data:`SIGNIFICANCE`): each cell compares a method with
``input`` on the *same* units of a glare level -- captures (frame x camera x exposure x TF)
for per-capture metrics and for AP and OR accuracy, frames of the tracked sequences for MOTA
and IDF1 -- by a paired percentile bootstrap (:mod:`deglare.metrics.bootstrap`): the units are
resampled with replacement ``N_BOOT`` = 1000 times, the metric is recomputed for the method and
for the input on each resample (pooled metrics are pooled again; a per-capture metric is the
mean over the captures where it is defined for both), and the 2.5th and 97.5th percentiles of
the differences are the 95 % interval. ``up`` / ``down``: the interval excludes 0 on the better
/ worse side; ``level``: it contains 0; ``n/a``: undefined for either side, or fewer than
``MIN_UNITS`` = 3 paired units. The seed of each cell is derived from ``BOOT_SEED`` and the
cell's (glare level, method, metric), so ``results.json`` is the same byte for byte on every
run. Frames of one sequence are correlated: the frame bootstrap of MOTA / IDF1 is narrower than
a bootstrap over independent sequences would be.

Real photos (a folder of 8-bit images without ``manifest.json``): image-only scoring, the
no-reference statistics of :func:`deglare.metrics.image.no_reference_stats`; when the folder has
a ``pairs.csv`` (``flare,clear`` columns) the clear photo is the reference: PSNR/SSIM, and the
protocol's detection / lane comparisons with the clear photo run through the same method
(:mod:`deglare.real`).
"""

from __future__ import annotations

import numpy as np

from simgen.dataset import layout

BASELINE = "input"  # the unprocessed capture, the baseline of every comparison
N_BOOT = 1000  # bootstrap resamples per summary cell
BOOT_SEED = 0  # base seed of the bootstrap (each cell: crc32 of seed, level, method, metric)
MIN_UNITS = 3  # fewer paired units: n/a
SIGNIFICANCE = ("paired percentile bootstrap of (method - input) over captures (frames for "
                "MOTA / IDF1), 1000 resamples, 95 % interval; up / down when it excludes 0, "
                "level when it contains 0, n/a when undefined or n < 3")
GLARE_LEVELS = layout.GLARE_LEVELS  # the dataset's levels, lowest first

# the two references of the image metrics: metric-key suffix -> what it is
REFERENCES = {
    "": "the glare-free capture (same noise seed as the glare capture)",
    "_ideal": "the noise-free glare-free reference (expected DN: no noise, fixed pattern, CFA)",
}

# metric name -> (task, higher_is_better, absolute tolerance of "level", description)
METRICS = {
    "psnr_db": ("image", True, 0.1, "PSNR vs the glare-free capture (same noise), encoded (dB)"),
    "ssim": ("image", True, 0.005, "SSIM vs the glare-free capture (same noise), encoded"),
    "log_rmse": ("image", False, 0.005, "log10-luminance RMSE vs the glare-free capture (same "
                                        "noise) on unsaturated pixels (decades)"),
    "psnr_db_ideal": ("image", True, 0.1, "PSNR vs the noise-free glare-free reference, "
                                          "encoded (dB)"),
    "ssim_ideal": ("image", True, 0.005, "SSIM vs the noise-free glare-free reference, encoded"),
    "log_rmse_ideal": ("image", False, 0.005, "log10-luminance RMSE vs the noise-free "
                                              "glare-free reference on unsaturated pixels "
                                              "(decades)"),
    "residual_glare": ("image", False, 0.01, "residual glare fraction in dark regions"),
    "od_map50_gt": ("detection", True, 0.01, "mean over groups of COCO AP50 vs labels"),
    "od_map_gt": ("detection", True, 0.01, "mean over groups of COCO AP@[.5:.95] vs labels"),
    "od_ap50_vehicle": ("detection", True, 0.01, "vehicles: COCO AP50 vs labels"),
    "od_ap50_person": ("detection", True, 0.01, "persons: COCO AP50 vs labels"),
    "od_ap50_traffic_sign": ("detection", True, 0.01, "traffic signs: COCO AP50 vs labels"),
    "od_ap50_traffic_light": ("detection", True, 0.01, "traffic lights: COCO AP50 vs labels"),
    "od_ap50_ref": ("detection", True, 0.01,
                    "mean over groups of AP50 vs the uniform-light reference's detections"),
    "od_union_iou_ref": ("detection", True, 0.01,
                         "mean IoU of box unions vs the uniform-light reference (n/a: both empty)"),
    "or_accuracy": ("recognition", True, 0.01, "class accuracy of matched detections"),
    "seg_mask_iou": ("segmentation", True, 0.01, "mean mask IoU of matched detections"),
    "lane_rmse_ref": ("lanes", False, 0.05, "lane points RMSE vs reference (px)"),
    "lane_rmse_gt": ("lanes", False, 0.05, "lane points RMSE vs labels (px)"),
    "lane_points": ("lanes", True, 0.5, "number of detected lane points"),
    "depth_rmse_ref": ("depth", False, 0.01, "SGBM depth RMSE vs reference (m)"),
    "depth_rmse_gt": ("depth", False, 0.01, "SGBM depth RMSE vs labels (m)"),
    "mota_gt": ("tracking", True, 0.01, "SORT MOTA vs labelled tracks"),
    "idf1_gt": ("tracking", True, 0.01, "SORT IDF1 vs labelled tracks"),
    "motp_gt": ("tracking", True, 0.01, "SORT MOTP (mean IoU) vs labelled tracks"),
    "mota_ref": ("tracking", True, 0.01, "SORT MOTA vs reference tracks"),
    "cdp": ("cdp", True, 0.01, "IEEE P2020 CDP of labelled objects"),
    # real photos: the MSER object detector of deglare.real
    "od_count": ("detection", True, 0.5, "number of MSER object regions"),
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
    ("image (PSNR vs noise-free)", "psnr_db_ideal"),
    ("image (log RMSE vs noise-free)", "log_rmse_ideal"),
    ("OD (mAP50)", "od_map50_gt"),
    ("OR (class accuracy)", "or_accuracy"),
    ("OT (MOTA)", "mota_gt"),
    ("OT (IDF1)", "idf1_gt"),
    ("DE (depth RMSE)", "depth_rmse_gt"),
    ("LD (lane RMSE)", "lane_rmse_gt"),
    ("CDP", "cdp"),
)
#: the pooled metrics of the summary table and how they are resampled (else: per capture mean)
POOLED = {"od_map50_gt": "captures", "od_map_gt": "captures", "od_ap50_ref": "captures",
          "or_accuracy": "captures", "seg_mask_iou": "captures", "mota_gt": "frames",
          "idf1_gt": "frames", "mota_ref": "frames",
          **{f"od_ap50_{g}": "captures" for g in ("vehicle", "person", "traffic_sign",
                                                   "traffic_light")}}
REAL_TABLE_TASKS = (
    ("PSNR vs clear", "psnr_db"),
    ("SSIM vs clear", "ssim"),
    ("OD (union IoU)", "od_union_iou_ref"),
    ("LD (lane RMSE)", "lane_rmse_ref"),
    ("veil (dark channel)", "dark_channel_mean"),
    ("RMS contrast", "rms_contrast"),
)


def trend(value, baseline, metric: str, rel_tol: float = 0.01) -> str:
    """The tolerance rule of the real-photo table (:mod:`deglare.real`; generated datasets use
    the bootstrap of :data:`SIGNIFICANCE`): ``up`` (better than the baseline), ``level`` or
    ``down`` for ``metric``; ``n/a`` when either is missing.
    Level: ``|delta| <= max(abs_tol, rel_tol * |baseline|)``."""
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
