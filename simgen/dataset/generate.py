"""The paired-dataset generator: recipe -> rendered light groups, exact labels and camera captures.

Recipe (TOML, e.g. ``datasets/ci.toml``; every field is validated and errors name it)::

    name = "ci"                       # optional; default: the file's stem
    seed = 7                          # dataset seed (int >= 0); every other seed derives from it
    width = 96                        # image size in pixels
    height = 54
    spp = 8                           # Monte Carlo samples per pixel
    fps = 10.0                        # optional frame rate of sequences (frames/s); default:
                                      # each scene recipe's camera.fps
    variant = "llvm_ad_rgb"           # optional Mitsuba variant override (default: auto)
    cameras = ["ids_ui3860cp"]        # camera profile ids (files cameras/<id>.toml)
    tfs = ["gamma", "log"]            # transfer functions (simgen.camera.transfer.TF_NAMES)
    bits = 8                          # code bits of the encoded captures (8, 10, 12, 16)
    stereo_baseline_m = 0.0           # > 0 renders a right camera at this baseline (metres)
    effects = [{ name = "vignetting", strength = 1.0 }]   # camera effects (simgen.camera.effects)

    [[scenes]]
    name = "tunnel"                   # builder in simgen.render.scenes.SCENES (its default recipe:
                                      # scenes/<name>.toml, else the builder defaults)
    recipe = "scenes/tunnel.toml"     # optional scene recipe (relative to this file, then to
                                      # the repository); name may then be left out
    id = "tunnel"                     # optional sequence-name prefix (unique), default name
    sequences = 1                     # number of sequences (each its own seed)
    frames = 2                        # sequence length (frames)

    [exposure]                        # the exposure sweep (per frame and camera)
    mode = "auto"                     # "auto" | "relative" | "ms"
    count = 6                         # auto: exposures in the geometric series
    over_stops = 2.0                  # auto: the series ends this many stops above the
                                      #       recommended exposure (heavy saturation)
    headroom = 0.5                    # brightest ideal raw sample / saturation at the
                                      # recommended exposure (uniform light) and at the lowest
                                      # exposure of an auto sweep (glare scene)
    values = [0.01, 0.1, 1.0, 4.0]    # relative: multiples of the recommended exposure;
                                      # ms: exposure times in milliseconds

    [mix]                             # light-group weights (linear mixing, no re-render)
    glare = { glare = 1.0, ambient = 1.0 }    # the glare scene
    uniform = { uniform = 1.0 }               # the uniform-light ground truth

    [glare_levels]                    # thresholds of the low/moderate/high rule (see below)
    moderate_saturated_fraction = 1e-4
    moderate_glare_energy = 0.05
    high_saturated_fraction = 5e-3
    high_glare_energy = 0.25

Exposures. The *recommended exposure* ``t_rec`` puts the brightest noise-free raw sample of
the uniform-light ground truth (``k_c(t) * (L conv g)_c`` after the camera's optical effects,
:func:`peak_dn_per_ms`) at ``headroom`` times the saturation level, so that capture has no
saturated pixel (the headroom absorbs shot noise and PRNU). An ``auto`` sweep is the geometric
series from ``t_lo`` (the glare scene's brightest sample at ``headroom`` of saturation: no
saturation anywhere) to ``t_rec * 2**over_stops`` (heavy saturation), ``count`` exposures, with
``t_rec`` inserted; exposures are rounded to 4 significant digits. Mean raw samples are exactly
linear in exposure time, so one optical image per scene and camera fixes the whole series.

Glare level of a capture (stated rule). ``s`` = the fraction of pixels whose raw sample
saturated in the recorded glare capture; ``E`` = the glare energy, ``sum_U max(glare -
glare_free, 0) / sum_U glare_free`` over the noise-free expected DN (above black, all channels)
of the glare and glare-free captures, ``U`` = the pixels unsaturated in both (the stray light
added to the unsaturated image relative to its own signal; :func:`glare_statistics`). A capture
is ``high`` when ``s >= high_saturated_fraction`` or ``E >= high_glare_energy``, else
``moderate`` when ``s >= moderate_saturated_fraction`` or ``E >= moderate_glare_energy``, else
``low``. Defaults: 5e-3 / 0.25 and 1e-4 / 0.05.

Seeds. ``render_seed = derive_seed(seed, "render", sequence)`` is shared by the frames of one
sequence (same layout, moving in time); ``noise_seed = derive_seed(seed, "noise", sequence,
frame, camera)`` is shared by the glare capture, its glare-free counterpart (g = delta, same
noise seed, as the camera contract requires) and the uniform-light capture, across the sweep.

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
        captures/<camera>/e<ii>/<tf>/glare.png, glare_free.png, uniform_gt.png
                                        encoded codes (8-bit PNG; 16-bit PNG for 10-16 bits;
                                        EXR of the DN for tf = "linear"); *_right.* for stereo
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import shutil
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simgen.camera.transfer import encode_codes
from simgen.dataset.manifest import (
    FRAME_RECORD_NAME,
    MANIFEST_NAME,
    SCHEMA,
    SCHEMA_VERSION,
    check_files,
    hash_files,
    is_temp_name,
    list_dataset_files,
    load_json,
    sha256_file,
)
from simgen.errors import InputError, ProfileError, SimgenError
from simgen.io import atomic
from simgen.io.png import read_png, to_png_codes, write_png  # noqa: F401  (read_png: re-export)
from simgen.paths import CAMERAS_DIR, REPO_DIR
from simgen.versions import package_versions

CAPTURE_KINDS = ("glare", "glare_free", "uniform_gt")
GLARE_LEVELS = ("low", "moderate", "high")
DEFAULT_GLARE_LEVELS = {
    "moderate_saturated_fraction": 1e-4,
    "moderate_glare_energy": 0.05,
    "high_saturated_fraction": 5e-3,
    "high_glare_energy": 0.25,
}
DEFAULT_MIX = {"glare": {"glare": 1.0, "ambient": 1.0}, "uniform": {"uniform": 1.0}}
DEFAULT_EXPOSURE = {"mode": "auto", "count": 6, "over_stops": 2.0, "headroom": 0.5}
EXPOSURE_MODES = ("auto", "relative", "ms")
TOP_KEYS = {"name", "seed", "width", "height", "spp", "fps", "variant", "cameras", "tfs", "bits",
            "stereo_baseline_m", "effects", "scenes", "exposure", "mix", "glare_levels",
            "description"}
SCENE_KEYS = {"name", "recipe", "id", "sequences", "frames"}


# --------------------------------------------------------------------------------------------
# recipe


@dataclass
class SceneSpec:
    name: str
    id: str
    recipe_path: str  # as given (relative paths resolve against the recipe dir, then the repo)
    sequences: int
    frames: int
    recipe: dict = field(default_factory=dict)  # the loaded, validated scene recipe


@dataclass
class Recipe:
    """A validated dataset recipe. ``raw`` is the TOML table as parsed."""

    source: str
    text: bytes
    raw: dict
    name: str
    seed: int
    width: int
    height: int
    spp: int
    fps: float | None
    variant: str | None
    cameras: list
    tfs: list
    bits: int
    stereo_baseline_m: float
    effects: list | None  # [(name, params)]; None = each profile's own effects
    scenes: list  # [SceneSpec]
    exposure: dict
    mix: dict
    glare_levels: dict

    def sequences(self) -> list[tuple[SceneSpec, int, str]]:
        """``[(scene, sequence_index, sequence_name)]`` in dataset order."""
        return [(s, k, f"{s.id}_{k:03d}") for s in self.scenes for k in range(s.sequences)]

    def n_frames(self) -> int:
        return sum(s.sequences * s.frames for s in self.scenes)


def _err(src, fieldname, msg) -> ProfileError:
    return ProfileError(f"{src}: field '{fieldname}' {msg}")


def _get_int(d, key, src, lo, default=None, prefix=""):
    name = prefix + key
    if key not in d:
        if default is None:
            raise ProfileError(f"{src}: missing field '{name}'")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise _err(src, name, f"must be an integer, got {v!r}")
    if v < lo:
        raise _err(src, name, f"must be >= {lo}, got {v}")
    return v


def _get_float(d, key, src, lo=None, lo_open=False, hi=None, default=None, prefix=""):
    name = prefix + key
    if key not in d:
        if default is None:
            raise ProfileError(f"{src}: missing field '{name}'")
        return float(default)
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _err(src, name, f"must be a finite number, got {v!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise _err(src, name, f"must be {'>' if lo_open else '>='} {lo}, got {v}")
    if hi is not None and v > hi:
        raise _err(src, name, f"must be <= {hi}, got {v}")
    return float(v)


def _get_str_list(d, key, src, default=None):
    if key not in d:
        if default is None:
            raise ProfileError(f"{src}: missing field '{key}'")
        return list(default)
    v = d[key]
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise _err(src, key, f"must be a non-empty list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise _err(src, key, f"has duplicates: {v!r}")
    return v


def _resolve_scene_recipe(path_str: str, recipe_dir: Path) -> Path:
    p = Path(path_str)
    if p.is_absolute():
        return p
    for base in (recipe_dir, REPO_DIR):
        if (base / p).is_file():
            return base / p
    return recipe_dir / p


def parse_recipe(text: bytes, source: str = "recipe", base_dir: Path | None = None,
                 check_scenes: bool = True) -> Recipe:
    """Validate a dataset recipe. Raises :class:`ProfileError` naming the field at fault.

    ``check_scenes`` loads the scene recipes with :func:`simgen.render.scenes.load_scene_recipe` and
    checks scene builders and camera profiles exist (off only in unit tests of the parser).
    """
    src = source
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    try:
        raw = tomllib.loads(text.decode("utf-8"))
    except UnicodeDecodeError:
        raise ProfileError(f"{src}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{src}: malformed TOML ({exc})") from None
    unknown = sorted(set(raw) - TOP_KEYS)
    if unknown:
        raise ProfileError(f"{src}: unknown field '{unknown[0]}' "
                           f"(known: {', '.join(sorted(TOP_KEYS))})")
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise _err(src, "name", f"must be a non-empty string, got {name!r}")
    seed = _get_int(raw, "seed", src, 0)
    width = _get_int(raw, "width", src, 8)
    height = _get_int(raw, "height", src, 8)
    spp = _get_int(raw, "spp", src, 1)
    fps = (_get_float(raw, "fps", src, lo=0, lo_open=True, hi=240.0) if "fps" in raw
           else None)  # None: each scene recipe's camera.fps
    variant = raw.get("variant")
    if variant is not None and (not isinstance(variant, str) or not variant):
        raise _err(src, "variant", f"must be a Mitsuba variant name, got {variant!r}")
    cameras = _get_str_list(raw, "cameras", src)
    from simgen.camera.transfer import ALLOWED_BITS, TF_NAMES

    tfs = _get_str_list(raw, "tfs", src, default=["gamma"])
    for tf in tfs:
        if tf not in TF_NAMES:
            raise _err(src, "tfs", f"has unknown transfer function {tf!r} "
                                   f"(one of {', '.join(TF_NAMES)})")
    bits = _get_int(raw, "bits", src, 1, default=8)
    if bits not in ALLOWED_BITS:
        raise _err(src, "bits", f"must be one of {ALLOWED_BITS}, got {bits}")
    baseline = _get_float(raw, "stereo_baseline_m", src, lo=0, default=0.0)

    effects = None if "effects" not in raw else []  # None: the profiles' own [[effects]]
    eff_raw = raw.get("effects", [])
    if not isinstance(eff_raw, list):
        raise _err(src, "effects", "must be a list of tables { name = ..., params... }")
    for i, e in enumerate(eff_raw):
        if not isinstance(e, dict) or not isinstance(e.get("name"), str):
            raise _err(src, f"effects[{i}]", f"must be a table with a 'name', got {e!r}")
        params = {k: v for k, v in e.items() if k != "name"}
        if check_scenes:
            from simgen.camera.effects import resolve

            try:
                resolve(e["name"], params)
            except SimgenError as exc:
                raise ProfileError(f"{src}: field 'effects[{i}]': {exc}") from None
        effects.append((e["name"], params))

    scenes_raw = raw.get("scenes")
    if not isinstance(scenes_raw, list) or not scenes_raw:
        raise ProfileError(f"{src}: field 'scenes' must be a non-empty array of tables "
                           f"([[scenes]] name = ..., frames = ...)")
    scenes, ids = [], set()
    for i, s in enumerate(scenes_raw):
        pre = f"scenes[{i}]."
        if not isinstance(s, dict):
            raise _err(src, f"scenes[{i}]", "must be a table")
        bad = sorted(set(s) - SCENE_KEYS)
        if bad:
            raise ProfileError(f"{src}: unknown field '{pre}{bad[0]}' "
                               f"(known: {', '.join(sorted(SCENE_KEYS))})")
        sname = s.get("name")
        rpath = s.get("recipe")
        if rpath is not None and (not isinstance(rpath, str) or not rpath):
            raise _err(src, pre + "recipe", f"must be a path to a scene recipe, got {rpath!r}")
        if sname is None and rpath is None:
            raise ProfileError(f"{src}: missing field '{pre}name' (a scene name) or "
                               f"'{pre}recipe' (a scene recipe file)")
        if sname is not None and (not isinstance(sname, str) or not sname):
            raise _err(src, pre + "name", f"must be a scene name, got {sname!r}")
        seqs = _get_int(s, "sequences", src, 1, default=1, prefix=pre)
        nfr = _get_int(s, "frames", src, 1, prefix=pre)
        loaded = {}
        if check_scenes:
            from simgen.render.scenes import SCENES, load_scene_recipe

            if sname is not None and sname not in SCENES:
                raise _err(src, pre + "name", f"unknown scene {sname!r} "
                                              f"(one of {', '.join(sorted(SCENES))})")
            if rpath is not None:
                path = _resolve_scene_recipe(rpath, base_dir)
                if not path.is_file():
                    raise _err(src, pre + "recipe", f"no such scene recipe {rpath!r}")
                loaded = load_scene_recipe(path)
                if sname is not None and loaded["scene"] != sname:
                    raise _err(src, pre + "name", f"is {sname!r} but {rpath} builds "
                                                  f"{loaded['scene']!r}")
            else:
                loaded = load_scene_recipe(sname)
            loaded = dict(loaded, _source=rpath or sname)  # no absolute paths in outputs
            sname = loaded["scene"]
        sname = sname or Path(rpath).stem
        sid = s.get("id", sname)
        if not isinstance(sid, str) or not sid or not all(c.isalnum() or c in "-_" for c in sid):
            raise _err(src, pre + "id", f"must be a simple name ([A-Za-z0-9_-]), got {sid!r}")
        if sid in ids:
            raise _err(src, pre + "id", f"duplicate sequence id {sid!r} (set a distinct 'id')")
        ids.add(sid)
        spec = SceneSpec(sname, sid, rpath or sname, seqs, nfr, loaded)
        scenes.append(spec)

    if check_scenes:
        from simgen.camera.profile import list_profiles, load_profile

        known = [p.stem for p in list_profiles()]
        for i, cam in enumerate(cameras):
            if cam not in known:
                raise _err(src, f"cameras[{i}]", f"unknown camera {cam!r} "
                                                 f"(profiles in cameras/: {', '.join(known)})")
            load_profile(cam)  # validates the profile (ProfileError names its field)

    exposure = _parse_exposure(raw.get("exposure", {}), src)
    mix = _parse_mix(raw.get("mix", {}), src)
    levels = _parse_levels(raw.get("glare_levels", {}), src)
    return Recipe(source=source, text=text, raw=raw, name=name, seed=seed, width=width,
                  height=height, spp=spp, fps=fps, variant=variant, cameras=cameras, tfs=tfs,
                  bits=bits, stereo_baseline_m=baseline, effects=effects, scenes=scenes,
                  exposure=exposure, mix=mix, glare_levels=levels)


def _parse_exposure(d, src) -> dict:
    if not isinstance(d, dict):
        raise _err(src, "exposure", "must be a table")
    known = {"mode", "count", "over_stops", "headroom", "values"}
    bad = sorted(set(d) - known)
    if bad:
        raise ProfileError(f"{src}: unknown field 'exposure.{bad[0]}' "
                           f"(known: {', '.join(sorted(known))})")
    mode = d.get("mode", "auto")
    if mode not in EXPOSURE_MODES:
        raise _err(src, "exposure.mode", f"must be one of {EXPOSURE_MODES}, got {mode!r}")
    out = {"mode": mode,
           "headroom": _get_float(d, "headroom", src, lo=0, lo_open=True, hi=1.0,
                                  default=DEFAULT_EXPOSURE["headroom"], prefix="exposure.")}
    if mode == "auto":
        out["count"] = _get_int(d, "count", src, 2, default=DEFAULT_EXPOSURE["count"],
                                prefix="exposure.")
        out["over_stops"] = _get_float(d, "over_stops", src, lo=0,
                                       default=DEFAULT_EXPOSURE["over_stops"], prefix="exposure.")
    else:
        vals = d.get("values")
        if not isinstance(vals, list) or not vals:
            raise _err(src, "exposure.values", f"must be a non-empty list (mode {mode!r})")
        for j, v in enumerate(vals):
            _get_float({"v": v}, "v", src, lo=0, lo_open=True,
                       prefix=f"exposure.values[{j}]")
        if len(set(vals)) != len(vals):
            raise _err(src, "exposure.values", f"has duplicates: {vals!r}")
        out["values"] = sorted(float(v) for v in vals)
    return out


def _parse_mix(d, src) -> dict:
    if not isinstance(d, dict):
        raise _err(src, "mix", "must be a table")
    bad = sorted(set(d) - {"glare", "uniform"})
    if bad:
        raise ProfileError(f"{src}: unknown field 'mix.{bad[0]}' (known: glare, uniform)")
    out = {}
    for key in ("glare", "uniform"):
        w = d.get(key, DEFAULT_MIX[key])
        if not isinstance(w, dict) or not w:
            raise _err(src, f"mix.{key}", f"must be a table of group = weight, got {w!r}")
        out[key] = {g: _get_float(w, g, src, lo=0, prefix=f"mix.{key}.") for g in w}
        if not any(v > 0 for v in out[key].values()):
            raise _err(src, f"mix.{key}", "needs at least one positive weight")
    return out


def _parse_levels(d, src) -> dict:
    if not isinstance(d, dict):
        raise _err(src, "glare_levels", "must be a table")
    bad = sorted(set(d) - set(DEFAULT_GLARE_LEVELS))
    if bad:
        raise ProfileError(f"{src}: unknown field 'glare_levels.{bad[0]}' "
                           f"(known: {', '.join(DEFAULT_GLARE_LEVELS)})")
    out = {k: _get_float(d, k, src, lo=0, default=v, prefix="glare_levels.")
           for k, v in DEFAULT_GLARE_LEVELS.items()}
    for q in ("saturated_fraction", "glare_energy"):
        if out[f"moderate_{q}"] > out[f"high_{q}"]:
            raise _err(src, f"glare_levels.moderate_{q}",
                       f"= {out[f'moderate_{q}']} exceeds high_{q} = {out[f'high_{q}']}")
    return out


def load_recipe(path, check_scenes: bool = True) -> Recipe:
    """Read and validate a dataset recipe file (see the module docstring for the schema)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such recipe file")
    return parse_recipe(path.read_bytes(), str(path), path.parent, check_scenes=check_scenes)


