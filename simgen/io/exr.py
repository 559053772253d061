"""OpenEXR and NPY image I/O (linear float data), with atomic writes and clear errors.

Arrays are float32 ``H x W x C``. Channel layouts: ``R,G,B`` (C=3), ``Y`` (C=1, luminance)
or any named list (e.g. ``Z`` for depth). Files are written ZIP-compressed, scanline, FLOAT.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from simgen.errors import InputError, check_finite
from simgen.io.atomic import atomic_path

_RGB = ("R", "G", "B")
_FD_LOCK = threading.Lock()


def write_exr(path, image, channels=None, attributes: dict | None = None,
              half: bool = False) -> Path:
    """Write ``image`` (H x W or H x W x C) to ``path`` atomically.

    ``channels`` names the C channels; default ``R,G,B`` for C=3, ``Y`` for C=1.
    ``attributes`` (str -> str/float/int) go into the EXR header.
    """
    path = Path(path)
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3:
        raise InputError(f"{path}: image must be H x W or H x W x C, got shape {arr.shape}")
    c = arr.shape[2]
    if channels is None:
        channels = _RGB if c == 3 else ("Y",) if c == 1 else tuple(f"C{i}" for i in range(c))
    if len(channels) != c:
        raise InputError(f"{path}: {c} channels but {len(channels)} names {channels}")
    import OpenEXR

    dtype = np.float16 if half else np.float32
    chans = {name: np.ascontiguousarray(arr[:, :, i], dtype=dtype) for i, name in enumerate(channels)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (attributes or {}).items():
        header[str(k)] = v if isinstance(v, (int, float)) else str(v)
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, chans) as f:
            f.write(str(tmp))
    return path


def read_exr(path, channels=None) -> np.ndarray:
    """Read an EXR into float32 ``H x W x C``.

    Channel order: ``R,G,B`` when present, else ``Y``, else sorted names; ``channels`` picks
    explicit names. Raises :class:`InputError` naming the file for unreadable/truncated files.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    import OpenEXR

    try:
        with _captured_c_output():  # OpenEXR prints diagnostics to fds 1 and 2
            if not OpenEXR.isOpenExrFile(str(path)):
                raise InputError(f"{path}: not an OpenEXR file")
            with OpenEXR.File(str(path), separate_channels=True) as f:
                chans = {k: np.array(v.pixels) for k, v in f.channels().items()}
    except InputError:
        raise
    except Exception as exc:  # OpenEXR raises RuntimeError/OSError for truncated files
        raise InputError(f"{path}: unreadable or truncated EXR ({exc})") from None
    if not chans:
        raise InputError(f"{path}: EXR has no channels")
    if channels is None:
        if all(k in chans for k in _RGB):
            channels = _RGB
        elif "Y" in chans:
            channels = ("Y",)
        else:
            channels = tuple(sorted(chans))
    missing = [c for c in channels if c not in chans]
    if missing:
        raise InputError(f"{path}: missing channel(s) {missing}; has {sorted(chans)}")
    return np.stack([chans[c].astype(np.float32) for c in channels], axis=-1)


def exr_channel_names(path) -> list[str]:
    """The channel names of an EXR file (sorted), from its header."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    import OpenEXR

    try:
        with _captured_c_output(), OpenEXR.File(str(path), header_only=True) as f:
            return sorted(str(c.name) for c in f.header()["channels"])
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - unreadable header
        raise InputError(f"{path}: unreadable EXR header ({exc})") from None


@contextlib.contextmanager
def _captured_c_output():
    """Send file descriptors 1 and 2 to a temporary file for the duration: the OpenEXR library
    prints diagnostics about corrupt files there (C stdio, std::cout, and through the bindings
    Python's own ``sys.stdout``), which would surround our one-line error and corrupt ``--json``
    output. The text is discarded: the exception raised by the bindings carries the reason.

    Python's ``sys.stdout``/``sys.stderr`` are flushed before the redirection (so earlier output
    reaches the real streams) and again before the descriptors are restored (so text written
    during the block goes to the temporary file, not to the real stdout later): without the
    second flush a block-buffered ``sys.stdout`` (a pipe, ``PYTHONUNBUFFERED`` unset) holds the
    library's warning until exit."""
    with _FD_LOCK:  # descriptors are process-wide: one redirection at a time
        try:
            saved = [os.dup(1), os.dup(2)]
        except OSError:  # no descriptors to redirect
            yield
            return
        _flush_python_streams()
        try:
            with tempfile.TemporaryFile() as tmp:
                os.dup2(tmp.fileno(), 1)
                os.dup2(tmp.fileno(), 2)
                try:
                    yield
                finally:
                    _flush_python_streams()  # Python's buffers into the temp file
                    with contextlib.suppress(Exception):  # C stdio buffers into the temp file
                        import ctypes

                        ctypes.CDLL(None).fflush(None)
                    os.dup2(saved[0], 1)
                    os.dup2(saved[1], 2)
        finally:
            for fd in saved:
                os.close(fd)


def _flush_python_streams() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()


def exr_attributes(path) -> dict:
    """Header attributes of an EXR file (plain Python values where possible)."""
    import OpenEXR

    with OpenEXR.File(str(path), header_only=True) as f:
        return dict(f.header())


def read_image_linear(path) -> np.ndarray:
    """Read a linear image from EXR or NPY as float32 H x W x C."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".exr":
        return read_exr(path)
    if suffix == ".npy":
        if not path.is_file():
            raise InputError(f"{path}: no such file")
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise InputError(f"{path}: unreadable NPY ({exc})") from None
        if arr.ndim == 2:
            arr = arr[:, :, None]
        if arr.ndim != 3:
            raise InputError(f"{path}: array must be H x W or H x W x C, got shape {arr.shape}")
        return arr.astype(np.float32)
    raise InputError(f"{path}: unsupported linear image type {suffix!r} (use .exr or .npy)")


def write_npy(path, array) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, np.asarray(array))
    return path


def validate_radiance(image: np.ndarray, source="radiance", channels: int | None = 3) -> np.ndarray:
    """Check a radiance map: finite, non-negative, with the expected channel count."""
    if image.ndim != 3:
        raise InputError(f"{source}: expected H x W x C, got shape {image.shape}")
    if channels is not None and image.shape[2] != channels:
        raise InputError(f"{source}: expected {channels} channels, got {image.shape[2]}")
    check_finite(image, source)
    if (image < 0).any():
        y, x, c = np.argwhere(image < 0)[0]
        raise InputError(f"{source}: negative radiance {image[y, x, c]} at pixel (y={y}, x={x}, c={c})")
    return image
