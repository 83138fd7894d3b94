"""The thesis's two-stage detector from Ultralytics YOLO11 ONNX exports.

A lab that trained YOLO11n (detect) and YOLO11n-seg on its own footage drops
``detect.onnx``, ``segment.onnx`` and a ``classes.json`` into one folder::

    {"detect": {"ball": 0}, "segment": {"ball": 0, "dot": 1, "x": 2},
     "detect_size": 640, "segment_size": 128, "crop_scale": 2.0}

Stage 1 finds the ball's box in the full frame; stage 2 runs on the box
enlarged by ``crop_scale`` (made square), resized to ``segment_size``, and
outlines the ball, the dot and the X. Each centre is the centre of the minimum
enclosing circle of its mask, mapped back with x = x1 + x_crop·w/s,
y = y1 + y_crop·h/s (thesis eqs. 3-1, 3-2).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from spinscope.pipeline.detection import (
    BallDetection,
    Image,
    MarkerDetection,
    ViewDetection,
    register,
)

from .onnx_models import ModelError, OnnxModel, read_model_json
from .yolo import decode_detect, decode_segment, letterbox, mask_centre


def read_classes(path: Path) -> dict[str, Any]:
    """Read and check ``classes.json``; raises :class:`ModelError` naming the field."""
    obj = read_model_json(path, 'it names the class ids of the two models, e.g. {"detect": '
                                '{"ball": 0}, "segment": {"ball": 0, "dot": 1, "x": 2}}')
    for stage, names in (("detect", ("ball",)), ("segment", ("ball", "dot", "x"))):
        if not isinstance(obj.get(stage), dict):
            raise ModelError(f"{path}: missing object '{stage}' with class ids")
        for n in names:
            if not isinstance(obj[stage].get(n), int):
                raise ModelError(f"{path}: '{stage}.{n}' must be an integer class id")
    obj.setdefault("detect_size", 640)
    obj.setdefault("segment_size", 128)
    obj.setdefault("crop_scale", 2.0)
    return obj


@register("yolo11")
class Yolo11TwoStage:
    """Two-stage ONNX detector from YOLO11 exports (see the module docstring)."""

    name = "yolo11"

    def __init__(self, model_dir: str | Path = "models/yolo11", conf: float = 0.25,
                 max_candidates: int = 3):
        d = Path(model_dir)
        self.classes = read_classes(d / "classes.json")
        self.det = OnnxModel(d / "detect.onnx", outputs=1)
        self.seg = OnnxModel(d / "segment.onnx", outputs=2)
        self.nc_det = int(self.det.session.get_outputs()[0].shape[1]) - 4
        self.nc_seg = int(self.seg.session.get_outputs()[0].shape[1]) - 4 - 32
        if self.nc_det < 1 or self.nc_seg < 3:
            raise ModelError(f"{d}: detect.onnx must output [1, 4+nc, N] and segment.onnx "
                             f"[1, 4+nc+32, N] with nc ≥ 3")
        self.conf = conf
        self.max_candidates = max_candidates

    def prepare(self, sample_left: Sequence[Image], sample_right: Sequence[Image]) -> None:
        return None

    def detect(self, index: int, left: Image, right: Image
               ) -> tuple[ViewDetection, ViewDetection]:
        return self._view(left), self._view(right)

    def _view(self, img: Image) -> ViewDetection:
        x, lb = letterbox(img, int(self.classes["detect_size"]))
        (out,) = self.det.run(x)
        d = decode_detect(out, lb, self.nc_det, conf=self.conf, class_agnostic=True)
        ball_id = self.classes["detect"]["ball"]
        cands = []
        for k in np.nonzero(d.classes == ball_id)[0][: self.max_candidates]:
            v = self._stage2(img, d.xyxy[k], float(d.scores[k]))
            if v is not None:
                cands.append(v)
        if not cands:
            return ViewDetection()
        return ViewDetection(cands[0].ball, cands[0].markers, tuple(cands[1:]))

    def _stage2(self, img: Image, xyxy: np.ndarray, score: float) -> ViewDetection | None:
        H, W = img.shape[:2]
        cx, cy = (xyxy[0] + xyxy[2]) / 2, (xyxy[1] + xyxy[3]) / 2
        side = max(xyxy[2] - xyxy[0], xyxy[3] - xyxy[1]) * float(self.classes["crop_scale"])
        x1, y1 = int(math.floor(cx - side / 2)), int(math.floor(cy - side / 2))
        size = max(int(math.ceil(side)), 8)
        pad = [max(0, -x1), max(0, -y1), max(0, x1 + size - W), max(0, y1 + size - H)]
        crop = img[max(y1, 0):min(y1 + size, H), max(x1, 0):min(x1 + size, W)]
        crop = np.asarray(cv2.copyMakeBorder(crop, pad[1], pad[3], pad[0], pad[2],
                                             cv2.BORDER_REPLICATE), np.uint8)
        s = int(self.classes["segment_size"])
        xs, lb = letterbox(crop, s)
        o0, o1 = self.seg.run(xs)
        seg = decode_segment(o0, o1, lb, (crop.shape[0], crop.shape[1]), self.nc_seg,
                             conf=self.conf)
        ids = self.classes["segment"]
        ball = None
        markers = []
        assert seg.masks is not None
        for k in range(len(seg)):
            c = mask_centre(seg.masks[k])
            if c is None:
                continue
            # Crop pixels back to frame pixels (thesis eqs. 3-1, 3-2; the crop is
            # resized in decode_segment already, so w/s = 1 here).
            u, v, r = x1 + c[0], y1 + c[1], c[2]
            cls = int(seg.classes[k])
            if cls == ids["ball"] and ball is None:
                ball = BallDetection(u, v, r, float(seg.scores[k]) * score)
            elif cls in (ids["dot"], ids["x"]):
                kind = "dot" if cls == ids["dot"] else "x"
                markers.append((kind, u, v, float(seg.scores[k])))
        if ball is None:
            return None
        out = []
        for kind, u, v, sc in markers:
            radial = math.hypot(u - ball.u, v - ball.v) / ball.radius_px
            if radial <= 1.0:
                out.append(MarkerDetection(u, v, kind, sc, radial))  # type: ignore[arg-type]
        return ViewDetection(ball, tuple(out))
