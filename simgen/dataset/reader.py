"""Reader API of generated datasets (layout: :mod:`simgen.dataset.layout`), verification, and an
optional PyTorch ``Dataset`` adapter (torch is imported only when the adapter is asked for).

>>> ds = Dataset("out/demo/dataset")
>>> for frame in ds.frames:                     # Frame: labels and light-group renders
...     depth = frame.depth()                   # H x W float32 metres
>>> for cap in ds.captures(camera="ids_ui3860cp", tf="gamma", glare_level="high"):
...     x, y = cap.glare(), cap.glare_free()    # H x W x 3 float32 encoded in [0, 1]
...     raw = cap.raw()                         # H x W x 3 float32 linear DN (glare capture)
...     ref = cap.glare_free_ideal()            # noise-free glare-free reference, linear DN
...     boxes = cap.labels["objects"]           # COCO annotations of the frame

``verify_dataset(root)`` (:mod:`simgen.dataset.verify`, re-exported here) checks a dataset
against its manifest and the consistency of its labels.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simgen.dataset import layout
from simgen.dataset.layout import CAPTURE_KINDS, LABEL_FILES, MANIFEST_NAME
from simgen.dataset.manifest import load_json, load_manifest
from simgen.dataset.verify import VerifyReport, mask_bbox, verify_dataset
from simgen.errors import InputError
from simgen.render.mix import mix_groups


def _read_exr(path):
    from simgen.io.exr import read_exr

    return read_exr(path)


def _read_png(path):
    from simgen.io.png import read_png

    return read_png(path)


def is_dataset(path) -> bool:
    """True when ``path`` is a finished generated dataset (it has its manifest)."""
    return (Path(path) / MANIFEST_NAME).is_file()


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
        return _read_exr(self.base / layout.group_file(name))

    def mix(self, weights: dict) -> np.ndarray:
        """Linear mix of light groups (the renders are linear in emission; float32)."""
        return mix_groups(self.group, self.group_names, weights, str(self.base))

    def bands(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The multispectral radiance of one light group (spectral variant): ``(H x W x N band
        values, band centres in nm)`` (:mod:`simgen.render.bands`), or None when its file has
        no ``bands`` layer (RGB renders, the ``uniform`` group)."""
        from simgen.io.exr import exr_channel_names, read_exr
        from simgen.render.bands import BAND_CHANNEL_PREFIX, centres_from_names

        if name not in self.group_names:
            raise InputError(f"{self.base}: no light group {name!r} (has {self.group_names})")
        path = self.base / layout.group_file(name)
        names = [c for c in exr_channel_names(path) if c.startswith(BAND_CHANNEL_PREFIX)]
        if not names:
            return None
        return read_exr(path, channels=names), centres_from_names(names)

    def mix_bands(self, weights: dict) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`mix` of the groups' bands (``(bands, centres_nm)``), or None when a weighted
        group has none."""
        parts = {g: self.bands(g) for g, w in weights.items() if w}
        if not parts or any(v is None for v in parts.values()):
            return None
        centres = next(iter(parts.values()))[1]
        return mix_groups(lambda g: parts[g][0], list(parts),
                          {g: w for g, w in weights.items() if w}, str(self.base)), centres

    def has_label(self, name: str) -> bool:
        """Whether the view stores label ``name`` (a key of
        :data:`simgen.dataset.layout.LABEL_FILES`: depth, instance, classes, coco, lanes,
        camera)."""
        return (self.base / LABEL_FILES[name]).is_file()

    def depth(self) -> np.ndarray:
        """z-depth in metres (H x W float32; inf where nothing is hit)."""
        return _read_exr(self.base / LABEL_FILES["depth"])[:, :, 0]

    def instance(self) -> np.ndarray:
        """Instance ids (H x W uint16; 0 = background / stuff)."""
        return _read_png(self.base / LABEL_FILES["instance"])

    @functools.cached_property
    def coco(self) -> dict:
        return load_json(self.base / LABEL_FILES["coco"])

    @functools.cached_property
    def class_table(self) -> dict:
        return load_json(self.base / LABEL_FILES["classes"])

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

    def boxes(self) -> list:
        """The objects as ``{"id", "track_id", "class_id", "bbox"}`` (instance id, track id,
        category, visible-extent box [x, y, w, h]), from the COCO annotations."""
        return [{"id": int(a.get("instance_id", a["id"])),
                 "track_id": int(a.get("track_id", a.get("instance_id", a["id"]))),
                 "class_id": int(a["category_id"]), "bbox": [float(v) for v in a["bbox"]]}
                for a in self.objects]

    @functools.cached_property
    def lanes(self) -> list:
        return load_json(self.base / LABEL_FILES["lanes"])["lanes"]

    @functools.cached_property
    def camera(self) -> dict:
        return load_json(self.base / LABEL_FILES["camera"])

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
                "depth_path": self.base / LABEL_FILES["depth"],
                "instance_path": self.base / LABEL_FILES["instance"]}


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
        self.stereo = View(root, self.base / layout.STEREO_DIR, record["groups"]) \
            if record["stereo"] else None
        self._captures = [Capture(self, c) for c in record["captures"]]

    def __repr__(self):
        return f"Frame({self.id!r}, captures={len(self._captures)})"

    def boxes(self) -> list:
        """As :meth:`View.boxes`; from the frame record's objects where the frame has no COCO
        annotations."""
        if self.has_label("coco"):
            return super().boxes()
        return [dict(o, class_id=int(o.get("class_id", 0))) for o in self.record.get("objects", [])]

    @property
    def classes(self) -> dict:
        """``{class_id: name}``: the label class table, else the frame record's."""
        if self.has_label("classes"):
            return super().classes
        return {int(k): v for k, v in self.record.get("classes", {}).items()}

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

    def has(self, kind: str, linear: bool = False) -> bool:
        """Whether the capture stores ``kind`` (``glare``, ``glare_free_right``, ...) encoded, or
        (``linear``) as linear DN."""
        return (layout.raw_key(kind) if linear else kind) in self.record["files"]

    @property
    def stereo(self) -> bool:
        """Whether the right camera's captures are stored too."""
        return self.frame.stereo is not None and self.has(CAPTURE_KINDS[0] + layout.RIGHT)

    def codes(self, kind: str = "glare") -> np.ndarray:
        """Integer codes of an encoded capture (``bits`` bits; uint8 / uint16, H x W x 3)."""
        from simgen.io.png import from_png_codes

        return from_png_codes(_read_png(self._path(kind)), self.bits)

    def encoded(self, kind: str = "glare") -> np.ndarray:
        """Encoded capture as float32 in [0, 1] (codes / (2**bits - 1); an EXR of DN is scaled
        by the saturation level and clipped)."""
        path = self._path(kind)
        if path.suffix.lower() == ".exr":
            return np.clip(_read_exr(path) / self.saturation_dn, 0, 1).astype(np.float32)
        return (self.codes(kind).astype(np.float64) / (2 ** self.bits - 1)).astype(np.float32)

    def glare(self) -> np.ndarray:
        return self.encoded("glare")

    def glare_free(self) -> np.ndarray:
        return self.encoded("glare_free")

    def uniform_gt(self) -> np.ndarray:
        return self.encoded("uniform_gt")

    def raw(self, kind: str = "glare") -> np.ndarray:
        """Linear capture: float32 DN above black level, demosaiced and white balanced.
        ``kind`` also takes ``glare_free_ideal`` (the noise-free reference, linear only)."""
        return _read_exr(self._path(layout.raw_key(kind)))

    def glare_free_ideal(self, view: str = "") -> np.ndarray:
        """The noise-free glare-free reference: the expected linear DN of the glare-free capture
        (float32, H x W x 3, white balanced like :meth:`raw`; no shot, dark or read noise, no
        fixed pattern, CFA or quantisation). ``view``: "" or "_right". Datasets written before
        it existed lack it: :meth:`has` (``linear=True``) tells."""
        return self.raw(layout.GLARE_FREE_IDEAL + view)

    def raw_mosaic(self) -> np.ndarray:
        """The glare capture's sensor data (uint16 DN with black level; Bayer mosaic for CFA
        sensors)."""
        return _read_png(self._path(layout.MOSAIC_KEY))

    def saturated(self) -> np.ndarray:
        """The glare capture's saturated pixels (H x W bool): sensor data above black at or
        over saturation where the mosaic and black level are stored, else linear DN at or over
        its white level (``linear_white_dn``; older datasets: the white-balanced saturation
        level) (1e-4 relative tolerance) in any channel."""
        sat = self.saturation_dn
        black = self.record.get("black_level_dn")
        if layout.MOSAIC_KEY in self.record["files"] and black is not None:
            m = (self.raw_mosaic().astype(np.float64) - float(black)) >= sat
            return m.any(axis=2) if m.ndim == 3 else m
        lin = self.raw(CAPTURE_KINDS[0]).astype(np.float32)
        lv = np.asarray(self.record["linear_white_dn"], np.float64) if (
            "linear_white_dn" in self.record) else (
            sat * np.asarray(self.record.get("white_balance_gains", (1, 1, 1)), np.float64))
        return (lin >= lv[None, None, :] * (1 - 1e-4)).any(axis=2)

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
        path = self.root / layout.gt_file(sequence)
        text = path.read_text() if path.is_file() else ""
        if not text.strip():
            return np.zeros((0, 9))
        return np.loadtxt(path, delimiter=",", ndmin=2)

    @property
    def coco_path(self) -> Path:
        return self.root / layout.DATASET_COCO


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


__all__ = ["is_dataset", "Dataset", "Frame", "View", "Capture", "CaptureSamples", "torch_dataset",
           "verify_dataset", "VerifyReport", "mask_bbox", "MANIFEST_NAME"]
