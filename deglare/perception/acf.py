"""The default detector: a two-stage sliding-window detector over aggregated channel features
(:mod:`.channels`) with an exact image pyramid and greedy non-maximum suppression per group.

Stage 1, per class group and aspect ratio, is a linear :class:`WindowModel` (logistic
regression): it scores every window of ``win_h x win_w`` cells of a channel map by correlation
with its weight map (``cv2.filter2D`` per channel), so one pyramid level costs a few filters.
The object fills the window's inner ``obj_h x obj_w`` cells (``pad`` cells of context on each
side); a window at cell ``(x, y)`` of the level with scale ``s`` proposes the box of height
``obj_h * SHRINK / s`` and width ``aspect`` times that, centred on the inner cells. Its local
maxima above the model's ``cand_threshold`` are the candidates.

Stage 2 (:mod:`.boost`, optional per model) re-scores each candidate with gradient-boosted
depth-2 trees on the candidate's window channels plus its stage-1 logit and log box height
(:func:`window_features`), and regresses its box (four boosted regressors of the centre offset
and log size, relative to the proposed box). A model without stage 2 reports the stage-1 logit
and box.

Model files (:meth:`AcfDetector.save` / :func:`load_acf`): ``model.json`` (the configuration,
the training record: recipe, seed, metrics) and ``model.npz`` (weights ``w<i>``, stage-2 trees
``c<i>_*`` and box regressors ``r<i>_<k>_*``, float32 / int32).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from deglare.perception.channels import N_CHANNELS, SHRINK, channels
from deglare.perception.groups import GROUPS
from simgen.errors import InputError

FORMAT = "deglare-acf-2"
FORMATS = ("deglare-acf-1", "deglare-acf-2")  # readable
TREE_KEYS = ("feat", "thr", "leaf")
MODEL_JSON = "model.json"
MODEL_NPZ = "model.npz"


@dataclass
class WindowModel:
    """One linear window classifier (a class group at one aspect ratio)."""

    group: str
    obj_w: int
    obj_h: int
    aspect: float
    pad: int = 1
    weights: np.ndarray | None = None  # (win_h, win_w, N_CHANNELS) float32
    bias: float = 0.0
    cand_threshold: float | None = None  # stage-1 logit below which no candidate (None: global)
    stage2: dict | None = None  # boosted trees {"feat", "thr", "leaf", "base"} on window_features
    boxreg: list | None = None  # 4 boosted regressors of (dx / w, dy / h, log w', log h')

    @property
    def win_w(self) -> int:
        return self.obj_w + 2 * self.pad

    @property
    def win_h(self) -> int:
        return self.obj_h + 2 * self.pad

    def config(self) -> dict:
        return {"group": self.group, "obj_w": self.obj_w, "obj_h": self.obj_h,
                "aspect": self.aspect, "pad": self.pad, "bias": self.bias,
                "cand_threshold": self.cand_threshold,
                "stage2": None if self.stage2 is None else {"base": self.stage2["base"],
                                                            "trees": len(self.stage2["feat"])},
                "boxreg": None if self.boxreg is None else [
                    {"base": r["base"], "trees": len(r["feat"])} for r in self.boxreg]}

    @property
    def n_features(self) -> int:
        return self.win_h * self.win_w * N_CHANNELS + 2

    def rescore(self, feats: np.ndarray, logits: np.ndarray, boxes: np.ndarray,
                scores: bool = True, regress: bool = True):
        """Stage 2 on candidates: ``(logits, boxes)`` (unchanged where the model has none, or
        where ``scores`` / ``regress`` is False)."""
        from deglare.perception.boost import predict_trees

        if scores and self.stage2 is not None:
            logits = predict_trees(feats, **self.stage2)
        if regress and self.boxreg is not None and len(boxes):
            t = np.stack([predict_trees(feats, **r) for r in self.boxreg], axis=1)
            t[:, 2:] = np.clip(t[:, 2:], -1.0, 1.0)
            w, h = boxes[:, 2], boxes[:, 3]
            cx = boxes[:, 0] + w / 2 + t[:, 0] * w
            cy = boxes[:, 1] + h / 2 + t[:, 1] * h
            nw, nh = w * np.exp(t[:, 2]), h * np.exp(t[:, 3])
            boxes = np.stack([cx - nw / 2, cy - nh / 2, nw, nh], axis=1)
        return logits, boxes

    def score_map(self, chans: np.ndarray) -> np.ndarray:
        """Logit of every window of ``chans`` (``(Hc - win_h + 1, Wc - win_w + 1)``)."""
        import cv2

        hc, wc = chans.shape[:2]
        oh, ow = hc - self.win_h + 1, wc - self.win_w + 1
        if oh <= 0 or ow <= 0:
            return np.zeros((0, 0), np.float32)
        acc = np.full((hc, wc), self.bias, np.float32)
        for c in range(chans.shape[2]):
            acc += cv2.filter2D(np.ascontiguousarray(chans[:, :, c]), cv2.CV_32F,
                                self.weights[:, :, c], anchor=(0, 0),
                                borderType=cv2.BORDER_CONSTANT)
        return acc[:oh, :ow]

    def boxes_at(self, xs, ys, sx: float, sy: float) -> np.ndarray:
        """Object boxes ``[x, y, w, h]`` (original pixels) of windows at cells ``(xs, ys)`` of a
        level scaled by ``(sx, sy)``."""
        cx = (np.asarray(xs, np.float64) + self.pad + self.obj_w / 2.0) * SHRINK / sx
        cy = (np.asarray(ys, np.float64) + self.pad + self.obj_h / 2.0) * SHRINK / sy
        h = np.full(cx.shape, self.obj_h * SHRINK / sy)
        w = h * self.aspect
        return np.stack([cx - w / 2, cy - h / 2, w, h], axis=1)


def window_features(chans: np.ndarray, ys, xs, m: WindowModel, logits, box_h) -> np.ndarray:
    """Stage-2 features of the windows of ``m`` at cells ``(xs, ys)`` of one level's channels:
    the window's channels (``win_h x win_w x N_CHANNELS``, row-major), the stage-1 logit and
    the log of the proposed box height in pixels; ``(K, m.n_features)`` float32."""
    ys, xs = np.asarray(ys, int), np.asarray(xs, int)
    k = len(ys)
    if k == 0:
        return np.zeros((0, m.n_features), np.float32)
    dy = np.arange(m.win_h)[None, :, None]
    dx = np.arange(m.win_w)[None, None, :]
    win = chans[ys[:, None, None] + dy, xs[:, None, None] + dx]  # (K, win_h, win_w, C)
    extra = np.stack([np.asarray(logits, np.float32),
                      np.log(np.maximum(np.asarray(box_h, np.float32), 1.0))], axis=1)
    return np.concatenate([win.reshape(k, -1).astype(np.float32), extra], axis=1)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-np.asarray(x, np.float64)))


def pyramid_scales(shape, min_height_px: float, models, step_per_octave: int = 4) -> list:
    """Scales of the image pyramid: from the one at which an object ``min_height_px`` tall fills
    the tallest model's inner window, down by ``2**(1/step_per_octave)`` until the smallest
    window no longer fits."""
    h, w = int(shape[0]), int(shape[1])
    s_max = max(m.obj_h * SHRINK for m in models) / float(min_height_px)
    min_win_h = min(m.win_h for m in models) * SHRINK
    min_win_w = min(m.win_w for m in models) * SHRINK
    out = []
    k = 0
    while True:
        s = s_max * 2.0 ** (-k / step_per_octave)
        if h * s < min_win_h or w * s < min_win_w:
            break
        out.append(s)
        k += 1
    return out


def level(image: np.ndarray, s: float, clean: bool = False):
    """Channels of ``image`` resized by ``s``; returns ``(chans, sx, sy)`` with the exact scale
    factors of the resized image (``clean``: ``image`` is already finite float32 in [0, 1])."""
    import cv2

    h, w = image.shape[:2]
    nh, nw = max(SHRINK, int(round(h * s))), max(SHRINK, int(round(w * s)))
    interp = cv2.INTER_LINEAR if s > 1 else cv2.INTER_AREA
    img = cv2.resize(image, (nw, nh), interpolation=interp) if (nh, nw) != (h, w) else image
    ch = channels(img, clean=clean)
    return ch, nw / w, nh / h


def as_float_image(image) -> np.ndarray:
    """The detector's input: an encoded RGB image, H x W x 3 float32 in [0, 1] (uint8 and
    uint16 are scaled; grey is repeated)."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = np.repeat(a[:, :, None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] < 3:
        raise InputError(f"detector input: expected an H x W x 3 image, got shape {a.shape}")
    if a.dtype == np.uint8:
        a = a.astype(np.float32) / 255.0
    elif a.dtype == np.uint16:
        a = a.astype(np.float32) / 65535.0
    return np.clip(np.nan_to_num(a[:, :, :3].astype(np.float32)), 0.0, 1.0)


