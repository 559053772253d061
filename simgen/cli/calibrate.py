"""``simgen calibrate``: point-source calibration captures, HDR merging, the joint GSF fit and
its validation against known GSFs (:mod:`simgen.calibrate`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from simgen.calibrate import rig
from simgen.errors import InputError


def _short(x: float, fmt: str = "g") -> str:
    """``x`` as the help texts write it: ``1e6``, not ``1e+06``."""
    return format(x, fmt).replace("e+0", "e").replace("e+", "e")


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="point-source GSF calibration: simulate, merge, fit, "
                       "validate", description=__doc__.splitlines()[0])
    cs = p.add_subparsers(dest="calibrate_command", required=True)

    s = cs.add_parser("simulate", help="simulate point-source HDR captures of a camera profile",
                      description="Render the calibration rig (a source behind a circular "
                      "aperture) with Mitsuba, capture an exposure stack through the camera "
                      "model and merge it: writes NAME_in.exr, NAME_capt.exr and NAME_stack/ "
                      "per capture, plus captures.json.")
    s.add_argument("--camera", required=True, help="camera profile (path or id in cameras/)")
    s.add_argument("--position", action="append", default=[], metavar="X,Y",
                   help="source position in normalised frame coordinates (-1..1, 0,0 = centre); "
                   "repeatable (default: 0,0)")
    s.add_argument("--out", required=True, help="output directory")
    n, r = rig.DEFAULT_EXPOSURES, rig.DEFAULT_RATIO
    s.add_argument("--distance-m", type=float, default=rig.DEFAULT_DISTANCE_M,
                   help=f"source distance (default {_short(rig.DEFAULT_DISTANCE_M)} m)")
    s.add_argument("--aperture-mm", type=float, default=rig.APERTURE_DIAMETER_MM,
                   help=f"aperture diameter ({_short(rig.APERTURE_DIAMETER_MM)} mm)")
    s.add_argument("--radiance", type=float, default=rig.DEFAULT_RADIANCE,
                   help="source radiance behind the aperture, cd/m^2 "
                   f"(default {_short(rig.DEFAULT_RADIANCE)})")
    s.add_argument("--exposures", type=int, default=n, help=f"exposures in the stack (default {n})")
    s.add_argument("--ratio", type=float, default=r,
                   help=f"exposure ratio t_k+1/t_k (default {_short(r)}: {n} exposures span "
                   f"{_short(r ** (n - 1), '.0e')})")
    s.add_argument("--width", type=int, help="frame width: a native-pitch window centred on the "
                   "axis (default: the full sensor)")
    s.add_argument("--height", type=int, help="frame height of the window")
    s.add_argument("--gsf", help="GSF TOML to simulate instead of the profile's")
    s.add_argument("--seed", type=int, default=0, help="noise and render seed (default 0)")
    s.add_argument("--spp", type=int, default=rig.DEFAULT_SPP,
                   help=f"Mitsuba samples per pixel ({rig.DEFAULT_SPP})")
    s.add_argument("--variant", help="Mitsuba variant (default: simgen.render.renderer.select_variant)")
    s.add_argument("--json", action="store_true", help="print the manifest as JSON")
    s.set_defaults(func=run_simulate)

    m = cs.add_parser("merge", help="merge an exposure stack directory into one HDR EXR",
                      description="Noise-aware (inverse-variance) merge of STACK_DIR (frames plus "
                      "stack.json with exposure times) over unsaturated samples.")
    m.add_argument("stack_dir", help="stack directory with stack.json")
    m.add_argument("--out", required=True, help="output EXR (radiance, sigma channels)")
    m.add_argument("--no-demosaic", action="store_true",
                   help="raw CFA stacks: write per-site radiance as one Y channel (white source)")
    m.add_argument("--json", action="store_true", help="print a summary as JSON")
    m.set_defaults(func=run_merge)

    f = cs.add_parser("fit", help="fit a (joint) parametric GSF to point-source pairs",
                      description="min_p sum_i alpha_i mean|log(l_in conv g) - log l_capt|^2 + "
                      "lambda ||p||^2 over the valid pixels of each camera's pairs.")
    f.add_argument("--pair", nargs=3, action="append", default=[],
                   metavar=("NAME", "IN.exr", "CAPT.exr"),
                   help="camera name, glare-free radiance map, merged capture (repeatable; "
                   "pairs with the same NAME are one camera)")
    f.add_argument("--alpha", action="append", default=[], metavar="NAME=VALUE",
                   help="per-camera weight (default 1)")
    f.add_argument("--lambda", dest="lam", type=float, default=0.0,
                   help="L2 regularisation weight on the parameters (default 0)")
    f.add_argument("--model", choices=("exp", "exp-sum"), default="exp",
                   help="exp: p1 delta + p2 exp(-p3 r^p4); exp-sum: K terms")
    f.add_argument("--terms", type=int, help="exp-sum terms (default 2)")
    f.add_argument("--weighting", choices=("snr", "pixel"), default="snr",
                   help="snr: inverse log-variance per pixel (default); pixel: plain mean")
    f.add_argument("--snr-min", type=float, default=5.0,
                   help="valid pixels: local mean >= SNR_MIN sigma (Rose criterion, 5)")
    f.add_argument("--channel", choices=("Y", "R", "G", "B"), default="Y",
                   help="channel to fit (Y = BT.709 luminance)")
    f.add_argument("--no-per-camera", action="store_true",
                   help="skip the single-camera fits")
    f.add_argument("--seed", type=int, default=0, help="pixel subsampling seed (default 0)")
    f.add_argument("--out", required=True, help="output GSF TOML")
    f.add_argument("--json", action="store_true", help="print params/per_camera/rmse_log")
    f.set_defaults(func=run_fit)

    v = cs.add_parser("validate", help="validate the fit against known GSFs (simulated)",
                      description="Simulate captures from the profiles' known GSFs, fit them and "
                      "report recovery, held-out, joint-set and lambda/alpha experiments.")
    v.add_argument("--cameras", nargs="+", help="profiles (ids or paths; default: all shipped)")
    v.add_argument("--out", default="out/calibration_validation",
                   help="output directory (default out/calibration_validation)")
    v.add_argument("--width", type=int, default=256, help="window width (default 256)")
    v.add_argument("--height", type=int, default=160, help="window height (default 160)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--json", action="store_true", help="print the results as JSON")
    v.set_defaults(func=run_validate)


def _position(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"--position {text!r}: expected X,Y (two numbers)") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InputError(f"--position {text!r}: must be finite")
    return x, y


def run_simulate(args) -> int:
    from simgen.camera.gsf import load_gsf
    from simgen.camera.profile import load_profile

    prof = load_profile(args.camera)
    gsf = load_gsf(args.gsf) if args.gsf else None
    positions = [_position(p) for p in args.position] or [(0.0, 0.0)]
    manifest = rig.simulate(prof, args.out, positions, gsf=gsf, distance_m=args.distance_m,
                            aperture_mm=args.aperture_mm, radiance=args.radiance,
                            n_exposures=args.exposures, ratio=args.ratio, width=args.width,
                            height=args.height, seed=args.seed, spp=args.spp,
                            variant=args.variant)
    captures = manifest["captures"]
    if args.json:
        print(json.dumps(manifest, indent=2))
    else:
        for c in captures:
            print(f"{c['name']}: aperture {c['aperture_diameter_px']:.2f} px at "
                  f"{c['centre_px'][0]:.1f},{c['centre_px'][1]:.1f}; {len(c['exposures_ms'])} "
                  f"exposures {c['exposures_ms'][0]:.4g}..{c['exposures_ms'][-1]:.4g} ms; "
                  f"noise floor {c['noise_floor']:.3g}")
        print(f"wrote {len(captures)} capture(s) to {Path(args.out)}")
    return 0


def run_merge(args) -> int:
    from simgen.calibrate.merge import merge_to_exr

    summary = merge_to_exr(args.stack_dir, args.out, demosaic=not args.no_demosaic)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"merged {args.stack_dir} -> {summary['out']} ({summary['units']}, "
              f"{summary['weights']})")
    return 0


def _alpha(items) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise InputError(f"--alpha {it!r}: expected NAME=VALUE")
        n, v = it.split("=", 1)
        try:
            out[n] = float(v)
        except ValueError:
            raise InputError(f"--alpha {it!r}: VALUE must be a number") from None
    return out


def run_fit(args) -> int:
    from simgen.calibrate.fit import fit_to_file
    from simgen.io.atomic import to_jsonable

    if not args.pair:
        raise InputError("fit: give at least one --pair NAME IN.exr CAPT.exr")
    doc = fit_to_file(args.pair, args.out, channel=args.channel, model=args.model,
                      n_terms=args.terms, alpha=_alpha(args.alpha), lam=args.lam,
                      per_camera=not args.no_per_camera, snr_min=args.snr_min, seed=args.seed,
                      weighting=args.weighting)
    if args.json:
        print(json.dumps(to_jsonable(doc), indent=2))
    else:
        names = list(dict.fromkeys(p[0] for p in args.pair))
        p = doc["params"]
        print(f"joint GSF ({args.model}) over {', '.join(names)}: "
              + ", ".join(f"{k}={v:.6g}" for k, v in p.items() if not isinstance(v, list))
              + (f", terms={p['terms']}" if "terms" in p else "")
              + f"; rmse_log {doc['rmse_log']:.4f}")
        for n, r in doc["per_camera"].items():
            print(f"  {n}: alone rmse_log {r['rmse_log']:.4f}, joint {r['rmse_log_joint']:.4f}")
        print(f"wrote {doc['out']}")
    return 0


def run_validate(args) -> int:
    from simgen.calibrate.validate import run_validation
    from simgen.io.atomic import to_jsonable

    res = run_validation(args.cameras, out_dir=args.out, width=args.width, height=args.height,
                         seed=args.seed)
    if args.json:
        print(json.dumps(to_jsonable(res), indent=2))
    else:
        print(Path(res["report"]).read_text())
    return 0
