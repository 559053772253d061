"""Photometric constants shared by the renderer, the camera model, calibration and the metrics.

``REC709_Y``: luminance weights of linear Rec.709 RGB, ``Y = 0.2126 R + 0.7152 G + 0.0722 B``
(ITU-R BT.709-6, item 3.2; the Y row of the RGB -> XYZ matrix for the Rec.709 primaries and D65).
"""

from __future__ import annotations

import numpy as np

REC709_Y = (0.2126, 0.7152, 0.0722)


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Luminance ``Y`` of a linear Rec.709 image (H x W x 3 -> H x W, float64); a single-channel
    image is returned as it is (H x W)."""
    a = np.asarray(rgb, np.float64)
    if a.ndim == 3 and a.shape[2] == 1:
        return a[:, :, 0]
    if a.ndim == 2:
        return a
    return a @ np.asarray(REC709_Y)
