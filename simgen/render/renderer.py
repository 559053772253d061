"""Mitsuba 3 rendering of the procedural scenes into light groups with exact labels.

``render_frame(recipe, frame_index, seed, width, height, spp)`` builds the scene description
(:mod:`simgen.render.scenes`), converts it into one Mitsuba scene and renders

* one linear radiance image per emitter **light group** (``glare``: headlamps, tunnel lamps,
  exit portal, street lamps; ``ambient``: every other light) with the ``path`` integrator, each
  group rendered with the other group's emitters switched off (radiance and sampling weight set
  to 0 through ``mi.traverse``; the geometry, and so every occluder and inter-reflection, is the
  same). Next-event estimation picks emitters by where the shading point is
  (``light_sampling``, default ``auto`` = ``spatial`` in the JIT variants: a grid of
  per-emitter selection probabilities with multi-jittered samples, :mod:`simgen.render.lights`;
  ``global`` = Mitsuba's ``path`` with its scene-wide choice by ``sampling_weight``). Light
  transport is linear in the emission, so ``glare + ambient`` is the fully lit scene
  and ``fr.mix({...})`` gives any intensity sweep without re-rendering. With a denoiser
  (``render.denoiser``, default ``auto`` = Intel Open Image Denoise when ``pyoidn`` imports) each
  group is the directly seen emission (``max_depth = 1``, never filtered, so sources keep their
  luminance) plus the denoised reflected light (``hide_emitters``), guided by the albedo and
  shading-normal AOVs (:mod:`simgen.render.denoise`; the glare group's direct / indirect apart);
* the ``uniform`` group, the uniform-light ground truth: the scene lit by a uniform radiance
  field ``L_fill`` (``render.uniform_fill_cd_m2``) with every light source off. A surface of
  diffuse reflectance ``rho`` in a uniform field reflects exactly ``rho * L_fill`` (the furnace
  identity of the rendering equation, e.g. Pharr, Jakob & Humphreys, *PBRT* 3rd ed., 13.8/14.5),
  so it is computed noise-free from Mitsuba's ``albedo`` AOV: ``uniform = albedo * L_fill``;
* in the spectral variant also the **multispectral radiance** of each rendered light group
  (``fr.bands[group]``, H x W x 41: the band values of :mod:`simgen.render.bands`, hats every
  10 nm over 380-780 nm, through Mitsuba's ``specfilm``; the same integrator, spp and
  emitter split as the RGB group; with a denoiser, the reflected light's bands guided by the
  denoised RGB, :func:`simgen.render.denoise.guide_bands`), from which a camera takes its
  channels by integrating its own curves over the true spectra (:meth:`simgen.camera.model.Camera.
  native_from_bands`); ``fr.mix_bands`` mixes them like ``fr.mix``. The ``uniform`` group has
  none (it is made from the RGB albedo);
* labels from a 1-ray-per-pixel-centre ``aov`` pass (stratified sampler without jitter, box
  filter): world position -> z-depth in metres (not ray distance) and shape index -> part ->
  16-bit instance id.

Units: linear Rec.709 RGB with ``Y`` in cd/m^2 (Mitsuba's RGB radiance numbers are used directly
as this scale: an area emitter of RGB radiance ``(v, v, v)`` renders with ``Y = v``).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from simgen.errors import InputError
from simgen.photometry import REC709_Y
from simgen.render import adaptive as AD
from simgen.render import bands as BD
from simgen.render import convert as CV
from simgen.render import denoise as DN
from simgen.render import lights as LS
from simgen.render.convert import build_mitsuba, emitter_params, make_opaque, make_sensor, part_of_key
from simgen.render.mix import mix_groups
from simgen.render.scenes import CLASS_IDS, CLASSES, SCENES, load_scene_recipe
from simgen.render.scenes import labels as LB
from simgen.render.scenes import spectra as SP
from simgen.render.scenes.model import SceneDescription

Y_WEIGHTS = np.array(REC709_Y, np.float32)
GROUPS = ("glare", "ambient", "uniform")
#: the path-traced light groups, whose samples per pixel ``group_spp_factor`` scales (the
#: ``uniform`` group is made from the albedo AOV, not traced)
TRACED_GROUPS = ("glare", "ambient")
MAX_SPP_FACTOR = 64.0


def _input_error(name: str, msg: str) -> InputError:
    return InputError(f"{name}: {msg}")


def check_spp_factor(value, where: str = "group_spp_factor", error=_input_error) -> dict:
    """``group_spp_factor`` validated: ``{group: factor}`` with groups from
    :data:`TRACED_GROUPS` and factors in (0, ``MAX_SPP_FACTOR``] (a missing group: 1). ``None``
    or ``{}``: every group at ``spp``. Raises ``error(name, message)`` (default
    :class:`InputError` ``"<name>: <message>"``) naming ``where`` or ``where.<group>``."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise error(where, f"must be a table of light group = factor (groups "
                           f"{', '.join(TRACED_GROUPS)}), got {value!r}")
    out = {}
    for g, f in value.items():
        if g not in TRACED_GROUPS:
            raise error(f"{where}.{g}", f"unknown light group (one of "
                                        f"{', '.join(TRACED_GROUPS)}; 'uniform' is not traced)")
        if (isinstance(f, bool) or not isinstance(f, (int, float, np.integer, np.floating))
                or not np.isfinite(f) or not 0.0 < float(f) <= MAX_SPP_FACTOR):
            raise error(f"{where}.{g}", f"must be a number in (0, {MAX_SPP_FACTOR:g}], "
                                        f"got {f!r}")
        out[str(g)] = float(f)
    return out


