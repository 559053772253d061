"""``simgen expose``: one capture of a radiance map through a camera profile."""

from __future__ import annotations

import json
from pathlib import Path

from simgen.camera.effects import parse_spec
from simgen.camera.gsf import load_gsf
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.camera.transfer import TF_NAMES
from simgen.errors import InputError
from simgen.io.atomic import write_json
from simgen.io.exr import read_exr, validate_radiance, write_exr
from simgen.io.png import to_png_codes, write_png


def register(sub) -> None:
    p = sub.add_parser("expose", help="expose a radiance EXR through a camera profile",
                       description="Expose a linear radiance EXR (Rec.709, Y in cd/m^2) through a "
                       "camera profile: GSF, exposure, noise, CFA, white balance, TF, quantisation.")
    p.add_argument("radiance", help="linear RGB radiance EXR (with a 'bands' layer, a spectral "
                   "render's: the camera integrates its curves over the bands)")
    p.add_argument("--camera", required=True, help="camera profile (path or id in cameras/)")
    p.add_argument("--exposure-ms", type=float, required=True, help="exposure time (ms)")
    p.add_argument("--gsf", help="GSF TOML replacing the profile's GSF")
    p.add_argument("--tf", choices=TF_NAMES, help="transfer function (default: the profile's)")
    p.add_argument("--bits", type=int, help="output bits: 8, 10, 12 or 16")
    p.add_argument("--effect", action="append", default=[], metavar="NAME[:key=value,...]",
                   help="add a camera effect (repeatable); see `simgen effects`")
    p.add_argument("--ideal", action="store_true",
                   help="no noise, fixed pattern, CFA, quantisation or effect")
    p.add_argument("--glare-free", action="store_true", help="g = delta, same noise seed")
    p.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    p.add_argument("--out", required=True, help="output: .png (encoded) or .exr (linear)")
    p.add_argument("--json", action="store_true", help="print the sidecar as JSON")
    p.set_defaults(func=run)

    e = sub.add_parser("effects", help="list the camera effects and their parameters")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=run_effects)


def _bands_layer(path):
    """``(bands, centres_nm)`` of an EXR's ``bands`` layer (:mod:`simgen.render.bands`), or
    None."""
    from simgen.io.exr import exr_channel_names
    from simgen.render.bands import BAND_CHANNEL_PREFIX, centres_from_names

    names = [c for c in exr_channel_names(path) if c.startswith(BAND_CHANNEL_PREFIX)]
    if not names:
        return None
    return read_exr(path, channels=names), centres_from_names(names)


def run(args) -> int:
    out = Path(args.out)
    suffix = out.suffix.lower()
    if suffix not in (".png", ".exr"):
        raise InputError(f"--out {out}: use .png (encoded) or .exr (linear)")
    if not out.parent.exists():
        raise InputError(f"--out {out}: directory {out.parent} does not exist")
    prof = load_profile(args.camera)
    gsf = load_gsf(args.gsf) if args.gsf else None
    radiance = validate_radiance(read_exr(args.radiance), args.radiance, channels=3)
    extra = [parse_spec(s) for s in args.effect]
    effects = list(prof.effects) + extra
    cam = Camera(prof, gsf=gsf, effects=effects)
    bands = _bands_layer(args.radiance) if prof.sensor.spectral is not None else None
    if bands is not None:  # a spectral render's group file: the camera curves over its bands
        cam = cam.for_bands()
        radiance = cam.native_from_bands(*bands)
    cap = cam.expose(radiance, args.exposure_ms, glare_free=args.glare_free, ideal=args.ideal,
                     tf=args.tf, bits=args.bits, seed=args.seed)
    meta = dict(cap.meta, radiance=str(args.radiance), output=str(out))
    if suffix == ".exr":
        if cap.meta["tf"] == "linear":
            write_exr(out, cap.linear, attributes={"simgen.units": "DN above black level"})
        else:
            write_exr(out, cap.encoded, attributes={"simgen.units": f"encoded {cap.meta['tf']}"})
    else:
        if cap.meta["bits"] != 8 and cap.meta["bits"] != 16:
            meta["png_scaling"] = "codes scaled to 16 bits: round(code * 65535 / (2**bits - 1))"
        write_png(out, to_png_codes(cap.code, cap.meta["bits"]))
    write_json(str(out) + ".json", meta)
    if args.json:
        print(json.dumps(meta, indent=2))
    else:
        print(f"{out}: {prof.name}, {args.exposure_ms} ms, tf {cap.meta['tf']} "
              f"{cap.meta['bits']} bit, {100 * cap.meta['saturated_fraction']:.2f} % saturated")
    return 0


def run_effects(args) -> int:
    from simgen.camera.effects import EFFECTS

    table = {n: {"stage": e.stage, "doc": e.doc, "glare": e.is_glare,
                 "params": {k: {"default": p.default, "min": p.lo, "max": p.hi, "doc": p.doc}
                            for k, p in e.params.items()}} for n, e in sorted(EFFECTS.items())}
    if args.json:
        print(json.dumps(table, indent=2))
    else:
        for n, t in table.items():
            ps = ", ".join(f"{k}={v['default']} [{v['min']}, {v['max']}]"
                           for k, v in t["params"].items())
            print(f"{n:14s} {t['stage']:10s} {t['doc']}: {ps}")
    return 0
