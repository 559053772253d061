"""The one writer of the dataset layout (:mod:`simgen.dataset.layout`): a frame's renders, labels,
captures and record, the output directory (probe, ``--resume``, ``--overwrite``), and the
dataset-wide files and ``manifest.json`` that complete a dataset.

:func:`write_frame` writes one frame from given arrays (tests and tools that build a dataset by
hand); :func:`write_manifest` then completes it.
"""

from __future__ import annotations

import contextlib
import hashlib
import shutil
from pathlib import Path

import numpy as np

from simgen.dataset import formats, layout
from simgen.dataset.manifest import (
    SCHEMA,
    SCHEMA_VERSION,
    check_files,
    hash_files,
    is_temp_name,
    list_dataset_files,
    load_json,
    sha256_file,
)
from simgen.dataset.plan import GLARE_LEVEL_RULE, derive_seed
from simgen.errors import InputError
from simgen.io import atomic
from simgen.io.png import to_png_codes, write_png
from simgen.paths import CAMERAS_DIR
from simgen.versions import package_versions

# --------------------------------------------------------------------------------------------
# one frame


def start_frame(root, fdir_rel: str) -> Path:
    """The frame directory ``root/fdir_rel``, emptied (any previous content removed)."""
    fdir = Path(root) / fdir_rel
    if fdir.exists():
        shutil.rmtree(fdir)
    fdir.mkdir(parents=True)
    return fdir


def write_groups(base: Path, groups: dict, bands: dict | None = None, band_centres_nm=None
                 ) -> None:
    """Linear radiance per light group (``render/<group>.exr``) of one view. With ``bands``
    (the spectral variant: group -> H x W x N band values at ``band_centres_nm``) a group's
    file also holds the layer ``bands`` (channels ``bands.0380`` ... ``bands.0780``,
    :mod:`simgen.render.bands`) next to R, G, B, which readers of RGB keep reading."""
    from simgen.io.exr import write_exr

    for g in sorted(groups):
        rgb = np.asarray(groups[g], np.float32)
        if bands and g in bands:
            from simgen.render.bands import band_names

            img = np.concatenate([rgb, np.asarray(bands[g], np.float32)], axis=2)
            write_exr(base / layout.group_file(g), img,
                      channels=["R", "G", "B", *band_names(band_centres_nm)],
                      attributes={"units": "cd/m^2 (Y), linear Rec.709 RGB",
                                  "bands_units": "int S w_j dl, S Mitsuba spectral radiance "
                                                 "(int S ybar / int ybar = cd/m^2)"})
            continue
        write_exr(base / layout.group_file(g), rgb,
                  attributes={"units": "cd/m^2 (Y), linear Rec.709 RGB"})


def write_labels(base: Path, instance=None, depth=None, classes: dict | None = None,
                 coco: dict | None = None, lanes: list | None = None,
                 camera: dict | None = None) -> None:
    """The label files of one view (each only when given): ``instance`` (H x W uint16 ids),
    ``depth`` (H x W metres), ``classes`` (``{"classes": {id: name}, "instance_class": {..}}``),
    ``coco`` (the frame's COCO dict), ``lanes`` (polylines), ``camera`` (intrinsics, ...)."""
    files = layout.LABEL_FILES
    if depth is not None:
        from simgen.io.exr import write_exr

        write_exr(base / files["depth"], np.asarray(depth, np.float32), channels=("Z",),
                  attributes={"units": "m (z-depth)"})
    if instance is not None:
        write_png(base / files["instance"], instance)
    if classes is not None:
        atomic.write_json(base / files["classes"], classes)
    if coco is not None:
        atomic.write_json(base / files["coco"], coco)
    if lanes is not None:
        atomic.write_json(base / files["lanes"], {"lanes": lanes})
    if camera is not None:
        atomic.write_json(base / files["camera"], camera)


def write_raw_captures(fdir: Path, camera: str, exposure_index: int, linear: dict,
                       mosaic=None) -> dict:
    """Linear DN per capture kind (``raw_<kind>.exr``) and the glare capture's sensor data
    (``mosaic``, uint16) of one exposure; returns their ``files`` entries."""
    from simgen.io.exr import write_exr

    files = {}
    for kind, lin in linear.items():
        rel = layout.raw_file(camera, exposure_index, kind)
        write_exr(fdir / rel, lin)
        files[layout.raw_key(kind)] = rel
    if mosaic is not None:
        rel = layout.mosaic_file(camera, exposure_index)
        write_png(fdir / rel, np.asarray(mosaic, np.uint16))
        files[layout.MOSAIC_KEY] = rel
    return files