def nms_per_group(boxes, scores, groups, iou: float, max_det: int,
                  pre_nms: int = 2000) -> np.ndarray:
    """Greedy NMS inside each group (OpenCV's ``dnn.NMSBoxes``, on at most ``pre_nms`` boxes of
    the highest scores per group); indices kept (by descending score, at most ``max_det``)."""
    import cv2

    boxes, scores, groups = np.asarray(boxes), np.asarray(scores), np.asarray(groups)
    keep = []
    for g in np.unique(groups):
        idx = np.flatnonzero(groups == g)
        if idx.size > pre_nms:
            idx = idx[np.argsort(-scores[idx], kind="stable")[:pre_nms]]
        if idx.size:
            k = cv2.dnn.NMSBoxes(boxes[idx].tolist(), scores[idx].astype(float).tolist(),
                                 0.0, float(iou))
            keep.extend(idx[np.asarray(k, int).reshape(-1)].tolist())
    keep = np.asarray(keep, int)
    keep = keep[np.argsort(-scores[keep], kind="stable")] if keep.size else keep
    return keep[:max_det]


@dataclass
class AcfDetector:
    """Detector callable: ``det(image) -> [{"bbox": [x, y, w, h], "score", "class_name"}]``."""

    models: list
    min_height_px: float = 12.0
    step_per_octave: int = 4
    threshold: float = -3.0  # logit below which a window is dropped
    nms_iou: float = 0.45
    max_det: int = 100
    per_level: int = 200  # most windows kept per model and pyramid level
    record: dict = field(default_factory=dict)
    name: str = "default"

    @property
    def groups(self) -> tuple:
        return tuple(g for g in GROUPS if any(m.group == g for m in self.models))

    def stage1(self, image, threshold=None):
        """Stage-1 candidates (local maxima per level of the linear score above the model's
        ``cand_threshold``, at most ``per_level`` per model and level): per model index
        ``(boxes (K, 4), logits (K,), stage-2 features (K, n_features))``."""
        import cv2

        img = as_float_image(image)
        per: dict = {}
        for s in pyramid_scales(img.shape, self.min_height_px, self.models, self.step_per_octave):
            ch, sx, sy = level(img, s, clean=True)
            for mi, m in enumerate(self.models):
                # object heights this level stands for: obj_h * SHRINK / s
                if m.obj_h * SHRINK / s < self.min_height_px * 0.99:
                    continue
                sm = m.score_map(ch)
                if sm.size == 0:
                    continue
                thr = threshold if threshold is not None else (
                    self.threshold if m.cand_threshold is None else m.cand_threshold)
                peak = cv2.dilate(sm, np.ones((3, 3), np.uint8))
                ys, xs = np.nonzero((sm >= peak) & (sm > thr))
                if ys.size == 0:
                    continue
                v = sm[ys, xs]
                if v.size > self.per_level:
                    top = np.argpartition(-v, self.per_level)[:self.per_level]
                    ys, xs, v = ys[top], xs[top], v[top]
                b = m.boxes_at(xs, ys, sx, sy)
                v = v.astype(np.float64)
                f = window_features(ch, ys, xs, m, v, b[:, 3])
                per.setdefault(mi, []).append((b, v, f))
        return {mi: tuple(np.concatenate(a) for a in zip(*parts)) for mi, parts in per.items()}

    def candidates(self, image, threshold=None):
        """Every candidate window before NMS, re-scored and re-boxed by stage 2 where the model
        has one (box regression only for logits above ``self.threshold``): ``(boxes (N, 4),
        logits (N,), model index (N,))``."""
        boxes, logits, which = [], [], []
        for mi, (b, v, f) in sorted(self.stage1(image, threshold).items()):
            m = self.models[mi]
            if m.stage2 is not None:
                v = m.rescore(f, v, b, regress=False)[0]
                keep = v > self.threshold
                b, v, f = b[keep], v[keep], f[keep]
            if m.boxreg is not None and len(b):
                b = m.rescore(f, v, b, scores=False)[1]
            boxes.append(b)
            logits.append(v)
            which.append(np.full(v.size, mi, int))
        if not boxes:
            return np.zeros((0, 4)), np.zeros(0), np.zeros(0, int)
        return np.concatenate(boxes), np.concatenate(logits), np.concatenate(which)

    def detect_arrays(self, image):
        """``(boxes (N, 4), scores (N,), group names (N,))`` after NMS, boxes clipped to the
        image."""
        img = as_float_image(image)
        b, lg, mi = self.candidates(img)
        if b.size == 0:
            return np.zeros((0, 4)), np.zeros(0), np.zeros(0, dtype=object)
        h, w = img.shape[:2]
        x0 = np.clip(b[:, 0], 0, w)
        y0 = np.clip(b[:, 1], 0, h)
        x1 = np.clip(b[:, 0] + b[:, 2], 0, w)
        y1 = np.clip(b[:, 1] + b[:, 3], 0, h)
        b = np.stack([x0, y0, x1 - x0, y1 - y0], axis=1)
        groups = np.array([self.models[i].group for i in mi], dtype=object)
        scores = _sigmoid(lg)
        keep = nms_per_group(b, scores, groups, self.nms_iou, self.max_det)
        return b[keep], scores[keep], groups[keep]

    def __call__(self, image) -> list:
        b, s, g = self.detect_arrays(image)
        return [{"bbox": [float(v) for v in bb], "score": float(sc), "class_name": str(gg)}
                for bb, sc, gg in zip(b, s, g)]

    # ---------------------------------------------------------------------------------- IO

    def config(self) -> dict:
        return {"format": FORMAT, "min_height_px": self.min_height_px,
                "step_per_octave": self.step_per_octave, "threshold": self.threshold,
                "nms_iou": self.nms_iou, "max_det": self.max_det, "per_level": self.per_level,
                "shrink": SHRINK, "channels": N_CHANNELS,
                "models": [m.config() for m in self.models]}

    def save(self, out_dir) -> Path:
        import io as _io

        from simgen.io.atomic import write_bytes

        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        buf = _io.BytesIO()
        arrays = {}
        for i, m in enumerate(self.models):
            arrays[f"w{i}"] = m.weights.astype(np.float32)
            if m.stage2 is not None:
                for k in TREE_KEYS:
                    arrays[f"c{i}_{k}"] = m.stage2[k]
            for j, r in enumerate(m.boxreg or []):
                for k in TREE_KEYS:
                    arrays[f"r{i}_{j}_{k}"] = r[k]
        np.savez_compressed(buf, **arrays)
        write_bytes(out / MODEL_NPZ, buf.getvalue())
        doc = {**self.config(), "record": self.record}
        write_bytes(out / MODEL_JSON, (json.dumps(doc, indent=1) + "\n").encode())
        return out


