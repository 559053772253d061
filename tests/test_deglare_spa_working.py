"""spa's working in the score report: what
:mod:`deglare.methods.spa.working` collects, how the runner keeps spa's result, the dataset's
true radiance, and the report section with its figures."""

import html
import json

import numpy as np
import pytest
from scipy import ndimage

from deglare.dataset_samples import dataset_samples
from deglare.methods.spa import spa, spa_estimate
from deglare.methods.spa.working import collect, radiance_summary
from deglare.report import write_report
from deglare.runner import MethodRunner, resolve_methods
from deglare.samples import Sample
from deglare.scoring import Options, score_samples
from simgen.camera.convolve import convolve
from simgen.camera.gsf import ParametricGSF

S = 100.0  # clip level


def _scene(H=96, W=128):
    """Road 1-3 (no black pixel), a compact lamp of 5e4 (a true source) and a wide surface at
    1.3 x the clip level (a true surface: it holds less than 2 x its clip content)."""
    yy, xx = np.mgrid[:H, :W]
    X = (1.0 + 2.0 * yy / H)[:, :, None] * np.ones((1, 1, 3))
    X[(yy - 30) ** 2 + (xx - 30) ** 2 <= 4] = 5e4
    X[55:80, 70:120] = 1.3 * S
    return X


@pytest.fixture(scope="module")
def case():
    gsf = ParametricGSF.exp(0.95, 3e-4, 0.5, 0.6)
    X = _scene()
    Y = np.minimum(convolve(X, gsf), S)
    res = spa_estimate(Y, gsf, saturation=S)
    return X, Y, gsf, res, collect(res, Y, gsf, S, truth=X, ideal=np.minimum(X, S))


def test_true_radiance_per_component_is_the_sum_over_its_footprint(case):
    X, Y, gsf, res, wk = case
    mask = Y >= S
    comps = wk.summary["components"]
    assert len(comps) == len(res.sources) > 0
    for d in comps:
        c = d["channel"]
        lab, _ = ndimage.label(mask[:, :, c], structure=np.ones((3, 3)))
        cy, cx = (int(round(v)) for v in d["centroid_yx"])
        k = lab[cy, cx] if lab[cy, cx] else np.bincount(
            lab[max(cy - 3, 0):cy + 4, max(cx - 3, 0):cx + 4].ravel())[1:].argmax() + 1
        assert d["area_px"] == int((lab == k).sum())
        assert d["true"] == pytest.approx(float(X[:, :, c][lab == k].sum()), rel=1e-9)
        assert d["ratio"] == pytest.approx(d["estimated"] / d["true"])
        assert d["true_class"] == ("source" if d["true"] >= 2.0 * d["clip_content"]
                                   else "surface")
        assert d["true_lamp"] == (d["true"] >= 10.0 * d["clip_content"])


def test_the_lamp_is_a_true_source_and_the_wide_surface_is_not(case):
    _, _, _, _, wk = case
    by_pos = {}
    for d in wk.summary["components"]:
        by_pos.setdefault("lamp" if d["centroid_yx"][0] < 45 else "surface", []).append(d)
    assert {d["true_class"] for d in by_pos["lamp"]} == {"source"}
    assert {d["true_class"] for d in by_pos["surface"]} == {"surface"}
    # the 5e4 lamp holds far more than 10 x its clip content; the 1.3 x surface is no lamp
    assert all(d["true_lamp"] for d in by_pos["lamp"])
    assert not any(d["true_lamp"] for d in by_pos["surface"])
    # the overlay map marks each class where spa put it
    cls = wk.classes
    for d in wk.summary["components"]:
        cy, cx = (int(round(v)) for v in d["centroid_yx"])
        assert cls[cy, cx] >= (2 if d["class"] == "source" else 1)
    assert (cls == 0).mean() > 0.8


def test_working_reports_dark_points_stray_estimate_and_solver(case):
    X, Y, gsf, res, wk = case
    s = wk.summary
    assert s["dark_points"] == res.info["dark_points"] == wk.dark_yx[0].size
    dy, dx = wk.dark_yx
    assert not (Y[dy, dx] >= S).any()  # dark points are unsaturated
    assert s["truth_check"]["median_ratio"] == pytest.approx(1.0)
    for ch in s["channels"]:
        assert ch["solver"] == "optimal"
        assert "lower envelope" in ch["stray_estimate"]
        # the scene's own share at D: g(0) X / Y there, in (0, 1] without noise
        assert 0 < ch["dark_scene_share_true"] <= 1.0 + 1e-9
    json.dumps(s)  # JSON-ready


