"""``load_detector(NAME)``: the one resolver of detector names.

* ``default`` -- the shipped ACF model (``deglare/perception/models/default``, trained by
  ``deglare train-detector`` on ``datasets/detector.toml``; no download);
* ``acf:MODEL_DIR`` or a ``MODEL_DIR`` path -- a model written by ``deglare train-detector``;
* ``onnx:PATH.onnx`` -- a YOLOv5/v8 ONNX export, run with onnxruntime (:mod:`.onnx_yolo`);
* ``ultralytics:PATH.pt`` -- an ultralytics checkpoint (ultralytics imported only here);
* ``module:function`` -- a callable ``f(image) -> [{"bbox", "score", "class_name"}]``.

Every detector is called as ``det(image)`` with an encoded H x W x 3 float image in [0, 1] and
returns a list of ``{"bbox": [x, y, w, h], "score": float, "class_name": group}``, the groups
being :data:`deglare.perception.groups.GROUPS`. Bad names, paths and models raise
:class:`simgen.errors.InputError` with a one-line message naming them.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np

from deglare.perception.groups import GROUPS
from simgen.errors import InputError

DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "models" / "default"


def check_detections(dets, name: str) -> list:
    """Validate a detector's output; a canonical copy (floats, known groups), or InputError."""
    if not isinstance(dets, (list, tuple)):
        raise InputError(f"detector {name!r} returned {type(dets).__name__}, expected a list")
    out = []
    for i, d in enumerate(dets):
        try:
            b = [float(v) for v in d["bbox"]]
            s = float(d["score"])
            g = str(d["class_name"])
        except (KeyError, TypeError, ValueError):
            raise InputError(f"detector {name!r}: detection {i} is not "
                             "{bbox: [x, y, w, h], score, class_name}") from None
        if len(b) != 4 or not np.isfinite(b + [s]).all() or b[2] < 0 or b[3] < 0:
            raise InputError(f"detector {name!r}: detection {i} has a bad box {b} or score {s}")
        if g not in GROUPS:
            raise InputError(f"detector {name!r}: detection {i} class {g!r} not one of {GROUPS}")
        out.append({"bbox": b, "score": s, "class_name": g})
    return out


class CheckedDetector:
    """Wraps a plug-in callable so that its output is validated."""

    def __init__(self, fn, name: str):
        self.fn, self.name = fn, name

    def __call__(self, image) -> list:
        return check_detections(self.fn(image), self.name)


class UltralyticsDetector:
    def __init__(self, path, conf: float = 0.05):
        from deglare.perception.onnx_yolo import NAME_TO_GROUP

        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: no such ultralytics checkpoint")
        try:
            from ultralytics import YOLO
        except ImportError:
            raise InputError(f"ultralytics:{self.path}: needs the ultralytics package "
                             "(pip install ultralytics)") from None
        try:
            self.model = YOLO(str(self.path))
        except Exception as exc:
            raise InputError(f"{self.path}: not a loadable ultralytics model "
                             f"({str(exc).strip().splitlines()[0][:200] if str(exc) else ''})"
                             ) from None
        self.map = {int(k): NAME_TO_GROUP.get(str(v)) for k, v in self.model.names.items()}
        self.conf = conf
        self.name = f"ultralytics:{self.path}"

    def __call__(self, image) -> list:
        from deglare.perception.acf import as_float_image

        img = (as_float_image(image)[:, :, ::-1] * 255.0 + 0.5).astype(np.uint8)  # BGR
        res = self.model.predict(img, conf=self.conf, verbose=False)[0]
        out = []
        for xyxy, s, c in zip(res.boxes.xyxy.cpu().numpy(), res.boxes.conf.cpu().numpy(),
                              res.boxes.cls.cpu().numpy()):
            g = self.map.get(int(c))
            if g is not None:
                x0, y0, x1, y1 = (float(v) for v in xyxy)
                out.append({"bbox": [x0, y0, x1 - x0, y1 - y0], "score": float(s),
                            "class_name": g})
        return out


def _acf(path, name):
    from deglare.perception.acf import load_acf

    return load_acf(path, name=name)


def load_detector(name: str = "default"):
    """Resolve a detector name (see the module docstring) to a callable detector."""
    name = str(name).strip()
    if name in ("", "default"):
        if not (DEFAULT_MODEL_DIR / "model.json").is_file():
            raise InputError(f"{DEFAULT_MODEL_DIR}: the shipped default detector model is "
                             "missing (reinstall, or train one: deglare train-detector)")
        return _acf(DEFAULT_MODEL_DIR, "default")
    kind, sep, rest = name.partition(":")
    if sep and kind == "onnx":
        from deglare.perception.onnx_yolo import OnnxYoloDetector

        return OnnxYoloDetector(rest)
    if sep and kind == "ultralytics":
        return UltralyticsDetector(rest)
    if sep and kind == "acf":
        return _acf(rest, name)
    if Path(name).is_dir():
        return _acf(name, name)
    if sep and rest and "/" not in kind and not kind.endswith((".onnx", ".pt")):
        try:
            mod = importlib.import_module(kind)
        except ImportError as exc:
            raise InputError(f"detector {name!r}: cannot import module {kind!r} ({exc})") from None
        fn = getattr(mod, rest, None)
        if not callable(fn):
            raise InputError(f"detector {name!r}: {kind!r} has no callable {rest!r}")
        return CheckedDetector(fn, name)
    raise InputError(f"detector {name!r}: not 'default', onnx:PATH.onnx, ultralytics:PATH.pt, "
                     "acf:MODEL_DIR, a model folder or module:function")
