"""Scoring samples of a generated dataset, read only through :mod:`simgen.dataset` (the reader
knows the layout; nothing here spells a file name)."""

from __future__ import annotations

import numpy as np

from deglare.samples import Labels, Sample
from simgen.dataset import is_dataset  # noqa: F401  (deglare's dataset test)
from simgen.errors import InputError, SimgenError


def _frame_labels(frame) -> Labels:
    """:class:`Labels` of a :class:`simgen.dataset.reader.Frame` (the labels it stores; objects
    from its COCO annotations, else from its frame record)."""
    inst = frame.instance() if frame.has_label("instance") else None
    depth = frame.depth() if frame.has_label("depth") else None
    lanes = frame.lanes if frame.has_label("lanes") else []
    focal = baseline = None
    if frame.has_label("camera"):
        focal = float(frame.intrinsics[0, 0])
        baseline = frame.camera.get("stereo_baseline_m")
    return Labels(objects=frame.boxes(), classes=dict(frame.classes), instance=inst,
                  depth_m=depth, lanes=lanes, focal_px=focal, baseline_m=baseline)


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

    ``gsf``: the GSF the methods use (a :class:`simgen.camera.gsf.GSF`); default each camera
    profile's own GSF (the simulator's, i.e. a perfectly calibrated camera). ``cameras`` /
    ``tfs`` / ``exposures``: optional lists of camera ids, transfer functions, exposure indices
    to keep; ``frames_per_sequence``: keep only the first N frames of each sequence.
    """
    from simgen.dataset.reader import Dataset

    ds = Dataset(root)
    if not ds.frames:
        raise InputError(f"{root}: dataset has no frames")
    gsf_cache: dict = {}
    recipe = ds.manifest.get("recipe") or {}
    for fr in ds.frames:
        if frames_per_sequence is not None and fr.index >= frames_per_sequence:
            continue
        labels, optical = None, {}  # the frame's glare-free optics per camera, loaded once
        for cap in fr.captures(camera=list(cameras) if cameras else None,
                               tf=list(tfs) if tfs else None,
                               exposure_index=sorted(exposures) if exposures else None):
            if labels is None:
                labels = _frame_labels(fr)
            yield _sample_from_capture(fr, cap, labels,
                                       gsf or _profile_gsf(cap.camera, gsf_cache), recipe,
                                       optical)


def _true_radiance(frame, capture, recipe: dict, optical: dict | None = None):
    """A loader of the capture's unclipped glare-free radiance in its DN (float32 H x W x 3):
    the frame's glare mix of the renders through the camera the dataset used
    (:func:`simgen.dataset.frames.camera_for`, glare-free optics = the delta GSF) and its
    noise-free response, white balance and CCM without any clip
    (:meth:`simgen.camera.Camera.unclipped_linear`): the noise-free glare-free reference before
    its clips, less its dark-current mean (not radiance). Raises ``KeyError`` when the dataset
    lacks what it needs. ``optical`` (shared by the frame's captures) caches the camera and its
    glare-free optical image per camera id: the renders are read and mixed once per frame."""
    optical = {} if optical is None else optical

    def load():
        from simgen.dataset.frames import camera_for

        weights = (recipe.get("mix") or {}).get("glare")
        if not weights or capture.record.get("dn_per_unit_radiance") is None:
            raise KeyError(("true_radiance", frame.id))
        if capture.camera not in optical:
            if capture.record.get("radiance_input") == "camera":  # spectral: from the bands
                cam = camera_for(capture.camera, recipe.get("effects"), bands=True)
                bands, centres = frame.mix_bands(weights)
                radiance = cam.native_from_bands(bands, centres)
            else:
                cam = camera_for(capture.camera, recipe.get("effects"))
                radiance = frame.mix(weights)
            optical[capture.camera] = (cam, cam.optical_image(radiance, glare_free=True))
        cam, opt = optical[capture.camera]
        return cam.unclipped_linear(opt, capture.exposure_ms).astype(np.float32)

    return load


def _sample_from_capture(frame, capture, labels, gsf, recipe=None, optical=None) -> Sample:
    cap = capture.record
    bits = int(cap.get("bits", 8))
    cache: dict = {}

    def load(domain, kind, view):
        key = (domain, kind, view)
        if key in cache:
            return cache[key]
        linear = domain == "linear"
        if not capture.has(kind + view, linear=linear):
            raise KeyError((domain, kind + view))
        if linear:
            arr = capture.raw(kind + view).astype(np.float32)
        else:
            arr = capture.encoded(kind + view)
        cache[key] = arr
        return arr

    return Sample(frame_id=frame.id, sequence=frame.sequence, frame_index=int(frame.index),
                  camera=capture.camera, exposure_index=capture.exposure_index,
                  exposure_ms=capture.exposure_ms, exposure_stops=cap.get("exposure_stops"),
                  tf=capture.tf, tf_params=dict(cap.get("tf_params") or {}), bits=bits,
                  glare_level=capture.glare_level, saturation_dn=capture.saturation_dn,
                  wb_gains=tuple(cap.get("white_balance_gains", (1.0, 1.0, 1.0))), gsf=gsf,
                  linear_white_dn=(tuple(cap["linear_white_dn"]) if cap.get("linear_white_dn")
                                   else None),
                  labels=labels, stereo=capture.stereo, load=load,
                  saturated_loader=capture.saturated,
                  true_radiance=_true_radiance(frame, capture, recipe or {}, optical))
