"""The plan of a dataset: seeds, exposure sweeps and the glare-level rule.

Exposures. The *recommended exposure* is ``t_rec = min(t_scene, t_uniform)``:

* ``t_scene`` puts the ``SCENE_PERCENTILE`` (99th) percentile of the noise-free raw samples of
  the glare-free capture of the glare scene (``g = delta``), over the pixels that do not see a
  light source, at ``headroom`` times the saturation level: the camera is exposed for the lit
  scene content (road, walls, vehicles), as a percentile-metering auto-exposure would, and the
  sources themselves (luminaires, headlamps, the exit portal's sky; at most a few % of the pixels)
  are allowed to clip, which is the glare scenario. Source pixels: the pixels whose part is an
  emitter (``RenderedFrame.meta["sources"]``) or sees no surface (sky), grown by
  ``SOURCE_MARGIN_PX`` pixels for their anti-aliased edges (:func:`scene_exposure_mask`).
* ``t_uniform`` puts the brightest noise-free raw sample of the uniform-light ground truth at
  ``headroom`` times saturation, so the ground-truth capture never saturates at ``t_rec``.

(Before, ``t_rec`` was ``t_uniform`` alone: in the tunnel, whose lamp-lit walls are ~10x
brighter than the 10 cd/m^2 uniform fill, that clipped ~3/4 of the pixels.) The samples are
``k_c(t) * (L conv g)_c`` after the camera's optical effects (:func:`exposure_levels`). An
``auto`` sweep is the geometric series from ``t_lo`` (the glare scene's brightest sample at
``headroom`` of saturation: no saturation anywhere) to ``t_rec * 2**over_stops`` (heavy
saturation), ``count`` exposures, with ``t_rec`` inserted; exposures are rounded to 4
significant digits. Mean raw samples are exactly linear in exposure time, so one optical image
per scene and camera fixes the whole series.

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
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from simgen.dataset.layout import GLARE_LEVELS
from simgen.errors import InputError

#: the recommended exposure's metering (module docstring, 'Exposures')
SCENE_PERCENTILE = 99.0
SOURCE_MARGIN_PX = 2

DEFAULT_GLARE_LEVELS = {
    "moderate_saturated_fraction": 1e-4,
    "moderate_glare_energy": 0.05,
    "high_saturated_fraction": 5e-3,
    "high_glare_energy": 0.25,
}
# the rule in words (the manifest states it next to its thresholds)
GLARE_LEVEL_RULE = ("high if s >= high_saturated_fraction or E >= "
                    "high_glare_energy; moderate if s >= moderate_saturated_"
                    "fraction or E >= moderate_glare_energy; else low. s = "
                    "saturated pixel fraction of the glare capture; E = sum_U "
                    "max(glare - glare_free, 0) / sum_U glare_free over the "
                    "noise-free expected DN, U = pixels unsaturated in both")


def derive_seed(base: int, *keys) -> int:
    """A 31-bit seed from the dataset seed and a path of keys (sha256, platform independent)."""
    h = hashlib.sha256(repr((int(base),) + tuple(str(k) for k in keys)).encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def glare_level(saturated_fraction: float, glare_energy: float, thresholds: dict | None = None
                ) -> str:
    """The stated low/moderate/high rule (module docstring) on one capture's statistics."""
    low, moderate, high = GLARE_LEVELS
    t = dict(DEFAULT_GLARE_LEVELS, **(thresholds or {}))
    if (saturated_fraction >= t["high_saturated_fraction"]
            or glare_energy >= t["high_glare_energy"]):
        return high
    if (saturated_fraction >= t["moderate_saturated_fraction"]
            or glare_energy >= t["moderate_glare_energy"]):
        return moderate
    return low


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