def write_encoded_captures(fdir: Path, camera: str, exposure_index: int, tf: str, codes: dict,
                           bits: int, raw_files: dict) -> dict:
    """Encoded codes per capture kind (``<tf>/<kind>.png``, ``bits`` bits) of one exposure;
    returns the capture's ``files``: ``raw_files``, the encoded kinds and ``raw``."""
    files = dict(raw_files)
    for kind, code in codes.items():
        rel = layout.encoded_file(camera, exposure_index, tf, kind)
        write_png(fdir / rel, to_png_codes(code, bits))
        files[kind] = rel
    glare_raw = layout.raw_key(layout.CAPTURE_KINDS[0])
    if glare_raw in raw_files:
        files[layout.RAW_KEY] = raw_files[glare_raw]
    return files


def write_frame_record(fdir: Path, record: dict) -> dict:
    """Write ``frame.json`` last: ``record`` plus ``files`` (the sha256 of every file of the
    frame directory). Returns the record as written."""
    rels = sorted(p.relative_to(fdir).as_posix() for p in fdir.rglob("*") if p.is_file())
    record = dict(record, files=hash_files(fdir, rels))
    atomic.write_json(fdir / layout.FRAME_RECORD_NAME, record)
    return record


def write_frame(root, record: dict, labels: dict | None = None, captures=()) -> dict:
    """Write one frame from arrays and return its record (as in ``frame.json``).

    ``record``: the frame's fields (``id``, ``dir``, ``number``, ``scene``, ``sequence``,
    ``index``, ``time_s``, ``groups``, ``stereo``, ...; see :func:`simgen.dataset.frames.
    process_frame`); ``labels``: keyword arguments of :func:`write_labels`; ``captures``: dicts
    with ``record`` (the capture's fields: ``camera``, ``exposure_index``, ``tf``, ``bits``, ...),
    ``linear`` (``{kind: H x W x 3 DN}``), ``codes`` (``{kind: integer codes}``, kinds with the
    ``_right`` suffix for the right camera) and optionally ``mosaic``.
    """
    fdir = start_frame(root, record["dir"])
    if labels:
        write_labels(fdir, **labels)
    caps = []
    for c in captures:
        r = c["record"]
        cam, e_i = r["camera"], r["exposure_index"]
        files = write_raw_captures(fdir, cam, e_i, c.get("linear", {}), c.get("mosaic"))
        files = write_encoded_captures(fdir, cam, e_i, r["tf"], c.get("codes", {}), r["bits"],
                                       files)
        caps.append(dict(r, files=files))
    return write_frame_record(fdir, dict(record, captures=caps))


def frame_is_complete(root, task: dict) -> dict | None:
    """The frame's record if its ``frame.json`` matches ``task`` and every file verifies."""
    fdir = Path(root) / task["dir"]
    p = fdir / layout.FRAME_RECORD_NAME
    if not p.is_file():
        return None
    try:
        rec = load_json(p)
    except InputError:
        return None
    if rec.get("key") != task["key"] or not isinstance(rec.get("files"), dict):
        return None
    if check_files(fdir, rec["files"]):
        return None
    return rec


def frame_coco(root, record: dict) -> dict:
    """The COCO dict a frame's record points at (its ``labels/coco.json``)."""
    return load_json(Path(root) / record["dir"] / layout.LABEL_FILES["coco"])


# --------------------------------------------------------------------------------------------
# the output directory


def _probe_output(out: Path) -> bool:
    """Create ``out`` if needed and check it is writable. Returns True when we created it."""
    created = False
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    try:
        if not out.exists():
            out.mkdir(parents=True)
            created = True
        probe = out / ".simgen-write-probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        if created:
            with contextlib.suppress(OSError):
                shutil.rmtree(out)
        raise InputError(f"--out {out}: output directory not writable "
                         f"({exc.strerror or exc})") from None
    return created


def remove_temporaries(root: Path) -> int:
    n = 0
    for p in list(root.rglob("*")):
        if p.is_file() and is_temp_name(p.name):
            p.unlink()
            n += 1
    return n


def _looks_like_dataset(root: Path) -> bool:
    return (root / layout.RECIPE_COPY_NAME).is_file() or (root / layout.MANIFEST_NAME).is_file()


