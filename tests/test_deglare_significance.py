"""The significance rule and the no-vacuous-score rule of the scorer, on hand-made examples with
values worked out independently of the code (order statistics of tiny bootstrap distributions,
AP by hand, IDF1 by hand)."""

import json
import math

import numpy as np
import pytest

from deglare.metrics import bootstrap as boot
from deglare.metrics.detection import (
    COCO_IOU_THRESHOLDS,
    coco_ap,
    match_image,
    pooled_ap,
    recognition_counts,
)
from deglare.metrics.tracking import clear_mot, idf1
from deglare.pooling import compare
from deglare.protocol import BASELINE
from deglare.runner import MethodEntry
from deglare.scoring import Options, score_samples


def test_bootstrap_interval_of_three_paired_differences():
    # differences 1, 2, 3: every resample mean lies in [1, 3]; the extremes (all three draws the
    # same unit) have probability 1/27 = 3.7 % > 2.5 % each, so with 1000 resamples the 2.5th
    # and 97.5th percentiles are exactly 1 and 3 (the chance of fewer than 25 extremes on a side
    # is below 1e-3 at this seed-independent level; the seed is fixed anyway)
    r = boot.paired_bootstrap(boot.mean_stat, [1.0, 2.0, 3.0], [0.0, 0.0, 0.0], seed=1)
    assert r["diff"] == pytest.approx(2.0) and r["ci95"] == [1.0, 3.0] and r["n"] == 3
    assert boot.call(r, higher_is_better=True) == "up"
    assert boot.call(r, higher_is_better=False) == "down"  # e.g. an RMSE that grew


def test_bootstrap_level_when_the_interval_contains_zero():
    # differences -1, 0, +1 (mean 0): the interval is [-1, 1] -> level
    r = boot.paired_bootstrap(boot.mean_stat, [1.0, 2.0, 3.0], [2.0, 2.0, 2.0], seed=2)
    assert r["diff"] == 0.0 and r["ci95"] == [-1.0, 1.0]
    assert boot.call(r, True) == "level"
    # equal everywhere: [0, 0] -> level
    r = boot.paired_bootstrap(boot.mean_stat, [5.0] * 4, [5.0] * 4)
    assert r["ci95"] == [0.0, 0.0] and boot.call(r, True) == "level"


def test_bootstrap_too_few_units_or_undefined_is_na():
    r = boot.paired_bootstrap(boot.mean_stat, [1.0, 2.0], [0.0, 0.0])
    assert boot.call(r, True) == "n/a"  # n = 2 < 3
    r = boot.paired_bootstrap(boot.mean_stat, [], [])
    assert r["n"] == 0 and boot.call(r, True) == "n/a"
    r = boot.paired_bootstrap(boot.ratio_stat("a", "b"), [{"a": 0, "b": 0}] * 5,
                              [{"a": 1, "b": 2}] * 5)
    assert math.isnan(r["value"]) and boot.call(r, True) == "n/a"


def test_bootstrap_is_reproducible_and_seeded_per_cell():
    a = list(np.linspace(0, 1, 20))
    b = list(np.linspace(0, 1, 20)[::-1])
    r1 = boot.paired_bootstrap(boot.mean_stat, a, b, seed=boot.cell_seed(0, "high", "m", "k"))
    r2 = boot.paired_bootstrap(boot.mean_stat, a, b, seed=boot.cell_seed(0, "high", "m", "k"))
    assert r1 == r2
    assert boot.cell_seed(0, "high", "m", "k") != boot.cell_seed(0, "low", "m", "k")


def test_percentile_interval_order_statistics():
    v = np.arange(1000.0)  # 0 .. 999: the 25th smallest and the 975th
    assert boot.percentile_interval(v) == (25.0, 974.0)
    assert boot.percentile_interval([np.inf, np.inf, np.inf]) == (np.inf, np.inf)


