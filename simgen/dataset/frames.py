"""One frame of a dataset: its task (a plain, picklable dict), rendering it, its labels and its
captures through every camera, exposure and transfer function, written by
:mod:`simgen.dataset.writer`. Self-contained: a Ray worker runs exactly :func:`process_frame`.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from simgen.camera.transfer import encode_codes
from simgen.dataset import layout, writer
from simgen.dataset.formats import class_id, frame_coco
from simgen.dataset.manifest import sha256_file
from simgen.dataset.plan import (
    derive_seed,
    frame_exposure_levels,
    glare_level,
    glare_statistics,
    plan_exposures,
)
from simgen.dataset.recipe import Recipe
from simgen.errors import InputError
from simgen.io.atomic import to_jsonable
from simgen.paths import CAMERAS_DIR


def frame_tasks(recipe: Recipe) -> list[dict]:
    """Every frame's task (plain, picklable dicts), in dataset order."""
    tasks, number = [], 0
    common = {"width": recipe.width, "height": recipe.height, "spp": recipe.spp,
              "variant": recipe.variant, "cameras": list(recipe.cameras),
              "tfs": list(recipe.tfs), "bits": recipe.bits,
              "stereo_baseline_m": recipe.stereo_baseline_m,
              "effects": (None if recipe.effects is None
                          else [[n, p] for n, p in recipe.effects]), "exposure": recipe.exposure,
              "mix": recipe.mix, "glare_levels": recipe.glare_levels,
              "camera_sha256": {c: _profile_sha256(c) for c in recipe.cameras}}
    if recipe.group_spp_factor:   # only when given: the task keys of older recipes stay
        common["group_spp_factor"] = dict(recipe.group_spp_factor)
    for spec, k, seq in recipe.sequences():
        rseed = derive_seed(recipe.seed, "render", seq)
        fps = recipe.fps or float(spec.recipe.get("camera", {}).get("fps", 10.0))
        for i in range(spec.frames):
            number += 1
            t = dict(common, fps=fps, scene=spec.name, scene_recipe=spec.recipe, sequence=seq,
                     sequence_index=k, index=i, number=number, frame_id=layout.frame_id(seq, i),
                     dir=layout.frame_dir(seq, i), render_seed=rseed,
                     noise_seeds={c: derive_seed(recipe.seed, "noise", seq, i, c)
                                  for c in recipe.cameras})
            t["key"] = task_key(t)
            tasks.append(t)
    return tasks


def _profile_sha256(name: str) -> str | None:
    p = CAMERAS_DIR / f"{name}.toml"
    return sha256_file(p) if p.is_file() else None


def task_key(task: dict) -> str:
    """sha256 of everything that determines a frame's bytes (resume trusts matching frames)."""
    t = {k: v for k, v in task.items() if k != "key"}
    return hashlib.sha256(json.dumps(t, sort_keys=True, default=str).encode()).hexdigest()


def render_task(task: dict):
    from simgen.render.renderer import render_frame

    recipe = dict(task["scene_recipe"])
    recipe["camera"] = dict(recipe.get("camera", {}), fps=task["fps"])
    baseline = task["stereo_baseline_m"] or None
    return render_frame(recipe, frame_index=task["index"], seed=task["render_seed"],
                        width=task["width"], height=task["height"], spp=task["spp"],
                        variant=task["variant"], stereo_baseline_m=baseline,
                        group_spp_factor=task.get("group_spp_factor"))


# render metadata that varies from run to run (wall-clock timings) never goes into a file
NONDETERMINISTIC_META = ("render_seconds",)


def stable_meta(meta: dict) -> dict:
    return to_jsonable({k: v for k, v in meta.items() if k not in NONDETERMINISTIC_META})


