"""Reader API of generated datasets (layout: :mod:`simgen.dataset.generate`), verification, and an
optional PyTorch ``Dataset`` adapter (torch is imported only when the adapter is asked for).

>>> ds = Dataset("out/demo/dataset")
>>> for frame in ds.frames:                     # Frame: labels and light-group renders
...     depth = frame.depth()                   # H x W float32 metres
>>> for cap in ds.captures(camera="ids_ui3860cp", tf="gamma", glare_level="high"):
...     x, y = cap.glare(), cap.glare_free()    # H x W x 3 float32 encoded in [0, 1]
...     raw = cap.raw()                         # H x W x 3 float32 linear DN (glare capture)
...     boxes = cap.labels["objects"]           # COCO annotations of the frame

``verify_dataset(root)`` checks a dataset against its manifest (presence, sha256, no stray or
temporary files) and the consistency of its labels (boxes inside the image and equal to the
extent of their instance masks, areas, ids and classes consistent, track ids stable within a
sequence, ``gt.txt`` equal to the per-frame boxes, the uniform-light ground truth unsaturated at
the recommended exposure).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simgen.dataset.manifest import (
    FRAME_RECORD_NAME,
    MANIFEST_NAME,
    check_files,
    is_temp_name,
    list_dataset_files,
    load_json,
    load_manifest,
)
from simgen.errors import InputError
from simgen.render.mix import mix_groups

KINDS = ("glare", "glare_free", "uniform_gt")
LEVELS = ("low", "moderate", "high")


def _read_exr(path):
    from simgen.io.exr import read_exr

    return read_exr(path)


def _read_png(path):
    from simgen.io.png import read_png

    return read_png(path)


class View:
    """Renders and labels of one camera view of a frame (the left/main view, or ``stereo``)."""

    def __init__(self, root: Path, base: Path, groups):
        self.root = root
        self.base = base
        self.group_names = list(groups)

    def path(self, rel: str) -> Path:
        return self.base / rel

    def group(self, name: str) -> np.ndarray:
        """Linear radiance of one light group (H x W x 3 float32, cd/m^2)."""
        if name not in self.group_names:
            raise InputError(f"{self.base}: no light group {name!r} (has {self.group_names})")
        return _read_exr(self.base / "render" / f"{name}.exr")

    def mix(self, weights: dict) -> np.ndarray:
        """Linear mix of light groups (the renders are linear in emission; float32)."""
        return mix_groups(self.group, self.group_names, weights, str(self.base))

    def depth(self) -> np.ndarray:
        """z-depth in metres (H x W float32; inf where nothing is hit)."""
        return _read_exr(self.base / "labels" / "depth.exr")[:, :, 0]

    def instance(self) -> np.ndarray:
        """Instance ids (H x W uint16; 0 = background / stuff)."""
        return _read_png(self.base / "labels" / "instance.png")

    @functools.cached_property
    def coco(self) -> dict:
        return load_json(self.base / "labels" / "coco.json")

    @functools.cached_property
    def class_table(self) -> dict:
        return load_json(self.base / "labels" / "classes.json")

    @property
    def classes(self) -> dict:
        return {int(k): v for k, v in self.class_table["classes"].items()}

    @property
    def instance_class(self) -> dict:
        return {int(k): int(v) for k, v in self.class_table["instance_class"].items()}

    @property
    def objects(self) -> list:
        """COCO annotations: bbox [x, y, w, h] of the visible extent, area, occlusion,
        instance_id, track_id, category_id, segmentation (RLE)."""
        return self.coco["annotations"]

    @functools.cached_property
    def lanes(self) -> list:
        return load_json(self.base / "labels" / "lanes.json")["lanes"]

    @functools.cached_property
    def camera(self) -> dict:
        return load_json(self.base / "labels" / "camera.json")

    @property
    def intrinsics(self) -> np.ndarray:
        return np.asarray(self.camera["intrinsics"], np.float64)

    @property
    def extrinsics(self) -> np.ndarray:
        return np.asarray(self.camera["extrinsics"], np.float64)

    @property
    def labels(self) -> dict:
        return {"objects": self.objects, "lanes": self.lanes, "classes": self.classes,
                "instance_class": self.instance_class, "intrinsics": self.intrinsics,
                "extrinsics": self.extrinsics,
                "depth_path": self.base / "labels" / "depth.exr",
                "instance_path": self.base / "labels" / "instance.png"}


class Frame(View):
    """One rendered frame: light groups, labels, stereo view and captures."""

    def __init__(self, dataset: Dataset, record: dict):
        root = dataset.root
        super().__init__(root, root / record["dir"], record["groups"])
        self.dataset = dataset
        self.record = record
        self.id: str = record["id"]
        self.number: int = record["number"]
        self.scene: str = record["scene"]
        self.sequence: str = record["sequence"]
        self.index: int = record["index"]
        self.time_s: float = record["time_s"]
        self.stereo = View(root, self.base / "stereo", record["groups"]) if record["stereo"] \
            else None
        self._captures = [Capture(self, c) for c in record["captures"]]

    def __repr__(self):
        return f"Frame({self.id!r}, captures={len(self._captures)})"

    def captures(self, **filters) -> list:
        return [c for c in self._captures if c.matches(**filters)]


@dataclass
class Capture:
    """One (frame, camera, exposure, transfer function) capture record."""

    frame: Frame
    record: dict
    camera: str = field(init=False)
    exposure_ms: float = field(init=False)
    exposure_index: int = field(init=False)
    tf: str = field(init=False)
    bits: int = field(init=False)
    glare_level: str = field(init=False)
    recommended: bool = field(init=False)

    def __post_init__(self):
        r = self.record
        self.camera = r["camera"]
        self.exposure_ms = float(r["exposure_ms"])
        self.exposure_index = int(r["exposure_index"])
        self.tf = r["tf"]
        self.bits = int(r["bits"])
        self.glare_level = r["glare_level"]
        self.recommended = bool(r["recommended"])

    def __repr__(self):
        return (f"Capture({self.frame.id!r}, {self.camera!r}, {self.exposure_ms} ms, "
                f"{self.tf!r}, {self.glare_level!r})")

    def matches(self, camera=None, tf=None, glare_level=None, exposure_index=None,
                recommended=None, scene=None) -> bool:
        def ok(val, want):
            return want is None or val == want or (isinstance(want, (list, tuple, set))
                                                   and val in want)
        return (ok(self.camera, camera) and ok(self.tf, tf) and ok(self.glare_level, glare_level)
                and ok(self.exposure_index, exposure_index) and ok(self.recommended, recommended)
                and ok(self.frame.scene, scene))

    @property
    def paths(self) -> dict:
        """Absolute paths: glare, glare_free, uniform_gt (encoded), raw_* (linear DN), ..."""
        return {k: self.frame.base / v for k, v in self.record["files"].items()}

    @property
    def labels(self) -> dict:
        return self.frame.labels

    @property
    def saturation_dn(self) -> float:
        return float(self.record["saturation_dn"])

    def codes(self, kind: str = "glare") -> np.ndarray:
        """Integer codes of an encoded capture (``bits`` bits; uint8 / uint16, H x W x 3)."""
        from simgen.io.png import from_png_codes

        return from_png_codes(_read_png(self._path(kind)), self.bits)

    def encoded(self, kind: str = "glare") -> np.ndarray:
        """Encoded capture as float32 in [0, 1] (codes / (2**bits - 1))."""
        return (self.codes(kind).astype(np.float64) / (2 ** self.bits - 1)).astype(np.float32)

    def glare(self) -> np.ndarray:
        return self.encoded("glare")

    def glare_free(self) -> np.ndarray:
        return self.encoded("glare_free")

    def uniform_gt(self) -> np.ndarray:
        return self.encoded("uniform_gt")

    def raw(self, kind: str = "glare") -> np.ndarray:
        """Linear capture: float32 DN above black level, demosaiced and white balanced."""
        return _read_exr(self._path(f"raw_{kind}"))

    def raw_mosaic(self) -> np.ndarray:
        """The glare capture's sensor data (uint16 DN with black level; Bayer mosaic for CFA
        sensors)."""
        return _read_png(self._path("raw_mosaic_glare"))

    def _path(self, key: str) -> Path:
        files = self.record["files"]
        if key not in files:
            raise InputError(f"{self.frame.id}: capture has no {key!r} (has {sorted(files)})")
        return self.frame.base / files[key]

    @property
    def stats(self) -> dict:
        keys = ("saturated_fraction", "glare_energy", "glare_free_saturated_fraction",
                "uniform_gt_saturated_fraction", "exposure_stops", "recommended_exposure_ms")
        return {k: self.record.get(k) for k in keys}


class Dataset:
    """A generated dataset. ``Dataset(root)`` reads ``manifest.json``; ``verify=True`` runs
    :func:`verify_dataset` first and raises :class:`InputError` on the first problem."""

    def __init__(self, root, verify: bool = False):
        self.root = Path(root)
        if verify:
            rep = verify_dataset(self.root)
            if not rep.ok:
                raise InputError(rep.reason())
        self.manifest = load_manifest(self.root)
        self.name = self.manifest.get("name", self.root.name)
        self.frames = [Frame(self, r) for r in self.manifest["frames"]]

    def __repr__(self):
        return f"Dataset({str(self.root)!r}, frames={len(self.frames)})"

    def __len__(self):
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)

    @property
    def cameras(self) -> list:
        return list(self.manifest["recipe"].get("cameras", []))

    @property
    def tfs(self) -> list:
        return list(self.manifest.get("tfs", []))

    @property
    def classes(self) -> dict:
        return {int(k): v for k, v in self.manifest.get("classes", {}).items()}

    @property
    def sequences(self) -> dict:
        out: dict = {}
        for f in self.frames:
            out.setdefault(f.sequence, []).append(f)
        return out

    def frame(self, frame_id: str) -> Frame:
        for f in self.frames:
            if f.id == frame_id:
                return f
        raise InputError(f"{self.root}: no frame {frame_id!r}")

    def captures(self, camera=None, tf=None, glare_level=None, exposure_index=None,
                 recommended=None, scene=None):
        """Yield the capture records matching the filters (each a value or a list)."""
        for f in self.frames:
            yield from f.captures(camera=camera, tf=tf, glare_level=glare_level,
                                  exposure_index=exposure_index, recommended=recommended,
                                  scene=scene)

    def mot_gt(self, sequence: str) -> np.ndarray:
        """MOTChallenge rows of a sequence: frame, id, x, y, w, h, conf, class, visibility."""
        path = self.root / sequence / "gt" / "gt.txt"
        text = path.read_text() if path.is_file() else ""
        if not text.strip():
            return np.zeros((0, 9))
        return np.loadtxt(path, delimiter=",", ndmin=2)

    @property
    def coco_path(self) -> Path:
        return self.root / "annotations" / "coco.json"


# --------------------------------------------------------------------------------------------
# verification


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
    inst = _read_png(base / "labels" / "instance.png")
    depth = _read_exr(base / "labels" / "depth.exr")
    if inst.shape != (height, width):
        problems.append(f"{where}: instance.png is {inst.shape}, expected {(height, width)}")
        return problems, {}
    if depth.shape[:2] != (height, width):
        problems.append(f"{where}: depth.exr is {depth.shape[:2]}, expected {(height, width)}")
    if np.isnan(depth).any() or (depth <= 0).any():
        problems.append(f"{where}: depth.exr has NaN or non-positive depths")
    coco = load_json(base / "labels" / "coco.json")
    table = load_json(base / "labels" / "classes.json")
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
        if f"{fr['dir']}/{FRAME_RECORD_NAME}" not in man["files"]:
            problems.append(f"{fr['id']}: {FRAME_RECORD_NAME} not in the manifest")
            continue
        for c in fr["captures"]:
            tag = f"{fr['id']}: capture {c['camera']} e{c['exposure_index']:02d} {c['tf']}"
            if c["glare_level"] not in LEVELS:
                problems.append(f"{tag}: glare_level {c['glare_level']!r} not in {LEVELS}")
            for k in KINDS:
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
            problems.extend(_check_gt(root / seq / "gt" / "gt.txt", info["rows"], seq))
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


# --------------------------------------------------------------------------------------------
# map-style sample access and the optional PyTorch adapter


class CaptureSamples:
    """Map-style access to captures as training samples (no torch needed).

    ``sample = CaptureSamples(ds, inputs="glare", targets="glare_free", tf="gamma")[i]`` is a
    dict with ``input`` and ``target`` (float32 H x W x 3 encoded in [0, 1], or linear DN when
    the kind starts with ``raw_``), ``meta`` (the capture record) and ``frame_id``.
    """

    def __init__(self, dataset, inputs: str = "glare", targets: str = "glare_free",
                 transform=None, **filters):
        self.dataset = dataset if isinstance(dataset, Dataset) else Dataset(dataset)
        self.items = list(self.dataset.captures(**filters))
        self.inputs, self.targets, self.transform = inputs, targets, transform

    def __len__(self):
        return len(self.items)

    @staticmethod
    def _load(cap: Capture, kind: str) -> np.ndarray:
        if kind.startswith("raw_"):
            return cap.raw(kind[4:])
        return cap.encoded(kind)

    def __getitem__(self, i: int) -> dict:
        cap = self.items[i]
        out = {"input": self._load(cap, self.inputs), "target": self._load(cap, self.targets),
               "meta": dict(cap.record), "frame_id": cap.frame.id}
        return self.transform(out) if self.transform else out


def torch_dataset(dataset, inputs: str = "glare", targets: str = "glare_free", **filters):
    """A ``torch.utils.data.Dataset`` of capture pairs (C x H x W float tensors).

    torch is imported here only; without it this raises :class:`ImportError` saying so.
    """
    try:
        import torch
        from torch.utils.data import Dataset as TorchDataset
    except ImportError as exc:
        raise ImportError("simgen.dataset.reader.torch_dataset needs PyTorch (pip install torch); "
                          "CaptureSamples gives the same samples as numpy arrays") from exc

    samples = CaptureSamples(dataset, inputs=inputs, targets=targets, **filters)

    class CapturePairs(TorchDataset):
        def __len__(self):
            return len(samples)

        def __getitem__(self, i):
            s = samples[i]
            return (torch.from_numpy(np.ascontiguousarray(s["input"].transpose(2, 0, 1))),
                    torch.from_numpy(np.ascontiguousarray(s["target"].transpose(2, 0, 1))))

    return CapturePairs()


__all__ = ["Dataset", "Frame", "View", "Capture", "CaptureSamples", "torch_dataset",
           "verify_dataset", "VerifyReport", "mask_bbox", "MANIFEST_NAME"]
