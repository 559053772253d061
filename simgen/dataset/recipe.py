"""Dataset recipes: the TOML file behind ``simgen generate`` (schema below), parsed and checked.

Recipe (TOML, e.g. ``datasets/ci.toml``; every field is validated and errors name it)::

    name = "ci"                       # optional; default: the file's stem
    seed = 7                          # dataset seed (int >= 0); every other seed derives from it
    width = 96                        # image size in pixels
    height = 54
    spp = 8                           # Monte Carlo samples per pixel
    group_spp_factor = { glare = 3 }  # optional: a light group's spp as a multiple of spp
                                      # (groups glare, ambient; factor in (0, 64]; default 1;
                                      # simgen.render.renderer.group_spp)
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
    headroom = 0.5                    # metered raw sample / saturation at the recommended
                                      # exposure (glare-free scene's 99th percentile off the
                                      # sources, or the uniform truth's peak) and the brightest
                                      # one at the lowest exposure of an auto sweep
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

Exposures. The *recommended exposure* ``t_rec`` puts the 99th percentile of the glare-free
scene's noise-free raw samples off the light sources at ``headroom`` of saturation (the camera
is exposed for the lit scene, the sources clip), or the brightest raw sample of the
uniform-light ground truth there if that exposure is shorter (the truth never clips).

The exposure sweep, the glare-level rule and the seeds are stated in :mod:`simgen.dataset.plan`;
the files a dataset holds in :mod:`simgen.dataset.layout`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from simgen import schema
from simgen.dataset.layout import sequence_name
from simgen.dataset.plan import DEFAULT_GLARE_LEVELS
from simgen.errors import InputError, ProfileError, SimgenError
from simgen.paths import REPO_DIR

DEFAULT_MIX = {"glare": {"glare": 1.0, "ambient": 1.0}, "uniform": {"uniform": 1.0}}
DEFAULT_EXPOSURE = {"mode": "auto", "count": 6, "over_stops": 2.0, "headroom": 0.5}
EXPOSURE_MODES = ("auto", "relative", "ms")
TOP_KEYS = {"name", "seed", "width", "height", "spp", "group_spp_factor", "fps", "variant",
            "cameras", "tfs", "bits", "stereo_baseline_m", "effects", "scenes", "exposure",
            "mix", "glare_levels", "description"}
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
    group_spp_factor: dict = field(default_factory=dict)  # {} = every group at spp

    def sequences(self) -> list[tuple[SceneSpec, int, str]]:
        """``[(scene, sequence_index, sequence_name)]`` in dataset order."""
        return [(s, k, sequence_name(s.id, k)) for s in self.scenes for k in range(s.sequences)]

    def n_frames(self) -> int:
        return sum(s.sequences * s.frames for s in self.scenes)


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
    raw = schema.parse_toml(text, src)
    schema.unknown_keys(raw, TOP_KEYS, src)
    name = raw.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise schema.field_error(src, "name", f"must be a non-empty string, got {name!r}")
    seed = schema.integer(raw, "seed", src, lo=0)
    width = schema.integer(raw, "width", src, lo=8)
    height = schema.integer(raw, "height", src, lo=8)
    spp = schema.integer(raw, "spp", src, lo=1)
    spp_factor = {}
    if "group_spp_factor" in raw:
        from simgen.render.renderer import check_spp_factor

        spp_factor = check_spp_factor(raw["group_spp_factor"], "group_spp_factor",
                                      lambda name, msg: schema.field_error(src, name, msg))
    fps = (schema.number(raw, "fps", src, lo=0, lo_open=True, hi=240.0) if "fps" in raw
           else None)  # None: each scene recipe's camera.fps
    variant = raw.get("variant")
    if variant is not None and (not isinstance(variant, str) or not variant):
        raise schema.field_error(src, "variant", f"must be a Mitsuba variant name, got {variant!r}")
    cameras = schema.name_list(raw, "cameras", src)
    from simgen.camera.transfer import ALLOWED_BITS, TF_NAMES

    tfs = schema.name_list(raw, "tfs", src, default=["gamma"])
    for tf in tfs:
        if tf not in TF_NAMES:
            raise schema.field_error(src, "tfs", f"has unknown transfer function {tf!r} "
                                   f"(one of {', '.join(TF_NAMES)})")
    bits = schema.integer(raw, "bits", src, lo=1, default=8)
    if bits not in ALLOWED_BITS:
        raise schema.field_error(src, "bits", f"must be one of {ALLOWED_BITS}, got {bits}")
    baseline = schema.number(raw, "stereo_baseline_m", src, lo=0, default=0.0)

    effects = None if "effects" not in raw else []  # None: the profiles' own [[effects]]
    eff_raw = raw.get("effects", [])
    if not isinstance(eff_raw, list):
        raise schema.field_error(src, "effects", "must be a list of tables { name = ..., params... }")
    for i, e in enumerate(eff_raw):
        if not isinstance(e, dict) or not isinstance(e.get("name"), str):
            raise schema.field_error(src, f"effects[{i}]", f"must be a table with a 'name', got {e!r}")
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
            raise schema.field_error(src, f"scenes[{i}]", "must be a table")
        schema.unknown_keys(s, SCENE_KEYS, src, prefix=pre)
        sname = s.get("name")
        rpath = s.get("recipe")
        if rpath is not None and (not isinstance(rpath, str) or not rpath):
            raise schema.field_error(src, pre + "recipe", f"must be a path to a scene recipe, got {rpath!r}")
        if sname is None and rpath is None:
            raise ProfileError(f"{src}: missing field '{pre}name' (a scene name) or "
                               f"'{pre}recipe' (a scene recipe file)")
        if sname is not None and (not isinstance(sname, str) or not sname):
            raise schema.field_error(src, pre + "name", f"must be a scene name, got {sname!r}")
        seqs = schema.integer(s, "sequences", src, lo=1, default=1, name=pre + "sequences")
        nfr = schema.integer(s, "frames", src, lo=1, name=pre + "frames")
        loaded = {}
        if check_scenes:
            from simgen.render.scenes import SCENES, load_scene_recipe

            if sname is not None and sname not in SCENES:
                raise schema.field_error(src, pre + "name", f"unknown scene {sname!r} "
                                              f"(one of {', '.join(sorted(SCENES))})")
            if rpath is not None:
                path = _resolve_scene_recipe(rpath, base_dir)
                if not path.is_file():
                    raise schema.field_error(src, pre + "recipe", f"no such scene recipe {rpath!r}")
                loaded = load_scene_recipe(path)
                if sname is not None and loaded["scene"] != sname:
                    raise schema.field_error(src, pre + "name", f"is {sname!r} but {rpath} builds "
                                                  f"{loaded['scene']!r}")
            else:
                loaded = load_scene_recipe(sname)
            loaded = dict(loaded, _source=rpath or sname)  # no absolute paths in outputs
            sname = loaded["scene"]
        sname = sname or Path(rpath).stem
        sid = s.get("id", sname)
        if not isinstance(sid, str) or not sid or not all(c.isalnum() or c in "-_" for c in sid):
            raise schema.field_error(src, pre + "id", f"must be a simple name ([A-Za-z0-9_-]), got {sid!r}")
        if sid in ids:
            raise schema.field_error(src, pre + "id", f"duplicate sequence id {sid!r} (set a distinct 'id')")
        ids.add(sid)
        spec = SceneSpec(sname, sid, rpath or sname, seqs, nfr, loaded)
        scenes.append(spec)

    if check_scenes:
        from simgen.camera.profile import list_profiles, load_profile

        known = [p.stem for p in list_profiles()]
        for i, cam in enumerate(cameras):
            if cam not in known:
                raise schema.field_error(src, f"cameras[{i}]", f"unknown camera {cam!r} "
                                                 f"(profiles in cameras/: {', '.join(known)})")
            load_profile(cam)  # validates the profile (ProfileError names its field)

    exposure = _parse_exposure(raw.get("exposure", {}), src)
    mix = _parse_mix(raw.get("mix", {}), src)
    levels = _parse_levels(raw.get("glare_levels", {}), src)
    return Recipe(source=source, text=text, raw=raw, name=name, seed=seed, width=width,
                  height=height, spp=spp, fps=fps, variant=variant, cameras=cameras, tfs=tfs,
                  bits=bits, stereo_baseline_m=baseline, effects=effects, scenes=scenes,
                  exposure=exposure, mix=mix, glare_levels=levels,
                  group_spp_factor=spp_factor)


def _parse_exposure(d, src) -> dict:
    if not isinstance(d, dict):
        raise schema.field_error(src, "exposure", "must be a table")
    known = {"mode", "count", "over_stops", "headroom", "values"}
    schema.unknown_keys(d, known, src, prefix="exposure.")
    mode = d.get("mode", "auto")
    if mode not in EXPOSURE_MODES:
        raise schema.field_error(src, "exposure.mode", f"must be one of {EXPOSURE_MODES}, got {mode!r}")
    out = {"mode": mode,
           "headroom": schema.number(d, "headroom", src, lo=0, lo_open=True, hi=1.0,
                                     default=DEFAULT_EXPOSURE["headroom"],
                                     name="exposure.headroom")}
    if mode == "auto":
        out["count"] = schema.integer(d, "count", src, lo=2, default=DEFAULT_EXPOSURE["count"],
                                      name="exposure.count")
        out["over_stops"] = schema.number(d, "over_stops", src, lo=0,
                                          default=DEFAULT_EXPOSURE["over_stops"],
                                          name="exposure.over_stops")
    else:
        vals = d.get("values")
        if not isinstance(vals, list) or not vals:
            raise schema.field_error(src, "exposure.values", f"must be a non-empty list (mode {mode!r})")
        for j, v in enumerate(vals):
            schema.check_number(v, schema.field(src, f"exposure.values[{j}]"), lo=0,
                                lo_open=True)
        if len(set(vals)) != len(vals):
            raise schema.field_error(src, "exposure.values", f"has duplicates: {vals!r}")
        out["values"] = sorted(float(v) for v in vals)
    return out


def _parse_mix(d, src) -> dict:
    if not isinstance(d, dict):
        raise schema.field_error(src, "mix", "must be a table")
    schema.unknown_keys(d, ("glare", "uniform"), src, prefix="mix.")
    out = {}
    for key in ("glare", "uniform"):
        w = d.get(key, DEFAULT_MIX[key])
        if not isinstance(w, dict) or not w:
            raise schema.field_error(src, f"mix.{key}", f"must be a table of group = weight, got {w!r}")
        out[key] = {g: schema.number(w, g, src, lo=0, name=f"mix.{key}.{g}") for g in w}
        if not any(v > 0 for v in out[key].values()):
            raise schema.field_error(src, f"mix.{key}", "needs at least one positive weight")
    return out


def _parse_levels(d, src) -> dict:
    if not isinstance(d, dict):
        raise schema.field_error(src, "glare_levels", "must be a table")
    schema.unknown_keys(d, DEFAULT_GLARE_LEVELS, src, prefix="glare_levels.")
    out = {k: schema.number(d, k, src, lo=0, default=float(v), name=f"glare_levels.{k}")
           for k, v in DEFAULT_GLARE_LEVELS.items()}
    for q in ("saturated_fraction", "glare_energy"):
        if out[f"moderate_{q}"] > out[f"high_{q}"]:
            raise schema.field_error(src, f"glare_levels.moderate_{q}",
                       f"= {out[f'moderate_{q}']} exceeds high_{q} = {out[f'high_{q}']}")
    return out


def load_recipe(path, check_scenes: bool = True) -> Recipe:
    """Read and validate a dataset recipe file (see the module docstring for the schema)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such recipe file")
    return parse_recipe(path.read_bytes(), str(path), path.parent, check_scenes=check_scenes)
