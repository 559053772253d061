"""``simgen gap``: sim-to-real gap diagnosis (``diagnose``) and its validation (``validate``)."""

from __future__ import annotations

import json

from simgen.camera.effects import parse_spec
from simgen.camera.gsf import load_gsf
from simgen.camera.profile import load_profile
from simgen.errors import InputError
from simgen.gap.diagnose import DEFAULT_CANDIDATES, WITHHELD, diagnose_capture, read_capture, validate
from simgen.gap.report import write_diagnosis_report, write_validation_report


def register(sub) -> None:
    p = sub.add_parser("gap", help="sim-to-real gap diagnosis",
                       description="Where a gap between a real and a simulated capture lies, which "
                       "unmodelled effect explains it, and how far it shrinks once it is added.")
    g = p.add_subparsers(dest="gap_command", required=True)
    d = g.add_parser("diagnose", help="diagnose one real capture against the simulator")
    d.add_argument("--radiance", required=True, help="scene radiance EXR (what the camera saw)")
    d.add_argument("--real", required=True,
                   help="real capture: linear EXR in DN above black (e.g. simgen expose --tf linear)")
    d.add_argument("--camera", required=True, help="camera profile (path or id)")
    d.add_argument("--exposure-ms", type=float, required=True)
    d.add_argument("--gsf", help="GSF TOML replacing the profile's")
    d.add_argument("--effect", action="append", default=[],
                   help="effect already in the simulator (NAME[:key=value,...]); repeatable")
    d.add_argument("--candidates", default=",".join(DEFAULT_CANDIDATES),
                   help="comma-separated candidate effects (default: all)")
    d.add_argument("--wb-gains", help="white-balance gains applied to the real capture, R,G,B")
    d.add_argument("--out", help="report directory (report.md, plots, gap.json)")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=run_diagnose)

    v = g.add_parser("validate", help="diagnose captures whose effect was withheld from the simulator")
    v.add_argument("--camera", default="ids_ui3860cp")
    v.add_argument("--effects", default=",".join(WITHHELD), help="effects to withhold")
    v.add_argument("--size", default="160x96", help="WxH of the analytic test scene")
    v.add_argument("--exposure-ms", type=float, default=30.0)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--out", help="report directory")
    v.add_argument("--json", action="store_true")
    v.set_defaults(func=run_validate)
    register_pair(g)


def _size(text):
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size {text!r}: expected WxH, e.g. 160x96") from None
    if w < 32 or h < 32:
        raise InputError(f"--size {text!r}: at least 32x32")
    return w, h


def run_diagnose(args) -> int:
    prof = load_profile(args.camera)
    gsf = load_gsf(args.gsf) if args.gsf else None
    radiance, real = read_capture(args.radiance, args.real)
    gains = None
    if args.wb_gains:
        try:
            gains = [float(x) for x in args.wb_gains.split(",")]
        except ValueError:
            raise InputError(f"--wb-gains {args.wb_gains!r}: expected R,G,B") from None
        if len(gains) != 3:
            raise InputError(f"--wb-gains {args.wb_gains!r}: expected 3 numbers")
    effects = [parse_spec(s) for s in args.effect]
    cands = [c.strip() for c in args.candidates.split(",") if c.strip()]
    prob, rep = diagnose_capture(prof, radiance, real, args.exposure_ms, cands, gsf=gsf,
                                 effects=effects, white_balance_gains=gains,
                                 radiance_path=args.radiance, real_path=args.real)
    if args.out:
        write_diagnosis_report(args.out, prob, rep, prof.name, args.real, args.radiance,
                               args.exposure_ms)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        b = rep["best"]
        print(f"gap {rep['gap_before']:.4f} (noise floor {rep['noise_floor']:.4f})"
              + (f"; best explanation: {b['effect']} -> {b['gap_after']:.4f} "
                 f"({100 * b['shrink']:.1f} % smaller)" if b else ""))
    return 0


def run_validate(args) -> int:
    prof = load_profile(args.camera)
    w, h = _size(args.size)
    names = [e.strip() for e in args.effects.split(",") if e.strip()]
    for n in names:
        if n not in WITHHELD:
            raise InputError(f"--effects: {n!r} has no validation case (one of {', '.join(WITHHELD)})")
    res = validate(prof, names, w, h, args.exposure_ms, args.seed, progress=not args.json)
    if args.out:
        write_validation_report(args.out, res, prof.name, w, h, args.exposure_ms)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for r in res["rows"]:
            print(f"{r['withheld']:14s} -> {r['identified']:14s} gap {r['gap_before']:.4f} -> "
                  f"{r['gap_after']:.4f} (floor {r['noise_floor']:.4f})")
        print(f"{res['identified']}/{res['total']} identified")
    return 0 if res["identified"] == res["total"] else 1


def register_pair(g) -> None:
    p = g.add_parser("pair", help="diagnose a real glare photo against a clear shot of the same view")
    p.add_argument("flare", help="8-bit photo with glare (JPEG/PNG, sRGB)")
    p.add_argument("clear", help="8-bit photo of the same view without glare")
    p.add_argument("--width", type=int, default=200, help="analysis width in pixels (default 200)")
    p.add_argument("--candidates", default="starburst,extra_glare,ghosts")
    p.add_argument("--out", help="report directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_pair)


def run_pair(args) -> int:
    from simgen.gap.pairs import diagnose_pair
    from simgen.gap.report import write_pair_report

    cands = [c.strip() for c in args.candidates.split(",") if c.strip()]
    prob, rep = diagnose_pair(args.flare, args.clear, args.width, cands)
    if args.out:
        write_pair_report(args.out, prob, rep, args.flare, args.clear)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        b = rep["best"]
        print(f"gap {rep['gap_before']:.4f} (floor {rep['noise_floor']:.4f}); "
              f"{rep['spikes']['spikes']} streaks at {rep['spikes']['rotation_deg']:.0f} deg"
              + (f"; best: {b['effect']} -> {b['gap_after']:.4f} ({100 * b['shrink']:.1f} %)"
                 if b else ""))
    return 0
