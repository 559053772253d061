"""The ONNX YOLO adapter end to end: a tiny ONNX graph, built here with onnx.helper, emits fixed
YOLO-format predictions; decoding, letterbox mapping, class mapping and NMS are the real code."""

import numpy as np
import onnx  # the test extra installs onnx and onnxruntime (scripts/setup.sh)
import pytest
from onnx import TensorProto, helper, numpy_helper

from deglare.perception import load_detector
from simgen.errors import InputError


def _model(path, table, names=None, size=64):
    """A graph with input ``images`` (1, 3, size, size) whose output is ``table`` (a constant,
    batch axis added) plus 0 * mean(images), so the input is really consumed."""
    table = np.asarray(table, np.float32)[None]
    const = numpy_helper.from_array(table, "table")
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["table", "z"], ["output0"]),
    ]
    zero = numpy_helper.from_array(np.zeros((), np.float32), "zero")
    graph = helper.make_graph(
        nodes, "fixed_yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(table.shape))],
        initializer=[const, zero])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    if names is not None:
        helper.set_model_props(model, {"names": repr(names)})
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def _v8_table(rows, nc=80):
    """(4 + nc, N) channels-first YOLOv8 table from rows (cx, cy, w, h, class, score)."""
    t = np.zeros((4 + nc, len(rows)), np.float32)
    for j, (cx, cy, w, h, c, s) in enumerate(rows):
        t[:4, j] = (cx, cy, w, h)
        t[4 + c, j] = s
    return t


def test_onnx_v8_decoding_class_map_and_nms(tmp_path):
    # 128 x 64 image letterboxed into 64 x 64: ratio 0.5, pad_y 16
    rows = [
        (20, 30, 10, 8, 2, 0.9),   # car -> vehicle
        (21, 30, 10, 8, 7, 0.6),   # truck overlapping the car: suppressed (same group)
        (40, 40, 4, 10, 0, 0.8),   # person
        (50, 20, 4, 4, 11, 0.7),   # stop sign -> traffic sign
        (10, 40, 4, 4, 9, 0.5),    # traffic light
        (30, 45, 6, 6, 16, 0.95),  # dog: no group, dropped
        (5, 20, 4, 4, 2, 0.01),    # below conf
    ]
    p = _model(tmp_path / "v8.onnx", _v8_table(rows))
    det = load_detector(f"onnx:{p}")
    out = det(np.zeros((64, 128, 3), np.float32))
    by = {d["class_name"]: d for d in out}
    assert sorted(by) == ["person", "traffic light", "traffic sign", "vehicle"]
    assert len(out) == 4
    car = by["vehicle"]
    assert car["score"] == pytest.approx(0.9)
    # network box (15, 26) .. (25, 34) -> image ((15 - 0) / 0.5, (26 - 16) / 0.5) ...
    np.testing.assert_allclose(car["bbox"], [30, 20, 20, 16], atol=1e-4)
    np.testing.assert_allclose(by["person"]["bbox"], [76, 38, 8, 20], atol=1e-4)
    assert [d["score"] for d in out] == sorted((d["score"] for d in out), reverse=True)


def test_onnx_v5_layout_with_metadata_names(tmp_path):
    names = {0: "person", 1: "car", 2: "traffic sign"}
    t = np.zeros((3, 5 + 3), np.float32)
    t[0, :5] = (32, 32, 8, 16, 0.9)
    t[0, 5 + 0] = 0.5  # person 0.45
    t[1, :5] = (10, 10, 8, 8, 0.8)
    t[1, 5 + 1] = 1.0  # car 0.8
    t[2, :5] = (50, 50, 6, 6, 0.02)
    t[2, 5 + 2] = 1.0  # below conf
    p = _model(tmp_path / "v5.onnx", t, names=names)
    out = load_detector(f"onnx:{p}")(np.zeros((64, 64, 3), np.float32))
    assert [(d["class_name"], round(d["score"], 3)) for d in out] == [("vehicle", 0.8),
                                                                      ("person", 0.45)]
    np.testing.assert_allclose(out[1]["bbox"], [28, 24, 8, 16], atol=1e-4)


def test_onnx_bad_path_and_malformed_model(tmp_path):
    with pytest.raises(InputError, match="nope.onnx"):
        load_detector(f"onnx:{tmp_path / 'nope.onnx'}")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx model")
    with pytest.raises(InputError, match="bad.onnx") as ei:
        load_detector(f"onnx:{bad}")
    assert "\n" not in str(ei.value)
    odd = _model(tmp_path / "odd.onnx", np.zeros((3, 3), np.float32))
    with pytest.raises(InputError, match="odd.onnx"):
        load_detector(f"onnx:{odd}")(np.zeros((64, 64, 3), np.float32))
