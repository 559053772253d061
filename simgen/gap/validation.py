"""Validation of the gap diagnosis that can fail (``simgen gap validate``).

Each trial makes a "real" capture with the camera model's full noise path (shot, read and dark
noise, fixed patterns, CFA, demosaicing) of a scene (:mod:`simgen.gap.scenes`: the analytic night
scene, or a rendered tunnel or night-road frame, built in or from a generated dataset; crop,
size and exposure drawn per trial), with something withheld from the simulator, and diagnoses
it against the simulator without it. The trials of each case cycle through the scenes (trial
``k`` of a case on scene ``k mod n``), so every case runs on every scene once there are as many
trials as scenes; the measures are reported overall and per scene (``per_scene``). Cases:

* **registry effects** at random parameters drawn within :data:`TRIAL_BOUNDS` (inside the
  registry's bounds, where the effect is visible at all); correct: ranked first (``top1``) and
  the verdict ``explained by`` it. A draw is kept only when the withheld effect is *visible*
  (:func:`visible`): the no-gap test would see its change with margin (:func:`detectable`);
  else it is drawn again (at most ``MAX_REDRAWS`` times; ``redraws`` in the row; the amplitude
  bounds double after every 5 invisible draws, :func:`amplitude_scale`). An invisible
  effect tests nothing (``no gap`` is then the right verdict): a trial whose last draw is still
  invisible is ``testable: false``, kept in the confusion matrix (as ``untestable: <verdict>``)
  and counted in ``untestable``, but not in the measures. (In ``TRIAL_BOUNDS`` most
  ``extra_glare`` draws were invisible on the analytic scene; on the tunnel frames, whose
  clipped luminaires are small against lamp-lit walls, ghosts, starburst and chromatic GSF
  changes mostly stay under the noise floor);
* **the null case**: nothing withheld; correct: ``no gap``;
* **out-of-registry effects**, written here directly on the optical image and not through
  :mod:`simgen.camera.effects` (a ring around the brightest source, a hot-pixel cluster, a column
  gain step, random row offsets), redrawn like the registry effects until visible; correct:
  ``unexplained`` or ``partly explained`` (never ``explained by`` and not ``no gap``);
* **pairs** of registry effects, each visible on top of the other; correct when both are in
  the verdict's combination.

A confusion matrix counts withheld case against verdict.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import numpy as np

from simgen.camera.model import Camera
from simgen.gap.scenes import SCENE_NAMES

TRIAL_BOUNDS = {  # kind, lo, hi: "log" / "lin" uniform, "int" inclusive
    "ghosts": {"reflectance": ("log", 1e-3, 6e-3), "blur_px": ("lin", 1.0, 6.0),
               "magnification": ("lin", -1.5, -0.6)},
    "starburst": {"strength": ("log", 2e-3, 1e-2), "blades": ("int", 4, 8),
                  "width_px": ("lin", 1.0, 2.5)},
    "vignetting": {"strength": ("lin", 0.8, 2.5)},
    "chromatic_gsf": {"exponent": ("lin", 2.5, 5.0)},
    "extra_glare": {"b": ("log", 1e-3, 5e-3), "a": ("lin", 2.0, 5.0), "c": ("lin", 0.2, 0.5)},
    "defocus": {"radius_px": ("lin", 1.2, 3.0)},
    "blooming": {"fraction": ("lin", 0.3, 0.9)},
}
PAIRS = [("ghosts", "vignetting"), ("starburst", "vignetting"), ("ghosts", "starburst"),
         ("extra_glare", "vignetting"), ("defocus", "ghosts")]
OUT_OF_REGISTRY = ("ring", "hot_pixels", "column_step", "row_offsets")
SIZES = ((128, 80), (144, 88))
VISIBLE_Z = 6.0  # a withheld effect's expected excess, in standard errors of the no-gap test
VISIBLE_REL = 0.1  # ... and as a share of the floor's square (detectable)
MAX_REDRAWS = 20
ESCALATE_EVERY = 5  # invisible draws before the amplitude bounds double (amplitude_scale)


def draw_params(name: str, rng: np.random.Generator, scale: float = 1.0) -> dict:
    """Random parameters of ``name`` within :data:`TRIAL_BOUNDS`; ``scale`` multiplies the
    bounds of its log-uniform (amplitude) parameters, capped at the registry's upper bound
    (:func:`amplitude_scale`)."""
    from simgen.camera.effects import EFFECTS

    out = {}
    for k, (kind, lo, hi) in TRIAL_BOUNDS[name].items():
        if kind == "log":
            cap = float(EFFECTS[name].params[k].hi)
            lo, hi = min(lo * scale, cap), min(hi * scale, cap)
            out[k] = float(min(math.exp(rng.uniform(math.log(lo), math.log(hi))), hi))
        elif kind == "int":
            out[k] = float(rng.integers(lo, hi + 1))
        else:
            out[k] = float(rng.uniform(lo, hi))
    return out


def amplitude_scale(redraws: int) -> float:
    """The amplitude bounds double after every ``ESCALATE_EVERY`` (5) invisible draws: on a
    scene where the effect at the bounds' amplitudes is lost in the noise (a tunnel frame's
    small luminaires against lamp-lit walls) the trial still tests it, at an amplitude that
    shows there (at most 8x after 15 draws, and never beyond the registry's bounds)."""
    return float(2.0 ** (redraws // ESCALATE_EVERY))


def detectable(prob) -> bool:
    """Would the no-gap test see the difference between ``prob``'s "real" capture (here the
    noise-free mean *with* the effect) and its simulator (without it)? With ``delta`` the log
    change and ``r`` the mean log residual of the simulator's own draws (what a perfect
    simulator leaves: noise and the demosaicing's bias, common to real and draws), a noisy
    capture with the effect would show the expected excess ``mean(delta^2 + 2 delta r)`` over
    the valid samples. Detectable when it is at least ``VISIBLE_Z`` (6, twice ``Z_NO_GAP``)
    standard errors of the test (:meth:`~simgen.gap.floor.NoiseFloor.excess_test`) and at
    least ``VISIBLE_REL`` (0.1, twice ``NO_GAP_MARGIN``) of the floor's square."""
    import warnings

    m = prob.mask
    delta = prob.residual(prob.base_sim)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no valid draw at a sample: NaN
        r = np.nan_to_num(np.nanmean(np.stack(prob._draw_res()), axis=0))
    ex = float((delta * delta + 2.0 * delta * r)[m].mean())
    t = prob.excess_test(prob.base_sim)
    return ex >= VISIBLE_Z * t["se"] and ex >= VISIBLE_REL * prob.noise_floor() ** 2


def visible(profile, radiance, exposure_ms: float, truth, inject=None) -> bool:
    """Does every effect of ``truth`` (``[(name, params)]``) show on top of the others? The
    noise-free mean capture with all of them (and ``inject`` applied to its optical image, an
    out-of-registry effect) is compared with the simulator without that effect (without
    anything, with ``inject``) by :func:`detectable`. (Before, the rule was an rms log change
    of half the EMVA 1288 floor; on a rendered tunnel frame the measured floor is ~7x the
    EMVA one, most of it the demosaicing at the frame's sharp edges, and effects that passed
    were below the test's noise: ``no gap`` was then the right verdict.)"""
    from simgen.errors import InputError
    from simgen.gap.diagnose import GapProblem

    cam = Camera(profile, effects=truth)
    opt = cam.optical_image(radiance)
    if inject is not None:
        opt = inject(opt)
    full = cam.mean_linear(opt, exposure_ms)
    withouts = [[]] if inject is not None else \
        [truth[:i] + truth[i + 1:] for i in range(len(truth))]
    for without in withouts:
        try:
            prob = GapProblem(radiance, full, Camera(profile, effects=without), exposure_ms)
        except InputError:  # too few valid pixels: nothing to see
            return False
        if not detectable(prob):
            return False
    return True


def inject_out_of_registry(kind: str, optical: np.ndarray, rng: np.random.Generator
                           ) -> np.ndarray:
    """Written directly (not through the registry): returns a modified copy of ``optical``."""
    img = np.array(optical, dtype=np.float64, copy=True)
    H, W = img.shape[:2]
    bg = float(np.median(img))
    yy, xx = np.mgrid[:H, :W]
    if kind == "ring":  # an annular ghost around the brightest pixel
        cy, cx = np.unravel_index(np.argmax(img.sum(axis=2)), (H, W))
        R = rng.uniform(0.12, 0.25) * min(H, W)
        r = np.hypot(yy - cy, xx - cx)
        ring = np.exp(-0.5 * ((r - R) / 1.5) ** 2)
        # relative to the signal it lies on: a ring crossing a bright source's halo at a few
        # times the *background* level changes that halo by ~0.02 % and is invisible
        level = max(bg, float(np.median(img[ring > 0.5])))
        img += (rng.uniform(2.0, 5.0) * level * ring)[:, :, None]
    elif kind == "hot_pixels":  # a cluster of hot pixels (a defect)
        cy, cx = rng.integers(H // 4, 3 * H // 4), rng.integers(W // 4, 3 * W // 4)
        n = int(rng.integers(20, 60))
        ys = np.clip(cy + rng.normal(0, 3, n).round().astype(int), 0, H - 1)
        xs = np.clip(cx + rng.normal(0, 3, n).round().astype(int), 0, W - 1)
        # relative to the signal it lies on (a cluster on a lit wall at a few times the
        # frame's median is lost in its noise)
        level = max(bg, float(np.median(img[ys, xs])))
        img[ys, xs] += rng.uniform(5.0, 30.0, n)[:, None] * level
    elif kind == "column_step":  # the columns right of x0 read a different gain
        x0 = int(rng.integers(W // 4, 3 * W // 4))
        s = rng.choice([-1.0, 1.0]) * rng.uniform(0.15, 0.4)
        img[:, x0:] *= 1.0 + s
    elif kind == "row_offsets":  # a random offset per row
        img += (rng.normal(0, 0.5, H) * bg)[:, None, None]
        img = np.clip(img, 0.0, None)
    else:
        raise ValueError(kind)
    return img


def _injector(kind: str, seed: int):
    """``optical -> optical`` with out-of-registry effect ``kind`` drawn from ``seed``."""
    def inject(optical):
        return inject_out_of_registry(kind, optical, np.random.default_rng(seed))
    return inject


def _case_list(trials: int, scenes=("analytic",)) -> list[tuple[str, object, str]]:
    """``(label, what, scene)``: trial ``k`` of each case on ``scenes[k % len(scenes)]``."""
    n = len(scenes)
    cases = [(name, name, scenes[k % n]) for name in TRIAL_BOUNDS for k in range(trials)]
    cases += [("null", None, scenes[k % n]) for k in range(trials)]
    half = max(2, trials // 2)
    cases += [("oor:" + o, o, scenes[k % n]) for o in OUT_OF_REGISTRY for k in range(half)]
    cases += [("pair", p, scenes[(k + i) % n]) for i, p in enumerate(PAIRS)
              for k in range(half)]
    return cases


def run_trial(profile, label, what, seed: int, candidates=None, scene: str = "analytic",
              frames=None) -> dict:
    """One trial of case ``label`` (``what``: the effect, pair or out-of-registry kind) on
    ``scene`` (``frames``: its :class:`~simgen.gap.scenes.SceneFrame` list, ``None`` for the
    analytic scene)."""
    from simgen.gap.diagnose import GapProblem
    from simgen.gap.scenes import draw_scene

    rng = np.random.default_rng([seed, 11])
    W, H = SIZES[int(rng.integers(len(SIZES)))]
    rad, T, source = draw_scene(frames, (W, H), rng)
    H, W = rad.shape[:2]
    truth: list = []
    names = list(what) if label == "pair" else [] if label == "null" or \
        label.startswith("oor:") else [what]
    redraws, seen = 0, True
    if names:
        truth = [(n, draw_params(n, rng)) for n in names]
        while not (seen := visible(profile, rad, T, truth)) and redraws < MAX_REDRAWS:
            redraws += 1
            truth = [(n, draw_params(n, rng, amplitude_scale(redraws))) for n in names]
    if label.startswith("oor:"):
        inject = _injector(what, int(rng.integers(1 << 30)))
        while not (seen := visible(profile, rad, T, [], inject)) and redraws < MAX_REDRAWS:
            inject = _injector(what, int(rng.integers(1 << 30)))
            redraws += 1
    cam = Camera(profile, effects=truth)
    opt = cam.optical_image(rad)
    if label.startswith("oor:"):
        opt = inject(opt)
    real = cam.capture(opt, T, seed=int(rng.integers(1 << 30)), white_balance="none").linear
    prob = GapProblem(rad, real, Camera(profile, effects=[]), T)
    rep = prob.diagnose(candidates)
    v = rep["verdict"]
    cands = {c["effect"]: c for c in rep["candidates"]}
    top = rep["candidates"][0]["effect"] if rep["candidates"] else None
    names = [n for n, _ in truth]
    row = {"case": label, "scene": scene, "scene_source": source,
           "truth": [{"effect": n, **p} for n, p in truth], "size": [W, H],
           "exposure_ms": T, "verdict": v["kind"], "verdict_effects": v.get("effects", []),
           "verdict_text": v["text"], "top1": top, "gap_before": rep["gap_before"],
           "noise_floor": rep["noise_floor"], "z": rep["excess_test"]["z"],
           "structure": v.get("structure"), "redraws": redraws, "testable": bool(seen)}
    if label == "null":
        row["correct"] = v["kind"] == "no gap"
    elif label.startswith("oor:"):
        row["correct"] = v["kind"] in ("unexplained", "partly explained")
    elif label == "pair":
        row["correct"] = set(names) <= set(v.get("effects", []))
    else:
        row["explained_test"] = cands[what]["explained_test"] if what in cands else 0.0
        row["top1_correct"] = top == what
        row["correct"] = v["kind"] == "explained" and v.get("effects") == [what]
    return row


def _verdict_label(row) -> str:
    if row["verdict"] in ("no gap", "unexplained"):
        return row["verdict"]
    return ("explained: " if row["verdict"] == "explained" else "partly: ") + \
        " + ".join(row["verdict_effects"])


def _measures(rows) -> dict:
    """The validation's measures over the testable ``rows`` (``None`` where a case is absent:
    n/a); the confusion matrix over all rows, untestable ones as ``untestable: <verdict>``."""
    conf: dict = defaultdict(Counter)
    for r in rows:
        conf[r["case"]][("" if r.get("testable", True) else "untestable: ")
                        + _verdict_label(r)] += 1
    untestable = sum(not r.get("testable", True) for r in rows)
    rows = [r for r in rows if r.get("testable", True)]
    reg = [r for r in rows if r["case"] in TRIAL_BOUNDS]
    nul = [r for r in rows if r["case"] == "null"]
    oor = [r for r in rows if r["case"].startswith("oor:")]
    par = [r for r in rows if r["case"] == "pair"]

    def frac(xs, key="correct"):
        return float(np.mean([x[key] for x in xs])) if xs else None

    return {"n_cases": len(rows) + untestable, "untestable": untestable,
            "top1_accuracy": frac(reg, "top1_correct"), "verdict_accuracy": frac(reg),
            "median_explained": float(np.median([r["explained_test"] for r in reg]))
            if reg else None,
            "null_correct": frac(nul), "unexplained_correct": frac(oor), "pair_recall": frac(par),
            "confusion": {k: dict(v) for k, v in conf.items()}}


def validate_trials(profile, trials: int = 10, seed: int = 0, candidates=None,
                    cases=None, progress: bool = False, workers: int = 1,
                    scenes=SCENE_NAMES, dataset=None) -> dict:
    """Run the validation (see the module docstring); ``cases`` restricts the case labels
    (e.g. ``["null", "ghosts"]``), ``scenes`` the scenes (:data:`simgen.gap.scenes.
    SCENE_NAMES`); ``dataset``: a generated dataset whose frames are the rendered scenes
    (default: the built-in renders, :func:`simgen.gap.scenes.builtin_frames`)."""
    from simgen.gap.scenes import scene_frames

    scenes = tuple(scenes)
    frames = scene_frames(profile, scenes, dataset)
    todo = [(lab, what, sc) for lab, what, sc in _case_list(trials, scenes)
            if cases is None or lab in cases or lab.split(":")[0] in cases]
    args = [(profile, lab, what, seed * 100003 + i, candidates, sc, frames[sc]) for i, (lab, what, sc)
            in enumerate(todo)]
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers) as pool:
            rows = list(pool.map(_run, args))
    else:
        it = args
        if progress:
            from tqdm import tqdm

            it = tqdm(args, desc="gap validate", unit="trial")
        rows = [_run(a) for a in it]
    reg = [r for r in rows if r["case"] in TRIAL_BOUNDS and r["testable"]]
    per_effect = {n: {"top1": float(np.mean([r["top1_correct"] for r in reg if r["case"] == n])),
                      "verdict_correct": float(np.mean([r["correct"] for r in reg
                                                        if r["case"] == n])),
                      "median_explained": float(np.median([r["explained_test"] for r in reg
                                                           if r["case"] == n])),
                      "n": sum(r["case"] == n for r in reg),
                      "untestable": sum(r["case"] == n and not r["testable"] for r in rows)}
                  for n in TRIAL_BOUNDS if any(r["case"] == n for r in reg)}
    sources = {sc: "analytic night scene (simgen.render.analytic), a seed per trial"
               if frames[sc] is None else [f.source for f in frames[sc]] for sc in scenes}
    return {"camera": profile.id, "trials": trials, "seed": seed, **_measures(rows),
            "per_effect": per_effect, "scenes": sources,
            "per_scene": {sc: _measures([r for r in rows if r["scene"] == sc]) for sc in scenes},
            "rows": rows}


def _run(a):
    return run_trial(*a)
