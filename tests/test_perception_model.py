"""The two-stage default detector: the boosted trees, stage-2 model IO, the metric code on
synthetic records, and the shipped model's held-out record (the acceptance figures recomputed
from the per-capture labels and detections shipped next to the model)."""

import gzip
import json

import numpy as np
import pytest

from deglare.perception.acf import AcfDetector, default_models, load_acf
from deglare.perception.boost import fit_trees, predict_trees
from deglare.perception.evaluate import (
    ap50,
    bootstrap_diff,
    image_record,
    records_from_json,
    records_to_json,
)
from deglare.perception.registry import DEFAULT_MODEL_DIR
from simgen.errors import InputError

TARGETS = {"vehicle": 0.5, "person": 0.3, "traffic sign": 0.3}


def test_boosted_trees_classify_and_regress():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(3000, 20)).astype(np.float32)
    y = ((X[:, 3] > 0.5) & (X[:, 10] < 0) | (X[:, 7] > 1.5)).astype(float)
    m = fit_trees(X[:2000], y[:2000], n_trees=60, frac_features=0.5, seed=1)
    acc = ((predict_trees(X[2000:], **m) > 0) == (y[2000:] > 0)).mean()
    assert acc > 0.95
    assert m["feat"].shape == (60, 3) and m["leaf"].shape == (60, 4)
    again = fit_trees(X[:2000], y[:2000], n_trees=60, frac_features=0.5, seed=1)
    assert all(np.array_equal(m[k], again[k]) for k in ("feat", "thr", "leaf"))  # seeded
    t = 2 * X[:, 5] + np.sin(X[:, 1])
    r = fit_trees(X[:2000], t[:2000], loss="squared", n_trees=80, frac_features=0.5)
    res = predict_trees(X[2000:], **r) - t[2000:]
    assert np.var(res) < 0.1 * np.var(t[2000:])
    assert predict_trees(X[:0], **r).shape == (0,)


def _two_stage(tmp_path):
    rng = np.random.default_rng(1)
    models = default_models()
    for m in models:
        m.weights = rng.normal(0, 0.1, (m.win_h, m.win_w, 10)).astype(np.float32)
        m.bias, m.cand_threshold = -1.0, -2.0
        X = rng.normal(size=(200, m.n_features)).astype(np.float32)
        m.stage2 = fit_trees(X, (X[:, 0] > 0).astype(float), n_trees=5)
        m.boxreg = [fit_trees(X, 0.1 * X[:, k], loss="squared", n_trees=3) for k in range(4)]
    det = AcfDetector(models=models, record={"seed": 3})
    det.save(tmp_path / "m")
    return det


def test_two_stage_model_roundtrip_and_malformed(tmp_path):
    det = _two_stage(tmp_path)
    back = load_acf(tmp_path / "m")
    img = np.random.default_rng(2).uniform(0, 1, (64, 96, 3)).astype(np.float32)
    out = det(img)
    assert back(img) == out and out
    for d in out:
        x, y, w, h = d["bbox"]
        assert 0 <= x and 0 <= y and x + w <= 96 + 1e-6 and y + h <= 64 + 1e-6
    with np.load(tmp_path / "m" / "model.npz") as z:
        arrays = dict(z)
    arrays["c0_feat"] = arrays["c0_feat"] + 10 ** 6  # feature index out of range
    np.savez(tmp_path / "m" / "model.npz", **arrays)
    with pytest.raises(InputError, match="malformed detector model"):
        load_acf(tmp_path / "m")


