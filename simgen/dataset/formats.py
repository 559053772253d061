"""Label formats: the COCO annotations (per frame and dataset-wide) and the MOTChallenge ground
truth and sequence info, built from frame results and frame records (the writer,
:mod:`simgen.dataset.writer`, puts them where :mod:`simgen.dataset.layout` says)."""

from __future__ import annotations

import numpy as np

from simgen.dataset.manifest import SCHEMA_VERSION
from simgen.errors import InputError
from simgen.io.atomic import to_jsonable


def class_id(obj, fr) -> int:
    if "category_id" in obj:
        return int(obj["category_id"])
    c = obj.get("class")
    if isinstance(c, (int, np.integer)):
        return int(c)
    for k, v in fr.classes.items():
        if v == c:
            return int(k)
    raise InputError(f"object {obj.get('id')}: class {c!r} not in the class table")


OBJECT_EXTRAS = ("class", "visibility", "unoccluded_area", "name", "parent", "depth_m",
                 "velocity_mps")


def frame_coco(fr, instance: np.ndarray, task: dict) -> dict:
    """COCO dict of one frame: one image, the objects' visible-extent boxes and RLE masks."""
    from pycocotools import mask as mask_utils

    anns = []
    for j, obj in enumerate(sorted(fr.objects, key=lambda o: int(o["id"]))):
        iid = int(obj["id"])
        m = np.asfortranarray((instance == iid).astype(np.uint8))
        rle = mask_utils.encode(m)
        rle["counts"] = rle["counts"].decode("ascii")
        x, y, w, h = (float(v) for v in obj["bbox"])
        anns.append({"id": j + 1, "image_id": task["number"], "category_id": class_id(obj, fr),
                     "bbox": [x, y, w, h], "area": float(obj.get("area", int(m.sum()))),
                     "iscrowd": 0, "segmentation": rle, "instance_id": iid,
                     "track_id": int(obj.get("track_id", iid)),
                     "occlusion": float(obj.get("occlusion", 0.0))}
                    | {k: to_jsonable(obj[k]) for k in OBJECT_EXTRAS if k in obj})
    return {"images": [{"id": task["number"], "file_name": task["dir"],
                        "frame_id": task["frame_id"], "width": task["width"],
                        "height": task["height"]}],
            "annotations": anns,
            "categories": [{"id": int(k), "name": str(v)} for k, v in sorted(fr.classes.items())]}


def merged_classes(records: list[dict]) -> dict:
    """The dataset's class table ``{id: name}`` (ids sorted) from its frame records."""
    classes: dict = {}
    for r in records:
        for k, v in r["classes"].items():
            if classes.setdefault(k, v) != v:
                raise InputError(f"{r['id']}: class {k} is {v!r} here but {classes[k]!r} "
                                 f"elsewhere (inconsistent class tables)")
    return dict(sorted(classes.items(), key=lambda kv: int(kv[0])))


def dataset_coco(name: str, frame_cocos: list[dict], classes: dict) -> dict:
    """One COCO dict of every frame's (in order), annotation ids renumbered from 1."""
    images, anns = [], []
    for coco in frame_cocos:
        images.extend(coco["images"])
        for a in coco["annotations"]:
            anns.append(dict(a, id=len(anns) + 1))
    return {"info": {"description": f"simgen dataset {name}", "version": str(SCHEMA_VERSION)},
            "images": images, "annotations": anns,
            "categories": [{"id": int(k), "name": v} for k, v in classes.items()]}


def mot_gt_text(records: list[dict]) -> str:
    """MOTChallenge ``gt.txt`` of one sequence's frame records: frame, track, box, conf = 1,
    class, visibility = 1 - occlusion; sorted by (frame, track)."""
    lines = []
    for r in records:
        for o in r["objects"]:
            x, y, w, h = o["bbox"]
            lines.append((r["index"] + 1, o["track_id"],
                          f"{r['index'] + 1},{o['track_id']},{x:.2f},{y:.2f},{w:.2f},{h:.2f},"
                          f"1,{o['class_id']},{1.0 - o['occlusion']:.4f}"))
    lines.sort()
    return "".join(s + "\n" for *_, s in lines)


def seqinfo_text(sequence: str, records: list[dict], width: int, height: int) -> str:
    """MOTChallenge ``seqinfo.ini`` of one sequence."""
    ext = ".png"
    return (f"[Sequence]\nname={sequence}\nimDir=frames\nframeRate={records[0]['fps']:g}\n"
            f"seqLength={len(records)}\nimWidth={width}\nimHeight={height}\nimExt={ext}\n")
