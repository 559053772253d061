"""``deglare apply INPUT OUTPUT --method NAME [--gsf GSF.toml] [--saturation LEVEL] [--tf NAME]``.

INPUT is a linear EXR/NPY (radiance-proportional, e.g. DN) or an encoded PNG/JPEG, linearised with
``--tf`` (default ``srgb``); OUTPUT has the same form. Linear-stage methods run on the linear
data, encoded-stage methods on the encoded data (for a linear INPUT: normalised by the clip level
and encoded with ``--tf``, default ``gamma``, then decoded back). ``--saturation`` is the linear
level at which the sensor clipped (one value or one per channel); by default it is detected from
the data and reported. INPUT may be a folder: every image in it is processed into the folder
OUTPUT under the same name. Bad input: a one-line error and exit status 2, nothing written.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from deglare.io import image_kind, read_image, write_encoded, write_linear
from simgen.errors import InputError


def register(subparsers) -> None:
    from deglare.methods import METHODS

    epilog = "methods: " + ", ".join(f"{n} ({m.stage})" for n, m in METHODS.items())
    p = subparsers.add_parser(
        "apply", help="run one glare-reduction method on an image",
        description="Run one glare-reduction method on a linear EXR/NPY or an encoded PNG/JPEG "
                    "image; OUTPUT has the same form as INPUT.", epilog=epilog)
    p.add_argument("input", help="linear .exr/.npy or encoded .png/.jpg, or a folder of them")
    p.add_argument("output", help="same form as INPUT (a folder for a folder)")
    p.add_argument("--method", required=True,
                   help="registered name (deglare.methods.METHODS) or module:function plug-in")
    p.add_argument("--gsf", help="GSF TOML file (needed by spa, wiener, talvala, "
                                 "richardson_lucy)")
    p.add_argument("--saturation", help="linear clip level, one value or R,G,B (default: "
                                        "detected)")
    p.add_argument("--tf", help="transfer function: linearises encoded INPUT (default srgb); "
                                "encodes linear INPUT for encoded-stage methods (default gamma)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="method parameter (repeatable)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=run)


def _parse_value(text: str):
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parse_params(items) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--param {item!r}: expected KEY=VALUE")
        out[key.strip()] = _parse_value(value.strip())
    return out


def parse_saturation(text):
    if text is None:
        return None
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise InputError(f"--saturation {text!r}: expected a number or R,G,B") from None
    if any(not np.isfinite(v) or v <= 0 for v in vals):
        raise InputError(f"--saturation {text!r}: levels must be finite and > 0")
    return vals[0] if len(vals) == 1 else vals


def apply_method(method, img: np.ndarray, info, gsf, tf_encode: str, params: dict) -> np.ndarray:
    """Run ``method`` in its stage; returns the linear result (units of ``img``)."""
    from simgen.camera.transfer import decode_dn, encode_dn

    levels = np.asarray(info.saturation, dtype=np.float64)
    sat_arg = None if not np.isfinite(levels).any() else levels
    try:
        if method.stage == "linear":
            return np.asarray(method(img, gsf, saturation=sat_arg, **params), dtype=np.float32)
        if info.kind == "encoded":
            enc = info.encoded
            out = method(enc, gsf, saturation=None, **params)
            return decode_dn(out, 1.0, info.tf).astype(np.float32)
        finite = levels[np.isfinite(levels)]
        scale = float(finite.min()) if finite.size else max(float(img.max()), 1e-30)
        enc = encode_dn(img, scale, tf_encode)
        out = method(enc, gsf, saturation=None, **params)
        return decode_dn(out, scale, tf_encode).astype(np.float32)
    except TypeError as exc:  # unknown keyword parameter
        raise InputError(f"method {method.name!r}: {exc}") from None


def apply_file(src, dst, method, gsf, params, args) -> dict:
    """Apply ``method`` to one file; returns the report row (raises InputError, writes nothing
    on failure)."""
    t0 = time.perf_counter()
    in_kind, out_kind = image_kind(src), image_kind(dst)
    if in_kind != out_kind:
        raise InputError(f"{dst}: OUTPUT must have the same form as INPUT ({in_kind})")
    img, info = read_image(src, tf=args.tf if in_kind == "encoded" else None,
                           saturation=parse_saturation(args.saturation))
    levels = np.asarray(info.saturation)
    if (img >= levels[None, None, :] * (1 - 1e-6)).all():
        raise InputError(f"{src}: every pixel is saturated; nothing to reduce glare in")
    tf_encode = args.tf or "gamma"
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
            "stage": method.stage, "params": params, "gsf": args.gsf,
            **{k: v for k, v in info.to_dict().items() if k not in ("path",)},
            "tf_encode": tf_encode if (method.stage == "encoded" and in_kind == "linear")
            else None,
            "shape": list(img.shape), "ms": round(ms, 1)}


def _print_row(r) -> None:
    sat = ", ".join("none" if v is None else f"{v:.6g}" for v in r["saturation"])
    h, w, c = r["shape"]
    print(f"{r['method']} ({r['stage']} stage): {r['input']} -> {r['output']}")
    print(f"  {w}x{h}x{c} {r['format']}"
          + (f" {r['bits']}-bit, tf {r['tf']}" if r["kind"] == "encoded" else ""))
    print(f"  saturation ({r['saturation_source']}): {sat}; "
          f"{100 * r['saturated_fraction']:.3f} % of pixels clipped")
    print(f"  {r['ms']:.0f} ms")


def run(args) -> int:
    from deglare.io import ENCODED_SUFFIXES, LINEAR_SUFFIXES
    from deglare.methods import get_method
    from simgen.camera.gsf import load_gsf

    method = get_method(args.method)
    params = parse_params(args.param)
    gsf = load_gsf(args.gsf) if args.gsf else None
    if method.needs_gsf and gsf is None:
        raise InputError(f"method {method.name!r} needs --gsf GSF.toml")
    src = Path(args.input)
    if src.is_dir():
        # a folder: every image in it, written under the same names into OUTPUT (a folder)
        dst = Path(args.output)
        if dst.exists() and not dst.is_dir():
            raise InputError(f"{dst}: INPUT is a folder, so OUTPUT must be a folder")
        files = sorted(p for p in src.iterdir() if p.is_file()
                       and p.suffix.lower() in LINEAR_SUFFIXES + ENCODED_SUFFIXES)
        if not files:
            raise InputError(f"{src}: no .exr/.npy/.png/.jpg images in this folder")
        dst.mkdir(parents=True, exist_ok=True)
        rows = [apply_file(f, dst / f.name, method, gsf, params, args) for f in files]
    else:
        rows = [apply_file(src, Path(args.output), method, gsf, params, args)]
    if args.json:
        print(json.dumps(rows[0] if len(rows) == 1 and not src.is_dir() else rows))
    else:
        for r in rows:
            _print_row(r)
    return 0