def group_spp(spp: int, factor: dict | None = None) -> dict:
    """Samples per pixel asked of each traced group: ``max(1, round(spp * factor[g]))`` (factor
    1 for a group not in ``factor``); ``all`` (every emitter in one render) takes the glare
    group's, as it carries the glare sources. The multi-jittered sampler may round a count up
    (to a product of two near-equal integers, e.g. 32 -> 35): ``meta["group_spp"]`` records
    the count each group's sampler took."""
    f = check_spp_factor(factor)
    out = {g: max(1, int(round(int(spp) * f.get(g, 1.0)))) for g in TRACED_GROUPS}
    out["all"] = out["glare"]
    return out


# ----------------------------------------------------------------------------------------------
# variants


def _has_backend(name: str) -> bool:
    try:
        import drjit as dr

        return bool(dr.has_backend(getattr(dr.JitBackend, name)))
    except Exception:  # noqa: BLE001 - any failure means: backend unusable
        return False


def select_variant(override: str | None = None, spectral: bool = False) -> str:
    """Mitsuba variant to render with: ``override`` if given (must be a compiled variant), else
    ``cuda_ad_rgb`` when a CUDA GPU is usable, else ``llvm_ad_rgb`` (needs libLLVM), else
    ``scalar_rgb`` with a warning (slow). ``spectral=True`` selects the ``*_spectral`` twin."""
    import mitsuba as mi

    if override:
        if override not in mi.variants():
            raise InputError(f"variant: unknown Mitsuba variant {override!r} "
                             f"(available: {', '.join(mi.variants())})")
        for prefix, backend, what in (("cuda", "CUDA", "a CUDA GPU"),
                                      ("llvm", "LLVM", "libLLVM")):
            if override.startswith(prefix) and not _has_backend(backend):
                raise InputError(f"variant: {override!r} needs {what}, which this machine "
                                 "lacks (leave the variant unset to choose automatically)")
        return override
    suffix = "spectral" if spectral else "rgb"
    if _has_backend("CUDA") and f"cuda_ad_{suffix}" in mi.variants():
        return f"cuda_ad_{suffix}"
    if _has_backend("LLVM") and f"llvm_ad_{suffix}" in mi.variants():
        return f"llvm_ad_{suffix}"
    warnings.warn(f"no CUDA GPU and no LLVM backend: rendering with scalar_{suffix}, which is "
                  "much slower (install libLLVM for llvm_ad_*)", RuntimeWarning, stacklevel=2)
    return f"scalar_{suffix}"


def _activate(variant: str):
    import mitsuba as mi

    if mi.variant() != variant:
        try:
            mi.set_variant(variant)
        except Exception as exc:  # noqa: BLE001
            raise InputError(f"variant: cannot switch Mitsuba to {variant!r} in this process "
                             f"(current: {mi.variant()}): {exc}") from None
    return mi


