"""``simgen gap``: sim-to-real gap diagnosis (``diagnose``, ``pair``) and its validation
(``validate``: exit 1 when an acceptance threshold of :data:`ACCEPT` is missed)."""

from __future__ import annotations

import json

import numpy as np

from simgen.camera.effects import parse_spec
from simgen.camera.gsf import load_gsf
from simgen.camera.profile import load_profile
from simgen.errors import InputError
from simgen.gap.diagnose import DEFAULT_CANDIDATES, diagnose_capture, read_capture
from simgen.gap.report import write_diagnosis_report, write_validation_report


def register(sub) -> None:
    p = sub.add_parser("gap", help="sim-to-real gap diagnosis",
                       description="Where a gap between a real and a simulated capture lies, which "
                       "unmodelled effect explains it, and how far it shrinks once it is added.")
    g = p.add_subparsers(dest="gap_command", required=True)
    d = g.add_parser("diagnose", help="diagnose one real capture against the simulator")
    d.add_argument("--radiance", required=True,
                   help="scene radiance EXR (what the camera saw); or a folder of them paired "
                   "with --real DIR by file name, or a generated dataset (manifest.json)")
    d.add_argument("--real", required=True,
                   help="real capture: linear EXR in DN above black (e.g. simgen expose --tf "
                   "linear); or a folder of them, each with its simgen expose sidecar "
                   "NAME.exr.json (exposure_ms), diagnosed jointly (simgen.gap.folders)")
    d.add_argument("--camera", required=True, help="camera profile (path or id)")
    d.add_argument("--exposure-ms", type=float,
                   help="exposure time (ms); required for one capture, read from the sidecars "
                   "for folders")
    d.add_argument("--gsf", help="GSF TOML replacing the profile's")
    d.add_argument("--effect", action="append", default=[],
                   help="effect already in the simulator (NAME[:key=value,...]); repeatable")
    d.add_argument("--candidates", default=",".join(DEFAULT_CANDIDATES),
                   help="comma-separated candidate effects (default: all)")
    d.add_argument("--wb-gains", help="white-balance gains applied to the real capture, R,G,B "
                   "(default: its simgen expose sidecar REAL.json when present, else none)")
    d.add_argument("--ccm", help="colour-correction matrix applied to the real capture after its "
                   "white balance, 9 numbers row-major (default: its sidecar's, else none)")
    d.add_argument("--out", help="report directory (report.md, plots, gap.json)")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=run_diagnose)

    v = g.add_parser("validate", help="diagnose captures whose effect was withheld from the "
                     "simulator (random parameters, null case, out-of-registry effects, pairs)")
    v.add_argument("--camera", default="ids_ui3860cp")
    v.add_argument("--trials", type=int, default=10,
                   help="random trials per registry effect and of the null case (default 10; "
                   "half as many per out-of-registry effect and per pair)")
    v.add_argument("--cases", help="comma-separated case labels to run (effect names, null, "
                   "oor, pair; default all)")
    v.add_argument("--scenes", help="comma-separated scenes (analytic, tunnel, night_road; "
                   "default all; trial k of each case on scene k mod n)")
    v.add_argument("--dataset", help="generated dataset whose frames are the rendered scenes "
                   "(default: tiny built-in Mitsuba renders, made once at the start)")
    v.add_argument("--workers", type=int, default=1, help="processes (default 1)")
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


