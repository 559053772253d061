"""spa against its per-glare-level acceptance rules, on generated datasets.

Scores ``input`` (the unprocessed capture), ``wiener`` and ``spa`` on every capture of each
``--dataset DIR`` through deglare's public scoring path (:func:`deglare.scoring.score_dataset`,
image metrics only: no detector, no uniform-light reference), and prints per glare level the
mean PSNR and log-RMSE of each method against both references (the glare-free capture with the
same noise, keys ``psnr_db`` / ``log_rmse``; the noise-free glare-free reference, keys
``psnr_db_ideal`` / ``log_rmse_ideal``), with the paired 95 % bootstrap interval of
``spa - input`` from the summary table, and PASS / FAIL of each rule. Rules (
"Acceptance"), evaluated on the level means against the reference named by ``--reference``
(default: the glare-free capture, the reference the acceptance rules were first stated against):

* every level: ``PSNR(spa) >= PSNR(input) - 0.2 dB``;
* every level: ``logRMSE(spa) <= logRMSE(input)``, at low glare within 5 %
  (``<= 1.05 x input``);
* moderate: ``logRMSE(spa) <= 0.9 x logRMSE(input)``;
* high: ``logRMSE(spa) <= logRMSE(wiener)``.

A rule on a level with no capture is ``n/a`` (never PASS). Also printed: the solver status of
each clipped channel, and per level the distribution of estimated / true integrated radiance
of the true glare sources (spa's working, :mod:`deglare.methods.spa.working`; the acceptance asks for
within 25 % median). Nothing is generated; the datasets are only read.

    python benchmarks/spa_levels.py --dataset DIR [--dataset DIR2 ...] [--json]
        [--reference glare_free|ideal] [--cameras a,b] [--tfs gamma] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

# keep this script's folder off the import path (benchmarks/deglare.py shadows the package)
_here = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _here]

METHODS = ("input", "wiener", "spa")
PSNR_MARGIN_DB = 0.2
LOW_LOG_SLACK = 1.05
MODERATE_LOG_FACTOR = 0.9


def rules(means: dict, suffix: str = "") -> list[dict]:
    """The acceptance rules on ``means[level][method][metric]`` (level means); each rule:
    ``{"level", "rule", "value", "bound", "status"}`` with status PASS / FAIL / n/a."""
    from deglare.protocol import GLARE_LEVELS

    p, lr = "psnr_db" + suffix, "log_rmse" + suffix
    out = []

    def add(level, text, value, bound, ok):
        if value is None or bound is None:
            out.append({"level": level, "rule": text, "value": value, "bound": bound,
                        "status": "n/a"})
        else:
            out.append({"level": level, "rule": text, "value": value, "bound": bound,
                        "status": "PASS" if ok(value, bound) else "FAIL"})

    def get(level, method, key):
        v = means.get(level, {}).get(method, {}).get(key)
        return None if v is None or v != v else float(v)

    for level in GLARE_LEVELS:
        pi, ps = get(level, "input", p), get(level, "spa", p)
        add(level, f"{p}(spa) >= {p}(input) - {PSNR_MARGIN_DB}", ps,
            None if pi is None else pi - PSNR_MARGIN_DB, lambda v, b: v >= b)
        li, ls = get(level, "input", lr), get(level, "spa", lr)
        slack = LOW_LOG_SLACK if level == "low" else 1.0
        add(level, f"{lr}(spa) <= {slack:g} x {lr}(input)", ls,
            None if li is None else slack * li, lambda v, b: v <= b)
        if level == "moderate":
            add(level, f"{lr}(spa) <= {MODERATE_LOG_FACTOR} x {lr}(input)", ls,
                None if li is None else MODERATE_LOG_FACTOR * li, lambda v, b: v <= b)
        if level == "high":
            add(level, f"{lr}(spa) <= {lr}(wiener)", ls, get(level, "wiener", lr),
                lambda v, b: v <= b)
    return out


def level_means(res) -> dict:
    """``{level: {method: {metric: mean, "n": captures}}}`` from a ScoreResult's by_level."""
    keys = ("psnr_db", "log_rmse", "psnr_db_ideal", "log_rmse_ideal", "saturated_fraction")
    out: dict = {}
    for a in res.by_level:
        out.setdefault(a["glare_level"], {})[a["method"]] = {
            "n": a["n"], "failed": a.get("failed", 0), **{k: a.get(k) for k in keys}}
    return out


def intervals(res) -> dict:
    """``{level: {metric: {"diff", "ci95", "trend", "n"}}}``: spa - input, paired bootstrap."""
    out: dict = {}
    for level, per_m in res.table.items():
        cells = per_m.get("spa", {})
        for task, cell in cells.items():
            if isinstance(cell, dict) and task.startswith("image"):
                out.setdefault(level, {})[task] = {k: cell.get(k) for k in
                                                   ("diff", "ci95", "trend", "n")}
    return out


def ratio_stats(ratios) -> dict:
    """Distribution of estimated / true integrated radiance over the true glare sources (the
    acceptance: within 25 % median, per source): n, quartiles, and the share within 25 %."""
    import numpy as np

    r = np.asarray(ratios, float)
    if not r.size:
        return {"n": 0}
    q1, med, q3 = (float(v) for v in np.quantile(r, [0.25, 0.5, 0.75]))
    return {"n": int(r.size), "q25": q1, "median": med, "q75": q3,
            "within_25pct": float(np.mean(np.abs(r - 1) <= 0.25))}


