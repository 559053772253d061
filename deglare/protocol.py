"""The scoring protocol: the metric catalogue, the summary-table tasks and the trend rule.

Protocol (after Alam, Kaleem and Kelouwani (2024), "the paper" below)
------------------------------------------------------------------------
For every capture of a dataset (frame x camera x exposure x transfer function) and every method
(plus ``input``, the unprocessed glare capture, the baseline of every comparison):

* the method runs on the glare capture at its stage: ``linear`` methods (the paper's "glare
  reduction A") on the linear DN capture, with ``saturation`` = the clip level of each channel
  (``saturation_dn`` times the white-balance gain); their output is encoded with the capture's
  transfer function and quantised to its bits, as the camera would. ``encoded`` methods ("B") run
  on the encoded capture (``saturation = 1``); their output is decoded for the linear metrics.
  Linear-stage results do not depend on the TF, so they are computed once per exposure and
  encoded for every TF (:class:`deglare.runner.MethodRunner`).
* **Image metrics** against the glare-free counterpart (same camera, exposure and noise seed,
  GSF = delta): PSNR and SSIM of the encoded images; log10-luminance RMSE on pixels unsaturated
  in the glare capture; residual glare (mean excess luminance left in the darkest 30 % of the
  glare-free capture, as a fraction of the input's excess).
* **Perception metrics**, each algorithm run on the method's output and scored two ways:
  with the exact labels, and with the paper's protocol, where the reference is the *same
  algorithm* run on the *same method's* output for the uniform-light ground-truth capture
  (Sec. V of the paper). Algorithms (all offline, CPU): the MSER object
  detector (category-agnostic) and OpenCV's HOG pedestrian detector (mean IoU of the union of
  boxes; COCO AP via pycocotools), classical lane detection (RMSE of lane points and the
  number of points), SGBM depth on stereo pairs (depth RMSE), a SORT tracker over each
  sequence (MOTA, MOTP), and the IEEE P2020 contrast detection probability of every labelled
  object against its surrounding ring (nominal contrast from the glare-free capture).

Pooled metrics (AP, MOTA, MOTP) are computed over the frames / sequences of a group; per-frame
metrics are averaged. Groups: per exposure (for the plots) and per glare level (for the summary
table: ``up`` / ``level`` / ``down`` of each method against ``input``, see :func:`trend`).
Per-capture scoring and pooling: :mod:`deglare.scoring`.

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
GLARE_LEVELS = layout.GLARE_LEVELS  # the dataset's levels, lowest first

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