def _write_render_and_labels(fr, fdir: Path, task: dict, sub: str = "") -> None:
    """Write groups, depth, instance, class table, COCO, lanes, camera of one view."""
    base = fdir / sub if sub else fdir
    writer.write_groups(base, fr.groups, getattr(fr, "bands", None),
                        getattr(fr, "band_centres_nm", None))
    inst = np.asarray(fr.instance)
    if inst.dtype != np.uint16:
        if inst.min() < 0 or inst.max() > 65535:
            raise InputError(f"{task['frame_id']}: instance ids outside 0..65535")
        inst = inst.astype(np.uint16)
    classes = {str(int(k)): str(v) for k, v in sorted(fr.classes.items())}
    inst_class = {str(int(k)): int(v) for k, v in sorted(fr.instance_class.items())}
    cam = {"width": task["width"], "height": task["height"],
           "intrinsics": to_jsonable(np.asarray(fr.intrinsics, np.float64)),
           "extrinsics": to_jsonable(np.asarray(fr.extrinsics, np.float64)),
           "convention": "x_img ~ K [R|t] X_world; extrinsics = world -> camera (4x4)",
           "stereo_baseline_m": task["stereo_baseline_m"] or None,
           "meta": stable_meta(fr.meta)}
    writer.write_labels(base, instance=inst, depth=fr.depth,
                        classes={"classes": classes, "instance_class": inst_class},
                        coco=frame_coco(fr, inst, task), lanes=to_jsonable(fr.lanes), camera=cam)


_CAMERAS: dict = {}


def camera_for(name: str, effects, bands: bool = False):
    """A cached :class:`simgen.camera.model.Camera` per (profile, effects) in this process, so the
    GSF kernel spectra and fixed patterns are computed once per worker, not once per frame.
    ``bands``: the camera taking camera-native radiance (:meth:`Camera.for_bands`)."""
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile

    key = (name, json.dumps(effects, sort_keys=True), bool(bands))
    cam = _CAMERAS.get(key)
    if cam is None:
        eff = None if effects is None else [(n, dict(p)) for n, p in effects]
        cam = Camera(load_profile(name), effects=eff,
                     radiance_input="camera" if bands else "rec709")
        _CAMERAS[key] = cam
    return cam


def camera_views(cam_name: str, effects, views: dict, band_views: dict, centres_nm):
    """The camera of a frame's captures and its inputs per view: ``views`` maps a view suffix
    to ``(scene, uniform)`` Rec.709 radiance; with multispectral ``band_views`` (the spectral
    variant: the glare scene's bands per view) and a profile with spectral curves, the camera
    takes camera-native radiance (:meth:`~simgen.camera.model.Camera.native_from_bands` for the
    scene, the upsampling for the uniform truth, which has no bands), else the views as they
    are."""
    cam = camera_for(cam_name, effects)
    if not band_views or any(b is None for b in band_views.values()) or \
            cam.profile.sensor.spectral is None:
        return cam, views
    cam = camera_for(cam_name, effects, bands=True)
    return cam, {sfx: (cam.native_from_bands(band_views[sfx], centres_nm),
                       cam.native_from_rgb(uni)) for sfx, (_, uni) in views.items()}