def test_radiance_summary_counts_by_hand():
    comps = [{"class": "source", "true_class": "source", "estimated": 2.0, "true": 1.0,
              "ratio": 2.0, "true_lamp": True},
             {"class": "surface", "true_class": "source", "estimated": 1.0, "true": 4.0,
              "ratio": 0.25},
             {"class": "surface", "true_class": "surface", "estimated": 1.0, "true": 1.0,
              "ratio": 1.0},
             {"class": "source", "true_class": None, "estimated": 1.0, "true": None}]
    r = radiance_summary(comps)
    assert r["components"] == 4 and r["with_truth"] == 3
    assert r["true_source"] == {"n": 2, "median_ratio": 1.125, "median_abs_error": 0.875}
    assert r["true_lamp"] == {"n": 1, "median_ratio": 2.0, "median_abs_error": 1.0}
    assert r["confusion"] == {"source_as_source": 1, "source_as_surface": 1,
                              "surface_as_source": 0, "surface_as_surface": 1}
    assert r["total_ratio"] == pytest.approx(4.0 / 6.0)
    assert radiance_summary([])["with_truth"] == 0  # nothing to compare: no ratio, not 1


def test_guarded_or_unsaturated_capture_says_so():
    gsf = ParametricGSF.exp(0.95, 3e-4, 0.5, 0.6)
    Y = np.full((40, 40, 3), 10.0)
    res = spa_estimate(Y, gsf, saturation=S)
    wk = collect(res, Y, gsf, S)
    assert "no saturated pixel" in wk.summary["note"] and "channels" not in wk.summary


def _sample(X, gsf, name):
    Y = np.minimum(convolve(X, gsf), S).astype(np.float32)
    enc = lambda a: np.clip(np.asarray(a, np.float64) / S, 0, 1) ** (1 / 2.2)  # noqa: E731
    free = np.minimum(X, S).astype(np.float32)
    data = {("linear", "glare"): Y, ("encoded", "glare"): enc(Y),
            ("linear", "glare_free"): free, ("encoded", "glare_free"): enc(free),
            ("encoded", "uniform_gt"): enc(free), ("linear", "glare_free_ideal"): free}

    def load(domain, kind, view):
        if view or (domain, kind) not in data:
            raise KeyError((domain, kind))
        return data[(domain, kind)]

    return Sample(frame_id=name, sequence=name, frame_index=0, camera="cam", exposure_index=0,
                  exposure_ms=1.0, exposure_stops=None, tf="gamma", tf_params={}, bits=8,
                  glare_level="high", saturation_dn=S, gsf=gsf, load=load,
                  true_radiance=lambda: X.astype(np.float32))


def test_runner_keeps_spa_result_without_changing_output():
    gsf = ParametricGSF.exp(0.95, 3e-4, 0.5, 0.6)
    s = _sample(_scene(), gsf, "a")
    runner = MethodRunner(max_cached=1)
    m_spa = resolve_methods("spa")[1]
    lin, _ = runner.run(m_spa, s, "glare")
    np.testing.assert_array_equal(lin, spa(s.load("linear", "glare", ""), gsf, saturation=S))
    det = runner.detail(m_spa, s, "glare")
    np.testing.assert_array_equal(det.output, lin)
    wiener = resolve_methods("wiener")[1]
    runner.run(wiener, s, "glare")
    assert runner.detail(wiener, s, "glare") is None  # Wiener has no working
    assert runner.detail(m_spa, s, "glare") is None  # evicted with spa's cached output