# ----------------------------------------------------------------------------------------------
# result


@dataclass
class RenderedFrame:
    """One rendered frame: light-group radiance images and exact labels (see docs/API.md).

    ``objects[i]["occlusion"]`` is ``1 - visible / unoccluded`` where ``visible`` is the
    object's pixel count in ``instance`` and ``unoccluded`` the pixel count of the object
    rasterised alone at the same pixel centres (both counted inside the image, so truncation
    by the image border is not occlusion); ``visibility`` is ``visible / unoccluded``.
    ``part_index`` / ``part_names`` give the scene part seen at each pixel centre (stuff such
    as road, lane markings, walls, lamps, colour-checker patches)."""

    groups: dict
    depth: np.ndarray
    instance: np.ndarray
    classes: dict
    instance_class: dict
    objects: list
    lanes: list
    intrinsics: np.ndarray
    extrinsics: np.ndarray
    meta: dict
    stereo: RenderedFrame | None = None
    part_index: np.ndarray | None = None  # HxW int32 index into part_names (-1: nothing hit)
    part_names: list = field(default_factory=list)
    bands: dict | None = None  # spectral variant: group -> H x W x N band values (float32)
    band_centres_nm: np.ndarray | None = None

    def mix(self, weights: dict) -> np.ndarray:
        """Linear mix ``sum_g w_g * groups[g]`` (float32 HxWx3 radiance, cd/m^2)."""
        return mix_groups(self.groups.__getitem__, list(self.groups), weights)

    def mix_bands(self, weights: dict) -> np.ndarray | None:
        """The multispectral counterpart of :meth:`mix` (None without bands); a group without
        bands (``uniform``) with a non-zero weight gives None too."""
        if not self.bands or any(w and g not in self.bands for g, w in weights.items()):
            return None
        return mix_groups(self.bands.__getitem__, list(self.bands),
                          {g: w for g, w in weights.items() if g in self.bands})

    def glare_scene(self, glare_weight: float = 1.0) -> np.ndarray:
        """The scene with every light on (glare sources scaled by ``glare_weight``)."""
        return self.mix({"glare": glare_weight, "ambient": 1.0})

    def uniform_ground_truth(self) -> np.ndarray:
        """The uniform-light ground truth (uniform fill, no glare sources)."""
        return self.groups["uniform"].astype(np.float32)


def _render_seed(seed: int, frame_index: int, salt: int, variant: str = "scalar"):
    """Sampler seed of one render. In JIT variants it is passed as an opaque ``UInt32``: a plain
    integer seed is baked into the kernel as a literal and would force an LLVM/CUDA compile for
    every frame."""
    s = int((int(seed) * 2654435761 + int(frame_index) * 40503 + salt * 9973) % (2**31 - 1))
    if variant.startswith("scalar"):
        return s
    import drjit as dr
    import mitsuba as mi

    return dr.opaque(mi.UInt32, s)


def _lum_stats(img: np.ndarray) -> dict:
    Y = img.astype(np.float64) @ Y_WEIGHTS.astype(np.float64)
    pos = Y[Y > 0]
    return {"min": float(Y.min()), "max": float(Y.max()), "mean": float(Y.mean()),
            "p01": float(np.percentile(Y, 1)), "p50": float(np.percentile(Y, 50)),
            "p99": float(np.percentile(Y, 99)),
            "min_nonzero": float(pos.min()) if pos.size else 0.0}


def _sources_meta(desc: SceneDescription) -> list:
    out = []
    for p in desc.parts:
        if p.emission is not None:
            out.append({"part": p.name, "source": p.emission.source, "group": p.emission.group,
                        "spd": p.emission.spd, "luminance_cd_m2": p.emission.luminance_cd_m2})
    for s in desc.spots:
        out.append({"part": s.name, "source": s.source, "group": s.group, "spd": s.spd,
                    "peak_intensity_cd": s.intensity_cd})
    for e in desc.envs:
        out.append({"part": e.name, "source": e.source, "group": e.group, "spd": e.spd,
                    "luminance_cd_m2": e.luminance_cd_m2})
    return out


# ----------------------------------------------------------------------------------------------
# rendering