def _read_trees(z, prefix: str, meta: dict, n_features: int) -> dict:
    feat = np.asarray(z[prefix + "feat"], np.int32)
    thr = np.asarray(z[prefix + "thr"], np.float32)
    leaf = np.asarray(z[prefix + "leaf"], np.float32)
    t = int(meta["trees"])
    if feat.shape != (t, 3) or thr.shape != (t, 3) or leaf.shape != (t, 4):
        raise ValueError(f"trees {prefix}*: shapes {feat.shape} {thr.shape} {leaf.shape}, "
                         f"expected ({t}, 3) (t, 3) ({t}, 4)")
    if t and (feat.min() < 0 or feat.max() >= n_features or not np.isfinite(leaf).all()
              or np.isnan(thr).any()):
        raise ValueError(f"trees {prefix}*: feature index or value out of range")
    return {"feat": feat, "thr": thr, "leaf": leaf, "base": float(meta["base"])}


def load_acf(model_dir, name: str | None = None) -> AcfDetector:
    """Read an :class:`AcfDetector` written by :meth:`AcfDetector.save`; a missing or malformed
    file raises :class:`InputError` naming it."""
    d = Path(model_dir)
    pj, pn = d / MODEL_JSON, d / MODEL_NPZ
    for p in (pj, pn):
        if not p.is_file():
            raise InputError(f"{p}: detector model file missing")
    try:
        doc = json.loads(pj.read_text())
        if doc.get("format") not in FORMATS:
            raise ValueError(f"format {doc.get('format')!r}, expected one of {FORMATS}")
        if int(doc.get("shrink", SHRINK)) != SHRINK or int(doc.get("channels")) != N_CHANNELS:
            raise ValueError("feature layout differs from this version's channels")
        with np.load(pn) as z:
            models = []
            for i, mc in enumerate(doc["models"]):
                m = WindowModel(group=mc["group"], obj_w=int(mc["obj_w"]),
                                obj_h=int(mc["obj_h"]), aspect=float(mc["aspect"]),
                                pad=int(mc["pad"]), bias=float(mc["bias"]))
                w = np.asarray(z[f"w{i}"], np.float32)
                if w.shape != (m.win_h, m.win_w, N_CHANNELS) or not np.isfinite(w).all():
                    raise ValueError(f"weights w{i} have shape {w.shape}, expected "
                                     f"{(m.win_h, m.win_w, N_CHANNELS)} (finite)")
                if m.group not in GROUPS:
                    raise ValueError(f"unknown group {m.group!r}")
                m.weights = w
                ct = mc.get("cand_threshold")
                m.cand_threshold = None if ct is None else float(ct)
                if mc.get("stage2"):
                    m.stage2 = _read_trees(z, f"c{i}_", mc["stage2"], m.n_features)
                if mc.get("boxreg"):
                    if len(mc["boxreg"]) != 4:
                        raise ValueError(f"model {i}: boxreg needs 4 regressors")
                    m.boxreg = [_read_trees(z, f"r{i}_{j}_", r, m.n_features)
                                for j, r in enumerate(mc["boxreg"])]
                models.append(m)
    except (ValueError, KeyError, TypeError, OSError) as exc:
        raise InputError(f"{d}: malformed detector model ({exc})") from None
    if not models:
        raise InputError(f"{d}: detector model has no window models")
    return AcfDetector(models=models, min_height_px=float(doc["min_height_px"]),
                       step_per_octave=int(doc["step_per_octave"]),
                       threshold=float(doc["threshold"]), nms_iou=float(doc["nms_iou"]),
                       max_det=int(doc["max_det"]), per_level=int(doc["per_level"]),
                       record=doc.get("record", {}), name=name or str(d))


def default_models() -> list:
    """The untrained window models of the default detector: group, inner size in cells, the
    aspect (w / h) of the boxes it reports (set from the training boxes by the trainer)."""
    return [
        WindowModel("vehicle", obj_w=6, obj_h=4, aspect=1.4),
        WindowModel("vehicle", obj_w=4, obj_h=5, aspect=0.75),
        WindowModel("person", obj_w=2, obj_h=6, aspect=0.38),
        WindowModel("person", obj_w=3, obj_h=6, aspect=0.55),
        WindowModel("traffic sign", obj_w=2, obj_h=6, aspect=0.33),
        WindowModel("traffic sign", obj_w=4, obj_h=5, aspect=0.75),
        WindowModel("traffic light", obj_w=1, obj_h=6, aspect=0.1),
    ]


__all__ = ["AcfDetector", "WindowModel", "window_features", "load_acf", "default_models", "pyramid_scales",
           "level", "as_float_image", "nms_per_group"]
