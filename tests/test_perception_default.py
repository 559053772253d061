"""The default detector's API: load_detector names, output contract, model IO and errors; the
held-out acceptance (slow, on a generated detector set named by DEGLARE_DETECTOR_DATASET)."""

import json
import os
import sys

import numpy as np
import pytest

from deglare.perception import GROUPS, check_detections, label_group, load_detector
from deglare.perception.acf import AcfDetector, default_models, load_acf
from simgen.errors import InputError


def test_label_groups():
    assert [label_group(c) for c in ("car", "bus", "truck")] == ["vehicle"] * 3
    assert label_group("person") == "person"
    assert label_group("traffic sign") == "traffic sign"
    assert label_group("traffic light") == "traffic light"
    assert label_group("tail light") is None and label_group("street lamp") is None


def test_default_detector_runs_and_keeps_the_contract():
    det = load_detector("default")
    assert det.record.get("seed") is not None
    img = np.random.default_rng(0).uniform(0, 1, (90, 160, 3)).astype(np.float32)
    out = det(img)
    assert check_detections(out, "default") == out
    for d in out:
        x, y, w, h = d["bbox"]
        assert 0 <= x and 0 <= y and x + w <= 160 + 1e-6 and y + h <= 90 + 1e-6
        assert 0 < d["score"] <= 1 and d["class_name"] in GROUPS
    assert det(np.zeros((90, 160, 3), np.uint8)) is not None


def _tiny(tmp_path):
    rng = np.random.default_rng(1)
    models = default_models()
    for m in models:
        m.weights = rng.normal(0, 0.1, (m.win_h, m.win_w, 10)).astype(np.float32)
        m.bias = -1.0
    det = AcfDetector(models=models, record={"seed": 3})
    det.save(tmp_path / "m")
    return det


def test_model_roundtrip_and_malformed(tmp_path):
    det = _tiny(tmp_path)
    back = load_detector(f"acf:{tmp_path / 'm'}")
    img = np.random.default_rng(2).uniform(0, 1, (64, 96, 3)).astype(np.float32)
    assert back(img) == det(img)
    assert load_acf(tmp_path / "m").record == {"seed": 3}
    doc = json.loads((tmp_path / "m" / "model.json").read_text())
    doc["models"][0]["obj_w"] = 99
    (tmp_path / "m" / "model.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="malformed detector model"):
        load_detector(str(tmp_path / "m"))
    with pytest.raises(InputError, match="missing"):
        load_detector(f"acf:{tmp_path / 'none'}")


def test_plugin_names(tmp_path, monkeypatch):
    (tmp_path / "mydet.py").write_text(
        "def good(img):\n    return [{'bbox': [1, 2, 3, 4], 'score': 0.5, "
        "'class_name': 'person'}]\n"
        "def bad(img):\n    return [{'bbox': [1, 2], 'score': 0.5, 'class_name': 'person'}]\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("mydet", None)
    assert load_detector("mydet:good")(np.zeros((8, 8, 3))) == [
        {"bbox": [1.0, 2.0, 3.0, 4.0], "score": 0.5, "class_name": "person"}]
    with pytest.raises(InputError, match="mydet:bad"):
        load_detector("mydet:bad")(np.zeros((8, 8, 3)))
    with pytest.raises(InputError, match="no callable"):
        load_detector("mydet:missing")
    with pytest.raises(InputError, match="cannot import"):
        load_detector("no_such_module_xyz:f")
    with pytest.raises(InputError, match="not 'default'"):
        load_detector("what")
    with pytest.raises(InputError, match="x.pt"):
        load_detector(f"ultralytics:{tmp_path / 'x.pt'}")


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("DEGLARE_DETECTOR_DATASET"),
                    reason="set DEGLARE_DETECTOR_DATASET to a generated datasets/detector.toml set")
def test_acceptance_heldout():
    from deglare.perception.evaluate import evaluate
    from deglare.perception.train import split_frames
    from simgen.dataset import Dataset

    ds = Dataset(os.environ["DEGLARE_DETECTOR_DATASET"])
    _, held = split_frames(ds)
    res = evaluate(load_detector("default"), held, n_boot=100)
    ap = {g: v["AP50"] for g, v in res["glare_free"].items()}
    assert ap["vehicle"] >= 0.5
    assert ap["person"] >= 0.3 and ap["traffic sign"] >= 0.3
    for g in ("vehicle", "person", "traffic sign"):
        eff = res["high_glare"]["effect"][g]
        assert eff["diff"] < 0 and eff["ci95"][1] < 0, (g, eff)