def render_description(desc: SceneDescription, width: int, height: int, spp: int, seed: int,
                       frame_index: int, variant: str, groups_to_render=GROUPS,
                       denoiser: str | None = None,
                       light_sampling: str = "auto",
                       light_samples: int | None = None,
                       part_filter: bool = True,
                       adaptive_spp: float = 0.0,
                       group_spp_factor: dict | None = None,
                       glossy_selection: bool | None = None) -> RenderedFrame:
    """Render a built :class:`SceneDescription` (see module docstring). ``groups_to_render``
    may also contain ``"all"``: every emitter on in one render (used to check linearity).
    ``denoiser`` (default: ``desc.denoiser``) is ``"oidn"``, ``"none"`` or ``"auto"``
    (:mod:`simgen.render.denoise`); ``light_sampling`` is ``"spatial"``, ``"global"`` or
    ``"auto"`` (:mod:`simgen.render.lights`); ``light_samples`` (spatial only): next-event
    estimates per path vertex in every group (default: ``lights.LIGHT_SAMPLES`` per group);
    ``part_filter`` (with a denoiser): the label-aware illumination filter after it
    (:func:`simgen.render.denoise.part_filter`); ``adaptive_spp`` (llvm/cuda variants): the
    fraction of each group's ``spp`` spent on the tiles with the highest measured noise
    (:mod:`simgen.render.adaptive`; 0 = off, every pixel gets ``spp``);
    ``group_spp_factor`` (``{"glare": 3.0}``): a light group's samples per pixel, as a multiple
    of ``spp`` (:func:`group_spp`; default: every group at ``spp``): the samples go where the
    noise is (the demo's remaining render noise is the glare group's; README, "Render noise").
    Labels and the auxiliary and seen-emission passes do not depend on it. ``glossy_selection``
    (spatial only): the BSDF-weighted emitter choice at glossy vertices in every group (default:
    where the scene's ``desc.glossy_selection`` (recipe ``render.glossy_selection``) is on, the
    groups of ``lights.GLOSSY_SELECTION``)."""
    denoiser = DN.resolve(desc.denoiser if denoiser is None else denoiser)
    light_sampling = LS.resolve(light_sampling, variant)
    adaptive_spp = AD.check_fraction(adaptive_spp)
    if adaptive_spp > 0 and variant.startswith("scalar"):
        raise InputError("adaptive_spp: needs an llvm or cuda variant (set it to 0)")
    mi = _activate(variant)
    spectral = "spectral" in variant
    if (jit := not variant.startswith("scalar")):
        CV.collect_unreachable()
    t_start = time.perf_counter()
    scene, emitter_groups, keys = build_mitsuba(mi, desc, spectral)
    if jit:
        make_opaque(scene)
    t_build = time.perf_counter() - t_start
    cam = desc.camera
    K = cam.intrinsics(width, height)
    T = cam.extrinsics()
    H, W = int(height), int(width)
    timings = {"build_s": t_build}

    # labels: 1 ray through each pixel centre
    t0 = time.perf_counter()
    lab_sensor = make_sensor(mi, cam, W, H, 1, centre_sampling=True)
    if jit:
        make_opaque(lab_sensor)
    lab_int = mi.load_dict({"type": "aov", "aovs": "pos:position,sid:shape_index"})
    lab = np.array(mi.render(scene, sensor=lab_sensor, integrator=lab_int, spp=1, seed=0))
    reg = {}
    import drjit as dr

    key_index = {k: i for i, k in enumerate(keys)}
    for i, shape in enumerate(scene.shapes()):
        # the shape_index AOV holds the JIT registry id of the shape in JIT variants and its
        # 1-based position in scene.shapes() in scalar variants
        if variant.startswith("scalar"):
            rid = i + 1
        else:
            rid = int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape))[0])
        reg[rid] = key_index[keys[part_of_key(shape.id())]]
    sid = np.rint(lab[..., 3]).astype(np.int64)
    lut = np.full(max(reg) + 2 if reg else 2, -1, np.int64)
    for rid, pi in reg.items():
        lut[rid] = pi
    part_index = np.where(sid > 0, lut[np.clip(sid, 0, len(lut) - 1)], -1).astype(np.int32)
    hit = part_index >= 0
    pc = lab[..., :3].reshape(-1, 3).astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    depth = np.where(hit, pc[:, 2].reshape(H, W), np.inf).astype(np.float32)
    part_inst = np.array([p.instance_id for p in desc.parts] + [0], np.int64)
    instance = part_inst[part_index].astype(np.uint16)  # index -1 -> the trailing 0
    timings["labels_s"] = time.perf_counter() - t0

    # auxiliary images (primary rays only): albedo (the uniform truth, the denoiser's guide)
    # and the shading normal (the denoiser's second guide)
    t0 = time.perf_counter()
    aux_spp = int(max(16, int(spp)))  # primary rays only: cheap next to the path groups
    aux_int = mi.load_dict({"type": "aov", "aovs": "alb:albedo,nn:sh_normal"})
    aux_sensor = make_sensor(mi, cam, W, H, aux_spp, centre_sampling=False)
    if jit:
        make_opaque(aux_sensor)
    aux = np.array(mi.render(scene, sensor=aux_sensor, integrator=aux_int, spp=aux_spp,
                             seed=_render_seed(seed, frame_index, 7, variant)), dtype=np.float32)
    albedo = np.clip(aux[..., 0:3], 0.0, 1.0)
    normal = np.ascontiguousarray(aux[..., 3:6])
    timings["aux_s"] = time.perf_counter() - t0

    # light groups: directly seen emission (primary rays, no noise but the anti-aliasing at
    # emitter edges) + reflected light (the Monte Carlo part, optionally denoised)
    out = {}
    params = mi.traverse(scene)
    eparams = emitter_params(params, emitter_groups)
    sampler_type = LS.PATH_SAMPLER if light_sampling == "spatial" else "independent"
    # each traced group's samples per pixel, as its sampler takes them
    spp_of = {g: LS.sample_count(n, sampler_type)
              for g, n in group_spp(spp, group_spp_factor).items()}
    em_sensor = make_sensor(mi, cam, W, H, aux_spp, centre_sampling=False)
    if jit:
        make_opaque(em_sensor)
    film = BD.band_film(W, H) if spectral else None
    sensors = {}   # (kind, spp) -> sensor, shared by the groups that take the same spp

    def sensor_for(kind: str, n: int):
        if (kind, n) not in sensors:
            s = make_sensor(mi, cam, W, H, n, centre_sampling=False, sampler=sampler_type,
                            **({"film": film} if kind == "bands" else {}))
            if jit:
                make_opaque(s)
            sensors[kind, n] = s
        return sensors[kind, n]

    half_spp = ({g: AD.first_pass_spp(n, adaptive_spp) for g, n in spp_of.items()}
                if adaptive_spp > 0 else None)
    bands = {} if spectral else None
    if spectral:  # the seen emission's sensor with the band film
        band_em_sensor = make_sensor(mi, cam, W, H, aux_spp, centre_sampling=False, film=film)
        if jit:
            make_opaque(band_em_sensor)
    split = denoiser != "none"
    if light_sampling == "spatial":
        paths = {g: LS.integrator(mi, int(desc.max_depth), bool(split),
                                  LS.LIGHT_SAMPLES[g] if light_samples is None
                                  else int(light_samples),
                                  LS.GLOSSY_SELECTION[g] and bool(desc.glossy_selection)
                                  if glossy_selection is None else bool(glossy_selection),
                                  direct_aov=bool(split and DN.DIRECT_SPLIT[g] and not spectral
                                                  and not adaptive_spp))
                 for g in ("glare", "ambient", "all") if g in groups_to_render}
        if set(groups_to_render) & {"glare", "ambient", "all"}:
            # before any group is switched off: the table keeps every sampling weight
            ltable = LS.emitter_table(scene, desc, params)
            LS.build_grid(desc, ltable)
    else:
        path = mi.load_dict({"type": "path", "max_depth": int(desc.max_depth),
                             "hide_emitters": bool(split)})
        paths = {g: path for g in ("glare", "ambient", "all")}
    seen = mi.load_dict({"type": "path", "max_depth": 1, "hide_emitters": False})
    # an emitter of a group that is off gets radiance 0 and sampling weight 0; in spectral
    # variants a spectrum must keep some mass (its wavelength-sampling distribution is
    # normalised), so it is scaled by 1e-20 instead: a relative residual far below float32 noise
    off = 1e-20 if spectral else 0.0
    denoise_meta = {"method": denoiser, "guides": ["albedo", "sh_normal"] if split else [],
                    "emission_spp": aux_spp if split else None,
                    "part_filter": dict(DN.PART_FILTER) if split and part_filter else None,
                    "light_sampling": light_sampling,
                    "light_samples": ({g: paths[g].nl for g in paths}
                                      if light_sampling == "spatial" else None),
                    "glossy_selection": ({g: paths[g].glossy for g in paths}
                                         if light_sampling == "spatial" else None),
                    "direct_split": {g: bool(getattr(paths[g], "direct", False))
                                     for g in paths if g in groups_to_render},
                    "adaptive_spp": ({"fraction": adaptive_spp, "tile_px": AD.TILE,
                                      "first_pass_spp": 2 * AD.first_pass_spp(spp,
                                                                              adaptive_spp),
                                      "budget_samples": int(spp) * W * H,
                                      "group_first_pass_spp": {}, "group_budget_samples": {},
                                      "extra_samples": {}, "traced_samples": {}}
                                     if half_spp else None)}
    taken_spp = {}   # the samples per pixel each group's sampler took
    for gi, g in enumerate(("glare", "ambient", "all")):
        if g not in groups_to_render:
            continue
        t0 = time.perf_counter()
        on = [k for k, gg in emitter_groups.items() if gg == g or g == "all"]
        if not on:
            out[g] = np.zeros((H, W, 3), np.float32)
            if spectral:
                bands[g] = np.zeros((H, W, len(BD.BAND_CENTRES_NM)), np.float32)
            timings[f"{g}_s"] = 0.0
            taken_spp[g] = 0   # no emitter in the group: nothing traced
            continue
        for k, gg in emitter_groups.items():
            for pk, orig in eparams[k]:
                params[pk] = type(orig)(orig) if (gg == g or g == "all") else orig * off
                dr.make_opaque(params[pk])  # no recompilation when only the values change
        params.update()
        if light_sampling == "spatial":
            LS.set_lights(paths[g], mi, scene, ltable,
                          [g == "all" or emitter_groups[k] == g for k in ltable["keys"]])
        n_g, direct = spp_of[g], None   # direct: the direct light's channels (DN.DIRECT_SPLIT)
        main_sensor = sensor_for("rgb", n_g)
        taken_spp[g] = int(main_sensor.sampler().sample_count())
        if half_spp:
            h_g = half_spp[g]
            ab = [np.array(mi.render(scene, sensor=sensor_for("rgb", h_g), integrator=paths[g], spp=h_g,
                                     seed=_render_seed(seed, frame_index, gi + k, variant)),
                           dtype=np.float32)[..., :3] for k in (1, 21)]
            refl, _xp, used, traced = AD.refine(
                mi, scene, main_sensor, paths[g], ab[0], ab[1], n_g, adaptive_spp,
                lambda j, gi=gi: _render_seed(seed, frame_index, 1000 + 100 * gi + j,
                                              variant))
            am = denoise_meta["adaptive_spp"]
            am["extra_samples"][g] = used
            am["traced_samples"][g] = traced
            am["group_first_pass_spp"][g] = 2 * h_g
            am["group_budget_samples"][g] = n_g * W * H
        else:
            img = np.array(mi.render(scene, sensor=main_sensor, integrator=paths[g], spp=n_g,
                                     seed=_render_seed(seed, frame_index, gi + 1, variant)),
                           dtype=np.float32)
            refl, direct = img[..., :3], (img[..., 3:6] if img.shape[-1] >= 6 else None)
        if split:
            em = np.array(mi.render(scene, sensor=em_sensor, integrator=seen, spp=aux_spp,
                                    seed=_render_seed(seed, frame_index, gi + 11, variant)),
                          dtype=np.float32)[..., :3]
            refl = DN.denoise_reflected(refl, direct, albedo, normal, part_index, denoiser,
                                        [p.material.kind != "diffuse" for p in desc.parts], part_filter)
            out[g] = (em + refl).astype(np.float32)
        else:
            out[g] = refl
        if spectral:
            # (seed offsets: 1 / 21 the RGB passes, 11 / 31 the seen emission, 41 the bands)
            b = np.array(mi.render(scene, sensor=sensor_for("bands", n_g), integrator=paths[g],
                                   spp=n_g,
                                   seed=_render_seed(seed, frame_index, gi + 41, variant)),
                         dtype=np.float32)
            if split:  # guided by the denoised RGB's luminance; then the seen emission
                b = DN.guide_bands(b, refl @ Y_WEIGHTS, part_index)
                b += np.array(mi.render(scene, sensor=band_em_sensor, integrator=seen,
                                        spp=aux_spp,
                                        seed=_render_seed(seed, frame_index, gi + 31, variant)),
                              dtype=np.float32)
            bands[g] = b
        timings[f"{g}_s"] = time.perf_counter() - t0
    for k in emitter_groups:
        for pk, orig in eparams[k]:
            params[pk] = type(orig)(orig)
    params.update()
    if "uniform" in groups_to_render:
        out["uniform"] = (albedo * np.float32(desc.uniform_fill_cd_m2)).astype(np.float32)

    # objects: boxes of the visible mask, occlusion against the unoccluded rasterised object
    t0 = time.perf_counter()
    boxes = LB.boxes_from_instances(instance)
    inst_parts = {}
    for p in desc.parts:
        if p.instance_id:
            inst_parts.setdefault(p.instance_id, []).append(p)
    objects = []
    for iid, (bbox, area) in sorted(boxes.items()):
        inst = desc.instances[iid]
        parts = inst_parts[iid]
        verts = np.vstack([LB.to_camera(p.vertices, T) for p in parts])
        starts = np.cumsum([0] + [len(p.vertices) for p in parts])
        faces = np.vstack([p.faces + o for p, o in zip(parts, starts[:-1])])
        full = int(np.count_nonzero(LB.rasterize(verts, faces, K, W, H)))
        vis = min(1.0, area / full) if full else 1.0
        objects.append({
            "id": int(iid), "class": inst.cls, "category_id": CLASS_IDS[inst.cls],
            "track_id": int(inst.track_id), "bbox": bbox, "area": int(area),
            "occlusion": round(1.0 - vis, 6), "visibility": round(vis, 6),
            "unoccluded_area": full, "name": inst.name, "parent": int(inst.parent),
            "velocity_mps": list(inst.velocity_mps),
            "depth_m": float(np.min(depth[instance == iid])),
        })
    lanes = LB.lane_polylines(desc.lanes, K, T, depth)
    checker = None
    if desc.checker is not None:
        names = [p.name for p in desc.parts]
        patch_parts = [names.index(f"checker_patch_{i:02d}") for i in range(24)]
        checker = {"patches": LB.checker_patches(desc.checker, K, T, part_index, patch_parts),
                   "white_index": SP.CHECKER_WHITE_INDEX,
                   "grey_indices": list(SP.CHECKER_GREY_INDICES),
                   "source": "colour.SDS_COLOURCHECKERS['ColorChecker N Ohta'], D65, CIE 1931"}
    timings["objects_s"] = time.perf_counter() - t0

    meta = {
        "scene": desc.scene, "frame_index": int(frame_index), "seed": int(seed), "spp": int(spp),
        # the light groups' own samples per pixel (render_description's group_spp_factor):
        # the factors as given, and the count each group's sampler took (0: no emitters)
        "group_spp_factor": check_spp_factor(group_spp_factor),
        "group_spp": taken_spp,
        "variant": variant, "width": W, "height": H, "fps": float(desc.fps),
        "time_s": float(desc.time_s), "max_depth": int(desc.max_depth),
        "units": "linear Rec.709 RGB, Y = 0.2126 R + 0.7152 G + 0.0722 B in cd/m^2",
        "uniform_fill_cd_m2": float(desc.uniform_fill_cd_m2),
        "luminance_cd_m2": {g: _lum_stats(img) for g, img in out.items()},
        "glare_scene_luminance_cd_m2": (_lum_stats(out["glare"] + out["ambient"])
                                        if "glare" in out and "ambient" in out else None),
        "sources": _sources_meta(desc),
        "pixel_convention": "K: pixel centres at integer coordinates (OpenCV, top-left pixel "
                            "centre = (0, 0)); bbox: COCO [x, y, w, h] pixel-edge convention",
        "camera_frame": "OpenCV: x right, y down, z forward; world: x forward, y left, z up (m)",
        "camera_position_m": [float(x) for x in cam.position],
        "ego_velocity_mps": list(desc.ego_velocity_mps),
        "colour_checker": checker,
        "denoise": denoise_meta,
        "bands": None if not spectral else {
            "centres_nm": [float(c) for c in BD.BAND_CENTRES_NM], "film": "specfilm",
            "response": "triangles between neighbouring centres (simgen.render.bands)",
            "units": "int S w_j dl of Mitsuba spectral radiance S (int S ybar / int ybar = "
                     "cd/m^2)", "denoised": (f"guided by the denoised RGB per part and "
                                                f"{DN.BAND_TILE_PX} px tile "
                                                "(simgen.render.denoise.guide_bands)"
                                                if split else False),
            "groups": sorted(bands)},
        "render_seconds": timings,
        "scene_meta": desc.meta,
    }
    return RenderedFrame(
        groups=out, depth=depth, instance=instance, classes=dict(CLASSES),
        instance_class={int(i): CLASS_IDS[inst.cls] for i, inst in desc.instances.items()},
        objects=objects, lanes=lanes, intrinsics=K, extrinsics=T, meta=meta,
        part_index=part_index, part_names=[p.name for p in desc.parts], bands=bands,
        band_centres_nm=None if bands is None else np.array(BD.BAND_CENTRES_NM))


