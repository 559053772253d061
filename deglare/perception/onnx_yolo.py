"""YOLO-format ONNX detectors run with onnxruntime (``load_detector("onnx:PATH.onnx")``).

Decoding. The export's first output is read as a prediction table, with the batch axis dropped:

* YOLOv5 layout ``(N, 5 + nc)``: ``cx, cy, w, h, objectness, class scores``; a box's score is
  objectness times its best class score;
* YOLOv8 layout ``(4 + nc, N)`` (channels first, as ultralytics exports it) or ``(N, 4 + nc)``:
  ``cx, cy, w, h, class scores`` (no objectness).

The layout is told from the class count: the ``names`` of the model's metadata (ultralytics
writes them) when present, else 80 (COCO); a table with ``5 + nc`` columns is v5, ``4 + nc``
v8; the channels-first v8 table is recognised by its first axis being the short one. Boxes are
in the network's input pixels: the image is letterboxed into the input size (aspect kept,
padded with grey 114/255, centred) and the boxes are mapped back.

Class mapping. With metadata names, a class maps by name (``person``, ``car``, ``bus``,
``truck``, ``traffic light``, ``stop sign``/``traffic sign``, ``vehicle``); without, by COCO-80
index (:data:`deglare.perception.groups.COCO_TO_GROUP`). Other classes are dropped. Then boxes
below ``conf`` are dropped and greedy NMS runs per group.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np

from deglare.perception.acf import as_float_image, nms_per_group
from deglare.perception.groups import COCO_TO_GROUP, GROUPS, LABEL_TO_GROUP
from simgen.errors import InputError

NAME_TO_GROUP = {**LABEL_TO_GROUP, "stop sign": "traffic sign", "vehicle": "vehicle",
                 **{g: g for g in GROUPS}}


def letterbox(image: np.ndarray, size: tuple) -> tuple:
    """Resize ``image`` (H x W x 3) into ``size = (h, w)`` keeping its aspect, pad with 114/255;
    returns ``(padded, ratio, (pad_x, pad_y))``."""
    import cv2

    h, w = image.shape[:2]
    th, tw = size
    r = min(th / h, tw / w)
    nh, nw = max(1, int(round(h * r))), max(1, int(round(w * r)))
    out = np.full((th, tw, 3), 114.0 / 255.0, np.float32)
    px, py = (tw - nw) // 2, (th - nh) // 2
    out[py:py + nh, px:px + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    return out, r, (px, py)


def decode_yolo(pred: np.ndarray, nc: int | None = None) -> tuple:
    """``(boxes_cxcywh (N, 4), scores (N,), class_index (N,))`` of a YOLOv5/v8 prediction table
    (batch axis already removed). Raises ValueError for a table of no known layout."""
    p = np.asarray(pred, np.float32)
    if p.ndim != 2:
        raise ValueError(f"prediction table of shape {p.shape}, expected 2-D after the batch axis")
    n_cls = 80 if nc is None else int(nc)
    a, b = p.shape
    if a == 4 + n_cls and b != 4 + n_cls and b != 5 + n_cls:
        p, layout = p.T, "v8"
    elif b == 5 + n_cls:
        layout = "v5"
    elif b == 4 + n_cls:
        layout = "v8"
    elif a < b and nc is None and a > 4:  # channels-first v8 of another class count
        p, layout, n_cls = p.T, "v8", a - 4
    elif nc is None and b > 5:
        layout, n_cls = "v5", b - 5
    else:
        raise ValueError(f"prediction table of shape {pred.shape} fits neither YOLOv5 "
                         f"(N, 5 + {n_cls}) nor YOLOv8 ({4 + n_cls}, N)")
    if layout == "v5":
        cls = p[:, 5:5 + n_cls]
        ci = cls.argmax(axis=1)
        sc = p[:, 4] * cls[np.arange(len(p)), ci]
    else:
        cls = p[:, 4:4 + n_cls]
        ci = cls.argmax(axis=1)
        sc = cls[np.arange(len(p)), ci]
    return p[:, :4].astype(np.float64), sc.astype(np.float64), ci.astype(int)


class OnnxYoloDetector:
    """A YOLO ONNX export as a detector (see the module docstring)."""

    def __init__(self, path, conf: float = 0.05, iou: float = 0.45, max_det: int = 100,
                 providers=None):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such ONNX model file")
        try:
            import onnxruntime as ort
        except ImportError:
            raise InputError(f"onnx:{self.path}: needs onnxruntime "
                             "(pip install 'glare-sim[onnx]')") from None
        try:
            self.session = ort.InferenceSession(str(self.path),
                                                providers=providers or ["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(f"{self.path}: not a loadable ONNX model ({msg[:200]})") from None
        inp = self.session.get_inputs()
        if len(inp) != 1 or len(inp[0].shape) != 4:
            raise InputError(f"{self.path}: expected one NCHW image input, got "
                             f"{[(i.name, i.shape) for i in inp]}")
        self.input_name = inp[0].name
        shp = inp[0].shape
        self.size = (shp[2] if isinstance(shp[2], int) else 640,
                     shp[3] if isinstance(shp[3], int) else 640)
        self.names = self._metadata_names()
        self.conf, self.iou, self.max_det = float(conf), float(iou), int(max_det)
        self.name = f"onnx:{self.path}"

    def _metadata_names(self):
        meta = self.session.get_modelmeta().custom_metadata_map or {}
        text = meta.get("names")
        if not text:
            return None
        try:
            names = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            raise InputError(f"{self.path}: metadata 'names' is not a dict or list") from None
        if isinstance(names, dict):
            return {int(k): str(v) for k, v in names.items()}
        return {i: str(v) for i, v in enumerate(names)}

    def group_of(self, index: int):
        if self.names is not None:
            return NAME_TO_GROUP.get(self.names.get(int(index), ""))
        return COCO_TO_GROUP.get(int(index))

    def __call__(self, image) -> list:
        img = as_float_image(image)
        padded, r, (px, py) = letterbox(img, self.size)
        x = np.ascontiguousarray(padded.transpose(2, 0, 1)[None])
        try:
            out = self.session.run(None, {self.input_name: x})[0]
        except Exception as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(f"{self.path}: inference failed ({msg[:200]})") from None
        out = np.asarray(out)
        if out.ndim == 3:
            out = out[0]
        try:
            cxcywh, sc, ci = decode_yolo(out, None if self.names is None else len(self.names))
        except ValueError as exc:
            raise InputError(f"{self.path}: {exc}") from None
        groups = np.array([self.group_of(i) for i in ci], dtype=object)
        ok = (sc >= self.conf) & np.array([g is not None for g in groups], bool)
        if not ok.any():
            return []
        cxcywh, sc, groups = cxcywh[ok], sc[ok], groups[ok]
        h, w = img.shape[:2]
        x0 = np.clip((cxcywh[:, 0] - cxcywh[:, 2] / 2 - px) / r, 0, w)
        y0 = np.clip((cxcywh[:, 1] - cxcywh[:, 3] / 2 - py) / r, 0, h)
        x1 = np.clip((cxcywh[:, 0] + cxcywh[:, 2] / 2 - px) / r, 0, w)
        y1 = np.clip((cxcywh[:, 1] + cxcywh[:, 3] / 2 - py) / r, 0, h)
        boxes = np.stack([x0, y0, x1 - x0, y1 - y0], axis=1)
        keep = nms_per_group(boxes, sc, groups, self.iou, self.max_det)
        return [{"bbox": [float(v) for v in boxes[k]], "score": float(sc[k]),
                 "class_name": str(groups[k])} for k in keep]
