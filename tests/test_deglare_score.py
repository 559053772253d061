"""The scorer on synthetic paired captures with known answers, the dataset reader, the report,
the CLI and real photos (skipped when absent)."""

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from deglare import real, stress
from deglare.dataset_samples import dataset_samples
from deglare.protocol import BASELINE, trend
from deglare.report import markdown_section, write_report
from deglare.runner import MethodEntry
from deglare.samples import Labels, Sample
from deglare.scoring import Options, score_samples
from simgen.camera.convolve import convolve
from simgen.camera.gsf import ParametricGSF
from simgen.camera.transfer import dequantise, encode, quantise
from simgen.errors import InputError

H, W = 72, 128
SAT = 1000.0
FOCAL, BASELINE_M, DISP = 100.0, 0.2, 4
GSF = ParametricGSF.exp(0.95, 0.002, 0.5, 0.6)
EXPOSURES = [(1.0, 10.0), (4.0, 40.0), (16.0, 160.0)]  # (ms, DN per cd/m^2)
TFS = ["gamma", "log"]


def _scene(t):
    """Radiance (cd/m^2) of frame t: background, road, two lane lines, two moving boxes, and a
    4x4 glare source; returns (glare scene, uniform-light scene, instance map, objects, lanes)."""
    import cv2

    L = np.full((H, W, 3), 0.5)
    L[H // 2:] = 0.3
    lanes = [[[20.0, H - 1.0], [55.0, H / 2 + 2]], [[110.0, H - 1.0], [75.0, H / 2 + 2]]]
    for (x0, y0), (x1, y1) in lanes:
        cv2.line(L, (int(x0), int(y0)), (int(x1), int(y1)), (3.0, 3.0, 3.0), 2)
    inst = np.zeros((H, W), np.uint16)
    objects = []
    for oid, (x, y, w, h) in enumerate([(30 + 3 * t, 10, 14, 12), (80 - 2 * t, 12, 12, 12)], 1):
        L[y:y + h, x:x + w] = 4.0
        inst[y:y + h, x:x + w] = oid
        objects.append({"id": oid, "track_id": oid, "class_id": 1, "bbox": [x, y, w, h]})
    uniform = L.copy()
    L = L.copy()
    L[4:8, 60:64] = 2e3
    return L, uniform, inst, objects, lanes


def _shift(img, d):
    """Right view of a rectified pair at constant disparity d: right(x) = left(x + d)."""
    out = np.empty_like(img)
    out[:, :-d] = img[:, d:]
    out[:, -d:] = img[:, -1:]
    return out


def blob_detector(image):
    """A test detector: filled bright blobs (luminance above the midpoint of the image's median
    and 99th percentile) at least 6 px tall are vehicles, scored by their mean luminance."""
    import cv2

    y = image[..., :3].mean(axis=2)
    med, top = np.percentile(y, [50, 99])
    n, lab, stats, _ = cv2.connectedComponentsWithStats(
        (y > med + 0.5 * (top - med)).astype(np.uint8), 8)
    out = []
    for i in range(1, n):
        x, yy, w, h, a = stats[i]
        if h >= 6 and w >= 6 and a >= 0.8 * w * h and top > med:
            out.append({"bbox": [float(x), float(yy), float(w), float(h)],
                        "score": float(y[lab == i].mean()), "class_name": "vehicle"})
    return out


def _enc(lin, tf):
    return dequantise(quantise(encode(np.clip(lin / SAT, 0, 1), tf), 8), 8).astype(np.float32)


def make_samples(n_frames=3, lookup=None):
    """Synthetic captures (ideal camera: min(k * (L conv g), sat)) with exact labels."""
    samples = []
    for t in range(n_frames):
        L, U, inst, objects, lanes = _scene(t)
        optical = {"glare": convolve(L, GSF), "glare_free": L, "uniform_gt": U}
        labels = Labels(objects=objects, classes={1: "car"}, instance=inst,
                           depth_m=np.full((H, W), FOCAL * BASELINE_M / DISP),
                           lanes=[{"id": i, "points": p} for i, p in enumerate(lanes)],
                           focal_px=FOCAL, baseline_m=BASELINE_M)
        for ei, (ms, k) in enumerate(EXPOSURES):
            lin = {kind: np.minimum(k * o, SAT).astype(np.float32) for kind, o in optical.items()}
            lin.update({kind + "_right": _shift(v, DISP) for kind, v in list(lin.items())})
            for tf in TFS:
                enc = {kind: _enc(v, tf) for kind, v in lin.items()}
                if lookup is not None:  # the oracle: glare -> glare-free, anything else itself
                    for view in ("", "_right"):
                        lookup[enc["glare" + view].tobytes()] = enc["glare_free" + view]
                        lookup[enc["uniform_gt" + view].tobytes()] = enc["uniform_gt" + view]

                def load(domain, kind, view, lin=lin, enc=enc):
                    d = lin if domain == "linear" else enc
                    return d[kind + view]

                samples.append(Sample(
                    frame_id=f"seq/{t:06d}", sequence="seq", frame_index=t, camera="synth",
                    exposure_index=ei, exposure_ms=ms, exposure_stops=math.log2(ms / 4.0),
                    tf=tf, tf_params={}, bits=8,
                    glare_level=("low", "moderate", "high")[ei], saturation_dn=SAT, gsf=GSF,
                    labels=labels, stereo=True, load=load))
    return samples


@pytest.fixture(scope="module")
def scored():
    lookup = {}
    samples = make_samples(lookup=lookup)
    calls = {"n": 0}

    def oracle(image, gsf, *, saturation):
        return lookup[np.asarray(image, np.float32).tobytes()]

    def veil(image, gsf, *, saturation):
        return 0.5 + 0.5 * image

    def identity(image, gsf, *, saturation):
        calls["n"] += 1
        assert np.allclose(saturation, SAT)
        return image

    methods = [MethodEntry(BASELINE, None, "none"),
               MethodEntry("oracle", oracle, "encoded"),
               MethodEntry("veil", veil, "encoded"),
               MethodEntry("identity", identity, "linear")]
    res = score_samples(samples, methods, Options(detector=blob_detector, min_height_px=6),
                        source="synthetic")
    return res, samples, calls


def _rows(res, method, **kw):
    return [r for r in res.rows if r["method"] == method
            and all(r[k] == v for k, v in kw.items())]


def test_input_psnr_matches_direct_computation(scored):
    res, samples, _ = scored
    for s in samples[:6]:
        g, f = s.load("encoded", "glare", ""), s.load("encoded", "glare_free", "")
        mse = np.mean((g.astype(np.float64) - f) ** 2)
        (row,) = _rows(res, BASELINE, frame_id=s.frame_id, exposure_index=s.exposure_index,
                       tf=s.tf)
        assert row["psnr_db"] == pytest.approx(10 * np.log10(1.0 / mse), rel=1e-9)


def test_oracle_scores_perfectly_and_veil_worse(scored):
    res, _, _ = scored
    for r in _rows(res, "oracle"):
        assert r["psnr_db"] == math.inf
        assert r["ssim"] == pytest.approx(1.0)
        assert abs(r["residual_glare"]) < 0.05  # 8-bit quantisation of the glare-free image
        assert r["cdp"] == pytest.approx(1.0)  # flat patch and ring at the nominal contrast
        assert r["depth_rmse_gt"] < 0.5  # Z = 5 m; SGBM of the exact-disparity pair
    hi_in = _rows(res, BASELINE, exposure_index=2)
    hi_veil = _rows(res, "veil", exposure_index=2)
    assert np.mean([r["psnr_db"] for r in hi_veil]) < np.mean([r["psnr_db"] for r in hi_in])
    # the glare veil at the longest exposure lowers the objects' CDP below the glare-free 1.0
    assert max(r["cdp"] for r in hi_in) < 1.0
    # input residual glare is 1 by definition (all of the input's glare is left)
    assert all(r["residual_glare"] == pytest.approx(1.0) for r in _rows(res, BASELINE))


def test_identity_linear_method_reproduces_the_input_encoding(scored):
    res, samples, calls = scored
    for a, b in zip(_rows(res, BASELINE), _rows(res, "identity")):
        assert a["frame_id"] == b["frame_id"] and a["tf"] == b["tf"]
        assert b["psnr_db"] == pytest.approx(a["psnr_db"], rel=1e-12)
        assert b["od_union_iou_ref"] == pytest.approx(a["od_union_iou_ref"], nan_ok=True)
    # linear-stage outputs are cached across TFs: one call per (frame, exposure, kind, view)
    n_frames, n_exp = 3, len(EXPOSURES)
    assert calls["n"] == n_frames * n_exp * 4  # glare, uniform_gt, left and right


def test_summary_table_trends(scored):
    res, _, _ = scored
    t = res.table
    assert set(t) == {"low", "moderate", "high"}
    assert t["high"]["oracle"]["image (PSNR)"]["trend"] == "up"
    assert t["high"]["veil"]["image (PSNR)"]["trend"] == "down"
    # identity reproduces the input exactly: every difference is 0, every cell level
    for task, cell in t["high"]["identity"].items():
        assert cell["trend"] in ("level", "n/a"), task
        assert cell["trend"] == "n/a" or cell["ci95"] == [0.0, 0.0]
    assert t["high"]["identity"]["OD (mAP50)"]["trend"] == "level"
    assert t["low"]["veil"]["CDP"]["trend"] == "down"
    # every up / down rests on an interval that excludes 0, and on >= 3 units
    for per_m in t.values():
        for cells in per_m.values():
            for c in cells.values():
                if c["trend"] in ("up", "down"):
                    lo, hi = c["ci95"]
                    assert (lo > 0 or hi < 0) and c["n"] >= 3


def test_pooled_tracking_and_ap(scored):
    res, _, _ = scored
    by = {(a["glare_level"], a["method"]): a for a in res.by_level}
    for key in [("low", BASELINE), ("high", "oracle")]:
        a = by[key]
        assert -10 <= a["mota_ref"] <= 1.0 and 0 <= a["od_map50_gt"] <= 1.0
        assert 0 <= a["idf1_gt"] <= 1.0 and a["n_mota_gt"] == 3 * 2 * 2  # frames x TFs x objects
    # one unit per tracked frame: frames x TFs x exposures x methods
    assert len(res.seq_results) == 3 * len(TFS) * len(EXPOSURES) * 4
    # the oracle's output is the glare-free image: the blob detector finds both boxes exactly
    assert by[("high", "oracle")]["od_map50_gt"] == pytest.approx(1.0)
    assert by[("high", "oracle")]["or_accuracy"] == pytest.approx(1.0)
    assert by[("high", "oracle")]["mota_gt"] == pytest.approx(1.0)
    # the oracle's output on the glare capture is the glare-free image, its reference the
    # uniform-light image: the two differ only by the (clipped) source, so detections agree
    # far better than the glare input's
    assert by[("low", "oracle")]["od_union_iou_ref"] > 0.9
    for level in ("low", "moderate", "high"):
        assert by[(level, "oracle")]["od_union_iou_ref"] >= \
            by[(level, BASELINE)]["od_union_iou_ref"]
    assert by[("high", "oracle")]["mota_ref"] >= by[("high", BASELINE)]["mota_ref"]


@pytest.mark.slow
def test_report_files(scored, tmp_path):
    res, _, _ = scored
    paths = write_report(res, tmp_path / "rep")
    md = paths["markdown"].read_text()
    assert "up / level / down" in md and "↑ up" in md and "↓ down" in md
    html = paths["html"].read_text()
    assert html.count("<table>") >= 4 and "plots/image.png" in html
    for task in ("image", "detection", "lanes", "depth", "tracking", "cdp"):
        assert (tmp_path / "rep" / "plots" / f"{task}.png").stat().st_size > 1000
    assert (tmp_path / "rep" / "gallery" / "00.png").is_file()
    doc = json.loads(paths["json"].read_text())
    assert doc["table"]["high"]["oracle"]["image (PSNR)"]["trend"] == "up"
    assert "n=" in md and "[+" in md  # intervals and counts in the summary
    assert "time_ms" not in json.dumps(doc) and (tmp_path / "rep" / "timing.json").is_file()
    assert any(r["psnr_db"] == "inf" for r in doc["rows"])  # JSON-safe infinities
    sec = markdown_section(res, tmp_path / "rep", link_prefix="deglare/")
    assert "](deglare/plots/image.png)" in sec and sec.startswith("## deglare stress test")


def _write_dataset(root: Path, samples):
    """A one-frame dataset of the given synthetic samples, written by simgen.dataset.writer."""
    from simgen.dataset import layout
    from simgen.dataset.writer import write_frame, write_manifest

    kinds = layout.CAPTURE_KINDS
    s0 = samples[0]
    caps = []
    for s in samples:
        caps.append({
            "record": {"camera": s.camera, "exposure_index": s.exposure_index,
                       "exposure_ms": s.exposure_ms, "exposure_stops": s.exposure_stops,
                       "tf": s.tf, "bits": 8, "glare_level": s.glare_level,
                       "recommended": False, "saturation_dn": SAT, "black_level_dn": 0.0,
                       "white_balance_gains": [1.0, 1.0, 1.0]},
            "linear": {k: s.load("linear", k, "") for k in kinds},
            "codes": {k + v: np.rint(s.load("encoded", k, v) * 255).astype(np.uint8)
                      for k in kinds for v in layout.VIEWS}})
    lab = s0.labels
    anns = [{"id": j + 1, "image_id": 1, "category_id": o["class_id"], "bbox": o["bbox"],
             "instance_id": o["id"], "track_id": o["track_id"]}
            for j, o in enumerate(lab.objects)]
    K = [[FOCAL, 0, W / 2], [0, FOCAL, H / 2], [0, 0, 1]]
    labels = {"instance": lab.instance, "depth": lab.depth_m, "lanes": lab.lanes,
              "coco": {"annotations": anns},
              "classes": {"classes": {"1": "car"}, "instance_class": {"1": 1, "2": 1}},
              "camera": {"intrinsics": K, "stereo_baseline_m": BASELINE_M}}
    rec = write_frame(root, {"id": layout.frame_id("seq", 0), "dir": layout.frame_dir("seq", 0),
                             "number": 1, "scene": "synthetic", "sequence": "seq", "index": 0,
                             "time_s": 0.0, "groups": [], "stereo": True},
                      labels=labels, captures=caps)
    write_manifest(root, [rec], recipe={"cameras": ["synth"]})


def test_dataset_reader_round_trip(tmp_path):
    samples = [s for s in make_samples(n_frames=1) if s.tf == "gamma"]
    _write_dataset(tmp_path / "ds", samples)
    read = list(dataset_samples(tmp_path / "ds", gsf=GSF))
    assert len(read) == len(samples)
    for a, b in zip(samples, read):
        assert (a.camera, a.exposure_index, a.tf) == (b.camera, b.exposure_index, b.tf)
        assert np.array_equal(a.load("linear", "glare", ""), b.load("linear", "glare", ""))
        assert np.allclose(a.load("encoded", "glare_free", "_right"),
                           b.load("encoded", "glare_free", "_right"), atol=1e-6)
        # the saturated mask from the linear data: the 4x4 source clips at every exposure
        assert b.saturated()[4:8, 60:64].all()
        assert b.stereo and b.labels.focal_px == FOCAL
        assert [o["bbox"] for o in b.labels.objects] == [o["bbox"] for o in a.labels.objects]
        assert b.labels.classes == {1: "car"} and b.labels.objects[1]["track_id"] == 2
    res = score_samples(read, [MethodEntry(BASELINE, None, "none")],
                        Options(detector=blob_detector))
    assert len(res.rows) == len(samples)
    with pytest.raises(InputError, match="manifest.json"):
        list(dataset_samples(tmp_path))
    # filters
    assert len(list(dataset_samples(tmp_path / "ds", gsf=GSF, exposures={1}))) == 1
    assert not list(dataset_samples(tmp_path / "ds", gsf=GSF, tfs=["log"]))


def _parser():
    from deglare.cli import score as cmd_score

    p = argparse.ArgumentParser()
    cmd_score.register(p.add_subparsers(dest="cmd"))
    return p


def test_cli_bad_input(tmp_path):
    p = _parser()
    args = p.parse_args(["score", str(tmp_path / "missing"), "--out", str(tmp_path / "r")])
    with pytest.raises(InputError, match="no such dataset"):
        args.func(args)
    empty = tmp_path / "empty"
    empty.mkdir()
    args = p.parse_args(["score", str(empty), "--out", str(tmp_path / "r")])
    with pytest.raises(InputError, match="no images"):
        args.func(args)
    assert not (tmp_path / "r" / "report.md").exists()


def test_trend_rule():
    assert trend(30.0, 29.0, "psnr_db") == "up"
    assert trend(29.05, 29.0, "psnr_db") == "level"
    assert trend(2.0, 1.0, "lane_rmse_ref") == "down"  # lower is better
    assert trend(math.nan, 1.0, "ssim") == "n/a"


@pytest.mark.slow
def test_real_paired_photos(tmp_path, monkeypatch, shared_data):
    pairs = shared_data("real/flare7kpp_fork_pairs")

    def brighten(image, gsf, *, saturation):
        return np.clip(image * 1.2, 0, 1)

    methods = [MethodEntry(BASELINE, None, "none"),
               MethodEntry("brighten", brighten, "encoded")]
    monkeypatch.setattr(real, "resolve_methods", lambda spec: methods)
    res = real.score_real_folder(pairs, limit=2, max_side=256)
    assert res.kind == "real" and len(res.rows) == 4
    r = res.rows[0]
    assert 5 < r["psnr_db"] < 40 and 0 < r["ssim"] < 1 and "dark_channel_mean" in r
    paths = write_report(res, tmp_path / "real")
    assert "real" in paths["markdown"].read_text()


def test_real_unpaired_photos_no_reference(tmp_path, monkeypatch, shared_data):
    monkeypatch.setattr(real, "resolve_methods",
                        lambda spec: [MethodEntry(BASELINE, None, "none")])
    res = real.score_real_folder(shared_data("real/flare7k_test"), limit=2, max_side=128)
    assert len(res.rows) == 2 and "psnr_db" not in res.rows[0]
    # the photos have clipped sources (README: 0.1-1.2 % of pixels >= 250)
    assert all(0 < r["clipped_fraction"] < 0.1 for r in res.rows)


def test_cli_scores_a_dataset_with_registry_methods(tmp_path, capsys, monkeypatch):
    from deglare.cli import main

    (tmp_path / "mydet.py").write_text(
        "def detect(image):\n"
        "    return [{'bbox': [30.0, 10.0, 14.0, 12.0], 'score': 0.9, 'class_name': 'vehicle'}]\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    samples = [s for s in make_samples(n_frames=1) if s.tf == "gamma"]
    _write_dataset(tmp_path / "ds", samples)
    rc = main(["score", str(tmp_path / "ds"), "--methods", "unsharp", "--out",
               str(tmp_path / "rep"), "--json", "--no-reference", "--no-figures",
               "--detector", "mydet:detect"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["methods"] == ["input", "unsharp"] and len(doc["rows"]) == 2 * len(samples)
    assert doc["detector"] == "mydet:detect"
    # one of the two labelled cars found in every capture: AP50 1/2 (precision 1 up to recall
    # 1/2), recognition exact
    (a,) = [a for a in doc["by_level"] if a["method"] == "input" and a["glare_level"] == "low"]
    assert a["od_ap50_vehicle"] == pytest.approx(0.5, abs=0.01) and a["or_accuracy"] == 1.0
    assert (tmp_path / "rep" / "report.html").is_file()
    # a method that is not registered: one-line error, exit 2, nothing written
    rc = main(["score", str(tmp_path / "ds"), "--methods", "nope", "--out",
               str(tmp_path / "rep2")])
    assert rc == 2 and "nope" in capsys.readouterr().err
    assert not (tmp_path / "rep2").exists()
    # a bad detector: one-line error naming it, exit 2, nothing written
    for bad in ("onnx:" + str(tmp_path / "missing.onnx"), "nosuchmodule:fn"):
        rc = main(["score", str(tmp_path / "ds"), "--detector", bad, "--out",
                   str(tmp_path / "rep3")])
        err = capsys.readouterr().err
        assert rc == 2 and bad.split(":")[-1] in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "rep3").exists()


@pytest.mark.slow
def test_stress_test_markdown_on_a_dataset(tmp_path):
    samples = [s for s in make_samples(n_frames=1) if s.tf == "gamma"]
    _write_dataset(tmp_path / "ds", samples)
    md = stress.stress_test_markdown(tmp_path / "ds", tmp_path / "demo", methods=["unsharp"],
                                 gsf=GSF)
    assert "every method across the exposure sweep" in md and "unsharp" in md
    assert "](deglare/plots/image.png)" in md
    assert (tmp_path / "demo" / "deglare" / "report.md").is_file()
    assert (tmp_path / "demo" / "deglare" / "plots" / "image.png").is_file()


def test_cli_real_photos_json(tmp_path, capsys, shared_data):
    from deglare.cli import main

    rc = main(["score", str(shared_data("real/flare7k_test")), "--methods", "unsharp", "--limit", "1",
               "--max-side", "96", "--out", str(tmp_path / "r"), "--json", "--no-figures"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["kind"] == "real" and {r["method"] for r in doc["rows"]} == {"input", "unsharp"}


def test_run_stage_dispatch():
    from deglare.methods.dispatch import StageInput, run_stage

    lin_in, enc_in = np.full((2, 2, 3), 4.0, np.float32), np.full((2, 2, 3), 0.5, np.float32)
    seen = []

    def f(image, gsf, *, saturation, k=1.0):
        seen.append(saturation)
        return image * k

    image = StageInput(linear=lambda: lin_in, encoded=lambda: enc_in, decode=lambda e: e * 10,
                       encode=lambda x: x / 10, saturation=8.0, encoded_saturation=1.0)
    lin, enc = run_stage(None, "none", image)
    assert lin is lin_in and enc is enc_in
    lin, enc = run_stage(f, "linear", image, params={"k": 0.5})
    assert lin.dtype == np.float32 and np.all(lin == 2.0) and np.allclose(enc, 0.2)
    lin, enc = run_stage(f, "encoded", image, params={"k": 3.0})
    assert np.all(enc == 1.0) and np.all(lin == 10.0)  # clipped to [0, 1], then decoded
    assert seen == [8.0, 1.0]
    with pytest.raises(InputError, match="stage"):
        run_stage(f, "raw", image)


def _with_noise_free_reference(samples, lookup):
    """Samples whose glare and glare-free captures share noise (same seed) and which carry the
    noise-free glare-free reference (the synthetic camera's exact glare-free image)."""
    import dataclasses

    out = []
    for i, s in enumerate(samples):
        rng = np.random.default_rng(i)
        noise = rng.normal(0.0, 8.0, (H, W, 3)).astype(np.float32)
        lin = {k: s.load("linear", k, "") for k in ("glare", "glare_free", "uniform_gt")}
        ideal = lin["glare_free"]
        lin = {k: np.clip(v + noise, 0, SAT).astype(np.float32) for k, v in lin.items()}
        lin["glare_free_ideal"] = ideal
        ns = dataclasses.replace(s, stereo=False, labels=None)
        enc = {k: ns.encode(v) for k, v in lin.items() if k != "glare_free_ideal"}
        lookup[lin["glare"].tobytes()] = ideal

        def load(domain, kind, view, lin=lin, enc=enc):
            if view:
                raise KeyError(view)
            return (lin if domain == "linear" else enc)[kind]

        out.append(dataclasses.replace(ns, load=load))
    return out


def test_scores_against_both_references(tmp_path):
    """Rows carry the image metrics against the same-noise glare-free capture and against the
    noise-free reference; an output equal to the noise-free reference scores PSNR = inf and
    log-RMSE = 0 against it (but not against the noisy capture); the report names both."""
    lookup = {}
    samples = _with_noise_free_reference([s for s in make_samples(n_frames=2)
                                          if s.tf == "gamma"], lookup)

    def noise_free(image, gsf, *, saturation):
        return lookup[np.asarray(image, np.float32).tobytes()]

    methods = [MethodEntry(BASELINE, None, "none"), MethodEntry("noise_free", noise_free, "linear")]
    res = score_samples(samples, methods, Options(perception=False), source="synthetic")
    keys = ("psnr_db", "ssim", "log_rmse", "psnr_db_ideal", "ssim_ideal", "log_rmse_ideal")
    for r in res.rows:
        assert all(k in r for k in keys)
    for s in samples:
        (row,) = _rows(res, BASELINE, frame_id=s.frame_id, exposure_index=s.exposure_index)
        ref = s.encode(s.load("linear", "glare_free_ideal", ""))
        mse = np.mean((s.load("encoded", "glare", "").astype(np.float64) - ref) ** 2)
        assert row["psnr_db_ideal"] == pytest.approx(10 * np.log10(1.0 / mse), rel=1e-9)
    for r in _rows(res, "noise_free"):
        assert r["psnr_db_ideal"] == math.inf and r["log_rmse_ideal"] == 0.0
        assert r["ssim_ideal"] == pytest.approx(1.0)
        assert np.isfinite(r["psnr_db"]) and r["log_rmse"] > 0  # the capture's noise remains
    cell = res.table["high"]["noise_free"]
    assert {"image (PSNR)", "image (PSNR vs noise-free)", "image (log RMSE vs noise-free)"} <= set(
        cell)
    md = markdown_section(res, tmp_path)
    assert "noise-free glare-free reference" in md and "same noise seed" in md
    assert "image (PSNR vs noise-free)" in md and "`psnr_db_ideal`" in md


def test_samples_without_the_noise_free_reference_have_no_ideal_keys(scored):
    res, _, _ = scored
    assert not any("psnr_db_ideal" in r for r in res.rows)
    assert all(c["trend"] == "n/a" for per_m in res.table.values() for cells in per_m.values()
               for t, c in cells.items() if "noise-free" in t)
