"""YOLO11 ONNX decoding, on small graphs built here that emit Ultralytics' layout."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from spinscope.detect.onnx_models import ModelError, OnnxModel
from spinscope.detect.yolo import decode_detect, decode_segment, letterbox, mask_centre, nms

S = 640


def constant_graph(path, outputs: list[np.ndarray], size: int = S):
    """An ONNX model whose outputs are fixed arrays (plus 0 × the input)."""
    nodes = [helper.make_node("ReduceSum", ["images"], ["s"], keepdims=0),
             helper.make_node("Mul", ["s", "zero"], ["z"])]
    inits = [helper.make_tensor("zero", TensorProto.FLOAT, [], [0.0])]
    outs = []
    for k, arr in enumerate(outputs):
        name = f"output{k}"
        inits.append(helper.make_tensor(f"c{k}", TensorProto.FLOAT, arr.shape,
                                        arr.astype(np.float32).ravel().tolist()))
        nodes.append(helper.make_node("Add", [f"c{k}", "z"], [name]))
        outs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, list(arr.shape)))
    graph = helper.make_graph(nodes, "yolo-like", [helper.make_tensor_value_info(
        "images", TensorProto.FLOAT, [1, 3, size, size])], outs, initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def _rows(boxes_scores, nc, extra=0):
    """Columns (cx, cy, w, h, scores…) -> [1, 4+nc+extra, N]."""
    a = np.zeros((4 + nc + extra, len(boxes_scores)), np.float32)
    for j, row in enumerate(boxes_scores):
        a[: len(row), j] = row
    return a[None]


def test_letterbox_round_trip():
    img = np.zeros((1080, 1440, 3), np.uint8)
    x, lb = letterbox(img, S)
    assert x.shape == (1, 3, S, S) and x.dtype == np.float32
    assert lb.pad_x == 0 and lb.pad_y == 80 and lb.scale == pytest.approx(S / 1440)
    assert x[0, 0, 0, 0] == pytest.approx(114 / 255)
    assert np.allclose(lb.to_image(np.array([[320.0, 320.0]])), [[720, 540]])


def test_nms_keeps_the_best_of_overlapping_boxes():
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]], float)
    keep = nms(boxes, np.array([0.8, 0.9, 0.5]), 0.5)
    assert list(keep) == [1, 2]


def test_detect_head_through_onnxruntime(tmp_path):
    nc = 2
    out0 = _rows([(320, 300, 20, 20, 0.9, 0.0),  # ball
                  (321, 301, 20, 20, 0.8, 0.0),  # duplicate: suppressed
                  (100, 200, 10, 10, 0.0, 0.7),  # class 1
                  (500, 500, 10, 10, 0.1, 0.1)],  # below threshold
                 nc)
    model = OnnxModel(constant_graph(tmp_path / "det.onnx", [out0]), outputs=1)
    x, lb = letterbox(np.zeros((1080, 1440, 3), np.uint8), S)
    (o,) = model.run(x)
    d = decode_detect(o, lb, nc, conf=0.25)
    assert len(d) == 2 and list(d.classes) == [0, 1]
    cx = (d.xyxy[0, 0] + d.xyxy[0, 2]) / 2
    cy = (d.xyxy[0, 1] + d.xyxy[0, 3]) / 2
    assert (cx, cy) == pytest.approx((320 / lb.scale, (300 - 80) / lb.scale))


def test_segment_head_masks_and_centres(tmp_path):
    nc, size = 3, 128
    ph = size // 4
    protos = np.zeros((1, 32, ph, ph), np.float32)
    yy, xx = np.mgrid[0:ph, 0:ph]
    protos[0, 0] = np.where((xx - 16) ** 2 + (yy - 12) ** 2 < 6**2, 1.0, -1.0)
    coef = np.zeros(32)
    coef[0] = 5.0
    out0 = _rows([(64, 48, 60, 60, 0.0, 0.95, 0.0, *coef)], nc, extra=32)
    model = OnnxModel(constant_graph(tmp_path / "seg.onnx", [out0, protos], size=size),
                      outputs=2)
    crop = np.zeros((128, 128, 3), np.uint8)
    x, lb = letterbox(crop, size)
    o0, o1 = model.run(x)
    d = decode_segment(o0, o1, lb, (128, 128), nc)
    assert len(d) == 1 and d.classes[0] == 1 and d.masks is not None
    cx, cy, r = mask_centre(d.masks[0])
    # The disc is at (16, 12) in prototype pixels = (64, 48) at stride 4.
    assert (cx, cy) == pytest.approx((64 + 1.5, 48 + 1.5), abs=2.0)
    assert r == pytest.approx(24, abs=3)


@pytest.mark.parametrize("content, expect", [
    (None, "does not exist"),
    (b"not an onnx file", "cannot be loaded as ONNX"),
])
def test_bad_model_files_are_named(tmp_path, content, expect):
    path = tmp_path / "model.onnx"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(ModelError, match=expect) as err:
        OnnxModel(path)
    assert "model.onnx" in str(err.value)


def test_wrong_output_count_is_refused(tmp_path):
    path = constant_graph(tmp_path / "det.onnx", [_rows([(1, 1, 1, 1, 1)], 1)])
    with pytest.raises(ModelError, match="expected 2 outputs"):
        OnnxModel(path, outputs=2)


def test_wrong_head_shape_is_refused():
    lb = letterbox(np.zeros((10, 10, 3), np.uint8), 32)[1]
    with pytest.raises(ValueError, match=r"\[1, 4\+3, N\]"):
        decode_detect(np.zeros((1, 5, 10), np.float32), lb, 3)


def _two_stage_dir(tmp_path):
    import json

    det = _rows([(320, 300, 8, 8, 0.9)], 1)  # ball at frame (720, 495), 18 px box
    constant_graph(tmp_path / "detect.onnx", [det])
    ph = 32
    protos = np.full((1, 32, ph, ph), -1.0, np.float32)
    yy, xx = np.mgrid[0:ph, 0:ph]
    protos[0, 0] = np.where((xx - 16) ** 2 + (yy - 16) ** 2 < 7**2, 1.0, -1.0)  # ball
    protos[0, 1] = np.where((xx - 19) ** 2 + (yy - 14) ** 2 < 2**2, 1.0, -1.0)  # dot
    c_ball, c_dot = np.zeros(32), np.zeros(32)
    c_ball[0], c_dot[1] = 4.0, 4.0
    seg = _rows([(64, 64, 70, 70, 0.9, 0, 0, *c_ball), (76, 56, 16, 16, 0, 0.8, 0, *c_dot)],
                3, extra=32)
    constant_graph(tmp_path / "segment.onnx", [seg, protos], size=128)
    (tmp_path / "classes.json").write_text(json.dumps(
        {"detect": {"ball": 0}, "segment": {"ball": 0, "dot": 1, "x": 2}}))
    return tmp_path


def test_two_stage_maps_crop_centres_back_to_the_frame(tmp_path):
    from spinscope.pipeline.detection import make_detector

    det = make_detector("yolo11", model_dir=_two_stage_dir(tmp_path))
    frame = np.zeros((1080, 1440, 3), np.uint8)
    view, _ = det.detect(0, frame, frame)
    assert view.ball is not None
    # Crop: 36 px square at (702, 477); 128/36 px per crop px; disc at 4·16 + 1.5.
    assert (view.ball.u, view.ball.v) == pytest.approx((702 + 65.5 * 36 / 128,
                                                         477 + 65.5 * 36 / 128), abs=1.0)
    dots = [m for m in view.markers if m.kind == "dot"]
    assert dots and dots[0].u > view.ball.u and dots[0].v < view.ball.v


def test_two_stage_missing_classes_json(tmp_path):
    from spinscope.detect.yolo_twostage import Yolo11TwoStage

    with pytest.raises(ModelError, match="classes.json does not exist"):
        Yolo11TwoStage(tmp_path)