# --------------------------------------------------------------------------------------------
# seeds, rules


def derive_seed(base: int, *keys) -> int:
    """A 31-bit seed from the dataset seed and a path of keys (sha256, platform independent)."""
    h = hashlib.sha256(repr((int(base),) + tuple(str(k) for k in keys)).encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def glare_level(saturated_fraction: float, glare_energy: float, thresholds: dict | None = None
                ) -> str:
    """The stated low/moderate/high rule (module docstring) on one capture's statistics."""
    t = dict(DEFAULT_GLARE_LEVELS, **(thresholds or {}))
    if (saturated_fraction >= t["high_saturated_fraction"]
            or glare_energy >= t["high_glare_energy"]):
        return "high"
    if (saturated_fraction >= t["moderate_saturated_fraction"]
            or glare_energy >= t["moderate_glare_energy"]):
        return "moderate"
    return "low"


def glare_statistics(mean_glare_dn: np.ndarray, mean_glare_free_dn: np.ndarray,
                     saturation_dn: float, saturated: np.ndarray) -> dict:
    """Statistics of a capture pair behind the glare-level rule (module docstring).

    ``mean_*_dn``: noise-free expected DN above black (H x W x C,
    :meth:`simgen.camera.model.Camera.mean_linear`) of the glare and the glare-free capture;
    ``saturated``: the recorded glare capture's saturated-pixel mask. ``U`` = pixels whose
    expected DN is below ``saturation_dn`` in every channel of both captures;
    ``glare_energy = sum_U max(glare - glare_free, 0) / sum_U glare_free`` (float64): the stray
    light the GSF adds to the unsaturated image, relative to that image's own signal (the flux the
    GSF takes away from a source's own pixels does not count).
    """
    g = np.asarray(mean_glare_dn, np.float64)
    f = np.asarray(mean_glare_free_dn, np.float64)
    if g.ndim == 2:
        g, f = g[:, :, None], f[:, :, None]
    unsat = (g < saturation_dn).all(axis=2) & (f < saturation_dn).all(axis=2)
    added = np.maximum(g - f, 0.0)[unsat].sum()
    denom = float(f[unsat].sum())
    energy = float(added / denom) if denom > 0 else (math.inf if added > 0 else 0.0)
    return {"saturated_fraction": float(np.mean(np.asarray(saturated, bool))),
            "glare_energy": energy, "unsaturated_fraction": float(unsat.mean())}


def round_sig(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


def plan_exposures(spec: dict, peak_uniform: float, peak_glare: float, sat: float
                   ) -> tuple[list[float], float]:
    """``(exposures_ms, recommended_ms)`` of a sweep (module docstring, 'Exposures')."""
    h = spec["headroom"]
    if peak_uniform <= 0:
        raise InputError("exposure planning: the uniform-light ground truth is black "
                         "(check [mix].uniform weights and the scene's uniform group)")
    t_rec = round_sig(h * sat / peak_uniform)
    if spec["mode"] == "ms":
        return list(spec["values"]), t_rec
    if spec["mode"] == "relative":
        return sorted({round_sig(t_rec * v) for v in spec["values"]}), t_rec
    t_hi = t_rec * 2.0 ** spec["over_stops"]
    t_lo = min(h * sat / peak_glare if peak_glare > 0 else t_rec, t_rec)
    series = np.geomspace(t_lo, t_hi, spec["count"]) if t_hi > t_lo else [t_rec]
    return sorted({round_sig(float(t)) for t in series} | {t_rec}), t_rec


# --------------------------------------------------------------------------------------------
# one frame (self-contained: a Ray worker runs exactly this)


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
    for spec, k, seq in recipe.sequences():
        rseed = derive_seed(recipe.seed, "render", seq)
        fps = recipe.fps or float(spec.recipe.get("camera", {}).get("fps", 10.0))
        for i in range(spec.frames):
            number += 1
            t = dict(common, fps=fps, scene=spec.name, scene_recipe=spec.recipe, sequence=seq,
                     sequence_index=k, index=i, number=number, frame_id=f"{seq}/{i:06d}",
                     dir=f"{seq}/frames/{i:06d}", render_seed=rseed,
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


def _render(task: dict):
    from simgen.render.renderer import render_frame

    recipe = dict(task["scene_recipe"])
    recipe["camera"] = dict(recipe.get("camera", {}), fps=task["fps"])
    baseline = task["stereo_baseline_m"] or None
    return render_frame(recipe, frame_index=task["index"], seed=task["render_seed"],
                        width=task["width"], height=task["height"], spp=task["spp"],
                        variant=task["variant"], stereo_baseline_m=baseline)


def _jsonable(x):
    return atomic.to_jsonable(x)


# render metadata that varies from run to run (wall-clock timings) never goes into a file
NONDETERMINISTIC_META = ("render_seconds",)


def stable_meta(meta: dict) -> dict:
    return _jsonable({k: v for k, v in meta.items() if k not in NONDETERMINISTIC_META})


def _write_render_and_labels(fr, fdir: Path, task: dict, sub: str = "") -> None:
    """Write groups, depth, instance, class table, COCO, lanes, camera of one view."""
    from simgen.io.exr import write_exr

    base = fdir / sub if sub else fdir
    for g in sorted(fr.groups):
        write_exr(base / "render" / f"{g}.exr", np.asarray(fr.groups[g], np.float32),
                  attributes={"units": "cd/m^2 (Y), linear Rec.709 RGB"})
    depth = np.asarray(fr.depth, np.float32)
    write_exr(base / "labels" / "depth.exr", depth, channels=("Z",),
              attributes={"units": "m (z-depth)"})
    inst = np.asarray(fr.instance)
    if inst.dtype != np.uint16:
        if inst.min() < 0 or inst.max() > 65535:
            raise InputError(f"{task['frame_id']}: instance ids outside 0..65535")
        inst = inst.astype(np.uint16)
    write_png(base / "labels" / "instance.png", inst)
    classes = {str(int(k)): str(v) for k, v in sorted(fr.classes.items())}
    inst_class = {str(int(k)): int(v) for k, v in sorted(fr.instance_class.items())}
    atomic.write_json(base / "labels" / "classes.json",
                      {"classes": classes, "instance_class": inst_class})
    coco = frame_coco(fr, inst, task)
    atomic.write_json(base / "labels" / "coco.json", coco)
    atomic.write_json(base / "labels" / "lanes.json", {"lanes": _jsonable(fr.lanes)})
    cam = {"width": task["width"], "height": task["height"],
           "intrinsics": _jsonable(np.asarray(fr.intrinsics, np.float64)),
           "extrinsics": _jsonable(np.asarray(fr.extrinsics, np.float64)),
           "convention": "x_img ~ K [R|t] X_world; extrinsics = world -> camera (4x4)",
           "stereo_baseline_m": task["stereo_baseline_m"] or None,
           "meta": stable_meta(fr.meta)}
    atomic.write_json(base / "labels" / "camera.json", cam)


def _class_id(obj, fr) -> int:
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
        anns.append({"id": j + 1, "image_id": task["number"], "category_id": _class_id(obj, fr),
                     "bbox": [x, y, w, h], "area": float(obj.get("area", int(m.sum()))),
                     "iscrowd": 0, "segmentation": rle, "instance_id": iid,
                     "track_id": int(obj.get("track_id", iid)),
                     "occlusion": float(obj.get("occlusion", 0.0))}
                    | {k: _jsonable(obj[k]) for k in OBJECT_EXTRAS if k in obj})
    return {"images": [{"id": task["number"], "file_name": task["dir"],
                        "frame_id": task["frame_id"], "width": task["width"],
                        "height": task["height"]}],
            "annotations": anns,
            "categories": [{"id": int(k), "name": str(v)} for k, v in sorted(fr.classes.items())]}


_CAMERAS: dict = {}


def camera_for(name: str, effects):
    """A cached :class:`simgen.camera.model.Camera` per (profile, effects) in this process, so the
    GSF kernel spectra and fixed patterns are computed once per worker, not once per frame."""
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile

    key = (name, json.dumps(effects, sort_keys=True))
    cam = _CAMERAS.get(key)
    if cam is None:
        eff = None if effects is None else [(n, dict(p)) for n, p in effects]
        cam = _CAMERAS[key] = Camera(load_profile(name), effects=eff)
    return cam


def peak_dn_per_ms(camera, optical: np.ndarray) -> float:
    """Brightest noise-free raw sample per millisecond of exposure of an optical image.

    The mean raw sample of channel ``c`` is ``k_c(t) * optical_c`` with ``k_c`` proportional to
    the exposure time ``t`` (:meth:`simgen.camera.model.Camera.dn_per_unit_radiance`); a mono sensor
    sums its channels.
    """
    k1 = np.asarray(camera.dn_per_unit_radiance(1.0), np.float64)
    dn = optical * k1[None, None, :]
    if camera.profile.sensor.mono:
        dn = dn.sum(axis=2)
    return float(np.max(dn))


def _captures(fr, fdir: Path, task: dict) -> list[dict]:
    """The exposure sweeps of one frame through every camera and transfer function.

    Per camera: one optical image (GSF convolution) per radiance map serves the whole sweep;
    per exposure one sensor capture per kind (glare, glare-free, uniform-light), stored as
    linear DN (``raw_*.exr``) and encoded with every transfer function from that linear capture.
    """
    from simgen.io.exr import write_exr

    views = {"": (fr.mix(task["mix"]["glare"]), fr.mix(task["mix"]["uniform"]))}
    if fr.stereo is not None:
        views["_right"] = (fr.stereo.mix(task["mix"]["glare"]),
                           fr.stereo.mix(task["mix"]["uniform"]))
    bits = task["bits"]
    records = []
    for cam_name in task["cameras"]:
        cam = camera_for(cam_name, task["effects"])
        seed = task["noise_seeds"][cam_name]
        sat = float(cam.profile.sensor.saturation_dn)
        optical = {}
        for suffix, (scene, uniform) in views.items():
            optical["glare" + suffix] = (cam.optical_image(scene), False)
            optical["glare_free" + suffix] = (cam.optical_image(scene, glare_free=True), True)
            optical["uniform_gt" + suffix] = (cam.optical_image(uniform), False)
        exposures, t_rec = plan_exposures(task["exposure"],
                                          peak_dn_per_ms(cam, optical["uniform_gt"][0]),
                                          peak_dn_per_ms(cam, optical["glare"][0]), sat)
        for e_i, t in enumerate(exposures):
            edir = Path("captures") / cam_name / f"e{e_i:02d}"
            caps = {kind: cam.capture(opt, t, tf="linear", bits=16, seed=seed, glare_free=free)
                    for kind, (opt, free) in optical.items()}
            files = {}
            for kind in CAPTURE_KINDS:
                rel = edir / f"raw_{kind}.exr"
                write_exr(fdir / rel, caps[kind].linear)
                files[f"raw_{kind}"] = rel.as_posix()
            rel = edir / "raw_mosaic_glare.png"
            write_png(fdir / rel, np.asarray(caps["glare"].raw, np.uint16))
            files["raw_mosaic_glare"] = rel.as_posix()
            g, f, u = (caps[k] for k in CAPTURE_KINDS)
            st = glare_statistics(cam.mean_linear(optical["glare"][0], t),
                                  cam.mean_linear(optical["glare_free"][0], t, glare_free=True),
                                  sat, g.saturated)
            level = glare_level(st["saturated_fraction"], st["glare_energy"],
                                task["glare_levels"])
            for tf in task["tfs"]:
                tfiles = dict(files)
                for kind, cap in caps.items():
                    rel = edir / tf / f"{kind}.png"
                    codes = encode_codes(np.asarray(cap.linear, np.float64), sat, tf, bits,
                                         **cam.profile.tf_params_for(tf))
                    write_png(fdir / rel, to_png_codes(codes, bits))
                    tfiles[kind] = rel.as_posix()
                tfiles["raw"] = files["raw_glare"]
                records.append({
                    "camera": cam_name, "exposure_index": e_i, "exposure_ms": t,
                    "recommended_exposure_ms": t_rec, "recommended": t == t_rec,
                    "exposure_stops": round(math.log2(t / t_rec), 6), "tf": tf,
                    "tf_params": _jsonable(cam.profile.tf_params_for(tf)), "bits": bits,
                    "seed": seed, "glare_level": level,
                    "saturated_fraction": st["saturated_fraction"],
                    "glare_energy": st["glare_energy"],
                    "glare_free_saturated_fraction": float(np.mean(f.saturated)),
                    "uniform_gt_saturated_fraction": float(np.mean(u.saturated)),
                    "dn_per_unit_radiance": g.meta["dn_per_unit_radiance"],
                    "saturation_dn": g.meta["saturation_dn"],
                    "black_level_dn": g.meta.get("black_level_dn"),
                    "white_balance_gains": g.meta["white_balance_gains"],
                    "files": tfiles})
    return records


def process_frame(task: dict, root) -> dict:
    """Render one frame, write its groups, labels and captures, then its ``frame.json``.

    Self-contained (a Ray worker calls exactly this). Returns the frame record (also written as
    ``frame.json``). Any previous content of the frame's directory is removed first.
    """
    root = Path(root)
    fdir = root / task["dir"]
    if fdir.exists():
        shutil.rmtree(fdir)
    fdir.mkdir(parents=True)
    fr = _render(task)
    _write_render_and_labels(fr, fdir, task)
    if fr.stereo is not None:
        _write_render_and_labels(fr.stereo, fdir, task, sub="stereo")
    captures = _captures(fr, fdir, task)
    rels = sorted(p.relative_to(fdir).as_posix() for p in fdir.rglob("*") if p.is_file())
    files = hash_files(fdir, rels)
    objects = [{"id": int(o["id"]), "track_id": int(o.get("track_id", o["id"])),
                "class_id": _class_id(o, fr), "bbox": [float(v) for v in o["bbox"]],
                "occlusion": float(o.get("occlusion", 0.0))}
               for o in sorted(fr.objects, key=lambda o: int(o["id"]))]
    meta = stable_meta(fr.meta)
    record = {"id": task["frame_id"], "dir": task["dir"], "number": task["number"],
              "scene": task["scene"], "sequence": task["sequence"], "index": task["index"],
              "time_s": meta.get("time_s", task["index"] / task["fps"]), "fps": task["fps"],
              "render_seed": task["render_seed"], "noise_seeds": task["noise_seeds"],
              "key": task["key"], "groups": sorted(fr.groups), "stereo": fr.stereo is not None,
              "classes": {str(int(k)): str(v) for k, v in sorted(fr.classes.items())},
              "objects": objects, "render_meta": meta, "captures": captures, "files": files}
    atomic.write_json(fdir / FRAME_RECORD_NAME, record)
    return record


def frame_is_complete(root, task: dict) -> dict | None:
    """The frame's record if its ``frame.json`` matches ``task`` and every file verifies."""
    fdir = Path(root) / task["dir"]
    p = fdir / FRAME_RECORD_NAME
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


# --------------------------------------------------------------------------------------------
# the whole dataset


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


def _remove_temporaries(root: Path) -> int:
    n = 0
    for p in list(root.rglob("*")):
        if p.is_file() and is_temp_name(p.name):
            p.unlink()
            n += 1
    return n


def _looks_like_dataset(root: Path) -> bool:
    return (root / "recipe.toml").is_file() or (root / MANIFEST_NAME).is_file()


def _prepare_output(recipe: Recipe, out: Path, resume: bool, overwrite: bool) -> bool:
    created = _probe_output(out)
    entries = [p for p in out.iterdir()]
    if entries and not created:
        if resume:
            old = out / "recipe.toml"
            if not old.is_file():
                raise InputError(f"--out {out}: --resume needs a dataset directory "
                                 f"(no recipe.toml there)")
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
    return created


def _finalize(recipe: Recipe, out: Path, records: list[dict]) -> dict:
    """Dataset-wide files (COCO, MOTChallenge, class table) and ``manifest.json``."""
    records = sorted(records, key=lambda r: r["number"])
    classes: dict = {}
    for r in records:
        for k, v in r["classes"].items():
            if classes.setdefault(k, v) != v:
                raise InputError(f"{r['id']}: class {k} is {v!r} here but {classes[k]!r} "
                                 f"elsewhere (inconsistent class tables)")
    classes = dict(sorted(classes.items(), key=lambda kv: int(kv[0])))
    atomic.write_json(out / "annotations" / "classes.json", {"classes": classes})
    images, anns = [], []
    for r in records:
        coco = load_json(out / r["dir"] / "labels" / "coco.json")
        images.extend(coco["images"])
        for a in coco["annotations"]:
            anns.append(dict(a, id=len(anns) + 1))
    atomic.write_json(out / "annotations" / "coco.json",
                      {"info": {"description": f"simgen dataset {recipe.name}",
                                "version": str(SCHEMA_VERSION)},
                       "images": images, "annotations": anns,
                       "categories": [{"id": int(k), "name": v} for k, v in classes.items()]})
    by_seq: dict = {}
    for r in records:
        by_seq.setdefault(r["sequence"], []).append(r)
    for seq, recs in by_seq.items():
        lines = []
        for r in recs:
            for o in r["objects"]:
                x, y, w, h = o["bbox"]
                lines.append((r["index"] + 1, o["track_id"],
                              f"{r['index'] + 1},{o['track_id']},{x:.2f},{y:.2f},{w:.2f},{h:.2f},"
                              f"1,{o['class_id']},{1.0 - o['occlusion']:.4f}"))
        lines.sort()
        atomic.write_text(out / seq / "gt" / "gt.txt", "".join(s + "\n" for *_, s in lines))
        ext = ".png"
        atomic.write_text(out / seq / "seqinfo.ini",
                          f"[Sequence]\nname={seq}\nimDir=frames\nframeRate={recs[0]['fps']:g}\n"
                          f"seqLength={len(recs)}\nimWidth={recipe.width}\n"
                          f"imHeight={recipe.height}\nimExt={ext}\n")
    _remove_temporaries(out)
    files = hash_files(out, list_dataset_files(out))
    from simgen.camera.profile import load_profile

    cams = {}
    for c in recipe.cameras:
        p = Path(load_profile(c).path or (CAMERAS_DIR / f"{c}.toml"))
        cams[c] = {"file": f"cameras/{c}.toml", "sha256": sha256_file(p) if p.is_file() else None}
    frames = [{k: r[k] for k in ("id", "dir", "number", "scene", "sequence", "index", "time_s",
                                 "groups", "stereo", "render_seed")}
              | {"captures": r["captures"], "n_objects": len(r["objects"])} for r in records]
    manifest = {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "name": recipe.name,
        "recipe": _jsonable(recipe.raw), "recipe_file": Path(recipe.source).name,
        "recipe_sha256": hashlib.sha256(recipe.text).hexdigest(),
        "seeds": {"dataset": recipe.seed,
                  "sequences": {seq: derive_seed(recipe.seed, "render", seq)
                                for _, _, seq in recipe.sequences()},
                  "noise": {r["id"]: r["noise_seeds"] for r in records}},
        "versions": package_versions(), "cameras": cams,
        "size": {"width": recipe.width, "height": recipe.height}, "spp": recipe.spp,
        "fps": recipe.fps, "tfs": recipe.tfs, "bits": recipe.bits,
        "glare_level_rule": {"thresholds": recipe.glare_levels,
                             "rule": "high if s >= high_saturated_fraction or E >= "
                                     "high_glare_energy; moderate if s >= moderate_saturated_"
                                     "fraction or E >= moderate_glare_energy; else low. s = "
                                     "saturated pixel fraction of the glare capture; E = sum_U "
                                     "max(glare - glare_free, 0) / sum_U glare_free over the "
                                     "noise-free expected DN, U = pixels unsaturated in both"},
        "exposure": recipe.exposure, "mix": recipe.mix,
        "classes": classes, "frames": frames, "files": files}
    atomic.write_json(out / MANIFEST_NAME, manifest)
    return manifest


class RayUnavailable(RuntimeError):
    """Ray could not start a local cluster (the caller falls back to in-process work)."""


def _run_ray(tasks, out: Path, workers: int, on_done):
    """Run frame tasks on a local Ray cluster of ``workers`` CPUs (one Mitsuba per worker)."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailable(f"ray not importable ({exc})") from None
    cpus = os.cpu_count() or 1
    threads = max(1, cpus // workers)
    env = {"SIMGEN_FFT_WORKERS": str(threads), "OMP_NUM_THREADS": str(threads)}
    try:
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                 configure_logging=False, runtime_env={"env_vars": env})
    except Exception as exc:  # noqa: BLE001 - any start-up failure: fall back
        with contextlib.suppress(Exception):
            ray.shutdown()
        raise RayUnavailable(f"ray.init(num_cpus={workers}) failed ({exc})") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_ray_frame)
        pending = [remote.remote(t, str(out), threads) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                on_done(ray.get(done[0]))
            except ray.exceptions.RayTaskError as exc:
                cause = getattr(exc, "cause", None)
                if isinstance(cause, SimgenError):
                    raise type(cause)(str(cause)) from None
                raise
    finally:
        ray.shutdown()


def _ray_frame(task, out, threads):
    with contextlib.suppress(Exception):
        import drjit as dr

        dr.set_thread_count(threads)
    return process_frame(task, out)


@dataclass
class GenerateResult:
    out: Path
    frames: int
    rendered: int
    resumed: int
    captures: int
    files: int
    seconds: float
    workers: int
    manifest_sha256: str

    def as_dict(self) -> dict:
        return {"out": str(self.out), "frames": self.frames, "rendered": self.rendered,
                "resumed": self.resumed, "captures": self.captures, "files": self.files,
                "seconds": round(self.seconds, 3), "workers": self.workers,
                "manifest_sha256": self.manifest_sha256}


def generate(recipe, out, workers: int = 1, resume: bool = False, overwrite: bool = False,
             progress: bool | None = None, max_frames: int | None = None) -> GenerateResult:
    """Generate the dataset of ``recipe`` (a path or :class:`Recipe`) under ``out``.

    ``workers > 1`` runs frames on a local Ray cluster (``ray.init(num_cpus=workers)``), one
    Mitsuba per worker process; ``workers = 1`` runs in-process. ``resume`` keeps frames whose
    ``frame.json`` verifies. ``progress``: a tqdm bar on stderr (None: only on a terminal).
    ``max_frames`` stops after that many new frames without writing the manifest (tests).
    """
    t0 = time.perf_counter()
    if not isinstance(recipe, Recipe):
        recipe = load_recipe(recipe)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers {workers!r}: must be an integer >= 1")
    out = Path(out)
    tasks = frame_tasks(recipe)  # before touching the disk: nothing partial on bad input
    _prepare_output(recipe, out, resume, overwrite)
    _remove_temporaries(out)
    with contextlib.suppress(FileNotFoundError):
        (out / MANIFEST_NAME).unlink()  # the dataset is incomplete until the manifest is back
    if not (out / "recipe.toml").is_file():
        atomic.write_bytes(out / "recipe.toml", recipe.text)

    records, todo = [], []
    for t in tasks:
        rec = frame_is_complete(out, t) if resume else None
        (records.append(rec) if rec is not None else todo.append(t))
    resumed = len(records)
    if max_frames is not None:
        todo = todo[:max_frames]
    from tqdm import tqdm

    bar = tqdm(total=len(tasks), initial=resumed, desc=f"generate {recipe.name}", unit="frame",
               file=sys.stderr, disable=(None if progress is None else not progress),
               dynamic_ncols=True)
    try:
        if workers > 1 and len(todo) > 1:
            def done(rec):
                records.append(rec)
                bar.update(1)

            try:
                _run_ray(todo, out, min(workers, len(todo)), done)
            except RayUnavailable as exc:
                print(f"warning: {exc}; generating in-process", file=sys.stderr)
                finished = {r["id"] for r in records}
                for t in todo:
                    if t["frame_id"] not in finished:
                        records.append(process_frame(t, out))
                        bar.update(1)
        else:
            for t in todo:
                records.append(process_frame(t, out))
                bar.update(1)
    finally:
        bar.close()
    if len(records) < len(tasks):
        return GenerateResult(out, len(tasks), len(todo), resumed, 0, 0,
                              time.perf_counter() - t0, workers, "")
    manifest = _finalize(recipe, out, records)
    ncap = sum(len(f["captures"]) for f in manifest["frames"])
    return GenerateResult(out, len(tasks), len(todo), resumed, ncap, len(manifest["files"]),
                          time.perf_counter() - t0, workers, sha256_file(out / MANIFEST_NAME))
