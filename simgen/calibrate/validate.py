"""Validation of the GSF calibration against known GSFs (simulated captures).

Experiments (``simgen calibrate validate``), all on captures simulated with
:mod:`simgen.calibrate.rig` from each profile's own GSF (the truth):

* **recovery** -- each camera fitted alone (model ``exp`` for ``exp`` profiles, two-term
  ``exp-sum`` otherwise) on two captures (on axis and off axis); the parameters, and the maximum
  relative error of ``g(r)`` over the radii where the true glare is above the capture's noise
  floor (the noise-free capture ``l_in conv g_true`` at least ``5 sigma`` of the merge, the Rose
  criterion used for the valid pixels);
* **held-out** -- fitted on the on-axis capture only, scored (RMS log residual) on the off-axis
  capture (a held-out position) and on a capture with another exposure series (held-out
  exposures), against the true GSF's score on the same captures (the noise limit);
* **exposures** -- recovery error as the stack grows (2..8 exposures), over the fixed radii where
  the 8-exposure stack's glare is above its floor;
* **joint** (the experiment of Alam, Kaleem and Kelouwani, 2024) -- the joint ``exp`` GSF as
  cameras are added one at a time, scored on every camera's captures; each camera left out of the
  joint set and scored;
* **joint, lens family** -- the same on the cameras' sensors with exp GSFs of one lens family
  (small per-camera deviations: the case a joint GSF is meant for);
* **trade-off** -- lambda and alpha on the lens family, with one camera held out (generality =
  its score) against the included cameras' fit;
* plots (radial profiles log-log, residual maps) and a Markdown report.

Resolution: by default every camera is simulated in a ``256 x 160`` window at its native pixel
pitch (the full-resolution frame restricted to a crop around the axis; the GSF at native scale),
so the experiments finish in a few minutes on two cores; ``width``/``height`` change it.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from simgen.calibrate import rig
from simgen.calibrate.fit import fit_samples, score
from simgen.calibrate.pairs import CalibrationPair, sample_pairs, to_channel
from simgen.errors import InputError

POSITIONS = ((0.0, 0.0), (0.55, -0.45))
ROSE_SNR = 5.0


def simulated_pair(prof, position, *, width, height, n_exposures=8, ratio=8.0, seed=0,
                   gsf=None, l_in=None, name=None, distance_m=rig.DEFAULT_DISTANCE_M):
    """Render (unless ``l_in`` is given), capture, merge -> (CalibrationPair, l_in RGB)."""
    if l_in is None:
        l_in, _ = rig.render_rig(prof, position, width=width, height=height, seed=seed,
                                 distance_m=distance_m)
    st = rig.capture_stack(prof, l_in, n_exposures=n_exposures, ratio=ratio, gsf=gsf, seed=seed)
    hdr = rig.merge_raw_stack(st)
    pair = CalibrationPair(name or prof.id, to_channel(l_in), hdr.radiance[:, :, 0],
                           hdr.sigma[:, :, 0], float(hdr.noise_floor[0]),
                           f"{prof.id}@{position}/n={n_exposures}",
                           {"reference_width_px": float(prof.width),
                            "exposures_ms": st.exposures_ms})
    return pair, l_in


def glare_radii(pair: CalibrationPair, true_gsf, snr: float = ROSE_SNR) -> np.ndarray:
    """Integer radii (from the source centroid) where the noise-free capture with the true GSF
    is at least ``snr`` standard deviations of the merge (the capture's noise floor)."""
    from simgen.camera.convolve import convolve

    m = convolve(pair.l_in, true_gsf)
    lj = pair.l_in
    ay, ax = np.nonzero(lj > 0)
    w = lj[ay, ax]
    cy, cx = (ay * w).sum() / w.sum(), (ax * w).sum() / w.sum()
    yy, xx = np.indices(m.shape)
    rho = np.hypot(yy - cy, xx - cx)
    sig = np.where(np.isfinite(pair.sigma), pair.sigma, np.inf) if pair.sigma is not None else \
        np.full(m.shape, pair.noise_floor)
    ok = m >= snr * sig
    return np.unique(np.round(rho[ok]).astype(int)).astype(np.float64)


def g_error(fitted, true, radii) -> tuple[float, float]:
    """Max relative error of ``g(r)`` over ``radii`` and the radius where it occurs."""
    e = np.abs(fitted.radial(radii) / true.radial(radii) - 1.0)
    i = int(np.argmax(e))
    return float(e[i]), float(radii[i])


def _model_of(prof) -> str:
    return "exp" if prof.gsf.model == "exp" else "exp-sum"


def run_validation(cameras=None, out_dir="out/calibration_validation", width=256, height=160,
                   seed=0, exposure_counts=(2, 3, 4, 6, 8), lambdas=(0.0, 1e-4, 1e-3, 1e-2),
                   plots=True) -> dict:
    """Run every experiment; write ``report.md``, ``results.json`` and plots into ``out_dir``."""
    from simgen.camera.profile import list_profiles, load_profile
    from simgen.io.atomic import write_json, write_text

    t0 = time.time()
    names = cameras or [p.stem for p in list_profiles()]
    profs = [load_profile(n) for n in names]
    ids = [p.id for p in profs]
    if len(set(ids)) != len(ids):
        raise InputError(f"--cameras: duplicate camera in {ids}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    truth = {p.id: rig.true_gsf(p) for p in profs}
    # -- captures ------------------------------------------------------------------------
    caps, heldexp, renders = {}, {}, {}
    for ci, p in enumerate(profs):
        pairs = []
        for pi, pos in enumerate(POSITIONS):
            pr, lin = simulated_pair(p, pos, width=width, height=height, seed=seed + 10 * ci + pi)
            pairs.append(pr)
            renders[(p.id, pi)] = lin
        caps[p.id] = pairs
        heldexp[p.id], _ = simulated_pair(p, POSITIONS[0], width=width, height=height,
                                          n_exposures=10, ratio=5.0, seed=seed + 10 * ci + 5,
                                          l_in=renders[(p.id, 0)])
    samples = {k: sample_pairs(v, seed=seed) for k, v in caps.items()}
    # -- recovery ------------------------------------------------------------------------
    recovery = {}
    fits = {}
    for p in profs:
        model = _model_of(p)
        r = fit_samples(samples[p.id], model, reference_width_px=float(p.width), seed=seed)
        fits[p.id] = r
        radii = np.union1d(*[glare_radii(pr, truth[p.id]) for pr in caps[p.id]])
        err, at = g_error(r.gsf, truth[p.id], radii)
        recovery[p.id] = {"model": model, "params": r.params, "true": truth[p.id].to_table(),
                          "max_rel_err_g": err, "at_r": at, "r_max": float(radii.max()),
                          "rmse_log": r.rmse_log,
                          "rmse_log_true": score(truth[p.id], samples[p.id])[p.id]}
    # -- held-out ------------------------------------------------------------------------
    held = {}
    for p in profs:
        tr = sample_pairs([caps[p.id][0]], seed=seed)
        r = fit_samples(tr, _model_of(p), seed=seed)
        pos_s = sample_pairs([caps[p.id][1]], seed=seed + 1)
        exp_s = sample_pairs([heldexp[p.id]], seed=seed + 2)
        held[p.id] = {
            "train_rmse_log": r.rmse_log,
            "heldout_position_rmse_log": score(r.gsf, pos_s)[p.id],
            "heldout_position_rmse_log_true": score(truth[p.id], pos_s)[p.id],
            "heldout_exposures_rmse_log": score(r.gsf, exp_s)[p.id],
            "heldout_exposures_rmse_log_true": score(truth[p.id], exp_s)[p.id],
        }
    # -- exposures -----------------------------------------------------------------------
    p0 = profs[0]
    stacks = {}
    for n in exposure_counts:
        stacks[n], _ = simulated_pair(p0, POSITIONS[0], width=width, height=height,
                                      n_exposures=n, seed=seed + 100 + n,
                                      l_in=renders[(p0.id, 0)])
    fixed = glare_radii(stacks[max(exposure_counts)], truth[p0.id])
    expo = []
    for n in exposure_counts:
        r = fit_samples(sample_pairs([stacks[n]], seed=seed), _model_of(p0), seed=seed)
        err, at = g_error(r.gsf, truth[p0.id], fixed)
        own = glare_radii(stacks[n], truth[p0.id])
        expo.append({"n_exposures": n, "max_rel_err_g_fixed_radii": err, "at_r": at,
                     "r_max_own": float(own.max()), "params": r.params})
    # -- joint (Alam et al. 2024): the shipped profiles, then a lens family ------------------------------
    joint = joint_experiment(samples, ids, seed=seed)
    fam_gsfs = lens_family(ids)
    fam_samples = {}
    for ci, c in enumerate(fam_gsfs):
        pr, _ = simulated_pair(profs[ids.index(c)], POSITIONS[0], width=width, height=height,
                               gsf=fam_gsfs[c], seed=seed + 200 + ci,
                               l_in=renders[(c, 0)])
        fam_samples[c] = sample_pairs([pr], seed=seed + ci)
    family = joint_experiment(fam_samples, list(fam_gsfs), seed=seed)
    family["gsfs"] = {c: g.params for c, g in fam_gsfs.items()}
    # -- lambda / alpha (on the lens family: generality = the left-out camera's score) ------
    fam_ids = list(fam_gsfs)
    held_cam = fam_ids[-1]
    fam_all = [s for c in fam_ids for s in fam_samples[c]]
    fam_in = [s for s in fam_all if s.name != held_cam]
    trade = {"held_out_camera": held_cam, "lambda": [], "alpha": []}
    for lam in lambdas:
        r = fit_samples(fam_in, "exp", lam=lam, seed=seed)
        sc = score(r.gsf, fam_all)
        trade["lambda"].append({
            "lambda": lam, "params": r.params, "rmse_log": sc,
            "mean_rmse_log_included": float(np.mean([sc[c] for c in fam_ids if c != held_cam])),
            "rmse_log_held_out": sc[held_cam]})
    for a in (1.0, 10.0, 100.0):
        r = fit_samples(fam_in, "exp", alpha={fam_ids[0]: a}, seed=seed)
        sc = score(r.gsf, fam_all)
        others = [sc[c] for c in fam_ids[1:] if c != held_cam]
        trade["alpha"].append({"camera": fam_ids[0], "alpha": a, "rmse_log_camera": sc[fam_ids[0]],
                               "mean_rmse_log_others": float(np.mean(others)) if others else
                               math.nan, "rmse_log_held_out": sc[held_cam],
                               "params": r.params})
    res = {"resolution": {"width": width, "height": height,
                          "note": "native-pitch window centred on the optical axis"},
           "cameras": ids, "recovery": recovery, "heldout": held,
           "exposures": {"camera": p0.id, "rows": expo, "fixed_r_max": float(fixed.max())},
           "joint": joint, "joint_family": family, "tradeoff": trade, "seconds": None}
    if plots:
        res["plots"] = _plots(out, profs, caps, fits, truth, expo, p0.id, joint)
    res["seconds"] = time.time() - t0
    write_json(out / "results.json", res)
    report = out / "report.md"
    write_text(report, _report(res))
    res["report"] = str(report)
    return res


def lens_family(ids) -> dict:
    """Exp GSFs of one lens family for up to 6 cameras: a common GSF (p1 0.92, p2 0.02, p3 4,
    p4 0.25) with small per-camera deviations (p2 by up to 12 %, p3 by 1 %, p4 by 0.4 %) -- the
    case a joint GSF is meant for (the shipped profiles' GSFs differ by orders of magnitude)."""
    from simgen.camera.gsf import ParametricGSF

    base = (0.92, 0.02, 4.0, 0.25)
    devs = [(1.0, 1.0, 1.0, 1.0), (1.0, 1.12, 1.01, 1.0), (1.01, 0.92, 0.995, 1.004),
            (0.99, 1.05, 1.0, 0.996), (1.0, 0.95, 1.005, 1.0), (1.005, 1.08, 0.99, 1.002)]
    return {c: ParametricGSF.exp(*(b * f for b, f in zip(base, d))) for c, d in zip(ids, devs)}


def joint_experiment(samples: dict, ids: list, model: str = "exp", seed: int = 0) -> dict:
    """The experiment of Alam, Kaleem and Kelouwani (2024): joint GSF as cameras are added one
    at a time (scored on every camera), the full joint set against each camera's own fit, and
    each camera left out."""
    all_samples = [s for c in ids for s in samples[c]]
    single = {c: fit_samples(samples[c], model, seed=seed) for c in ids}
    steps = []
    for k in range(1, len(ids) + 1):
        inc = ids[:k]
        r = fit_samples([s for s in all_samples if s.name in inc], model, seed=seed)
        steps.append({"cameras": inc, "params": r.params, "rmse_log": score(r.gsf, all_samples)})
    full_sc = steps[-1]["rmse_log"]
    leave_out = {}
    for c in ids:
        if len(ids) < 2:
            break
        r = fit_samples([s for s in all_samples if s.name != c], model, seed=seed)
        leave_out[c] = {"rmse_log_left_out": score(r.gsf, samples[c])[c],
                        "rmse_log_included": full_sc[c],
                        "rmse_log_single": single[c].rmse_log, "params": r.params}
    return {"model": model, "params": steps[-1]["params"], "per_camera": {
        c: {"rmse_log_joint": full_sc[c], "rmse_log_single": single[c].rmse_log,
            "ratio": full_sc[c] / single[c].rmse_log} for c in ids},
        "steps": steps, "leave_one_out": leave_out}


# -- plots and report ------------------------------------------------------------------------

def _plots(out: Path, profs, caps, fits, truth, expo, p0, joint) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from simgen.camera.convolve import convolve

    files = []
    n = len(profs)
    cols = min(3, n)
    rows = int(math.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, p in zip(axes.ravel(), profs):
        radii = np.union1d(*[glare_radii(pr, truth[p.id]) for pr in caps[p.id]])
        r = np.geomspace(1.0, max(radii.max(), 2.0) * 2, 200)
        ax.loglog(r, truth[p.id].radial(r), "k-", label="true g(r)")
        ax.loglog(r, fits[p.id].gsf.radial(r), "r--", label="fitted")
        ax.axvline(radii.max(), color="0.6", lw=0.8, label="noise floor reached")
        ax.set_title(p.id, fontsize=9)
        ax.set_xlabel("r (px)")
        ax.legend(fontsize=7)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.tight_layout()
    f = out / "radial_profiles.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f.name)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, p in zip(axes.ravel(), profs):
        pr = caps[p.id][0]
        m = convolve(pr.l_in, rig.native_gsf(fits[p.id].gsf))  # radii in window pixels
        with np.errstate(invalid="ignore", divide="ignore"):
            res = np.log(pr.l_capt) - np.log(m)
            res[~(pr.l_capt > ROSE_SNR * pr.sigma)] = np.nan
        im = ax.imshow(res, cmap="coolwarm", vmin=-0.3, vmax=0.3)
        ax.set_title(f"{p.id}: log capt - log fit", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.tight_layout()
    f = out / "residual_maps.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f.name)
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.semilogy([e["n_exposures"] for e in expo], [e["max_rel_err_g_fixed_radii"] for e in expo],
                "o-")
    ax.set_xlabel("exposures in the stack")
    ax.set_ylabel("max rel. error of g(r)")
    ax.set_title(f"{p0}: recovery vs stack size", fontsize=9)
    fig.tight_layout()
    f = out / "exposures.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f.name)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    steps = joint["steps"]
    for c in steps[-1]["cameras"]:
        ax.plot(range(1, len(steps) + 1), [s["rmse_log"][c] for s in steps], "o-", label=c)
    ax.set_xlabel("cameras in the joint set (added in order)")
    ax.set_ylabel("rmse_log on the camera's captures")
    ax.legend(fontsize=7)
    fig.tight_layout()
    f = out / "joint_steps.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    files.append(f.name)
    return files


def _fmt_params(p: dict) -> str:
    if "terms" in p:
        return f"p1={p['p1']:.4g}; " + "; ".join(
            f"b={t['b']:.4g} a={t['a']:.4g} c={t['c']:.4g}" for t in p["terms"])
    return ", ".join(f"{k}={v:.4g}" for k, v in p.items())


def _true_params(t: dict) -> str:
    if t.get("model") == "exp":
        return _fmt_params({k: t[k] for k in ("p1", "p2", "p3", "p4")})
    return _fmt_params({"p1": t["p1"], "terms": t["terms"]})


def _report(res: dict) -> str:
    r = res["resolution"]
    L = ["# GSF calibration: validation against known GSFs", "",
         f"Simulated point-source captures ({r['width']} x {r['height']} {r['note']}; every "
         "capture is a merged 8-exposure raw stack through the camera model with noise). "
         f"Runtime {res['seconds']:.0f} s.", "",
         "## Recovery (each camera fitted alone)", "",
         "max rel. err = max |g_fit(r)/g_true(r) - 1| over the radii where the true glare is "
         "above the capture's noise floor (5 sigma of the merge).", "",
         "| camera | model | fitted | true | max rel. err g | at r | r_max | rmse_log (true) |",
         "|---|---|---|---|---|---|---|---|"]
    for c, v in res["recovery"].items():
        L.append(f"| {c} | {v['model']} | {_fmt_params(v['params'])} | {_true_params(v['true'])}"
                 f" | {100 * v['max_rel_err_g']:.2f} % | {v['at_r']:.0f} | {v['r_max']:.0f} | "
                 f"{v['rmse_log']:.4f} ({v['rmse_log_true']:.4f}) |")
    L += ["", "## Held-out captures (fit on the on-axis capture)", "",
          "| camera | train | held-out position (true GSF) | held-out exposures (true GSF) |",
          "|---|---|---|---|"]
    for c, v in res["heldout"].items():
        L.append(f"| {c} | {v['train_rmse_log']:.4f} | {v['heldout_position_rmse_log']:.4f} "
                 f"({v['heldout_position_rmse_log_true']:.4f}) | "
                 f"{v['heldout_exposures_rmse_log']:.4f} "
                 f"({v['heldout_exposures_rmse_log_true']:.4f}) |")
    e = res["exposures"]
    L += ["", f"## Recovery vs stack size ({e['camera']}; error over r <= "
          f"{e['fixed_r_max']:.0f} px, where the 8-exposure stack sees glare)", "",
          "| exposures | max rel. err g | at r | own r_max |", "|---|---|---|---|"]
    for row in e["rows"]:
        L.append(f"| {row['n_exposures']} | {100 * row['max_rel_err_g_fixed_radii']:.2f} % | "
                 f"{row['at_r']:.0f} | {row['r_max_own']:.0f} |")
    for key, title in (("joint", "shipped profiles"), ("joint_family", "a lens family")):
        j = res[key]
        L += ["", f"## Joint GSF, {title} (the paper's experiment, model exp)", ""]
        if key == "joint_family":
            L += ["The cameras' sensors and noise with exp GSFs of one lens family: "
                  + "; ".join(f"{c}: {_fmt_params(g)}" for c, g in j["gsfs"].items()), ""]
        else:
            L += ["The shipped profiles' GSFs differ by orders of magnitude (delta fraction "
                  "0.0006..0.95, exp-sum tails) and the exp model cannot represent the exp-sum "
                  "ones: the joint GSF is a poor compromise for every camera here.", ""]
        L += [f"Joint over all cameras: {_fmt_params(j['params'])}", "",
              "| camera | rmse_log joint | rmse_log single | ratio | left out | included |",
              "|---|---|---|---|---|---|"]
        for c, v in j["per_camera"].items():
            lo = j["leave_one_out"].get(c, {})
            L.append(f"| {c} | {v['rmse_log_joint']:.4f} | {v['rmse_log_single']:.4f} | "
                     f"{v['ratio']:.3f} | {lo.get('rmse_log_left_out', math.nan):.4f} | "
                     f"{lo.get('rmse_log_included', math.nan):.4f} |")
        cams = list(j["per_camera"])
        L += ["", "Cameras added one at a time (rmse_log on each camera's captures):", "",
              "| joint set | " + " | ".join(cams) + " |", "|---|" + "---|" * len(cams)]
        for st in j["steps"]:
            L.append(f"| {'+'.join(st['cameras'])} | " + " | ".join(
                f"{st['rmse_log'][c]:.4f}" for c in cams) + " |")
    t = res["tradeoff"]
    L += ["", f"## Generality vs per-camera fit (lens family; {t['held_out_camera']} held out)",
          "", "| lambda | mean rmse_log included | rmse_log held-out camera | params |",
          "|---|---|---|---|"]
    for row in t["lambda"]:
        L.append(f"| {row['lambda']:g} | {row['mean_rmse_log_included']:.4f} | "
                 f"{row['rmse_log_held_out']:.4f} | {_fmt_params(row['params'])} |")
    L += ["", "| alpha (camera) | rmse_log camera | mean rmse_log other included | held-out |",
          "|---|---|---|---|"]
    for row in t["alpha"]:
        L.append(f"| {row['alpha']:g} ({row['camera']}) | {row['rmse_log_camera']:.4f} | "
                 f"{row['mean_rmse_log_others']:.4f} | {row['rmse_log_held_out']:.4f} |")
    if res.get("plots"):
        L += ["", "## Plots", ""] + [f"![{f}]({f})" for f in res["plots"]]
    return "\n".join(L) + "\n"
