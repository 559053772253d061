"""Detector class groups and the maps from label classes and COCO ids to them.

Every detector of :mod:`deglare.perception` reports one of :data:`GROUPS` as ``class_name``.
The generator's label classes (:data:`simgen.render.scenes.model.CLASSES`) map to them with
:func:`label_group` (``car``, ``bus``, ``truck`` -> ``vehicle``; tail lights and street lamps map
to no group: they are light sources, not objects to detect). YOLO exports trained on COCO map
with :data:`COCO_TO_GROUP` (0-based indices of the 80 COCO classes as YOLOv5/v8 number them).
"""

from __future__ import annotations

#: the detector class groups, in output order
GROUPS = ("vehicle", "person", "traffic sign", "traffic light")

#: label class name -> group (classes not listed map to no group)
LABEL_TO_GROUP = {
    "car": "vehicle",
    "bus": "vehicle",
    "truck": "vehicle",
    "person": "person",
    "traffic sign": "traffic sign",
    "traffic light": "traffic light",
}

#: 0-based COCO-80 index (YOLOv5/v8 order) -> group
COCO_TO_GROUP = {
    0: "person",
    2: "vehicle",   # car
    5: "vehicle",   # bus
    7: "vehicle",   # truck
    9: "traffic light",
    11: "traffic sign",  # stop sign
}


def label_group(class_name: str) -> str | None:
    """The detector group of a label class name (``None`` for classes no detector reports)."""
    return LABEL_TO_GROUP.get(str(class_name))


def group_id(group: str) -> int:
    """1-based category id of a group (for :func:`deglare.metrics.detection.coco_ap`)."""
    return GROUPS.index(group) + 1