def test_pooled_ap_equals_pycocotools_and_weights_are_resampling():
    rng = np.random.default_rng(3)
    gts, dts, recs = [], [], []
    for _ in range(6):
        g = np.c_[rng.uniform(0, 80, (3, 2)), rng.uniform(8, 20, (3, 2))]
        d = np.r_[g[:2] + rng.normal(0, 2, (2, 4)), [[90, 90, 10, 10]]]
        d[:, 2:] = np.abs(d[:, 2:])
        s = rng.random(3)
        gts.append({"boxes": g})
        dts.append({"boxes": d, "scores": s})
        recs.append(match_image(d, s, g, iou_thresholds=COCO_IOU_THRESHOLDS))
    ref = coco_ap(gts, dts)
    assert pooled_ap(recs)[0] == pytest.approx(ref["AP"], abs=1e-12)
    assert pooled_ap(recs, threshold_index=0)[0] == pytest.approx(ref["AP50"], abs=1e-12)
    # weight 2 on image 0 and 0 on image 5 == the images listed that way
    w = np.array([[2, 1, 1, 1, 1, 0]], float)
    dup = [recs[0], recs[0], *recs[1:5]]
    assert pooled_ap(recs, w)[0] == pytest.approx(pooled_ap(dup)[0], abs=1e-12)
    ref2 = coco_ap([gts[0], gts[0], *gts[1:5]], [dts[0], dts[0], *dts[1:5]])
    assert pooled_ap(recs, w)[0] == pytest.approx(ref2["AP"], abs=1e-12)


def test_ap_of_no_labelled_object_is_na_not_one():
    # no labelled object: AP undefined whatever is detected -- and never 1.0 when nothing is
    # detected either (the vacuous case)
    empty = match_image([], [], [])
    assert np.isnan(pooled_ap([empty, empty])[0])
    fp = match_image([[0, 0, 5, 5]], [0.9], [])
    assert np.isnan(pooled_ap([fp])[0])
    # labelled objects, no detection: 0, not n/a
    miss = match_image([], [], [[0, 0, 10, 10]])
    assert pooled_ap([miss])[0] == 0.0


def test_small_objects_are_ignored_not_missed():
    # a detection on an ignored (too small) object is dropped: no false positive
    r = match_image([[0, 0, 10, 20], [50, 50, 8, 8]], [0.9, 0.95], [[0, 0, 10, 20]],
                    ignore_boxes=[[50, 50, 8, 8]])
    assert r["n_gt"] == 1 and len(r["scores"]) == 1 and pooled_ap([r])[0] == pytest.approx(1.0)


def test_recognition_counts_by_hand():
    gt = [[0, 0, 10, 10], [20, 0, 10, 10], [40, 0, 10, 10]]
    det = [[0, 0, 10, 10], [0, 1, 10, 10], [20, 0, 10, 10], [80, 80, 5, 5]]
    # object 0: the person detection (0.9) outranks the vehicle one (0.8) -> wrong class;
    # object 1: vehicle -> right; object 2: nothing; the far detection matches nothing
    rc = recognition_counts(det, [0.9, 0.8, 0.7, 0.99], ["person", "vehicle", "vehicle", "x"],
                            gt, ["vehicle", "vehicle", "vehicle"])
    assert rc == {"matched": 2, "correct": 1}
    assert recognition_counts([], [], [], gt, ["vehicle"] * 3) == {"matched": 0, "correct": 0}


def test_idf1_and_mota_of_an_identity_switch():
    box = [0, 0, 10, 10]
    gt = [[(1, box)]] * 4
    hyp = [[(7, box)], [(7, box)], [(8, box)], [(8, box)]]
    # one identity switch over 4 frames: MOTA = 1 - 1/4; IDF1: the best global assignment
    # keeps 2 of 4 frames, 2 * 2 / (4 + 4) = 0.5
    m = clear_mot(gt, hyp)
    assert m["mota"] == pytest.approx(0.75) and m["id_switches"] == 1
    assert [f["id_switches"] for f in m["per_frame"]] == [0, 0, 1, 0]
    r = idf1(gt, hyp)
    assert r["idf1"] == pytest.approx(0.5) and sum(r["per_frame_idtp"]) == 2
    assert np.isnan(idf1([[]] * 3, [[]] * 3)["idf1"])  # nothing on either side: n/a


