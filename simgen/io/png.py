"""PNG (8/16-bit) and JPEG I/O for encoded images and label maps, deterministic and atomic.

Arrays are ``H x W x 3`` RGB (or ``H x W`` single channel), uint8 or uint16. OpenCV writes the
files (no timestamps, so the same array gives the same bytes).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgen.errors import InputError
from simgen.io.atomic import write_bytes


def to_png_codes(code: np.ndarray, bits: int) -> np.ndarray:
    """Codes of ``bits`` bits -> PNG samples: uint8 for 8 bits, else scaled to full 16 bits
    (``round(code * 65535 / (2**bits - 1))``; invert with :func:`from_png_codes`)."""
    if bits == 8:
        return np.asarray(code, dtype=np.uint8)
    if bits == 16:
        return np.asarray(code, dtype=np.uint16)
    return np.rint(np.asarray(code, np.float64) * (65535.0 / (2**bits - 1))).astype(np.uint16)


def from_png_codes(samples: np.ndarray, bits: int) -> np.ndarray:
    if bits in (8, 16):
        return samples
    return np.rint(samples.astype(np.float64) * ((2**bits - 1) / 65535.0)).astype(np.uint16)


def write_png(path, image: np.ndarray) -> Path:
    """Write uint8/uint16 RGB (H x W x 3) or single-channel (H x W) PNG atomically."""
    import cv2

    path = Path(path)
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"{path}: PNG needs uint8 or uint16 data, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        img = img[:, :, ::-1]  # RGB -> OpenCV's BGR
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    elif img.ndim != 2:
        raise InputError(f"{path}: PNG needs H x W or H x W x 3, got {img.shape}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise InputError(f"{path}: PNG encoding failed")
    write_bytes(path, buf.tobytes())
    return path


def read_png(path) -> np.ndarray:
    """Read a PNG/JPEG as RGB (H x W x 3) or single channel (H x W), keeping the bit depth."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: unreadable or truncated image")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        img = img[:, :, ::-1]
    return np.ascontiguousarray(img)