def _captures(fr, fdir: Path, task: dict) -> list[dict]:
    """The exposure sweeps of one frame through every camera and transfer function.

    Per camera: one optical image (GSF convolution) per radiance map serves the whole sweep;
    per exposure one sensor capture per kind (glare, glare-free, uniform-light), stored as
    linear DN (``raw_*.exr``) and encoded with every transfer function from that linear capture,
    plus the noise-free glare-free reference (:meth:`Camera.expected_linear`, linear DN only).
    """
    views = {"": (fr.mix(task["mix"]["glare"]), fr.mix(task["mix"]["uniform"]))}
    if fr.stereo is not None:
        views[layout.RIGHT] = (fr.stereo.mix(task["mix"]["glare"]),
                               fr.stereo.mix(task["mix"]["uniform"]))
    # the spectral variant: the glare scene from its bands (each camera's curves over the true
    # spectra, camera-native radiance); the uniform truth (RGB albedo) through the upsampling
    band_views = {}
    if getattr(fr, "bands", None):
        band_views[""] = fr.mix_bands(task["mix"]["glare"])
        if fr.stereo is not None:
            band_views[layout.RIGHT] = fr.stereo.mix_bands(task["mix"]["glare"])
    glare, glare_free, uniform_gt = layout.CAPTURE_KINDS
    bits = task["bits"]
    records = []
    for cam_name in task["cameras"]:
        cam, cam_views = camera_views(cam_name, task["effects"], views, band_views,
                                      getattr(fr, "band_centres_nm", None))
        seed = task["noise_seeds"][cam_name]
        sat = float(cam.white_level_dn)
        optical = {}
        for suffix, (scene, uniform) in cam_views.items():
            optical[glare + suffix] = (cam.optical_image(scene), False)
            optical[glare_free + suffix] = (cam.optical_image(scene, glare_free=True), True)
            optical[uniform_gt + suffix] = (cam.optical_image(uniform), False)
        pu, pg, level = frame_exposure_levels(cam, fr, optical[glare][0],
                                              optical[glare_free][0], optical[uniform_gt][0])
        exposures, t_rec = plan_exposures(task["exposure"], pu, pg, sat, scene_level=level)
        for e_i, t in enumerate(exposures):
            caps = {kind: cam.capture(opt, t, tf="linear", bits=16, seed=seed, glare_free=free)
                    for kind, (opt, free) in optical.items()}
            linear = {k: caps[k].linear for k in layout.CAPTURE_KINDS}
            for suffix in views:  # the noise-free glare-free reference of each view
                linear[layout.GLARE_FREE_IDEAL + suffix] = cam.expected_linear(
                    optical[glare_free + suffix][0], t, glare_free=True)
            files = writer.write_raw_captures(fdir, cam_name, e_i, linear,
                                              mosaic=caps[glare].raw)
            g, f, u = (caps[k] for k in layout.CAPTURE_KINDS)
            st = glare_statistics(cam.mean_linear(optical[glare][0], t),
                                  cam.mean_linear(optical[glare_free][0], t, glare_free=True),
                                  sat, g.saturated)
            level = glare_level(st["saturated_fraction"], st["glare_energy"],
                                task["glare_levels"])
            for tf in task["tfs"]:
                codes = {kind: encode_codes(np.asarray(cap.linear, np.float64), sat, tf, bits,
                                            **cam.profile.tf_params_for(tf))
                         for kind, cap in caps.items()}
                tfiles = writer.write_encoded_captures(fdir, cam_name, e_i, tf, codes, bits, files)
                records.append({
                    "camera": cam_name, "exposure_index": e_i, "exposure_ms": t,
                    "recommended_exposure_ms": t_rec, "recommended": t == t_rec,
                    "exposure_stops": round(math.log2(t / t_rec), 6), "tf": tf,
                    "tf_params": to_jsonable(cam.profile.tf_params_for(tf)), "bits": bits,
                    "seed": seed, "glare_level": level,
                    "saturated_fraction": st["saturated_fraction"],
                    "glare_energy": st["glare_energy"],
                    "glare_free_saturated_fraction": float(np.mean(f.saturated)),
                    "uniform_gt_saturated_fraction": float(np.mean(u.saturated)),
                    "dn_per_unit_radiance": g.meta["dn_per_unit_radiance"],
                    "saturation_dn": g.meta["saturation_dn"],
                    "black_level_dn": g.meta.get("black_level_dn"),
                    "white_balance_gains": g.meta["white_balance_gains"],
                    "linear_white_dn": g.meta["linear_white_dn"],
                    "ccm": g.meta["ccm"],
                    "radiance_input": g.meta["radiance_input"],
                    "files": tfiles})
    return records


def process_frame(task: dict, root) -> dict:
    """Render one frame, write its groups, labels and captures, then its ``frame.json``.

    Self-contained (a Ray worker calls exactly this). Returns the frame record (also written as
    ``frame.json``). Any previous content of the frame's directory is removed first.
    """
    fdir = writer.start_frame(root, task["dir"])
    fr = render_task(task)
    _write_render_and_labels(fr, fdir, task)
    if fr.stereo is not None:
        _write_render_and_labels(fr.stereo, fdir, task, sub=layout.STEREO_DIR)
    captures = _captures(fr, fdir, task)
    objects = [{"id": int(o["id"]), "track_id": int(o.get("track_id", o["id"])),
                "class_id": class_id(o, fr), "bbox": [float(v) for v in o["bbox"]],
                "occlusion": float(o.get("occlusion", 0.0))}
               for o in sorted(fr.objects, key=lambda o: int(o["id"]))]
    meta = stable_meta(fr.meta)
    record = {"id": task["frame_id"], "dir": task["dir"], "number": task["number"],
              "scene": task["scene"], "sequence": task["sequence"], "index": task["index"],
              "time_s": meta.get("time_s", task["index"] / task["fps"]), "fps": task["fps"],
              "render_seed": task["render_seed"], "noise_seeds": task["noise_seeds"],
              "key": task["key"], "groups": sorted(fr.groups), "stereo": fr.stereo is not None,
              "classes": {str(int(k)): str(v) for k, v in sorted(fr.classes.items())},
              "objects": objects, "render_meta": meta, "captures": captures}
    return writer.write_frame_record(fdir, record)