def test_report_shows_spa_working_with_figures(tmp_path):
    gsf = ParametricGSF.exp(0.95, 3e-4, 0.5, 0.6)
    X2 = _scene()
    X2[10:20, 90:100] = 3e3
    samples = [_sample(_scene(), gsf, "a"), _sample(X2, gsf, "b")]
    res = score_samples(samples, resolve_methods("wiener,spa"),
                        Options(perception=False, reference=False, n_boot=50))
    rows = [r for r in res.rows if r["method"] == "spa"]
    assert all("spa_working" in r for r in rows)
    assert all("spa_working" not in r for r in res.rows if r["method"] != "spa")
    paths = write_report(res, tmp_path)
    md = (tmp_path / "report.md").read_text()
    assert "## spa's working" in md and "| a cam e00 | high |" in md
    table = [ln for ln in md.splitlines() if ln.startswith("| capture |")][0]
    assert table.count("|") == 15  # 14 columns: no stray pipe in a header
    assert "plots/spa_radiance.png" in md and "gallery/spa_" in md
    for key in ("plot:spa_radiance", "gallery:spa_0"):
        assert paths[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert html.escape("spa's working") in (tmp_path / "report.html").read_text()
    doc = json.loads((tmp_path / "results.json").read_text())
    assert any("spa_working" in r for r in doc["rows"])
    # without figures: the table, no image links
    out2 = tmp_path / "nofig"
    write_report(res, out2, figures=False)
    md2 = (out2 / "report.md").read_text()
    assert "## spa's working" in md2 and "spa_radiance.png" not in md2
    assert not (out2 / "plots").exists()


def test_dataset_true_radiance_is_the_unclipped_noise_free_reference(ci):
    """On a generated dataset: the renders through the camera equal the noise-free reference
    where it is unclipped and reach the clip level where it clips; recomputed here as the glare
    mix of the renders through the sensor's raw response, then the capture record's white
    balance gains and CCM (the processing order WB -> CCM of the capture)."""
    from simgen.camera import Camera
    from simgen.camera.profile import load_profile
    from simgen.dataset.reader import Dataset

    ds = Dataset(ci)
    weights = ds.manifest["recipe"]["mix"]["glare"]
    frames = {f.id: f for f in ds.frames}
    n = 0
    for s in dataset_samples(ci, tfs=["gamma"], exposures=[4]):
        truth = s.true_radiance()
        ideal = s.load("linear", "glare_free_ideal", "")
        fr = frames[s.frame_id]
        cap = fr.captures(camera=s.camera, tf="gamma", exposure_index=4)[0]
        rec = cap.record
        mix = sum(w * fr.group(g) for g, w in weights.items())
        prof = load_profile(s.camera)
        resp = Camera(prof).raw_response(s.exposure_ms)
        # the row sums of the raw response are the record's DN per unit (neutral) radiance
        np.testing.assert_allclose(resp.sum(axis=1), rec["dn_per_unit_radiance"], rtol=1e-6)
        gains = np.asarray(rec["white_balance_gains"], np.float64)
        ccm = np.asarray(rec.get("ccm") or np.eye(3), np.float64)
        # no lens effects in the ci recipe: the glare-free optics pass the radiance unchanged
        hand = np.einsum("ij,hwj->hwi", ccm, np.einsum("ij,hwj->hwi", resp, mix) * gains)
        np.testing.assert_allclose(truth, hand, rtol=1e-4, atol=1e-3)
        white = np.asarray(rec["linear_white_dn"], np.float64)
        # the reference also holds the dark current's mean (not radiance), through WB and CCM
        sen = prof.sensor
        d_raw = sen.dark_current_e_per_s * s.exposure_ms * 1e-3 * sen.conversion_gain_dn_per_e
        dark = ccm @ (gains * d_raw)
        # (the output range also clips negative CCM results at 0)
        unclipped = (ideal < 0.5 * white).all(axis=2) & ((truth + dark) > 0).all(axis=2)
        np.testing.assert_allclose((truth + dark)[unclipped], ideal[unclipped], rtol=1e-4,
                                   atol=1e-2)
        # where the reference clips in a channel, the light reached the white level either
        # after the CCM in that channel or before it in some channel (the CCM mixes channels)
        clip = ideal >= white * (1 - 1e-4)
        pre = np.linalg.solve(ccm, truth.reshape(-1, 3).T).T.reshape(truth.shape) + gains * d_raw
        over_after = truth >= white * (1 - 1e-3)
        over_before = (pre >= white.min() * (1 - 1e-3)).any(axis=2, keepdims=True)
        assert clip.any() and (over_after | over_before)[clip].all()
        n += 1
    assert n > 0


def test_sample_working_uses_the_capture_clip_level(monkeypatch):
    """The working labels the clipped set at the level spa ran with: the capture's
    ``linear_white_dn`` (white balance, white clip, CCM), not saturation x gains (which would
    leave the red and blue clipped sets empty when the gains exceed 1)."""
    import deglare.working as dw
    from deglare.samples import Sample

    seen = {}
    monkeypatch.setattr(dw, "collect", lambda res, img, gsf, sat, params, truth, ideal:
                        seen.setdefault("sat", np.asarray(sat)))
    img = np.zeros((4, 4, 3))
    s = Sample(frame_id="f", sequence="q", frame_index=0, camera="c", exposure_index=0,
               exposure_ms=1.0, exposure_stops=None, tf="linear", tf_params={}, bits=8,
               glare_level="high", saturation_dn=4031.0, wb_gains=(2.0, 1.0, 1.7),
               linear_white_dn=(4031.0, 4031.0, 4031.0),
               load=lambda domain, kind, view: img)
    dw.sample_working(s, None)
    assert seen["sat"].tolist() == [4031.0, 4031.0, 4031.0]