# ------------------------------------------------------------------------------------------
# through the scorer


@pytest.fixture(scope="module")
def synthetic():
    import importlib
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    mod = importlib.import_module("test_deglare_score")
    return mod


def _nothing(image):
    return []


def test_detector_that_finds_nothing_scores_zero_or_na_never_one(synthetic):
    samples = [s for s in synthetic.make_samples(n_frames=3) if s.tf == "gamma"]
    methods = [MethodEntry(BASELINE, None, "none"),
               MethodEntry("same", lambda im, g, *, saturation: im, "encoded")]
    res = score_samples(samples, methods, Options(detector=_nothing, min_height_px=6))
    for a in res.by_level:
        # two labelled cars per frame, none found: AP 0 (it rests on the labelled cars)
        assert a["od_map50_gt"] == 0.0 and a["n_od_map50_gt"] == 2 * a["n"]
        # the classes without a labelled object are n/a, not 1.0
        assert "od_ap50_person" not in a or math.isnan(a["od_ap50_person"])
        # nothing matched: recognition n/a with count 0; nothing on either side: union IoU n/a
        assert math.isnan(a["or_accuracy"]) and a["n_or_accuracy"] == 0
        assert math.isnan(a["od_union_iou_ref"]) and a["n_od_union_iou_ref"] == 0
    for per_m in res.table.values():
        cell = per_m["same"]["OR (class accuracy)"]
        assert cell["trend"] == "n/a"
        assert per_m["same"]["OD (mAP50)"]["trend"] == "level"  # 0 vs 0 on every resample


def test_paired_pooled_comparison_up_and_level(synthetic):
    # per capture, the method finds both cars, the input one: AP50 1 against 1/2 on every
    # resample -> interval [+0.495, +0.495] -> up; a copy of the input -> level
    rows_m, rows_b = [], []
    for i in range(5):
        gt = [[0, 0, 10, 12], [30, 0, 10, 12]]
        both = {"od": {g: match_image([], [], []) for g in ("person", "traffic sign",
                                                              "traffic light")},
                "or": {"matched": 2, "correct": 2}}
        one = json.loads(json.dumps({"or": {"matched": 1, "correct": 1}}))
        one["od"] = dict(both["od"])
        both["od"]["vehicle"] = match_image(gt, [0.9, 0.8], gt)
        one["od"]["vehicle"] = match_image(gt[:1], [0.9], gt)
        key = {"frame_id": f"f{i}", "camera": "c", "exposure_index": 0, "tf": "gamma"}
        rows_m.append({**key, "_eval": both})
        rows_b.append({**key, "_eval": one})
    r = compare("od_map50_gt", rows_m, rows_b, [], [], seed=0)
    assert r["diff"] == pytest.approx(1 - 51 / 101) and r["trend"] == "up"
    assert r["ci95"] == pytest.approx([1 - 51 / 101] * 2) and r["n"] == 5 and r["count"] == 10
    assert compare("od_map50_gt", rows_b, rows_b, [], [], seed=0)["trend"] == "level"
    # recognition: 10/10 against 5/5 correct -> 0 difference -> level
    assert compare("or_accuracy", rows_m, rows_b, [], [])["trend"] == "level"


def test_results_json_is_reproducible_byte_for_byte(synthetic):
    samples = [s for s in synthetic.make_samples(n_frames=3) if s.tf == "gamma"]
    methods = [MethodEntry(BASELINE, None, "none"),
               MethodEntry("veil", lambda im, g, *, saturation: 0.5 + 0.5 * im, "encoded")]
    opts = Options(detector=synthetic.blob_detector, min_height_px=6, n_boot=200)
    a = json.dumps(score_samples(samples, methods, opts).to_json(), sort_keys=True)
    b = json.dumps(score_samples(samples, methods, opts).to_json(), sort_keys=True)
    assert a == b
