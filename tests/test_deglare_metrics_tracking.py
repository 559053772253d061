"""CLEAR MOT on a toy sequence with known misses, false positives and ID switches; SORT."""

import motmetrics as mm
import numpy as np
import pytest

from deglare.metrics.tracking import SortTracker, clear_mot, track_sequence

A = [0, 0, 10, 10]
B = [50, 0, 10, 10]
A1 = [1, 0, 10, 10]  # IoU with A: 90 / 110


def _toy():
    gt = [[("A", A), ("B", B)], [("A", A), ("B", B)], [("A", A), ("B", B)], [("A", A)]]
    hyp = [
        [(1, A), (2, B)],       # 2 matches
        [(1, A1)],              # A matched (IoU 9/11), B missed
        [(1, B), (3, A)],       # A -> 3 (was 1), B -> 1 (was 2): two ID switches
        [(3, A), (4, [200, 200, 10, 10])],  # A matched, 4 is a false positive
    ]
    return gt, hyp


def test_clear_mot_toy_sequence():
    gt, hyp = _toy()
    r = clear_mot(gt, hyp, iou_threshold=0.5)
    assert r["n_gt"] == 7
    assert r["matches"] == 6
    assert r["misses"] == 1
    assert r["false_positives"] == 1
    assert r["id_switches"] == 2
    assert r["mota"] == pytest.approx(1 - (1 + 1 + 2) / 7)
    assert r["motp"] == pytest.approx((5 + 90 / 110) / 6)


def test_previous_correspondence_is_kept_over_a_better_new_one():
    # frame 2: hyp 1 still overlaps A (IoU 0.818 >= 0.5); hyp 2 is exact but A keeps hyp 1, so
    # hyp 2 is a false positive and there is no switch (CLEAR MOT step 1).
    gt = [[("A", A)], [("A", A)]]
    hyp = [[(1, A)], [(1, A1), (2, A)]]
    r = clear_mot(gt, hyp)
    assert r["id_switches"] == 0 and r["false_positives"] == 1 and r["matches"] == 2


def test_clear_mot_matches_motmetrics():
    gt, hyp = _toy()
    acc = mm.MOTAccumulator(auto_id=True)
    from deglare.metrics.detection import box_iou

    for g, h in zip(gt, hyp):
        iou = box_iou([b for _, b in g], [b for _, b in h])
        dist = np.where(iou >= 0.5, 1.0 - iou, np.nan)
        acc.update([{"A": 101, "B": 102}[o] for o, _ in g], [k for k, _ in h], dist)
    summary = mm.metrics.create().compute(acc, metrics=["mota", "motp", "num_switches"])
    r = clear_mot(gt, hyp)
    assert summary["mota"].iloc[0] == pytest.approx(r["mota"])
    assert summary["motp"].iloc[0] == pytest.approx(1 - r["motp"])
    assert summary["num_switches"].iloc[0] == r["id_switches"]


def _moving(n_frames, v=(4.0, 1.0), start=(10.0, 20.0), size=(20.0, 40.0)):
    return [[start[0] + v[0] * t, start[1] + v[1] * t, *size] for t in range(n_frames)]


def test_sort_keeps_identities_of_two_moving_objects():
    n = 20
    p = _moving(n)
    q = _moving(n, v=(-3.0, 0.0), start=(200.0, 100.0), size=(30.0, 30.0))
    dets = [[p[t], q[t]] for t in range(n)]
    tracks = track_sequence(dets, max_age=1, min_hits=3)
    gt = [[("p", p[t]), ("q", q[t])] for t in range(n)]
    r = clear_mot(gt, tracks)
    assert r["mota"] == pytest.approx(1.0) and r["id_switches"] == 0
    assert r["motp"] > 0.95
    ids = {tid for fr in tracks for tid, _ in fr}
    assert len(ids) == 2


def test_sort_bridges_a_missed_detection_with_the_same_id():
    n = 12
    p = _moving(n, v=(5.0, 0.0))
    dets = [[p[t]] if t != 6 else [] for t in range(n)]
    tr = SortTracker(max_age=2, min_hits=1)
    out = [tr.update(d) for d in dets]
    assert out[6] == []  # SORT reports only tracks updated this frame
    assert {tid for fr in out for tid, _ in fr} == {1}  # re-associated after the gap
    # the Kalman prediction across the gap keeps the box on the constant-velocity path
    assert np.allclose(out[7][0][1][:2], p[7][:2], atol=2.0)