def test_metric_code_on_synthetic_records():
    objs = [("vehicle", [10, 10, 40, 20], 0.0), ("vehicle", [100, 50, 20, 14], 0.0),
            ("person", [60, 5, 6, 10], 0.0)]  # a 10 px person: ignored, not missed
    perfect = [{"bbox": [10, 10, 40, 20], "score": 0.9, "class_name": "vehicle"},
               {"bbox": [101, 51, 20, 14], "score": 0.8, "class_name": "vehicle"},
               {"bbox": [60, 5, 6, 10], "score": 0.7, "class_name": "person"}]
    rec = image_record(perfect, objs)
    assert len(rec["person"]["det"]) == 0 and len(rec["person"]["gt"]) == 0
    assert ap50([rec], "vehicle") == (pytest.approx(1.0), 2)
    half = image_record(perfect[:1] + [{"bbox": [0, 200, 20, 14], "score": 0.95,
                                        "class_name": "vehicle"}], objs)
    a, n = ap50([half], "vehicle")
    assert n == 2 and 0.2 < a < 0.6
    none = image_record([], objs)
    assert ap50([none], "vehicle")[0] == pytest.approx(0.0)
    back = records_from_json(json.loads(json.dumps(records_to_json([rec, half]))))
    assert ap50(back, "vehicle")[0] == pytest.approx(ap50([rec, half], "vehicle")[0])
    good, bad = [rec] * 12, [none] * 6 + [rec] * 6
    d = bootstrap_diff(bad, good, "vehicle", n_boot=50)
    assert d["diff"] == pytest.approx(-0.5, abs=0.05) and d["excludes_0"] and d["ci95"][1] < 0
    same = bootstrap_diff(good, good, "vehicle", n_boot=20)
    assert same["diff"] == 0 and not same["excludes_0"]


def _shipped():
    doc = json.loads((DEFAULT_MODEL_DIR / "model.json").read_text())
    held = json.loads(gzip.decompress((DEFAULT_MODEL_DIR / "heldout.json.gz").read_bytes()))
    return doc, held


def test_shipped_model_record_split_and_recipe():
    doc, held = _shipped()
    rec = doc["record"]
    assert rec["seed"] is not None and rec["recipe"]["name"] == "detector"
    train, test = set(rec["train_sequences"]), set(rec["heldout_sequences"])
    assert test and not train & test
    assert {s.split("_0")[0] for s in test} >= {"night_road", "tunnel"}
    assert all(c.split("/")[0] in test for c in held["captures"])
    assert len({c.split()[1] for c in held["captures"]}) >= 2  # cameras
    assert len({c.split()[2] for c in held["captures"]}) >= 2  # transfer functions


def test_shipped_model_heldout_ap_meets_the_targets():
    """Recomputes AP50 from the shipped held-out records (labels and the shipped model's
    detections on held-out glare-free captures at the recommended exposure)."""
    doc, held = _shipped()
    free = records_from_json(held["glare_free"])
    assert len(free) == len(held["captures"]) >= 40
    for g, target in TARGETS.items():
        a, n = ap50(free, g)
        assert n >= 30, g
        assert a == pytest.approx(doc["record"]["metrics"]["glare_free"][g]["AP50"], abs=0.01)
        assert a >= target, (g, a)


def test_shipped_model_glare_hurts_it():
    """The paired high-glare effect: point estimates recomputed from the shipped records, the
    recorded 95 % bootstrap intervals (200 resamples) exclude 0, and a small bootstrap
    recomputed here agrees in sign (the full one takes a minute: pycocotools per resample)."""
    doc, held = _shipped()
    free = records_from_json(held["glare_free"])
    glare = records_from_json(held["glare"])
    free_hi = [free[i] for i in held["high"]]
    assert len(glare) == len(free_hi) >= 10
    effect = doc["record"]["metrics"]["high_glare"]["effect"]
    for g in TARGETS:
        d = ap50(glare, g)[0] - ap50(free_hi, g)[0]
        assert d == pytest.approx(effect[g]["diff"], abs=0.01)
        assert effect[g]["diff"] < 0 and effect[g]["ci95"][1] < 0, (g, effect[g])
        assert effect[g]["n_boot"] >= 100
    small = bootstrap_diff(glare, free_hi, "person", n_boot=12)
    assert small["diff"] < 0 and small["ci95"][1] < 0
