"""The plan of a dataset: seeds, exposure sweeps and the glare-level rule.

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
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from simgen.dataset.layout import GLARE_LEVELS
from simgen.errors import InputError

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



def peak_dn_per_ms(camera, optical: np.ndarray) -> float:
    """Brightest noise-free raw sample per millisecond of exposure of an optical image.

    The mean raw sample of sensor channel ``k`` is ``sum_c M_kc(t) optical_c`` with ``M``
    proportional to the exposure time ``t`` (:meth:`simgen.camera.model.Camera.raw_response`;
    diagonal for the narrow-band model, one row for a mono sensor).
    """
    return float(np.max(camera.raw_mean(optical, 1.0)))
