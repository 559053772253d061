"""Hue of clipped coloured light sources: does a method keep a red or amber light's colour?

A light that clips in one or more channels has a *core* (its clipped pixels: the capture's
colour there is lost, only the clip levels are known) and an unsaturated *fringe* around it
(its own halo and the lamp housing: there the capture still records the light's colour). The
rule: after glare reduction, in the core, the fringe's dominant channel stays dominant
and the core's hue angle stays within :data:`MAX_HUE_DEG` of the fringe's.

Hue angle: the hexcone hue of HSV (Smith 1978, "Color gamut transform pairs", SIGGRAPH 78,
p. 12-19), in degrees ``[0, 360)``, of the mean linear RGB of a region. The fringe is the
capture's (the measurement), the core the method's output. A component counts as *coloured*
when its fringe's HSV saturation ``(max - min) / max`` is at least :data:`MIN_CHROMA`; white
lights have no hue to keep.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from simgen.errors import InputError

MAX_HUE_DEG = 20.0  # the rule's tolerance on the core's hue angle
MIN_CHROMA = 0.25  # HSV saturation of the fringe from which a light counts as coloured
FRINGE_PX = (2, 6)  # the fringe: unsaturated pixels this far (px, Euclidean) from the core


def hue_deg(rgb) -> float:
    """HSV hue (degrees, ``[0, 360)``) of one linear RGB triple; ``nan`` for a grey one."""
    r, g, b = (float(v) for v in np.asarray(rgb, np.float64)[:3])
    mx, mn = max(r, g, b), min(r, g, b)
    d = mx - mn
    if not d > 0:
        return float("nan")
    if mx == r:
        h = ((g - b) / d) % 6.0
    elif mx == g:
        h = (b - r) / d + 2.0
    else:
        h = (r - g) / d + 4.0
    return float(60.0 * h % 360.0)


def hue_difference(a: float, b: float) -> float:
    """Smallest absolute difference of two hue angles (degrees, ``[0, 180]``)."""
    d = abs(a - b) % 360.0
    return float(min(d, 360.0 - d))


@dataclass
class SourceHue:
    """One clipped component: its fringe (capture) and core (output) colour."""

    label: int
    area_px: int
    centroid_yx: tuple
    clipped_channels: tuple  # channels clipped somewhere in the core
    fringe_rgb: tuple
    core_rgb: tuple
    fringe_hue: float
    core_hue: float
    hue_error_deg: float
    fringe_dominant: int
    core_dominant: int

    @property
    def chroma(self) -> float:
        f = np.asarray(self.fringe_rgb)
        return float((f.max() - f.min()) / f.max()) if f.max() > 0 else 0.0

    @property
    def kept(self) -> bool:
        """The rule: dominant channel kept and hue within :data:`MAX_HUE_DEG`."""
        return (self.core_dominant == self.fringe_dominant
                and self.hue_error_deg <= MAX_HUE_DEG)


def source_hues(output, capture, levels, *, min_area: int = 1, min_chroma: float = MIN_CHROMA,
                fringe_px=FRINGE_PX) -> list[SourceHue]:
    """The coloured clipped components of ``capture`` (``H x W x 3`` linear, clipped at
    ``levels``: one number or one per channel) with their fringe hue (capture) and core hue
    (``output``, linear, same shape). Components: 8-connected pixels where any channel clips."""
    cap = np.asarray(capture, np.float64)
    out = np.asarray(output, np.float64)
    if cap.ndim != 3 or cap.shape[2] != 3 or out.shape != cap.shape:
        raise InputError(f"source_hues: need two H x W x 3 images of one shape, got {cap.shape} "
                         f"and {out.shape}")
    lv = np.broadcast_to(np.asarray(levels, np.float64), (3,))
    clipped = cap >= lv[None, None, :] * (1 - 1e-6)
    anyc = clipped.any(axis=2)
    labels, n = ndimage.label(anyc, structure=np.ones((3, 3), bool))
    if n == 0:
        return []
    # the fringe of each component: unclipped pixels at fringe distance from the nearest one
    dist, (iy, ix) = ndimage.distance_transform_edt(~anyc, return_indices=True)
    near = labels[iy, ix]
    fr = ~anyc & (dist >= fringe_px[0]) & (dist <= fringe_px[1])
    res = []
    for k in range(1, n + 1):
        core = labels == k
        area = int(core.sum())
        if area < min_area:
            continue
        fm = fr & (near == k)
        if not fm.any():
            continue
        f = cap[fm].mean(axis=0)
        c = out[core].mean(axis=0)
        if not f.max() > 0 or (f.max() - f.min()) / f.max() < min_chroma:
            continue
        fh, ch = hue_deg(f), hue_deg(c)
        err = hue_difference(fh, ch) if np.isfinite(ch) else 180.0
        yy, xx = np.nonzero(core)
        res.append(SourceHue(k, area, (float(yy.mean()), float(xx.mean())),
                             tuple(int(i) for i in np.flatnonzero(clipped[core].any(axis=0))),
                             tuple(float(v) for v in f), tuple(float(v) for v in c), fh, ch,
                             err, int(np.argmax(f)), int(np.argmax(c))))
    return res
