"""The data model of scoring: :class:`Labels` of a frame and :class:`Sample`, one capture to score.

A sample's encode / decode are the camera's own (:func:`simgen.camera.transfer.encode_codes`,
:func:`~simgen.camera.transfer.encode_dn`, :func:`~simgen.camera.transfer.decode_dn`), so a
linear-stage method's output is written the way the camera writes its captures.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from simgen.dataset.layout import CAPTURE_KINDS, GLARE_FREE_IDEAL

KINDS = CAPTURE_KINDS  # the dataset's capture kinds
# the noise-free glare-free reference (linear domain only; absent from older datasets)
IDEAL_KIND = GLARE_FREE_IDEAL
PEDESTRIAN_NAMES = ("pedestrian", "person", "people", "walker")
LIGHT_WORDS = ("light", "lamp", "headlamp", "headlight")  # class names containing these


@dataclass
class Labels:
    """Exact labels of one frame (left camera)."""

    objects: list  # [{"id", "track_id", "class_id", "bbox": [x, y, w, h]}]
    classes: dict  # {class_id(int): name}
    instance: np.ndarray | None = None  # H x W int
    depth_m: np.ndarray | None = None  # H x W, inf = no hit
    lanes: list = field(default_factory=list)  # [{"id", "points": [[x, y], ...]}]
    focal_px: float | None = None
    baseline_m: float | None = None

    def pedestrian_ids(self) -> set:
        return {int(k) for k, v in self.classes.items()
                if str(v).lower() in PEDESTRIAN_NAMES}

    def light_ids(self) -> set:
        return {int(k) for k, v in self.classes.items()
                if any(w in str(v).lower() for w in LIGHT_WORDS)}


@dataclass
class Sample:
    """One capture to score. ``load(domain, kind, view)`` returns an ``H x W x 3`` float array:
    ``domain`` "linear" (DN above black) or "encoded" ([0, 1]), ``kind`` in :data:`KINDS`
    (or :data:`IDEAL_KIND`, linear only),
    ``view`` "" (left) or "_right" (stereo). Missing data raises ``KeyError``."""

    frame_id: str
    sequence: str
    frame_index: int
    camera: str
    exposure_index: int
    exposure_ms: float
    exposure_stops: float | None
    tf: str
    tf_params: dict
    bits: int
    glare_level: str
    saturation_dn: float
    wb_gains: tuple = (1.0, 1.0, 1.0)
    linear_white_dn: tuple | None = None  # clip level of the linear capture per channel
    gsf: object = None
    labels: Labels | None = None
    stereo: bool = False
    load: Callable | None = None
    saturated_loader: Callable | None = None
    # the unclipped glare-free radiance in the capture's DN (H x W x 3, white balanced): the
    # renders through the camera profile; None when unknown (real photos, plain folders)
    true_radiance: Callable | None = None

    @property
    def linear_key(self):
        return (self.frame_id, self.camera, self.exposure_index)

    @property
    def linear_saturation(self) -> np.ndarray:
        """Clip level of the linear capture per channel (DN): ``linear_white_dn`` where the
        capture records it (white balance, then a white clip, then the CCM), else the
        saturation level times the white-balance gains."""
        if self.linear_white_dn is not None:
            return np.asarray(self.linear_white_dn, np.float64)
        return self.saturation_dn * np.asarray(self.wb_gains, np.float64)

    def saturated(self) -> np.ndarray:
        if self.saturated_loader is not None:
            return self.saturated_loader()
        lin = self.load("linear", "glare", "")
        lv = self.linear_saturation
        return (lin >= lv[None, None, :] * (1 - 1e-4)).any(axis=2)

    def encode(self, linear_dn: np.ndarray) -> np.ndarray:
        """Encoded values (float32 in [0, 1]) of a linear DN image as this sample's camera writes
        them: quantised codes, except for the linear TF (stored unquantised)."""
        from simgen.camera.transfer import dequantise, encode_codes, encode_dn

        lin = np.asarray(linear_dn, np.float64)
        if self.tf == "linear":
            enc = encode_dn(lin, self.saturation_dn, self.tf, **self.tf_params)
            return np.clip(enc, 0.0, 1.0).astype(np.float32)
        codes = encode_codes(lin, self.saturation_dn, self.tf, self.bits, **self.tf_params)
        return dequantise(codes, self.bits).astype(np.float32)

    def decode(self, encoded: np.ndarray) -> np.ndarray:
        """Linear DN (float32) of encoded values of this sample's camera."""
        from simgen.camera.transfer import decode_dn

        return decode_dn(encoded, self.saturation_dn, self.tf, **self.tf_params).astype(np.float32)
