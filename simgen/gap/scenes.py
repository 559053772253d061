"""The scenes of ``simgen gap validate``: the analytic night scene and rendered frames.

A validation trial needs a scene radiance (what the camera saw, linear Rec.709 cd/m^2) and an
exposure. Scenes:

* ``analytic``: :func:`simgen.render.analytic.night_scene` at the trial's size, a new seed per
  trial, exposed ``ANALYTIC_EXPOSURES_MS`` (20, 30 or 45 ms);
* ``tunnel`` and ``night_road``: frames rendered with Mitsuba (:func:`simgen.render.renderer.
  render_frame`, the scene recipes of ``scenes/``), the glare scene (every light on). Without a
  dataset they are rendered once per process at validation start (:func:`builtin_frames`,
  cached: ``RENDER_SIZE`` 176x99, ``RENDER_SPP`` 16 samples per pixel with the denoiser,
  layout seeds ``RENDER_SEEDS``; about 4 s per frame on one core). With ``--dataset DIR`` they
  are the frames of a generated dataset (:func:`dataset_frames`, read only through
  :class:`simgen.dataset.reader.Dataset`: each frame's light groups mixed with the dataset's
  ``mix.glare`` weights, exactly what its glare captures saw), binned to about the same size
  (an integer factor, area mean: pixel integration).

A rendered frame's *recommended exposure* ``t_rec`` is the dataset generator's
(:mod:`simgen.dataset.plan`, 'Exposures': the 99th percentile of the lit scene off the sources at
half of saturation, capped by the uniform-light truth); a dataset frame takes it from its capture
records of the validated camera. A trial takes a random crop of the trial size
(:data:`simgen.gap.validation.SIZES`; a smaller frame whole), mirrored left-right at random
(a mirrored scene is as physical as the scene), exposed ``t_rec`` times one of
``RENDERED_EXPOSURE_FACTORS`` (1, 2 or 4: at ``t_rec`` the luminaires and headlamps clip, as at
night).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgen.errors import InputError

SCENE_NAMES = ("analytic", "tunnel", "night_road")
RENDERED = ("tunnel", "night_road")
ANALYTIC_EXPOSURES_MS = (20.0, 30.0, 45.0)
RENDER_SIZE = (176, 99)  # W x H of the built-in renders (16:9), cropped per trial
RENDER_SPP = 16
RENDER_SEEDS = (0, 1)  # layout seeds of the built-in renders, frame 0 each
RENDERED_EXPOSURE_FACTORS = (1.0, 2.0, 4.0)
MIN_SIZE = 32


@dataclass(frozen=True)
class SceneFrame:
    """One rendered frame for the validation: ``radiance`` (H x W x 3 float32), its recommended
    exposure ``t_rec_ms`` for the validated camera, and where it came from."""

    scene: str
    radiance: np.ndarray
    t_rec_ms: float
    source: str


def recommended_exposure_ms(profile, fr) -> float:
    """``t_rec`` of rendered frame ``fr`` (a :class:`~simgen.render.renderer.RenderedFrame`)
    through ``profile`` without effects, by the dataset generator's rule
    (:func:`simgen.dataset.plan.plan_exposures`)."""
    from simgen.camera.model import Camera
    from simgen.dataset.plan import frame_exposure_levels, plan_exposures
    from simgen.dataset.recipe import DEFAULT_EXPOSURE

    cam = Camera(profile, effects=[])
    scene = fr.glare_scene()
    og = cam.optical_image(scene)
    of = cam.optical_image(scene, glare_free=True)
    ou = cam.optical_image(fr.uniform_ground_truth())
    pu, pg, level = frame_exposure_levels(cam, fr, og, of, ou)
    _, t = plan_exposures(dict(DEFAULT_EXPOSURE), pu, pg, float(profile.sensor.saturation_dn),
                          scene_level=level)
    return float(t)


@functools.lru_cache(maxsize=8)
def _render(scene: str, seed: int, width: int, height: int, spp: int):
    from simgen.render.renderer import render_frame

    return render_frame(scene, 0, seed=seed, width=width, height=height, spp=spp)


def builtin_frames(profile, scene: str) -> list[SceneFrame]:
    """The built-in renders of ``scene`` (module docstring); rendered once per process."""
    if scene not in RENDERED:
        raise InputError(f"gap validate: no rendered scene {scene!r} (one of {RENDERED})")
    W, H = RENDER_SIZE
    out = []
    for seed in RENDER_SEEDS:
        fr = _render(scene, seed, W, H, RENDER_SPP)
        out.append(SceneFrame(scene, fr.glare_scene().astype(np.float32),
                              recommended_exposure_ms(profile, fr),
                              f"render {scene} seed {seed} frame 0 {W}x{H} {RENDER_SPP} spp"))
    return out


def bin_factor(width: int, height: int) -> int:
    """Integer binning that brings a ``width x height`` frame to about ``RENDER_SIZE``
    (never below it, so a trial crop fits)."""
    return max(1, min(width // RENDER_SIZE[0], height // RENDER_SIZE[1]))


def _bin(img: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return img
    H, W = img.shape[0] // k * k, img.shape[1] // k * k
    return img[:H, :W].reshape(H // k, k, W // k, k, -1).mean(axis=(1, 3))


def dataset_frames(root, profile) -> dict[str, list[SceneFrame]]:
    """The frames of the generated dataset ``root`` by scene (module docstring). Errors name
    the dataset: not a dataset, no capture of the validated camera, no rendered scene."""
    from simgen.dataset.reader import Dataset, is_dataset

    if not Path(root).is_dir() or not is_dataset(root):
        raise InputError(f"--dataset {root}: not a generated dataset (no manifest)")
    ds = Dataset(root)
    weights = ds.manifest["recipe"]["mix"]["glare"]
    out: dict[str, list[SceneFrame]] = {}
    for f in ds.frames:
        caps = f.captures(camera=profile.id)
        if not caps:
            raise InputError(f"--dataset {root}: frame {f.id} has no capture of camera "
                             f"{profile.id!r} (its recommended exposure is the trial's); "
                             f"cameras: {', '.join(ds.cameras) or 'none'}")
        t_rec = caps[0].record.get("recommended_exposure_ms")
        if not (isinstance(t_rec, (int, float)) and t_rec > 0):
            raise InputError(f"--dataset {root}: frame {f.id}: capture record without a "
                             f"positive recommended_exposure_ms ({t_rec!r})")
        rad = f.mix(weights)
        k = bin_factor(rad.shape[1], rad.shape[0])
        if rad.shape[1] < MIN_SIZE or rad.shape[0] < MIN_SIZE:
            raise InputError(f"--dataset {root}: frame {f.id} is {rad.shape[1]}x"
                             f"{rad.shape[0]}; the validation needs at least "
                             f"{MIN_SIZE}x{MIN_SIZE}")
        out.setdefault(f.scene, []).append(SceneFrame(
            f.scene, _bin(rad.astype(np.float64), k).astype(np.float32), float(t_rec),
            f"dataset {root} frame {f.id} binned {k}x{k}"))
    if not out:
        raise InputError(f"--dataset {root}: no frames")
    return out


def scene_frames(profile, scenes, dataset=None) -> dict[str, list[SceneFrame] | None]:
    """``{scene: frames}`` for the validated ``scenes`` (``None`` for ``analytic``): the
    dataset's frames when ``dataset`` is given (its scenes; ``scenes`` restricts them), else
    the built-in renders."""
    out: dict[str, list[SceneFrame] | None] = {}
    ds = dataset_frames(dataset, profile) if dataset is not None else None
    for s in scenes:
        if s == "analytic":
            out[s] = None
        elif ds is not None:
            if s not in ds:
                raise InputError(f"--dataset {dataset}: no frame of scene {s!r} (has "
                                 f"{', '.join(sorted(ds))})")
            out[s] = ds[s]
        elif s in RENDERED:
            out[s] = builtin_frames(profile, s)
        else:
            raise InputError(f"gap validate: unknown scene {s!r} (one of "
                             f"{', '.join(SCENE_NAMES)})")
    return out


def draw_scene(frames: list[SceneFrame] | None, size: tuple[int, int],
               rng: np.random.Generator) -> tuple[np.ndarray, float, str]:
    """``(radiance, exposure_ms, source)`` of one trial (module docstring)."""
    from simgen.render.analytic import night_scene

    W, H = size
    if frames is None:
        T = float(ANALYTIC_EXPOSURES_MS[int(rng.integers(len(ANALYTIC_EXPOSURES_MS)))])
        seed = int(rng.integers(1 << 30))
        return night_scene(W, H, seed=seed), T, f"analytic seed {seed}"
    fr = frames[int(rng.integers(len(frames)))]
    h, w = fr.radiance.shape[:2]
    W, H = min(W, w), min(H, h)  # a smaller frame is taken whole
    y0, x0 = int(rng.integers(h - H + 1)), int(rng.integers(w - W + 1))
    rad = fr.radiance[y0:y0 + H, x0:x0 + W]
    flip = bool(rng.integers(2))
    if flip:
        rad = rad[:, ::-1]
    f = float(RENDERED_EXPOSURE_FACTORS[int(rng.integers(len(RENDERED_EXPOSURE_FACTORS)))])
    src = f"{fr.source}, crop at ({x0}, {y0}){', mirrored' if flip else ''}, {f:g} x t_rec"
    return np.ascontiguousarray(rad, dtype=np.float64), f * fr.t_rec_ms, src
