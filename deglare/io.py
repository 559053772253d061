"""Image I/O for ``deglare apply``: linear EXR/NPY and encoded PNG/JPEG, with saturation detection.

* Linear inputs (``.exr``, ``.npy``) hold radiance-proportional data (e.g. DN after black-level
  subtraction, as :attr:`simgen.camera.model.CameraCapture.linear`). Saturation is detected per channel as
  the most frequent value among the bright samples (clipped samples share the full-well value
  times the white-balance gain; demosaicking may overshoot above it), held by at least
  ``max(4, 1e-5 N)`` pixels; otherwise the channel never clipped (``inf``).
* Encoded inputs (``.png`` 8/16 bit, ``.jpg``/``.jpeg`` 8 bit) are linearised with a transfer
  function of :mod:`simgen.camera.transfer` (``--tf``, default ``srgb`` for photos): the linear values are
  normalised to [0, 1] by the clip level (DESIGN.md: ``V = DN / saturation_dn``), so the top code
  decodes to 1. A pixel at the top code (JPEG: within 3 codes of it, for compression ringing) is
  clipped; saturation is reported as detected when at least ``max(4, 1e-5 N)`` pixels are.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from simgen.errors import InputError, check_finite
from simgen.io.atomic import atomic_path
from simgen.io.png import read_png

LINEAR_SUFFIXES = (".exr", ".npy")
ENCODED_SUFFIXES = (".png", ".jpg", ".jpeg")
JPEG_TOL_CODES = 3


@dataclass
class ImageInfo:
    path: str
    kind: str  # "linear" | "encoded"
    format: str  # exr | npy | png | jpeg
    bits: int | None = None  # encoded code depth
    tf: str | None = None  # transfer function used to linearise (encoded)
    channels: int = 3
    saturation: list = field(default_factory=list)  # per channel, linear units (inf: none)
    saturation_source: str = "none"  # "given" | "detected" | "none"
    saturated_fraction: float = 0.0  # of pixels with any channel clipped
    encoded: np.ndarray | None = field(default=None, repr=False)  # [0, 1] values (encoded)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("encoded")
        d["saturation"] = [None if not np.isfinite(v) else float(v) for v in self.saturation]
        return d


def image_kind(path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix in LINEAR_SUFFIXES:
        return "linear"
    if suffix in ENCODED_SUFFIXES:
        return "encoded"
    raise InputError(f"{path}: unsupported image type {suffix!r} (use .exr/.npy for linear, "
                     ".png/.jpg for encoded)")


def _min_count(n_pixels: int) -> int:
    return max(4, int(np.ceil(1e-5 * n_pixels)))


def detect_saturation_linear(img: np.ndarray) -> np.ndarray:
    """Per-channel clip level of linear data, ``inf`` where the channel never clipped.

    Clipped samples share one value (the full well or ADC top times the channel's white-balance
    gain), while demosaicking can overshoot above it: the level is the most frequent value among
    the samples above half the channel maximum, when at least ``max(4, 1e-5 N)`` samples hold it.
    """
    H, W, C = img.shape
    out = np.full(C, np.inf)
    for c in range(C):
        v = img[:, :, c].ravel()
        m = float(v.max())
        if m <= 0:
            continue
        top = v[v >= 0.5 * m]
        vals, counts = np.unique(top, return_counts=True)
        j = int(np.argmax(counts))
        if counts[j] >= _min_count(H * W):
            out[c] = float(vals[j]) * (1.0 - 1e-5)
    return out


def _read_encoded(path: Path):
    raw = read_png(path)  # RGB order, alpha dropped, one-line error on a bad file
    if raw.dtype == np.uint8:
        bits = 8
    elif raw.dtype == np.uint16:
        bits = 16
    else:
        raise InputError(f"{path}: unsupported sample type {raw.dtype} (8 or 16 bit)")
    if raw.ndim == 2:
        raw = raw[:, :, None]
    return raw, bits


def read_image(path, tf: str | None = None, saturation=None) -> tuple[np.ndarray, ImageInfo]:
    """Read ``path`` as linear ``H x W x C`` float32 plus :class:`ImageInfo`.

    ``saturation``: given clip level(s) in the linear units of the result (None: detected).
    """
    from simgen.io.exr import read_image_linear

    path = Path(path)
    kind = image_kind(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if kind == "linear":
        img = read_image_linear(path)
        info = ImageInfo(str(path), "linear", path.suffix.lower().lstrip("."),
                         channels=img.shape[2])
        check_finite(img, path)
        detected = detect_saturation_linear(img)
    else:
        from simgen.camera.transfer import decode, decode_dn, dequantise

        codes, bits = _read_encoded(path)
        tf = tf or "srgb"
        enc = dequantise(codes, bits)
        img = decode_dn(enc, 1.0, tf).astype(np.float32)
        fmt = "png" if path.suffix.lower() == ".png" else "jpeg"
        info = ImageInfo(str(path), "encoded", fmt, bits, tf, img.shape[2],
                         encoded=enc.astype(np.float32))
        check_finite(img, path)
        top = 2 ** bits - 1
        tol = JPEG_TOL_CODES * (top // 255) if fmt == "jpeg" else 0
        level = float(decode(np.array([(top - tol) / top]), tf)[0])
        clipped = codes >= top - tol
        detected = np.where(clipped.reshape(-1, img.shape[2]).sum(axis=0) >=
                            _min_count(codes.shape[0] * codes.shape[1]), level, np.inf)
    C = img.shape[2]
    if saturation is not None:
        s = np.atleast_1d(np.asarray(saturation, dtype=np.float64))
        if s.size not in (1, C) or np.any(np.isnan(s)) or np.any(s <= 0):
            raise InputError(f"--saturation {saturation!r}: need one level > 0 or {C} levels")
        info.saturation = np.broadcast_to(s, (C,)).astype(float).tolist()
        info.saturation_source = "given"
    else:
        info.saturation = detected.astype(float).tolist()
        info.saturation_source = "detected" if np.isfinite(detected).any() else "none"
    lv = np.asarray(info.saturation)
    info.saturated_fraction = float((img >= lv[None, None, :] * (1 - 1e-6)).any(axis=2).mean())
    return img, info


def write_encoded(path, encoded: np.ndarray, bits: int = 8, jpeg_quality: int = 95) -> Path:
    """Quantise ``encoded`` (H x W x C in [0, 1]) and write PNG (8/16 bit) or JPEG atomically."""
    import cv2

    from simgen.camera.transfer import quantise

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in ENCODED_SUFFIXES:
        raise InputError(f"{path}: not an encoded image type (.png, .jpg)")
    if suffix != ".png":
        bits = 8
    codes = quantise(encoded, bits)
    if codes.shape[2] == 3:
        codes = codes[:, :, ::-1]
    codes = np.ascontiguousarray(codes if codes.shape[2] != 1 else codes[:, :, 0])
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if suffix != ".png" else []
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), codes, params):
            raise InputError(f"{path}: could not write image")
    return path


def write_linear(path, linear: np.ndarray, attributes: dict | None = None) -> Path:
    from simgen.io.exr import write_exr, write_npy

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".exr":
        return write_exr(path, linear.astype(np.float32), attributes=attributes)
    if suffix == ".npy":
        return write_npy(path, linear.astype(np.float32))
    raise InputError(f"{path}: not a linear image type (.exr, .npy)")
