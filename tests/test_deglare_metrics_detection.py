"""Detection metrics on hand-computed box sets, a toy COCO case, and the classical detectors."""

import numpy as np
import pytest

from deglare.metrics.detection import (
    box_iou,
    coco_ap,
    detect_objects_mser,
    mean_union_iou,
    nms,
    union_iou,
    union_mask,
)


def test_box_iou_hand_computed():
    a = [[0, 0, 10, 10]]
    b = [[5, 5, 10, 10], [20, 20, 5, 5], [0, 0, 10, 10]]
    # overlap 5x5 = 25, union 100 + 100 - 25 = 175
    assert np.allclose(box_iou(a, b), [[25 / 175, 0.0, 1.0]])


def test_union_iou_of_known_box_sets():
    shape = (50, 50)
    test = [[0, 0, 10, 10], [5, 5, 10, 10]]  # union area 175
    ref = [[0, 0, 10, 10], [30, 30, 10, 10]]  # union area 200
    # intersection: the first ref box (100) is inside the test union; the second is disjoint
    # union of unions: 175 + 200 - 100 = 275
    assert union_mask(test, shape).sum() == 175
    assert union_iou(test, ref, shape) == pytest.approx(100 / 275)
    assert np.isnan(union_iou([], [], shape))  # nothing on either side: no score, never 1.0
    assert union_iou(test, [], shape) == 0.0
    # boxes overlapping each other are merged, not double counted
    assert union_iou([[0, 0, 10, 10], [0, 0, 10, 10]], [[0, 0, 10, 10]], shape) == 1.0
    m = mean_union_iou([(test, ref), ([], [])], shape)
    assert m == pytest.approx(100 / 275)  # the empty pair is left out
    assert np.isnan(mean_union_iou([([], [])], shape))
    # boxes leaving the image are clipped to it
    assert union_mask([[45, 45, 10, 10]], shape).sum() == 25


def test_coco_ap_toy_case():
    # one image, two GT boxes; a false positive (score 0.95) ranks above a true positive (0.9):
    # precision/recall after each detection: (0, 0), (0.5, 0.5). Interpolated precision is 0.5
    # for recall in [0, 0.5] and 0 above: 51 of the 101 COCO recall points -> 25.5 / 101.
    gt = [{"boxes": [[10, 10, 20, 20], [50, 50, 20, 20]]}]
    det = [{"boxes": [[10, 10, 20, 20], [80, 0, 10, 10]], "scores": [0.9, 0.95]}]
    r = coco_ap(gt, det, shape=(100, 100))
    assert r["AP50"] == pytest.approx(25.5 / 101)
    assert r["AP"] == pytest.approx(25.5 / 101)  # the TP is exact: every IoU threshold passes
    assert r["AR100"] == pytest.approx(0.5)
    # perfect detections -> AP 1; no detections -> 0; no ground truth -> nan
    assert coco_ap(gt, [{"boxes": gt[0]["boxes"], "scores": [0.5, 0.6]}])["AP"] == \
        pytest.approx(1.0)
    assert coco_ap(gt, [{"boxes": []}])["AP"] == 0.0
    assert np.isnan(coco_ap([{"boxes": []}], det)["AP"])


def test_coco_ap_localisation_threshold():
    # a detection with IoU 0.6 passes IoU 0.5 and 0.55, fails 0.65 .. 0.95: AP = 3/10 of 1? No:
    # thresholds 0.50, 0.55, 0.60 pass (IoU >= t), 7 fail -> AP@[.5:.95] = 0.3, AP50 = 1, AP75 = 0
    gt = [{"boxes": [[0, 0, 40, 10]]}]
    det = [{"boxes": [[10, 0, 40, 10]], "scores": [1.0]}]  # inter 300, union 500 -> 0.6
    r = coco_ap(gt, det)
    assert r["AP50"] == pytest.approx(1.0) and r["AP75"] == pytest.approx(0.0)
    assert r["AP"] == pytest.approx(0.3)


def test_nms_keeps_best_of_overlapping():
    keep = nms([[0, 0, 10, 10], [1, 0, 10, 10], [50, 50, 5, 5]], [0.5, 0.9, 0.1], 0.4)
    assert list(keep) == [1, 2]


def test_detect_objects_mser_finds_known_boxes_and_loses_them_under_a_veil():
    img = np.full((120, 160, 3), 0.1)
    img[30:60, 20:50] = 0.6  # bright object (900 px < max_area_frac * 19200)
    img[80:100, 100:140] = 0.02  # dark object
    boxes, scores = detect_objects_mser(img, blur=0)
    got = {tuple(int(v) for v in b) for b in boxes}
    assert (20, 30, 30, 30) in got and (100, 80, 40, 20) in got
    # contrast scores: |0.6 - 0.1| (bright box surround is 0.1) ranks above |0.02 - 0.1|
    sb = dict(zip(map(tuple, boxes.astype(int).tolist()), scores))
    assert sb[(20, 30, 30, 30)] == pytest.approx(0.5, abs=0.01)
    assert sb[(100, 80, 40, 20)] == pytest.approx(0.08, abs=0.01)
    # a veil compressing both contrasts below MSER's 5-level stability step removes them
    veiled = 0.9 + 0.01 * img
    assert len(detect_objects_mser(veiled, blur=0)[0]) == 0
    # regions inside the exclusion mask (e.g. clipped sources) are dropped
    ex = np.zeros((120, 160), bool)
    ex[30:60, 20:50] = True
    got = {tuple(int(v) for v in b) for b in detect_objects_mser(img, blur=0, exclude=ex)[0]}
    assert (20, 30, 30, 30) not in got and (100, 80, 40, 20) in got


