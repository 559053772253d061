"""spa's per-glare-level acceptance rules, on small full camera-model captures.

The scenes are written here (numpy, no renderer): a road whose radiance is a gradient times a
blocky texture (no black pixel, as in rendered scenes), an extended bright sign, and per level
lamps of known radiance (low: none; moderate: two compact lamps that just clip; high: three
bright lamps and a red light). They go through :class:`simgen.camera.model.Camera` with the
IDS UI-3860CP profile (noise, RGGB CFA, demosaic, white balance, gamma, 8 bits) and its GSF;
the level of each capture is the dataset's own rule (:func:`simgen.dataset.plan.glare_level`
on :func:`~simgen.dataset.plan.glare_statistics`), asserted. Scoring goes through deglare's
public path (:func:`deglare.scoring.score_samples`), and PSNR and log-RMSE of the input and of
spa are recomputed here with numpy from their definitions (PSNR of the encoded images, peak
1; RMSE of log10 Rec.709 luminance over the unsaturated pixels, floor 1e-3 x the clip level).

Rules, on the level means: at every level ``PSNR(spa) >= PSNR(input) -
0.2 dB`` and ``logRMSE(spa) <= logRMSE(input)`` (within 5 % at low glare); moderate:
``logRMSE(spa) <= 0.9 x logRMSE(input)``; high: ``logRMSE(spa) <= logRMSE(wiener)``. Each
against both references: the glare-free capture with the same noise (keys ``psnr_db``,
``log_rmse``) and the noise-free glare-free reference (``psnr_db_ideal``, ``log_rmse_ideal``).
These captures are well exposed; the low rule on dark captures (the datasets' low level) is
:func:`test_low_glare_dark_captures_keep_the_input_psnr`.
"""

import numpy as np
import pytest

from deglare.methods.spa import spa
from deglare.runner import resolve_methods
from deglare.samples import Sample
from deglare.scoring import Options, score_samples
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.dataset.plan import glare_level, glare_statistics

PROFILE = "ids_ui3860cp"
TF = "gamma"
SEEDS = (0, 1, 2, 3)
LEVELS = ("low", "moderate", "high")
REC709 = np.array([0.2126, 0.7152, 0.0722])  # ITU-R BT.709 luma weights
SIGN = 30.0  # the sign's radiance; the exposure puts it at 60 % of the clip level


