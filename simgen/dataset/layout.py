"""The dataset layout: the one place that spells a dataset's file names and declares its capture
kinds and glare levels. The writer (:mod:`simgen.dataset.writer`) and the reader
(:mod:`simgen.dataset.reader`) both take every name from here; nothing else spells them.

Dataset layout (``DIR``)::

    manifest.json                       schema, recipe, seeds, versions, sha256 of every file
    recipe.toml                         the recipe bytes as given
    annotations/coco.json               COCO boxes of every frame (image id = frame number)
    annotations/classes.json            class table {id: name}
    <seq>/seqinfo.ini                   MOTChallenge sequence info (<seq> = <id>_<nnn>)
    <seq>/gt/gt.txt                     MOTChallenge ground truth (frame, track, box, ..)
    <seq>/frames/<nnnnnn>/frame.json    the frame's record: files + sha256, labels, captures
        render/<group>.exr              linear radiance per light group (cd/m^2, R,G,B)
        labels/depth.exr                z-depth in metres (channel Z; inf = no hit)
        labels/instance.png             16-bit instance ids (0 = background)
        labels/classes.json             class table and instance -> class
        labels/coco.json                COCO boxes (visible extent, occlusion, track id, RLE)
        labels/lanes.json               lane polylines in image coordinates
        labels/camera.json              intrinsics K (3x3 px), extrinsics (4x4 world->camera)
        stereo/...                      the right camera's render/ and labels/ (stereo only)
        captures/<camera>/e<ii>/raw_glare.exr, raw_glare_free.exr, raw_uniform_gt.exr
                                        linear DN after black-level subtraction (R,G,B)
        captures/<camera>/e<ii>/raw_glare_free_ideal.exr
                                        the noise-free glare-free reference: the expected DN of
                                        the glare-free capture (camera model mean: no shot, dark
                                        or read noise, no fixed pattern, no CFA or quantisation;
                                        white balanced like raw_glare_free.exr; R,G,B float32)
        captures/<camera>/e<ii>/raw_mosaic_glare.png
                                        the glare capture's sensor data (uint16 DN with black)
        captures/<camera>/e<ii>/<tf>/glare.png, glare_free.png, uniform_gt.png
                                        encoded codes (8-bit PNG; 16-bit PNG for 10-16 bits);
                                        glare_right.png, ... for stereo

A capture record's ``files`` maps keys to paths relative to the frame directory: the encoded
kinds (``glare``, ``glare_free_right``, ...), the linear ones (``raw_<kind>``, with the
linear-only ``raw_glare_free_ideal`` and, for stereo, ``raw_glare_free_ideal_right``), the mosaic
(``raw_mosaic_glare``) and ``raw`` (the glare capture's linear file again).
"""

from __future__ import annotations

MANIFEST_NAME = "manifest.json"
FRAME_RECORD_NAME = "frame.json"
RECIPE_COPY_NAME = "recipe.toml"

CAPTURE_KINDS = ("glare", "glare_free", "uniform_gt")
# the noise-free glare-free reference: stored as linear DN only (``raw_<kind>.exr``), no codes
GLARE_FREE_IDEAL = "glare_free_ideal"
LINEAR_ONLY_KINDS = (GLARE_FREE_IDEAL,)
GLARE_LEVELS = ("low", "moderate", "high")
RIGHT = "_right"  # the suffix of the right (stereo) camera's capture kinds
VIEWS = ("", RIGHT)

DATASET_COCO = "annotations/coco.json"
DATASET_CLASSES = "annotations/classes.json"
STEREO_DIR = "stereo"
LABEL_FILES = {
    "depth": "labels/depth.exr",
    "instance": "labels/instance.png",
    "classes": "labels/classes.json",
    "coco": "labels/coco.json",
    "lanes": "labels/lanes.json",
    "camera": "labels/camera.json",
}
MOSAIC_KEY = "raw_mosaic_glare"
RAW_KEY = "raw"  # the glare capture's linear file, under a second key


def sequence_name(scene_id: str, k: int) -> str:
    return f"{scene_id}_{k:03d}"


def frame_id(sequence: str, index: int) -> str:
    return f"{sequence}/{index:06d}"


def frame_dir(sequence: str, index: int) -> str:
    return f"{sequence}/frames/{index:06d}"


def frame_record(fdir: str) -> str:
    """The frame record of the frame directory ``fdir`` (relative to the dataset root)."""
    return f"{fdir}/{FRAME_RECORD_NAME}"


def gt_file(sequence: str) -> str:
    return f"{sequence}/gt/gt.txt"


def seqinfo_file(sequence: str) -> str:
    return f"{sequence}/seqinfo.ini"


def group_file(group: str) -> str:
    """A light group's render, relative to its view's directory."""
    return f"render/{group}.exr"


def exposure_dir(camera: str, exposure_index: int) -> str:
    return f"captures/{camera}/e{exposure_index:02d}"


def raw_key(kind: str) -> str:
    """The ``files`` key of a capture kind's linear DN (``kind`` may carry the view suffix)."""
    return f"raw_{kind}"


def raw_file(camera: str, exposure_index: int, kind: str) -> str:
    return f"{exposure_dir(camera, exposure_index)}/{raw_key(kind)}.exr"


def mosaic_file(camera: str, exposure_index: int) -> str:
    return f"{exposure_dir(camera, exposure_index)}/{MOSAIC_KEY}.png"


def encoded_file(camera: str, exposure_index: int, tf: str, kind: str) -> str:
    return f"{exposure_dir(camera, exposure_index)}/{tf}/{kind}.png"
