"""Verification of a generated dataset against its manifest (presence, sha256, no stray or
temporary files) and of its labels' consistency (boxes inside the image and equal to the extent
of their instance masks, areas, ids and classes consistent, track ids stable within a sequence,
``gt.txt`` equal to the per-frame boxes, the uniform-light ground truth unsaturated at the
recommended exposure). ``simgen verify DIR`` runs :func:`verify_dataset`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.dataset import layout
from simgen.dataset.layout import CAPTURE_KINDS, GLARE_LEVELS, LABEL_FILES
from simgen.dataset.manifest import check_files, is_temp_name, list_dataset_files, load_json, load_manifest


def _read_exr(path):
    from simgen.io.exr import read_exr

    return read_exr(path)


def _read_png(path):
    from simgen.io.png import read_png

    return read_png(path)


@dataclass
class VerifyReport:
    root: Path
    problems: list
    files: int = 0
    frames: int = 0
    captures: int = 0

    @property
    def ok(self) -> bool:
        return not self.problems

    def reason(self) -> str:
        if self.ok:
            return (f"{self.root}: ok ({self.files} files, {self.frames} frames, "
                    f"{self.captures} captures)")
        more = f" (and {len(self.problems) - 1} more)" if len(self.problems) > 1 else ""
        return f"{self.root}: {self.problems[0]}{more}"

    def as_dict(self) -> dict:
        return {"root": str(self.root), "ok": self.ok, "files": self.files,
                "frames": self.frames, "captures": self.captures, "problems": self.problems}


def mask_bbox(mask: np.ndarray):
    """``[x, y, w, h]`` of the pixels of a boolean mask (COCO convention: the box covers whole
    pixels, ``w = x_max - x_min + 1``), or None when the mask is empty."""
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return None
    return [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1),
            float(ys.max() - ys.min() + 1)]


def check_view_labels(base: Path, width: int, height: int, where: str) -> tuple[list, dict]:
    """Label problems of one view, and ``{instance_id: (track_id, category_id, bbox)}``."""
    problems = []
    inst = _read_png(base / LABEL_FILES["instance"])
    depth = _read_exr(base / LABEL_FILES["depth"])
    if inst.shape != (height, width):
        problems.append(f"{where}: instance.png is {inst.shape}, expected {(height, width)}")
        return problems, {}
    if depth.shape[:2] != (height, width):
        problems.append(f"{where}: depth.exr is {depth.shape[:2]}, expected {(height, width)}")
    if np.isnan(depth).any() or (depth <= 0).any():
        problems.append(f"{where}: depth.exr has NaN or non-positive depths")
    coco = load_json(base / LABEL_FILES["coco"])
    table = load_json(base / LABEL_FILES["classes"])
    classes = {int(k) for k in table.get("classes", {})}
    inst_class = {int(k): int(v) for k, v in table.get("instance_class", {}).items()}
    seen = {}
    for a in coco.get("annotations", []):
        iid = int(a["instance_id"])
        tag = f"{where}: instance {iid}"
        if iid in seen:
            problems.append(f"{tag}: two annotations")
        if a["category_id"] not in classes:
            problems.append(f"{tag}: category {a['category_id']} not in the class table")
        if inst_class.get(iid, a["category_id"]) != a["category_id"]:
            problems.append(f"{tag}: category {a['category_id']} but instance_class says "
                            f"{inst_class[iid]}")
        x, y, w, h = a["bbox"]
        if x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > width or y + h > height:
            problems.append(f"{tag}: box {a['bbox']} outside the {width}x{height} image")
        m = inst == iid
        ext = mask_bbox(m)
        if ext is None:
            problems.append(f"{tag}: box {a['bbox']} but no pixel in instance.png")
        elif any(abs(p - q) > 1e-6 for p, q in zip(ext, a["bbox"])):
            problems.append(f"{tag}: box {a['bbox']} differs from its mask extent {ext}")
        elif abs(float(a["area"]) - float(m.sum())) > 1e-6:
            problems.append(f"{tag}: area {a['area']} but the mask has {int(m.sum())} pixels")
        if not 0.0 <= float(a.get("occlusion", 0.0)) <= 1.0:
            problems.append(f"{tag}: occlusion {a.get('occlusion')} outside [0, 1]")
        seen[iid] = (int(a["track_id"]), int(a["category_id"]), [float(v) for v in a["bbox"]])
    ids = set(int(v) for v in np.unique(inst)) - {0}
    orphans = sorted(ids - set(seen))
    if orphans:
        problems.append(f"{where}: instance ids {orphans[:5]} in instance.png have no annotation")
    return problems, seen


def verify_dataset(root, labels: bool = True) -> VerifyReport:
    """Check a dataset against its manifest and (``labels``) its label consistency."""
    root = Path(root)
    man = load_manifest(root)
    rep = VerifyReport(root, [], files=len(man["files"]), frames=len(man["frames"]))
    problems = rep.problems
    on_disk = list_dataset_files(root)
    temps = [p for p in on_disk if is_temp_name(Path(p).name)]
    if temps:
        problems.append(f"{temps[0]}: leftover temporary file (interrupted write)")
    problems.extend(check_files(root, man["files"]))
    unlisted = sorted(set(on_disk) - set(man["files"]) - set(temps))
    if unlisted:
        problems.append(f"{unlisted[0]}: not in the manifest")
    if problems:
        return rep
    size = man.get("size", {})
    width, height = int(size.get("width", 0)), int(size.get("height", 0))
    tracks: dict = {}
    numbers = set()
    for fr in man["frames"]:
        rep.captures += len(fr["captures"])
        if fr["number"] in numbers:
            problems.append(f"{fr['id']}: duplicate frame number {fr['number']}")
        numbers.add(fr["number"])
        if layout.frame_record(fr["dir"]) not in man["files"]:
            problems.append(f"{fr['id']}: {layout.FRAME_RECORD_NAME} not in the manifest")
            continue
        for c in fr["captures"]:
            tag = f"{fr['id']}: capture {c['camera']} e{c['exposure_index']:02d} {c['tf']}"
            if c["glare_level"] not in GLARE_LEVELS:
                problems.append(f"{tag}: glare_level {c['glare_level']!r} not in {GLARE_LEVELS}")
            for k in CAPTURE_KINDS:
                if k not in c["files"]:
                    problems.append(f"{tag}: no {k} file")
            for rel in c["files"].values():
                if f"{fr['dir']}/{rel}" not in man["files"]:
                    problems.append(f"{tag}: {rel} not in the manifest")
            if c["recommended"] and c["uniform_gt_saturated_fraction"] > 0:
                problems.append(f"{tag}: uniform-light ground truth saturated at the "
                                f"recommended exposure ({c['uniform_gt_saturated_fraction']:.2e})")
        if not labels:
            continue
        base = root / fr["dir"]
        probs, seen = check_view_labels(base, width, height, fr["id"])
        problems.extend(probs)
        if fr.get("stereo"):
            problems.extend(check_view_labels(base / "stereo", width, height,
                                              fr["id"] + " (stereo)")[0])
        seq = tracks.setdefault(fr["sequence"], {"tracks": {}, "rows": []})
        for iid, (tid, cat, bbox) in seen.items():
            prev = seq["tracks"].setdefault(tid, (iid, cat))
            if prev != (iid, cat):
                problems.append(f"{fr['id']}: track {tid} is instance {iid} class {cat} here but "
                                f"instance {prev[0]} class {prev[1]} earlier (unstable track id)")
            seq["rows"].append((fr["index"] + 1, tid, bbox, cat))
    if labels:
        for seq, info in tracks.items():
            problems.extend(_check_gt(root / layout.gt_file(seq), info["rows"], seq))
    return rep


def _check_gt(path: Path, rows: list, seq: str) -> list:
    if not path.is_file():
        return [f"{seq}: gt/gt.txt missing"]
    want = {(f, t): (b, c) for f, t, b, c in rows}
    got = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split(",")
        if len(parts) != 9:
            return [f"{path.name} line {n}: expected 9 comma-separated fields"]
        f, t = int(parts[0]), int(parts[1])
        got[(f, t)] = ([float(v) for v in parts[2:6]], int(parts[7]))
    if set(got) != set(want):
        diff = sorted(set(got) ^ set(want))[:3]
        return [f"{seq}: gt.txt (frame, track) rows {diff} differ from the frames' boxes"]
    for key, (b, c) in want.items():
        gb, gc = got[key]
        if gc != c or any(abs(p - q) > 0.01 for p, q in zip(gb, b)):
            return [f"{seq}: gt.txt frame {key[0]} track {key[1]} box {gb} class {gc} differs "
                    f"from the frame's {b} class {c}"]
    return []
