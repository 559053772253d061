"""Step 6 of spa: the output on the saturated set ``S`` (a choice the paper does not make).

The deconvolved output estimates the glare-free capture. Where the capture clipped, that
capture is clipped too (its radiance there was at least the clip level), so by default each
clipped channel of the output is limited to its clip level ``s_c``; without it, the substituted
source glare ``G * X_s`` deconvolves into values far above the clip level in pixels next to the
cores (tunnel frames: 20 % of the unsaturated pixels of a Bayer capture, whose interpolated
channels clip where no photosite did, were 1.3 decades too bright).

Per-channel clipping alone turns a coloured light's core white or into another hue: a red light
that clips in red and green but not in blue has a core ``(s_r, s_g, B)``, yellow, and a channel
that clips in fewer pixels can end up dominant. A light's colour is still measured in its
unsaturated *fringe* (its halo and housing, 2-6 px from the core). For a component of ``S``
(any channel clipped, 8-connected) that holds an estimated glare *source* in some channel or is
light-sized (at most ``COMPACT_PX`` pixels: a lamp whose halo is too faint to weigh is still a
lamp; Flare7K night photos: 5 of 40 coloured lights) and whose fringe is coloured (HSV
saturation ``(max - min) / max >= MIN_CHROMA``), each core pixel gets the smallest multiple
``t c`` of the fringe colour ``c`` (normalised to a maximum of 1) that is at least the capture
``Y`` in every channel, ``t = max_k Y_k / c_k`` (``Y_k = s_k`` where channel ``k`` clipped).
The radiance of a clipped pixel is at least its capture in every channel (the lower bound of
Alam et al.'s ``X_s``) and a lamp's core has its fringe's chromaticity (the halo is the lamp's
own light spread by the GSF, achromatic up to the channels' GSF differences); ``t c`` is the
least radiance with both properties. An unclipped channel of the core is raised to ``t c_k``
when the core is whiter than the fringe. Larger components without a source (clipped surfaces)
and achromatic lights keep the per-channel clip.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from deglare.methods.spa.sources import COMPACT_PX, _distance_near, _in_boxes, _Nearest

MIN_CHROMA = 0.25  # fringe HSV saturation from which a light counts as coloured
FRINGE_PX = (2.0, 6.0)  # the fringe: unsaturated pixels this far (px) from the component
CHROMA_FLOOR = 0.02  # smallest normalised fringe channel used (bounds t for a pure colour)


def output_on_s(out, img, mask, levels, source_px):
    """The output with step 6 applied (module docstring): ``out`` (H x W x C deconvolved),
    ``img`` the capture, ``mask`` its per-channel clipped pixels, ``levels`` the clip levels,
    ``source_px`` (H x W bool) the pixels of the components classed as sources in any channel.
    ``out`` is overwritten (it becomes the output). Returns ``(output, info)`` with ``info``
    the number of recoloured components and pixels."""
    # in place: ``out`` is the caller's fresh deconvolution
    res = np.minimum(out, levels[None, None, :], out=out, where=mask)
    info = {"recoloured_components": 0, "recoloured_px": 0}
    if img.shape[2] != 3 or not source_px.any():
        return res, info
    anyc = mask.any(axis=2)
    labels, n = ndimage.label(anyc, structure=np.ones((3, 3), bool))
    area = np.bincount(labels.ravel(), minlength=n + 1)
    hit = np.union1d(np.unique(labels[source_px & anyc]),
                     np.flatnonzero(area <= COMPACT_PX))
    hit = hit[hit > 0]
    if hit.size == 0:
        return res, info
    # the fringe: the distance to S on crops around it (exact up to FRINGE_PX[1])
    dist, boxes = _distance_near(anyc, FRINGE_PX[1])
    fy, fx = _in_boxes(boxes, anyc.shape[1],
                       lambda b: (dist[b] >= FRINGE_PX[0]) & (dist[b] <= FRINGE_PX[1]))
    qy, qx, _ = _Nearest(anyc, boxes)(fy, fx)
    fl = labels[qy, qx]
    fvals = img[fy, fx]
    counts = np.bincount(fl, minlength=n + 1)
    sums = np.stack([np.bincount(fl, weights=fvals[:, k], minlength=n + 1) for k in range(3)],
                    axis=1)
    boxes = ndimage.find_objects(labels)  # each component's bounding box: no full-frame scan
    for k in hit:
        if counts[k] == 0:
            continue
        f = sums[k] / counts[k]
        fmax = float(f.max())
        if not fmax > 0 or (fmax - float(f.min())) / fmax < MIN_CHROMA:
            continue
        c = np.maximum(f / fmax, CHROMA_FLOOR)
        box = boxes[k - 1]
        core = labels[box] == k
        sub = res[box]  # a view: writing it writes the output
        t = np.max(np.maximum(img[box][core], 0.0) / c[None, :], axis=1)
        sub[core] = t[:, None] * c[None, :]
        info["recoloured_components"] += 1
        info["recoloured_px"] += int(core.sum())
    return res, info