def _numbers(flag: str, text: str, n: int, what: str) -> list:
    """``n`` comma-separated numbers of option ``flag``, or a clear error."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"{flag} {text!r}: expected {n} numbers ({what})") from None
    if len(v) != n:
        raise InputError(f"{flag} {text!r}: expected {n} numbers ({what}), got {len(v)}")
    return v


def _colour_of_real(args):
    """White-balance gains and CCM the real capture had applied (both undone before the
    comparison): ``--wb-gains`` / ``--ccm``, else its ``simgen expose`` sidecar
    (``REAL.exr.json``) when present, else none."""
    from pathlib import Path

    from simgen.gap.folders import read_sidecar

    gains = ccm = None
    if args.wb_gains:
        gains = _numbers("--wb-gains", args.wb_gains, 3, "R,G,B")
    if args.ccm:
        v = _numbers("--ccm", args.ccm, 9, "a row-major 3 x 3 matrix")
        ccm = [v[0:3], v[3:6], v[6:9]]
        if abs(np.linalg.det(np.asarray(ccm))) < 1e-9:
            raise InputError(f"--ccm {args.ccm!r}: the matrix is singular")
    if gains is None and ccm is None and Path(str(args.real) + ".json").is_file():
        side = read_sidecar(Path(args.real))
        gains, ccm = side["white_balance_gains"], side["ccm"]
    return gains, ccm


def run_diagnose(args) -> int:
    from pathlib import Path

    from simgen.gap.folders import SEQUENCE_ONLY, diagnose_folders

    prof = load_profile(args.camera)
    gsf = load_gsf(args.gsf) if args.gsf else None
    effects = [parse_spec(s) for s in args.effect]
    cands = [c.strip() for c in args.candidates.split(",") if c.strip()]
    if Path(args.real).is_dir() or Path(args.radiance).is_dir():
        if not (Path(args.real).is_dir() and Path(args.radiance).is_dir()):
            raise InputError(f"--real {args.real} and --radiance {args.radiance}: both folders "
                             "(paired by name) or both files")
        if args.wb_gains or args.exposure_ms is not None:
            raise InputError("--exposure-ms / --wb-gains: with folders they come from each "
                             "capture's sidecar (NAME.exr.json)")
        given = None if args.candidates == ",".join(DEFAULT_CANDIDATES) else cands
        prob, rep = diagnose_folders(prof, args.real, args.radiance, given, gsf=gsf,
                                     effects=effects)
        return _finish(args, prof, prob, rep, prob.exposure_ms,
                       f"{len(rep['captures'])} captures, jointly: ")
    if args.exposure_ms is None:
        raise InputError("--exposure-ms: required for one capture (a file --real)")
    bad = [c for c in cands if c in SEQUENCE_ONLY]
    if bad:
        raise InputError(f"--candidates {','.join(bad)}: needs several captures (a sequence; "
                         "--real DIR --radiance DIR): in one capture temporal row noise looks "
                         "like row FPN and PWM flicker like an exposure error")
    radiance, real = read_capture(args.radiance, args.real)
    gains, ccm = _colour_of_real(args)
    prob, rep = diagnose_capture(prof, radiance, real, args.exposure_ms, cands, gsf=gsf,
                                 effects=effects, white_balance_gains=gains, ccm=ccm,
                                 radiance_path=args.radiance, real_path=args.real)
    return _finish(args, prof, prob, rep, args.exposure_ms, "")


def _finish(args, prof, prob, rep, exposure_ms, lead: str) -> int:
    """The end of a completed diagnosis (one capture or a folder): noise statistics, the
    report with ``--out``, then the JSON or a one-line summary starting with ``lead``."""
    _noise_statistics(prob, rep)
    if args.out:
        write_diagnosis_report(args.out, prob, rep, prof.name, args.real, args.radiance,
                               exposure_ms)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(f"{lead}gap {rep['gap_before']:.4f} (noise floor {rep['noise_floor']:.4f}); "
              f"{rep['verdict']['text']}")
    return 0


def _noise_statistics(prob, rep) -> None:
    """``noise_statistics``: gain and read-noise mismatch by photon transfer
    (:func:`simgen.gap.ptc.compare_noise`)."""
    from simgen.gap.ptc import compare_noise

    rep["noise_statistics"] = compare_noise(prob)


# acceptance thresholds of ``gap validate``: the exit status is 1 when one is missed
ACCEPT = {"top1_accuracy": 0.9, "median_explained": 0.8, "null_correct": 0.9,
          "unexplained_correct": 0.9, "pair_recall": 0.7}


def run_validate(args) -> int:
    from simgen.gap.validation import validate_trials

    prof = load_profile(args.camera)
    if args.trials < 1:
        raise InputError(f"--trials {args.trials}: at least 1")
    from simgen.gap.scenes import SCENE_NAMES

    cases = [c.strip() for c in args.cases.split(",") if c.strip()] if args.cases else None
    scenes = [c.strip() for c in args.scenes.split(",") if c.strip()] if args.scenes else \
        list(SCENE_NAMES)
    for s in scenes:
        if s not in SCENE_NAMES:
            raise InputError(f"--scenes: unknown scene {s!r} (one of {', '.join(SCENE_NAMES)})")
    if not scenes:
        raise InputError("--scenes: empty")
    res = validate_trials(prof, args.trials, args.seed, cases=cases,
                          progress=not args.json and args.workers == 1, workers=args.workers,
                          scenes=scenes, dataset=args.dataset)
    res["acceptance"] = {k: {"threshold": t, "value": res.get(k),
                             "met": res.get(k) is None or res[k] >= t} for k, t in ACCEPT.items()}
    if args.out:
        write_validation_report(args.out, res, prof.name)
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        for case, row in res["confusion"].items():
            print(f"{case:16s} " + ", ".join(f"{k}: {v}" for k, v in sorted(row.items())))
        for sc, m in res["per_scene"].items():
            print(f"scene {sc:12s} " + ", ".join(
                f"{k} {'n/a' if m[k] is None else format(m[k], '.2f')}" for k in ACCEPT))
        for k, a in res["acceptance"].items():
            val = "n/a" if a["value"] is None else f"{a['value']:.2f}"
            print(f"{k:20s} {val} (>= {a['threshold']}) {'ok' if a['met'] else 'MISSED'}")
    return 0 if all(a["met"] for a in res["acceptance"].values()) else 1


def register_pair(g) -> None:
    p = g.add_parser("pair", help="diagnose a real glare photo against a clear shot of the same view")
    p.add_argument("flare", help="8-bit photo with glare (JPEG/PNG, sRGB)")
    p.add_argument("clear", help="8-bit photo of the same view without glare")
    p.add_argument("--width", type=int, default=200, help="analysis width in pixels (default 200)")
    p.add_argument("--candidates", default="starburst,extra_glare,ghosts")
    p.add_argument("--plain", action="store_true",
                   help="skip the tone-curve, local-tone, scene-change and measured-floor steps "
                   "(simgen.gap.photo): registration and one exposure ratio only")
    p.add_argument("--one-split", action="store_true",
                   help="fit on one colour of the tiles and score on the other, instead of "
                   "cross-fitting both (simgen.gap.crossfit): about 2.6x faster, but the "
                   "verdict then depends on which colour is fitted")
    p.add_argument("--checkerboard", action="store_true",
                   help="square tiles instead of the polar tiles about the sources "
                   "(simgen.gap.polar)")
    p.add_argument("--out", help="report directory")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run_pair)


def run_pair(args) -> int:
    from simgen.gap.pairs import diagnose_pair
    from simgen.gap.report import write_pair_report

    cands = [c.strip() for c in args.candidates.split(",") if c.strip()]
    prob, rep = diagnose_pair(args.flare, args.clear, args.width, cands, robust=not args.plain,
                              cross_fit=not args.one_split, polar=not args.checkerboard)
    if args.out:
        write_pair_report(args.out, prob, rep, args.flare, args.clear)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(f"gap {rep['gap_before']:.4f} (floor {rep['noise_floor']:.4f}); "
              f"{rep['spikes']['spikes']} streaks at {rep['spikes']['rotation_deg']:.0f} deg; "
              f"{rep['verdict']['text']}")
    return 0
