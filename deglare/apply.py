"""Run one glare-reduction method on image files (the library behind ``deglare apply``).

An INPUT is a linear EXR/NPY (radiance-proportional, e.g. DN) or an encoded PNG/JPEG, linearised
with ``tf`` (default ``srgb``); the OUTPUT has the same form. The method runs at its stage through
:func:`deglare.methods.dispatch.run_stage`: linear-stage methods on the linear data (with the
clip level as ``saturation``), encoded-stage methods on the encoded data (for a linear INPUT:
normalised by the clip level and encoded with ``tf_encode``, default ``gamma``, then decoded
back). Bad input raises :class:`simgen.errors.InputError` and writes nothing.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from deglare.io import (
    ENCODED_SUFFIXES,
    LINEAR_SUFFIXES,
    image_kind,
    read_image,
    write_encoded,
    write_linear,
)
from deglare.methods.dispatch import StageInput, run_stage
from simgen.errors import InputError


def _stage_input(method, img: np.ndarray, info, tf_encode: str) -> StageInput:
    """How ``img`` (read as ``info``) is presented to ``method``'s stage."""
    from simgen.camera.transfer import decode_dn, encode_dn

    levels = np.asarray(info.saturation, dtype=np.float64)
    sat_arg = None if not np.isfinite(levels).any() else levels
    if method.stage == "linear" or info.kind == "encoded":
        # linear stage: img itself; an encoded INPUT: its encoded values, decoded with its TF
        return StageInput(linear=lambda: img, encoded=lambda: info.encoded,
                          decode=lambda out: decode_dn(out, 1.0, info.tf).astype(np.float32),
                          saturation=sat_arg, encoded_saturation=None, clip_encoded=False)
    finite = levels[np.isfinite(levels)]
    scale = float(finite.min()) if finite.size else max(float(img.max()), 1e-30)
    return StageInput(linear=lambda: img, encoded=lambda: encode_dn(img, scale, tf_encode),
                      decode=lambda out: decode_dn(out, scale, tf_encode).astype(np.float32),
                      saturation=sat_arg, encoded_saturation=None, clip_encoded=False)


def apply_method(method, img: np.ndarray, info, gsf, tf_encode: str, params: dict) -> np.ndarray:
    """Run ``method`` (a :class:`deglare.methods.Method`) in its stage on ``img`` (read as
    :class:`deglare.io.ImageInfo` ``info``); returns the linear result (units of ``img``)."""
    try:
        lin, _ = run_stage(method, method.stage, _stage_input(method, img, info, tf_encode), gsf,
                           params)
        return lin
    except TypeError as exc:  # unknown keyword parameter
        raise InputError(f"method {method.name!r}: {exc}") from None


def apply_file(src, dst, method, gsf=None, params: dict | None = None, *, tf: str | None = None,
               saturation=None, gsf_source: str | None = None) -> dict:
    """Apply ``method`` to one file ``src``, writing ``dst`` (same form); returns the report row
    (raises InputError, writes nothing on failure).

    ``tf``: linearises an encoded ``src`` (default ``srgb``) and encodes a linear one for an
    encoded-stage method (default ``gamma``); ``saturation``: the linear clip level, one value or
    one per channel (default: detected); ``gsf_source``: where ``gsf`` came from, for the row.
    """
    params = params or {}
    t0 = time.perf_counter()
    in_kind, out_kind = image_kind(src), image_kind(dst)
    if in_kind != out_kind:
        raise InputError(f"{dst}: OUTPUT must have the same form as INPUT ({in_kind})")
    img, info = read_image(src, tf=tf if in_kind == "encoded" else None, saturation=saturation)
    levels = np.asarray(info.saturation)
    if (img >= levels[None, None, :] * (1 - 1e-6)).all():
        raise InputError(f"{src}: every pixel is saturated; nothing to reduce glare in")
    tf_encode = tf or "gamma"
    out = apply_method(method, img, info, gsf, tf_encode, params)
    if out.shape != img.shape:
        raise InputError(f"method {method.name!r} returned shape {out.shape}, expected "
                         f"{img.shape}")
    if not np.all(np.isfinite(out)):
        raise InputError(f"method {method.name!r} produced non-finite values; nothing written")
    if out_kind == "linear":
        write_linear(dst, out, {"deglare_method": method.name, "deglare_input": Path(src).name})
    else:
        from simgen.camera.transfer import encode_dn

        write_encoded(dst, encode_dn(out, 1.0, info.tf), info.bits or 8)
    ms = (time.perf_counter() - t0) * 1e3
    return {"input": str(src), "output": str(dst), "method": method.name,
            "stage": method.stage, "params": params, "gsf": gsf_source,
            **{k: v for k, v in info.to_dict().items() if k not in ("path",)},
            "tf_encode": tf_encode if (method.stage == "encoded" and in_kind == "linear")
            else None,
            "shape": list(img.shape), "ms": round(ms, 1)}


def image_files(folder) -> list[Path]:
    """The images ``deglare apply`` processes in a folder (sorted)."""
    return sorted(p for p in Path(folder).iterdir() if p.is_file()
                  and p.suffix.lower() in LINEAR_SUFFIXES + ENCODED_SUFFIXES)


def apply_folder(src, dst, method, gsf=None, params: dict | None = None, *, tf: str | None = None,
                 saturation=None, gsf_source: str | None = None) -> list[dict]:
    """Apply ``method`` to every image of the folder ``src``, written under the same names into
    the folder ``dst`` (created); returns the report rows (see :func:`apply_file`)."""
    src, dst = Path(src), Path(dst)
    if dst.exists() and not dst.is_dir():
        raise InputError(f"{dst}: INPUT is a folder, so OUTPUT must be a folder")
    files = image_files(src)
    if not files:
        raise InputError(f"{src}: no .exr/.npy/.png/.jpg images in this folder")
    dst.mkdir(parents=True, exist_ok=True)
    return [apply_file(f, dst / f.name, method, gsf, params, tf=tf, saturation=saturation,
                       gsf_source=gsf_source) for f in files]