def prepare_output(recipe, out: Path, resume: bool, overwrite: bool) -> bool:
    """Check ``out`` for a run of ``recipe`` (empty, or ``resume`` of the same recipe, or
    ``overwrite`` of a dataset), mark the dataset incomplete (no manifest) and copy the recipe
    there. Returns True when ``out`` was created."""
    created = _probe_output(out)
    entries = [p for p in out.iterdir()]
    if entries and not created:
        if resume:
            old = out / layout.RECIPE_COPY_NAME
            if not old.is_file():
                raise InputError(f"--out {out}: --resume needs a dataset directory "
                                 f"(no {layout.RECIPE_COPY_NAME} there)")
            if old.read_bytes() != recipe.text:
                raise InputError(f"--out {out}: --resume with a different recipe than the one "
                                 f"in {old} (use a new --out or --overwrite)")
        elif overwrite:
            if not _looks_like_dataset(out):
                raise InputError(f"--out {out}: not a simgen dataset; refusing to --overwrite it")
            for p in entries:
                shutil.rmtree(p) if p.is_dir() else p.unlink()
        else:
            raise InputError(f"--out {out}: directory not empty (use --resume to continue it, "
                             f"--overwrite to replace it, or another --out)")
    remove_temporaries(out)
    with contextlib.suppress(FileNotFoundError):
        (out / layout.MANIFEST_NAME).unlink()  # the dataset is incomplete until it is back
    if not (out / layout.RECIPE_COPY_NAME).is_file():
        atomic.write_bytes(out / layout.RECIPE_COPY_NAME, recipe.text)
    return created


# --------------------------------------------------------------------------------------------
# completing the dataset


def write_manifest(root, frames: list, **fields) -> dict:
    """Write ``manifest.json`` (last): schema, ``fields`` in order, ``frames`` and the sha256 of
    every other file under ``root``. ``recipe``, ``seeds`` and ``versions`` default to empty."""
    root = Path(root)
    manifest = {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, **fields}
    for key in ("recipe", "seeds", "versions"):
        manifest.setdefault(key, {})
    manifest["frames"] = frames
    manifest["files"] = hash_files(root, list_dataset_files(root))
    atomic.write_json(root / layout.MANIFEST_NAME, manifest)
    return manifest


def finalize(recipe, out: Path, records: list[dict]) -> dict:
    """Dataset-wide files (COCO, MOTChallenge, class table) and ``manifest.json``."""
    records = sorted(records, key=lambda r: r["number"])
    classes = formats.merged_classes(records)
    atomic.write_json(out / layout.DATASET_CLASSES, {"classes": classes})
    atomic.write_json(out / layout.DATASET_COCO,
                      formats.dataset_coco(recipe.name, [frame_coco(out, r) for r in records],
                                           classes))
    by_seq: dict = {}
    for r in records:
        by_seq.setdefault(r["sequence"], []).append(r)
    for seq, recs in by_seq.items():
        atomic.write_text(out / layout.gt_file(seq), formats.mot_gt_text(recs))
        atomic.write_text(out / layout.seqinfo_file(seq),
                          formats.seqinfo_text(seq, recs, recipe.width, recipe.height))
    remove_temporaries(out)
    from simgen.camera.profile import load_profile

    cams = {}
    for c in recipe.cameras:
        p = Path(load_profile(c).path or (CAMERAS_DIR / f"{c}.toml"))
        cams[c] = {"file": f"cameras/{c}.toml", "sha256": sha256_file(p) if p.is_file() else None}
    frames = [{k: r[k] for k in ("id", "dir", "number", "scene", "sequence", "index", "time_s",
                                 "groups", "stereo", "render_seed")}
              | {"captures": r["captures"], "n_objects": len(r["objects"])} for r in records]
    return write_manifest(
        out, frames, name=recipe.name, recipe=atomic.to_jsonable(recipe.raw),
        recipe_file=Path(recipe.source).name,
        recipe_sha256=hashlib.sha256(recipe.text).hexdigest(),
        seeds={"dataset": recipe.seed,
               "sequences": {seq: derive_seed(recipe.seed, "render", seq)
                             for _, _, seq in recipe.sequences()},
               "noise": {r["id"]: r["noise_seeds"] for r in records}},
        versions=package_versions(), cameras=cams,
        size={"width": recipe.width, "height": recipe.height}, spp=recipe.spp,
        fps=recipe.fps, tfs=recipe.tfs, bits=recipe.bits,
        glare_level_rule={"thresholds": recipe.glare_levels, "rule": GLARE_LEVEL_RULE},
        exposure=recipe.exposure, mix=recipe.mix, classes=classes)