def scene(seed: int, level: str, H: int = 120, W: int = 200) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:H, :W]
    base = 0.3 + 1.5 * (yy / H)[:, :, None] * np.array([1.0, 0.9, 0.8])
    X = base * np.kron(rng.uniform(0.5, 1.5, (H // 10, W // 10, 3)), np.ones((10, 10, 1)))
    X[50:70, 150:180] = [SIGN, SIGN, 0.93 * SIGN]
    lamps = {"low": [], "moderate": [(30, 40, 1, 2e4), (35, 100, 1, 1.5e4)],
             "high": [(30, 40, 2, 4e4), (35, 100, 2, 3e4), (80, 60, 1, 2e5)]}[level]
    for cy, cx, r, L in lamps:
        cy, cx = cy + int(rng.integers(-5, 6)), cx + int(rng.integers(-5, 6))
        X[(yy - cy) ** 2 + (xx - cx) ** 2 <= r * r] = L
    if level == "high":
        X[(yy - 20) ** 2 + (xx - 160) ** 2 <= 4] = [2e4, 2e3, 1e3]  # a red signal light
        X[50:70, 150:180] *= 2.7  # the sign clips: 1.6 x the clip level (an extended surface)
        X[40:60, 85:115] = [150.0, 150.0, 140.0]  # a tunnel exit, 3 x the clip level
        if seed % 2:  # lit walls clip over a third of the frame at 1.1-1.9 x the clip level
            X[:45] = X[:45] * 0 + SIGN / 0.6 * rng.uniform(1.1, 1.9, (45, W, 1))
    return X


def make_sample(cam: Camera, seed: int, level: str, exposure: float = 1.0
                ) -> tuple[Sample, dict]:
    X = scene(seed, level)
    prof, sen = cam.profile, cam.profile.sensor
    t = exposure * 0.6 * sen.saturation_dn / (SIGN * cam.dn_per_unit_radiance(1.0)[1])
    og, of = cam.optical_image(X), cam.optical_image(X, glare_free=True)
    g = cam.capture(og, t, tf=TF, bits=8, seed=100 + seed)
    f = cam.capture(of, t, tf=TF, bits=8, seed=100 + seed, glare_free=True)
    st = glare_statistics(cam.mean_linear(og, t), cam.mean_linear(of, t, glare_free=True),
                          sen.saturation_dn, g.saturated)
    data = {("linear", "glare"): g.linear, ("encoded", "glare"): g.encoded,
            ("linear", "glare_free"): f.linear, ("encoded", "glare_free"): f.encoded,
            ("encoded", "uniform_gt"): f.encoded,
            ("linear", "glare_free_ideal"): cam.expected_linear(of, t, glare_free=True)}

    def load(domain, kind, view):
        if view or (domain, kind) not in data:
            raise KeyError((domain, kind, view))
        return data[(domain, kind)]

    s = Sample(frame_id=f"{level}/{seed:06d}", sequence=level, frame_index=seed,
               camera=prof.id, exposure_index=0, exposure_ms=t, exposure_stops=None, tf=TF,
               tf_params=dict(prof.tf_params_for(TF)), bits=8,
               glare_level=glare_level(st["saturated_fraction"], st["glare_energy"]),
               saturation_dn=float(sen.saturation_dn), wb_gains=tuple(g.meta["white_balance_gains"]),
               gsf=cam.gsf, load=load, saturated_loader=lambda: g.saturated,
               true_radiance=lambda: (of * (cam.dn_per_unit_radiance(t)
                                            * np.asarray(g.meta["white_balance_gains"]))
                                      ).astype(np.float32))
    return s, {"level": level, "glare": g, "free": f, "stats": st}


@pytest.fixture(scope="module")
def scored():
    cam = Camera(load_profile(PROFILE))
    made = [make_sample(cam, seed, level) for level in LEVELS for seed in SEEDS]
    res = score_samples([s for s, _ in made], resolve_methods("wiener,spa"),
                        Options(perception=False, reference=False, n_boot=200))
    means = {(a["glare_level"], a["method"]): a for a in res.by_level}
    return made, res, means


def _psnr(a, b):
    return 10 * np.log10(1.0 / np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2))


def _log_rmse(a, b, mask, floor):
    la = np.log10(np.maximum(np.asarray(a, float) @ REC709, floor))
    lb = np.log10(np.maximum(np.asarray(b, float) @ REC709, floor))
    return float(np.sqrt(np.mean((la - lb)[mask] ** 2)))


def test_captures_have_the_intended_glare_levels(scored):
    made, _, _ = scored
    assert [s.glare_level for s, _ in made] == [lv for lv in LEVELS for _ in SEEDS], \
        [(s.frame_id, m["stats"]) for s, m in made]


def test_metrics_match_an_independent_computation(scored):
    """The scorer's PSNR and log-RMSE of the input and of spa equal numpy's, per capture."""
    made, res, _ = scored
    rows = {(r["frame_id"], r["method"]): r for r in res.rows}
    for s, m in made:
        g, f = m["glare"], m["free"]
        floor = 1e-3 * s.saturation_dn
        unsat = ~g.saturated
        r = rows[(s.frame_id, "input")]
        assert r["psnr_db"] == pytest.approx(_psnr(g.encoded, f.encoded), abs=1e-9)
        assert r["log_rmse"] == pytest.approx(_log_rmse(g.linear, f.linear, unsat, floor),
                                              abs=1e-9)
        out = spa(g.linear, s.gsf, saturation=s.saturation_dn * np.asarray(s.wb_gains))
        r = rows[(s.frame_id, "spa")]
        assert r["psnr_db"] == pytest.approx(_psnr(s.encode(out), f.encoded), abs=1e-6)
        assert r["log_rmse"] == pytest.approx(_log_rmse(out, f.linear, unsat, floor), abs=1e-6)


def test_spa_working_is_reported_per_capture(scored):
    """Each spa row carries its working; the truth agrees with the noise-free reference where
    that is unclipped, and the solver status is recorded per clipped channel."""
    made, res, _ = scored
    estimated = 0
    for r in (r for r in res.rows if r["method"] == "spa"):
        w = r["spa_working"]
        if r["glare_level"] == "low":
            assert "note" in w  # nothing clipped: spa is Wiener
            continue
        if "note" in w:  # the guard (package docstring): over 18 % clipped, Wiener
            assert "Wiener on the clipped capture" in w["note"], w["note"]
            assert r["saturated_fraction"] > 0.15
            continue
        estimated += 1
        assert w["dark_points"] >= 3
        assert w["truth_check"]["median_ratio"] == pytest.approx(1.0, abs=0.01)
        chans = [c for c in w["channels"] if c["saturated_px"]]
        assert chans and all(c["solver"] == "optimal" for c in chans), chans
        assert w["radiance"]["with_truth"] == len(w["components"]) > 0
    assert estimated >= 4


# rules that fail on spa on these captures, with the measured level means (4 captures per
# level), marked xfail with the numbers; none now
# (psnr-high failed on d7de62b: 19.92 dB against the input's 21.50, from the two captures whose
# walls clip over a third of the frame; it holds since spa's guard, now at 18 % clipped)
MEASURED: dict = {}


def _level(means, level, method, key):
    return float(means[(level, method)][key])


def _check(rule: str, value: float, bound: float, ok: bool):
    assert ok, f"{rule}: {value:.4f} vs bound {bound:.4f}"


REFS = ("", "_ideal")  # the glare-free capture (same noise) and the noise-free reference


@pytest.mark.parametrize("ref", REFS)
@pytest.mark.parametrize("level", LEVELS)
def test_psnr_at_least_input_minus_0p2(scored, level, ref, request):
    _, _, means = scored
    k = "psnr_db" + ref
    v, b = _level(means, level, "spa", k), _level(means, level, "input", k) - 0.2
    _xfail_known(request, f"psnr{ref}-{level}")
    _check(f"{level}: {k}(spa) >= {k}(input) - 0.2", v, b, v >= b)


@pytest.mark.parametrize("ref", REFS)
@pytest.mark.parametrize("level", LEVELS)
def test_log_rmse_at_most_input(scored, level, ref, request):
    _, _, means = scored
    k = "log_rmse" + ref
    slack = 1.05 if level == "low" else 1.0
    v = _level(means, level, "spa", k)
    b = slack * _level(means, level, "input", k)
    _xfail_known(request, f"logrmse{ref}-{level}")
    _check(f"{level}: {k}(spa) <= {slack} x {k}(input)", v, b, v <= b)


@pytest.mark.parametrize("ref", REFS)
def test_moderate_log_rmse_at_most_0p9_input(scored, ref, request):
    _, _, means = scored
    k = "log_rmse" + ref
    v = _level(means, "moderate", "spa", k)
    b = 0.9 * _level(means, "moderate", "input", k)
    _xfail_known(request, f"logrmse{ref}-moderate-0.9")
    _check(f"moderate: {k}(spa) <= 0.9 x {k}(input)", v, b, v <= b)


@pytest.mark.parametrize("ref", REFS)
def test_high_log_rmse_at_most_wiener(scored, ref, request):
    _, _, means = scored
    k = "log_rmse" + ref
    v = _level(means, "high", "spa", k)
    b = _level(means, "high", "wiener", k)
    _xfail_known(request, f"logrmse{ref}-high-wiener")
    _check(f"high: {k}(spa) <= {k}(wiener)", v, b, v <= b)


def _xfail_known(request, key):
    """Rules that fail on main's spa are expected failures (not strict: a fix turns them into
    passes), with the numbers measured on main in the reason."""
    if key in MEASURED:
        request.applymarker(pytest.mark.xfail(reason=MEASURED[key], strict=False))


DARK_PROFILE = "canon_eos2000d"  # g0 = 0.85 at this size: plain deconvolution's noise gain 1.5 dB
DARK_EXPOSURE = 0.03  # the sign at 1.8 % of the clip level: a dataset sweep's darkest exposure


def test_low_glare_dark_captures_keep_the_input_psnr():
    """Low glare on dark captures (the darkest exposure of a sweep, where the datasets' low
    level lives: the noise and the ISP's rectified noise floor dominate): PSNR(spa) >=
    PSNR(input) - 0.2 dB against both references, recomputed here with numpy; the same
    captures through spa without the noise weighting (plain Wiener at step 5: the 1 / g0 noise
    gain) miss the rule, so these captures test it."""
    cam = Camera(load_profile(DARK_PROFILE))
    got = {"input": [], "spa": [], "plain": []}
    got_id = {"input": [], "spa": [], "plain": []}
    for seed in SEEDS:
        s, m = make_sample(cam, seed, "low", exposure=DARK_EXPOSURE)
        assert s.glare_level == "low", m["stats"]
        g, f = m["glare"], m["free"]
        ideal_enc = s.encode(s.load("linear", "glare_free_ideal", ""))
        lv = s.saturation_dn * np.asarray(s.wb_gains)
        outs = {"input": g.linear, "spa": spa(g.linear, s.gsf, saturation=lv),
                "plain": spa(g.linear, s.gsf, saturation=lv, keep_noise=False)}
        for k, o in outs.items():
            e = g.encoded if k == "input" else s.encode(o)
            got[k].append(_psnr(e, f.encoded))
            got_id[k].append(_psnr(e, ideal_enc))
    for ref, d in (("glare-free capture", got), ("noise-free reference", got_id)):
        pi, ps, pp = (float(np.mean(d[k])) for k in ("input", "spa", "plain"))
        _check(f"low, dark, vs the {ref}: PSNR(spa) >= PSNR(input) - 0.2", ps, pi - 0.2,
               ps >= pi - 0.2)
        assert pp < pi - 0.2, (ref, pp, pi)


def _bench():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "spa_levels.py"
    spec = importlib.util.spec_from_file_location("spa_levels_bench", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmark_rules_by_hand():
    """benchmarks/spa_levels.py's PASS / FAIL on hand-made level means (and n/a, never PASS,
    for a level without captures)."""
    rules = _bench().rules
    m = {"low": {"input": {"psnr_db": 30.0, "log_rmse": 0.100},
                 "spa": {"psnr_db": 29.85, "log_rmse": 0.104}},  # -0.15 dB, +4 %: PASS
         "moderate": {"input": {"psnr_db": 27.0, "log_rmse": 0.20},
                      "spa": {"psnr_db": 26.7, "log_rmse": 0.19}}}  # -0.3 dB, 0.95 x: FAIL
    got = {(r["level"], r["rule"]): r["status"] for r in rules(m)}
    assert got[("low", "psnr_db(spa) >= psnr_db(input) - 0.2")] == "PASS"
    assert got[("low", "log_rmse(spa) <= 1.05 x log_rmse(input)")] == "PASS"
    assert got[("moderate", "psnr_db(spa) >= psnr_db(input) - 0.2")] == "FAIL"
    assert got[("moderate", "log_rmse(spa) <= 1 x log_rmse(input)")] == "PASS"
    assert got[("moderate", "log_rmse(spa) <= 0.9 x log_rmse(input)")] == "FAIL"
    assert {s for (lv, _), s in got.items() if lv == "high"} == {"n/a"}
    m["low"]["spa"]["log_rmse"] = 0.106  # 6 % above the input: outside the 5 %
    assert {(r["level"], r["rule"]): r["status"] for r in rules(m)}[
        ("low", "log_rmse(spa) <= 1.05 x log_rmse(input)")] == "FAIL"
