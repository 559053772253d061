"""Multi-object tracking: a SORT tracker and the CLEAR MOT metrics.

Tracker (:class:`SortTracker`): SORT (Bewley, Ge, Ott, Ramos, Upcroft, "Simple online and
realtime tracking", ICIP 2016): one constant-velocity Kalman filter per track on the state
``[u, v, s, r, u', v', s']`` (box centre, area, aspect ratio w/h, and velocities), detections
assigned to predicted tracks by the Hungarian algorithm on IoU
(``scipy.optimize.linear_sum_assignment``), a track is reported after ``min_hits`` consecutive
hits and deleted after ``max_age`` frames without one. Noise matrices are those of the reference
implementation.

Metrics (:func:`clear_mot`): CLEAR MOT (Bernardin and Stiefelhagen, "Evaluating multiple object
tracking performance: the CLEAR MOT metrics", EURASIP JIVP 2008, Sec. 2): per frame, first keep
each object's previous correspondence if that hypothesis is present and within the threshold,
then match the rest by the Hungarian algorithm on the distance ``1 - IoU``; a new match of an
object whose last correspondence was another hypothesis is a mismatch (ID switch).
``MOTA = 1 - (misses + false positives + mismatches) / ground-truth objects`` (eq. 2) and MOTP
is the mean matched overlap (IoU) -- the overlap form of eq. 1 used for boxes; the distance form
reported by py-motmetrics is ``1 - MOTP`` here. Per-frame error counts are returned too
(``per_frame``), so that MOTA can be pooled over any subset of frames (e.g. a bootstrap).

:func:`idf1`: identification F1 (Ristani, Solera, Zou, Cucchiara, Tomasi, "Performance measures
and a data set for multi-target, multi-camera tracking", ECCV workshops 2016): one global
one-to-one assignment of ground-truth identities to hypothesis identities maximising the number
of frames where an assigned pair overlaps by ``IoU >= threshold`` (IDTP), by the Hungarian
algorithm; ``IDF1 = 2 IDTP / (ground-truth boxes + hypothesis boxes)``. The IDTP of each frame
is returned as well (the assignment is global, its per-frame counts add up).

Correspondences are computed here, so motmetrics (whose 1.4 release calls ``np.asfarray``, gone
in NumPy 2) is not needed.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from deglare.metrics.detection import as_boxes, box_iou


def _box_to_z(b):
    x, y, w, h = b
    return np.array([x + w / 2, y + h / 2, w * h, w / max(h, 1e-9)])


def _x_to_box(x):
    s, r = max(float(x[2]), 1e-9), max(float(x[3]), 1e-9)
    w = np.sqrt(s * r)
    h = s / w
    return np.array([x[0] - w / 2, x[1] - h / 2, w, h])


class _KalmanBoxTrack:
    """Constant-velocity Kalman filter of one box (the SORT state and noise model)."""

    F = np.eye(7)
    F[0, 4] = F[1, 5] = F[2, 6] = 1.0
    H = np.eye(4, 7)
    R = np.diag([1.0, 1.0, 10.0, 10.0])
    Q = np.diag([1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 1e-4])

    def __init__(self, box, track_id):
        self.x = np.zeros(7)
        self.x[:4] = _box_to_z(box)
        self.P = np.diag([10.0, 10.0, 10.0, 10.0, 1e4, 1e4, 1e4])
        self.id = track_id
        self.time_since_update = 0
        self.hits = 1
        self.hit_streak = 1
        self.age = 0

    def predict(self):
        if self.x[2] + self.x[6] <= 0:
            self.x[6] = 0.0
        self.x = self.F @ self.x
        self.P = self.F @ self.P @ self.F.T + self.Q
        self.age += 1
        if self.time_since_update > 0:
            self.hit_streak = 0
        self.time_since_update += 1
        return _x_to_box(self.x)

    def update(self, box):
        z = _box_to_z(box)
        y = z - self.H @ self.x
        S = self.H @ self.P @ self.H.T + self.R
        K = self.P @ self.H.T @ np.linalg.inv(S)
        self.x = self.x + K @ y
        self.P = (np.eye(7) - K @ self.H) @ self.P
        self.time_since_update = 0
        self.hits += 1
        self.hit_streak += 1

    @property
    def box(self):
        return _x_to_box(self.x)


class SortTracker:
    """SORT tracker. ``update(boxes)`` once per frame returns ``[(track_id, box), ...]``."""

    def __init__(self, max_age: int = 1, min_hits: int = 3, iou_threshold: float = 0.3):
        self.max_age = max_age
        self.min_hits = min_hits
        self.iou_threshold = iou_threshold
        self.tracks: list[_KalmanBoxTrack] = []
        self.frame_count = 0
        self._next_id = 1

    def update(self, boxes) -> list[tuple[int, np.ndarray]]:
        dets = as_boxes(boxes)
        self.frame_count += 1
        preds = []
        alive = []
        for t in self.tracks:
            p = t.predict()
            if np.isfinite(p).all():
                preds.append(p)
                alive.append(t)
        self.tracks = alive
        preds = np.asarray(preds).reshape(-1, 4)
        matched_d = set()
        if len(dets) and len(preds):
            iou = box_iou(dets, preds)
            rows, cols = linear_sum_assignment(-iou)
            for i, j in zip(rows, cols):
                if iou[i, j] >= self.iou_threshold:
                    self.tracks[j].update(dets[i])
                    matched_d.add(int(i))
        for i in range(len(dets)):
            if i not in matched_d:
                self.tracks.append(_KalmanBoxTrack(dets[i], self._next_id))
                self._next_id += 1
        out = []
        for t in self.tracks:
            if t.time_since_update < 1 and (t.hit_streak >= self.min_hits
                                            or self.frame_count <= self.min_hits):
                out.append((t.id, t.box))
        self.tracks = [t for t in self.tracks if t.time_since_update <= self.max_age]
        return out


def track_sequence(frame_boxes, **kw) -> list[list[tuple[int, np.ndarray]]]:
    """Run a fresh :class:`SortTracker` over per-frame detections; per-frame track outputs."""
    tr = SortTracker(**kw)
    return [tr.update(b) for b in frame_boxes]


def clear_mot(gt_frames, hyp_frames, iou_threshold: float = 0.5) -> dict:
    """CLEAR MOT of a hypothesis sequence against a ground-truth sequence.

    Each sequence is a list (one entry per frame) of ``[(id, [x, y, w, h]), ...]``. A pair can
    match when ``IoU >= iou_threshold``. Returns ``{"mota", "motp", "misses", "false_positives",
    "id_switches", "matches", "n_gt"}``; ``motp`` is the mean IoU of matches (``nan`` without
    one), ``mota`` is ``nan`` when there is no ground-truth object.
    """
    if len(gt_frames) != len(hyp_frames):
        from simgen.errors import InputError

        raise InputError(f"clear_mot: {len(gt_frames)} ground-truth frames but "
                         f"{len(hyp_frames)} hypothesis frames")
    last: dict = {}  # object id -> hypothesis id of its most recent correspondence
    misses = fps = switches = matches = n_gt = 0
    overlap = 0.0
    per_frame = []
    for gt, hyp in zip(gt_frames, hyp_frames):
        before = (misses, fps, switches, matches, overlap)
        oids = [o for o, _ in gt]
        hids = [h for h, _ in hyp]
        n_gt += len(oids)
        iou = box_iou([b for _, b in gt], [b for _, b in hyp]) if gt and hyp else \
            np.zeros((len(oids), len(hids)))
        ok = iou >= iou_threshold
        used_o, used_h = set(), set()
        # 1. keep previous correspondences still valid
        for i, o in enumerate(oids):
            if o in last and last[o] in hids:
                j = hids.index(last[o])
                if j not in used_h and ok[i, j]:
                    used_o.add(i)
                    used_h.add(j)
                    matches += 1
                    overlap += iou[i, j]
        # 2. Hungarian on the rest
        ri = [i for i in range(len(oids)) if i not in used_o]
        cj = [j for j in range(len(hids)) if j not in used_h]
        if ri and cj:
            sub_ok = ok[np.ix_(ri, cj)]
            cost = np.where(sub_ok, 1.0 - iou[np.ix_(ri, cj)], 1e6)
            rows, cols = linear_sum_assignment(cost)
            for a, b in zip(rows, cols):
                if not sub_ok[a, b]:
                    continue
                i, j = ri[a], cj[b]
                o, h = oids[i], hids[j]
                if o in last and last[o] != h:
                    switches += 1
                last[o] = h
                used_o.add(i)
                used_h.add(j)
                matches += 1
                overlap += iou[i, j]
        misses += len(oids) - len(used_o)
        fps += len(hids) - len(used_h)
        per_frame.append({"n_gt": len(oids), "misses": misses - before[0],
                          "false_positives": fps - before[1],
                          "id_switches": switches - before[2], "matches": matches - before[3],
                          "overlap": float(overlap - before[4]), "n_hyp": len(hids)})
    mota = 1.0 - (misses + fps + switches) / n_gt if n_gt else float("nan")
    motp = overlap / matches if matches else float("nan")
    return {"mota": float(mota), "motp": float(motp), "misses": misses,
            "false_positives": fps, "id_switches": switches, "matches": matches,
            "n_gt": n_gt, "per_frame": per_frame}


def idf1(gt_frames, hyp_frames, iou_threshold: float = 0.5) -> dict:
    """IDF1 of a hypothesis sequence against a ground-truth sequence (same format as
    :func:`clear_mot`). Returns ``{"idf1", "idtp", "n_gt", "n_hyp", "per_frame_idtp"}``;
    ``idf1`` is ``nan`` when both sequences are empty."""
    if len(gt_frames) != len(hyp_frames):
        from simgen.errors import InputError

        raise InputError(f"idf1: {len(gt_frames)} ground-truth frames but "
                         f"{len(hyp_frames)} hypothesis frames")
    oids = sorted({o for fr in gt_frames for o, _ in fr})
    hids = sorted({h for fr in hyp_frames for h, _ in fr})
    oi, hi = {o: i for i, o in enumerate(oids)}, {h: j for j, h in enumerate(hids)}
    n_gt = sum(len(fr) for fr in gt_frames)
    n_hyp = sum(len(fr) for fr in hyp_frames)
    hits = np.zeros((len(oids), len(hids)))
    frame_hits = []
    for gt, hyp in zip(gt_frames, hyp_frames):
        pairs = []
        if gt and hyp:
            iou = box_iou([b for _, b in gt], [b for _, b in hyp])
            for a, b in zip(*np.nonzero(iou >= iou_threshold)):
                pairs.append((oi[gt[a][0]], hi[hyp[b][0]]))
                hits[pairs[-1]] += 1
        frame_hits.append(pairs)
    assign = set()
    if hits.size:
        rows, cols = linear_sum_assignment(-hits)
        assign = {(int(r), int(c)) for r, c in zip(rows, cols) if hits[r, c] > 0}
    per_frame = [sum(1 for p in pairs if p in assign) for pairs in frame_hits]
    idtp = int(sum(per_frame))
    den = n_gt + n_hyp
    return {"idf1": 2.0 * idtp / den if den else float("nan"), "idtp": idtp, "n_gt": n_gt,
            "n_hyp": n_hyp, "per_frame_idtp": per_frame}