def render_frame(recipe, frame_index: int = 0, seed: int = 0, width: int = 480,
                 height: int = 270, spp: int = 64, variant: str | None = None,
                 stereo_baseline_m: float | None = None,
                 group_spp_factor: dict | None = None) -> RenderedFrame:
    """Render frame ``frame_index`` (time ``frame_index / camera.fps``) of the scene ``recipe``
    (a validated dict, a path or a scene name) with layout seed ``seed`` at ``width x height``
    and ``spp`` samples per pixel per light group (``group_spp_factor``, e.g. ``{"glare": 3}``:
    a group's spp as a multiple of ``spp``, :func:`group_spp`). ``stereo_baseline_m`` adds ``fr.stereo``, the
    right camera displaced by that baseline along the camera x axis (same seed and layout).
    The same arguments give bit-identical arrays."""
    recipe = load_scene_recipe(recipe)
    for name, val, lo in (("width", width, 8), ("height", height, 8), ("spp", spp, 1)):
        if not isinstance(val, (int, np.integer)) or val < lo:
            raise InputError(f"{name}: must be an integer >= {lo}, got {val!r}")
    if not isinstance(frame_index, (int, np.integer)) or frame_index < 0:
        raise InputError(f"frame_index: must be an integer >= 0, got {frame_index!r}")
    group_spp_factor = check_spp_factor(group_spp_factor)
    variant = variant or select_variant(spectral=recipe["render"]["spectral"])
    if recipe["render"]["spectral"] and "spectral" not in variant:
        raise InputError(f"variant: recipe asks for spectral rendering but variant is {variant!r}")
    build = SCENES[recipe["scene"]]
    desc = build(recipe, int(frame_index), int(seed))
    fr = render_description(desc, width, height, spp, seed, frame_index, variant,
                            group_spp_factor=group_spp_factor)
    fr.meta["recipe"] = recipe.get("_source", "")
    fr.meta["name"] = recipe["name"]
    if stereo_baseline_m is not None:
        if not (0.0 < float(stereo_baseline_m) < 10.0):
            raise InputError(f"stereo_baseline_m: must be in (0, 10) m, got {stereo_baseline_m}")
        desc_r = build(recipe, int(frame_index), int(seed), float(stereo_baseline_m))
        fr.stereo = render_description(desc_r, width, height, spp, seed, frame_index, variant,
                                       group_spp_factor=group_spp_factor)
        fr.meta["stereo_baseline_m"] = float(stereo_baseline_m)
        fr.stereo.meta["stereo_baseline_m"] = float(stereo_baseline_m)
        fr.stereo.meta["stereo_side"] = "right"
    return fr