def score(root: str, cameras=None, tfs=None) -> dict:
    from deglare.scoring import Options, score_dataset

    t0 = time.perf_counter()
    res = score_dataset(root, methods="wiener,spa", cameras=cameras, tfs=tfs,
                        opts=Options(perception=False, reference=False))
    means = level_means(res)
    spa_status: dict = {}
    seen, ratios, lamps = set(), {}, {}
    for r in res.rows:
        w = r.get("spa_working")
        key = (r["frame_id"], r["camera"], r["exposure_index"])
        if r["method"] != "spa" or not isinstance(w, dict) or key in seen:
            continue  # one working per linear capture (it does not depend on the TF)
        seen.add(key)
        for d in w.get("components", []):
            if d.get("ratio") is not None and d.get("true_class") == "source":
                ratios.setdefault(r["glare_level"], []).append(d["ratio"])
            if d.get("ratio") is not None and d.get("true_lamp"):
                lamps.setdefault(r["glare_level"], []).append(d["ratio"])
        for ch in w.get("channels", []):
            if ch.get("saturated_px"):
                st = str(ch.get("solver", "n/a"))
                spa_status[st] = spa_status.get(st, 0) + 1
    return {"dataset": str(root), "captures": len({(r["frame_id"], r["camera"],
                                                     r["exposure_index"], r["tf"])
                                                    for r in res.rows}),
            "means": means, "intervals": intervals(res),
            "rules": rules(means), "rules_ideal": rules(means, "_ideal"),
            "spa_solver_status_channels": spa_status,
            "true_source_radiance": {lv: ratio_stats(v) for lv, v in ratios.items()},
            "true_lamp_radiance": {lv: ratio_stats(v) for lv, v in lamps.items()},
            "seconds": round(time.perf_counter() - t0, 1)}


def _f(v, nd=3):
    return "n/a" if v is None else f"{v:.{nd}f}"


def print_table(d: dict, reference: str) -> None:
    from deglare.protocol import GLARE_LEVELS

    print(f"\n== {d['dataset']}  ({d['captures']} captures, {d['seconds']} s)")
    print(f"{'level':9s} {'method':7s} {'n':>4s} {'sat%':>6s} {'PSNR':>7s} {'logRMSE':>8s} "
          f"{'PSNR_id':>8s} {'logRMSE_id':>10s}")
    for lv in GLARE_LEVELS:
        for m in METHODS:
            a = d["means"].get(lv, {}).get(m)
            if a is None:
                continue
            sat = a.get("saturated_fraction")
            print(f"{lv:9s} {m:7s} {a['n']:4d} {_f(None if sat is None else 100 * sat, 1):>6s} "
                  f"{_f(a.get('psnr_db'), 2):>7s} {_f(a.get('log_rmse')):>8s} "
                  f"{_f(a.get('psnr_db_ideal'), 2):>8s} {_f(a.get('log_rmse_ideal')):>10s}")
    for lv, cells in d["intervals"].items():
        for task, c in cells.items():
            lo, hi = (c.get("ci95") or [None, None])[:2]
            print(f"  {lv:9s} spa - input, {task}: {_f(c.get('diff'))} [{_f(lo)}, {_f(hi)}] "
                  f"n={c.get('n')} ({c.get('trend')})")
    key = "rules_ideal" if reference == "ideal" else "rules"
    ref = ("the noise-free glare-free reference" if reference == "ideal"
           else "the glare-free capture (same noise)")
    print(f"rules (level means vs {ref}):")
    for r in d[key]:
        print(f"  {r['status']:4s} {r['level']:9s} {r['rule']}: {_f(r['value'], 4)} vs "
              f"bound {_f(r['bound'], 4)}")
    if d["spa_solver_status_channels"]:
        print("spa solver status (clipped channels, one per frame, camera and exposure): "
              f"{d['spa_solver_status_channels']}")
    for key, what in (("true_source_radiance", "true sources (>= 2 x clip content)"),
                      ("true_lamp_radiance", "lamps (>= 10 x clip content)")):
        for lv in GLARE_LEVELS:
            st = d.get(key, {}).get(lv)
            if st and st["n"]:
                print(f"{what}, {lv}: est / true median {st['median']:.3g} (quartiles "
                      f"{st['q25']:.3g}-{st['q75']:.3g}), {100 * st['within_25pct']:.0f} % "
                      f"within 25 %, n={st['n']} (component x channel)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", action="append", required=True,
                    help="a generated dataset directory (repeatable); only read")
    ap.add_argument("--json", action="store_true", help="print JSON instead of the tables")
    ap.add_argument("--out", help="also write the JSON document here (atomic)")
    ap.add_argument("--reference", choices=("glare_free", "ideal"), default="glare_free",
                    help="the reference the printed PASS/FAIL uses (both are in the JSON)")
    ap.add_argument("--cameras", help="comma-separated camera ids to keep")
    ap.add_argument("--tfs", help="comma-separated transfer functions to keep")
    a = ap.parse_args(argv)
    from simgen.errors import SimgenError

    def split(s):
        return [v.strip() for v in s.split(",") if v.strip()] if s else None

    docs = []
    try:
        for root in a.dataset:
            docs.append(score(root, split(a.cameras), split(a.tfs)))
    except SimgenError as exc:
        print(f"spa_levels: {exc}", file=sys.stderr)
        return 2
    doc = {"benchmark": "spa_levels", "methods": list(METHODS), "datasets": docs}
    if a.out:
        from simgen.io import atomic

        atomic.write_json(a.out, doc)
    if a.json:
        print(json.dumps(doc, indent=1))
    else:
        for d in docs:
            print_table(d, a.reference)
    fails = [r for d in docs for r in d["rules_ideal" if a.reference == "ideal" else "rules"]
             if r["status"] == "FAIL"]
    print(f"\n{len(fails)} rule(s) FAIL", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
