"""Object detectors for perception scoring: a default detector trained on the generator's exact
labels (:mod:`.acf`, :mod:`.train`), plug-ins (ONNX YOLO exports, ultralytics, module:function)
resolved by :func:`load_detector`, and the held-out evaluation (:mod:`.evaluate`).

>>> det = load_detector("default")              # or "onnx:yolov8n.onnx", "pkg.mod:fn", ...
>>> dets = det(image)                           # H x W x 3 float in [0, 1], encoded
>>> dets[0]                                     # {"bbox": [x, y, w, h], "score": .., "class_name": "vehicle"}
>>> label_group("bus")                          # "vehicle": label class -> detector group
"""

from deglare.perception.groups import COCO_TO_GROUP, GROUPS, LABEL_TO_GROUP, group_id, label_group
from deglare.perception.registry import check_detections, load_detector

__all__ = ["load_detector", "check_detections", "label_group", "group_id", "GROUPS",
           "LABEL_TO_GROUP", "COCO_TO_GROUP"]