def plan_exposures(spec: dict, peak_uniform: float, peak_glare: float, sat: float,
                   scene_level: float | None = None) -> tuple[list[float], float]:
    """``(exposures_ms, recommended_ms)`` of a sweep (module docstring, 'Exposures').

    ``peak_uniform`` / ``peak_glare``: the brightest raw sample per ms of the uniform-light truth
    and of the glare scene; ``scene_level``: the glare-free scene's ``SCENE_PERCENTILE`` raw
    sample per ms off the sources (None or <= 0: ``t_rec = t_uniform``, the rule for a frame
    without scene content)."""
    h = spec["headroom"]
    if peak_uniform <= 0:
        raise InputError("exposure planning: the uniform-light ground truth is black "
                         "(check [mix].uniform weights and the scene's uniform group)")
    t_rec = h * sat / peak_uniform
    if scene_level is not None and scene_level > 0:
        t_rec = min(t_rec, h * sat / scene_level)
    t_rec = round_sig(t_rec)
    if spec["mode"] == "ms":
        return list(spec["values"]), t_rec
    if spec["mode"] == "relative":
        return sorted({round_sig(t_rec * v) for v in spec["values"]}), t_rec
    t_hi = t_rec * 2.0 ** spec["over_stops"]
    t_lo = min(h * sat / peak_glare if peak_glare > 0 else t_rec, t_rec)
    series = np.geomspace(t_lo, t_hi, spec["count"]) if t_hi > t_lo else [t_rec]
    return sorted({round_sig(float(t)) for t in series} | {t_rec}), t_rec


def scene_exposure_mask(part_index: np.ndarray, part_names, source_parts,
                        margin_px: int = SOURCE_MARGIN_PX) -> np.ndarray:
    """HxW bool: the pixels ``t_scene`` meters on (module docstring): not a source part, not
    the sky (``part_index < 0``), and at least ``margin_px`` pixels (Chebyshev) from both."""
    names = list(part_names)
    src = np.array([n in set(source_parts) for n in names] + [True], bool)  # index -1: sky
    bad = src[np.asarray(part_index)]
    if margin_px > 0:
        grown = bad.copy()
        H, W = bad.shape
        pad = np.pad(bad, margin_px)
        for dy in range(2 * margin_px + 1):
            for dx in range(2 * margin_px + 1):
                grown |= pad[dy:dy + H, dx:dx + W]
        bad = grown
    return ~bad


def exposure_levels(camera, glare: np.ndarray, glare_free: np.ndarray, uniform: np.ndarray,
                    mask: np.ndarray | None) -> tuple[float, float, float | None]:
    """``(peak_uniform, peak_glare, scene_level)`` per ms for :func:`plan_exposures` from the
    optical images (after the camera's effects) of the uniform truth, the glare scene and its
    glare-free counterpart; ``mask`` (:func:`scene_exposure_mask`, None: no scene level) selects
    the pixels of the percentile."""
    level = None
    if mask is not None and np.any(mask):
        level = percentile_dn_per_ms(camera, glare_free, mask)
    return peak_dn_per_ms(camera, uniform), peak_dn_per_ms(camera, glare), level


def frame_exposure_levels(camera, fr, glare: np.ndarray, glare_free: np.ndarray,
                          uniform: np.ndarray) -> tuple[float, float, float | None]:
    """:func:`exposure_levels` of rendered frame ``fr`` (its left view): the metering mask from
    its part map and its ``meta["sources"]`` (None when the frame has no part map)."""
    mask = None
    if getattr(fr, "part_index", None) is not None:
        srcs = [s.get("part") for s in fr.meta.get("sources", [])]
        mask = scene_exposure_mask(fr.part_index, fr.part_names, srcs)
    return exposure_levels(camera, glare, glare_free, uniform, mask)


def percentile_dn_per_ms(camera, optical: np.ndarray, mask: np.ndarray,
                         q: float = SCENE_PERCENTILE) -> float:
    """The ``q``-th percentile over the ``mask`` pixels of their brightest channel's noise-free
    raw sample per millisecond (the channel that clips first)."""
    dn = camera.raw_mean(optical, 1.0).max(axis=2)
    return float(np.percentile(dn[np.asarray(mask, bool)], q))


def peak_dn_per_ms(camera, optical: np.ndarray) -> float:
    """Brightest noise-free raw sample per millisecond of exposure of an optical image.

    The mean raw sample of sensor channel ``k`` is ``sum_c M_kc(t) optical_c`` with ``M``
    proportional to the exposure time ``t`` (:meth:`simgen.camera.model.Camera.raw_response`;
    diagonal for the narrow-band model, one row for a mono sensor).
    """
    return float(np.max(camera.raw_mean(optical, 1.0)))
