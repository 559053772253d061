"""Dataset adapter: :class:`~deglare.samples.Sample` objects of a generated dataset directory
(the layout of :mod:`simgen.dataset.generate`, read with :class:`simgen.dataset.reader.Dataset`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from deglare.samples import Labels, Sample
from simgen.errors import InputError, SimgenError


def is_dataset(path) -> bool:
    return (Path(path) / "manifest.json").is_file()


def _read_encoded(path: Path, bits: int, saturation_dn: float) -> np.ndarray:
    if path.suffix.lower() == ".exr":
        from simgen.io.exr import read_exr

        return np.clip(read_exr(path) / saturation_dn, 0, 1).astype(np.float32)
    from simgen.io.png import from_png_codes, read_png

    codes = from_png_codes(read_png(path), bits)
    return (codes.astype(np.float64) / (2 ** bits - 1)).astype(np.float32)


def _frame_labels(frame) -> Labels:
    """:class:`Labels` of a :class:`simgen.dataset.reader.Frame` (objects from its frame record)."""
    rec = frame.record
    base = frame.base / "labels"
    inst = frame.instance() if (base / "instance.png").is_file() else None
    depth = frame.depth() if (base / "depth.exr").is_file() else None
    lanes = frame.lanes if (base / "lanes.json").is_file() else []
    focal = baseline = None
    if (base / "camera.json").is_file():
        focal = float(frame.intrinsics[0, 0])
        baseline = frame.camera.get("stereo_baseline_m")
    if (base / "coco.json").is_file():  # the per-frame COCO annotations (visible extents)
        objects = [{"id": int(a.get("instance_id", a["id"])),
                    "track_id": int(a.get("track_id", a.get("instance_id", a["id"]))),
                    "class_id": int(a["category_id"]), "bbox": [float(v) for v in a["bbox"]]}
                   for a in frame.objects]
    else:
        objects = [dict(o, class_id=int(o.get("class_id", 0))) for o in rec.get("objects", [])]
    if (base / "classes.json").is_file():
        classes = dict(frame.classes)
    else:
        classes = {int(k): v for k, v in rec.get("classes", {}).items()}
    return Labels(objects=objects, classes=classes, instance=inst, depth_m=depth, lanes=lanes,
                  focal_px=focal, baseline_m=baseline)


def _profile_gsf(camera: str, cache: dict):
    """The camera profile's GSF; None when the profile cannot be loaded (the methods that need a
    GSF then fail on these captures, which the report lists)."""
    if camera not in cache:
        from simgen.camera.profile import load_profile

        try:
            cache[camera] = load_profile(camera).gsf
        except SimgenError:
            cache[camera] = None
    return cache[camera]


def dataset_samples(root, cameras=None, tfs=None, gsf=None, exposures=None,
                    frames_per_sequence: int | None = None):
    """Yield :class:`Sample` objects of a generated dataset, read with
    :class:`simgen.dataset.reader.Dataset`.

    ``gsf``: the GSF the methods use (a :class:`simgen.camera.gsf.GSF`); default each camera profile's
    own GSF (the simulator's, i.e. a perfectly calibrated camera). ``cameras`` / ``tfs`` /
    ``exposures``: optional lists of camera ids, transfer functions, exposure indices to keep;
    ``frames_per_sequence``: keep only the first N frames of each sequence.
    """
    from simgen.dataset.reader import Dataset

    ds = Dataset(root)
    if not ds.frames:
        raise InputError(f"{root}: dataset has no frames")
    gsf_cache: dict = {}
    for fr in ds.frames:
        if frames_per_sequence is not None and fr.index >= frames_per_sequence:
            continue
        labels = None
        for cap in fr.captures(camera=list(cameras) if cameras else None,
                               tf=list(tfs) if tfs else None,
                               exposure_index=sorted(exposures) if exposures else None):
            if labels is None:
                labels = _frame_labels(fr)
            yield _sample_from_capture(fr, cap, labels,
                                       gsf or _profile_gsf(cap.camera, gsf_cache))


def _sample_from_capture(frame, capture, labels, gsf) -> Sample:
    rec, cap = frame.record, capture.record
    paths = capture.paths
    sat = float(cap["saturation_dn"])
    bits = int(cap.get("bits", 8))
    black = cap.get("black_level_dn")
    tfp = dict(cap.get("tf_params") or {})
    cache: dict = {}

    def load(domain, kind, view):
        key = (domain, kind, view)
        if key in cache:
            return cache[key]
        name = f"raw_{kind}{view}" if domain == "linear" else f"{kind}{view}"
        if name not in paths:
            raise KeyError(name)
        if domain == "linear":
            from simgen.io.exr import read_exr

            arr = read_exr(paths[name]).astype(np.float32)
        else:
            arr = _read_encoded(paths[name], bits, sat)
        cache[key] = arr
        return arr

    def saturated():
        if "raw_mosaic_glare" in paths and black is not None:
            raw = capture.raw_mosaic().astype(np.float64)
            m = (raw - float(black)) >= sat
            return m.any(axis=2) if m.ndim == 3 else m
        lin = load("linear", "glare", "")
        lv = sat * np.asarray(cap.get("white_balance_gains", (1, 1, 1)), np.float64)
        return (lin >= lv[None, None, :] * (1 - 1e-4)).any(axis=2)

    return Sample(frame_id=frame.id, sequence=frame.sequence, frame_index=int(frame.index),
                  camera=capture.camera, exposure_index=capture.exposure_index,
                  exposure_ms=capture.exposure_ms, exposure_stops=cap.get("exposure_stops"),
                  tf=capture.tf, tf_params=tfp, bits=bits, glare_level=capture.glare_level,
                  saturation_dn=sat,
                  wb_gains=tuple(cap.get("white_balance_gains", (1.0, 1.0, 1.0))), gsf=gsf,
                  labels=labels, stereo=bool(rec.get("stereo")) and "glare_right" in paths,
                  load=load, saturated_loader=saturated)

