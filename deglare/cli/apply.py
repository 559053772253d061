"""``deglare apply INPUT OUTPUT --method NAME [--gsf GSF.toml] [--saturation LEVEL] [--tf NAME]``.

INPUT is a linear EXR/NPY (radiance-proportional, e.g. DN) or an encoded PNG/JPEG, linearised with
``--tf`` (default ``srgb``); OUTPUT has the same form. Linear-stage methods run on the linear
data, encoded-stage methods on the encoded data (for a linear INPUT: normalised by the clip level
and encoded with ``--tf``, default ``gamma``, then decoded back). ``--saturation`` is the linear
level at which the sensor clipped (one value or one per channel); by default it is detected from
the data and reported. INPUT may be a folder: every image in it is processed into the folder
OUTPUT under the same name. Bad input: a one-line error and exit status 2, nothing written.

This module parses the arguments and prints; the work is :mod:`deglare.apply`'s.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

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
    from deglare.apply import apply_file, apply_folder
    from deglare.methods import get_method
    from simgen.camera.gsf import load_gsf

    method = get_method(args.method)
    params = parse_params(args.param)
    gsf = load_gsf(args.gsf) if args.gsf else None
    if method.needs_gsf and gsf is None:
        raise InputError(f"method {method.name!r} needs --gsf GSF.toml")
    src = Path(args.input)
    saturation = parse_saturation(args.saturation)
    options = dict(tf=args.tf, saturation=saturation, gsf_source=args.gsf)
    if src.is_dir():
        # a folder: every image in it, written under the same names into OUTPUT (a folder)
        rows = apply_folder(src, Path(args.output), method, gsf, params, **options)
    else:
        rows = [apply_file(src, Path(args.output), method, gsf, params, **options)]
    if args.json:
        print(json.dumps(rows[0] if len(rows) == 1 and not src.is_dir() else rows))
    else:
        for r in rows:
            _print_row(r)
    return 0
