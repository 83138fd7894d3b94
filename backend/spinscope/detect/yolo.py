"""Decoding of Ultralytics YOLO11 ONNX outputs with numpy.

Layout (ECOSYSTEM.md): input ``images`` [1,3,S,S] RGB/255 letterboxed with grey
114. Detect: ``output0`` [1, 4+nc, N] — cx, cy, w, h in letterboxed pixels, then
per-class scores already through a sigmoid, no objectness, no NMS in the graph.
Segment: ``output0`` [1, 4+nc+32, N] (32 raw mask coefficients) and ``output1``
[1, 32, S/4, S/4] prototypes; mask = sigmoid(coefficients @ prototypes) > 0.5
(i.e. the logit > 0), cropped to the box, upsampled, letterbox undone.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into the S×S input: scale, then padding (px)."""

    scale: float
    pad_x: float
    pad_y: float
    size: int

    def to_image(self, xy: FloatArray) -> FloatArray:
        """Letterboxed input pixels (…,2) -> original image pixels."""
        out = np.asarray(xy, float).copy()
        out[..., 0] = (out[..., 0] - self.pad_x) / self.scale
        out[..., 1] = (out[..., 1] - self.pad_y) / self.scale
        return out


def letterbox(image_bgr: NDArray[np.uint8], size: int) -> tuple[NDArray[np.float32], Letterbox]:
    """BGR image -> ([1,3,S,S] float32 RGB/255 tensor, transform), grey 114 padding."""
    h, w = image_bgr.shape[:2]
    scale = min(size / w, size / h)
    nw, nh = int(round(w * scale)), int(round(h * scale))
    resized = cv2.resize(image_bgr, (nw, nh), interpolation=cv2.INTER_LINEAR)
    canvas = np.full((size, size, 3), 114, np.uint8)
    px, py = (size - nw) // 2, (size - nh) // 2
    canvas[py:py + nh, px:px + nw] = resized
    tensor = canvas[:, :, ::-1].transpose(2, 0, 1)[None].astype(np.float32) / 255.0
    return np.ascontiguousarray(tensor), Letterbox(scale, float(px), float(py), size)


def nms(boxes_xyxy: FloatArray, scores: FloatArray, iou: float) -> NDArray[np.int64]:
    """Greedy non-maximum suppression; indices of kept boxes, best first."""
    order = np.argsort(-scores)
    keep = []
    x1, y1, x2, y2 = boxes_xyxy.T
    area = np.maximum(x2 - x1, 0) * np.maximum(y2 - y1, 0)
    while len(order):
        i = order[0]
        keep.append(i)
        xx1 = np.maximum(x1[i], x1[order[1:]])
        yy1 = np.maximum(y1[i], y1[order[1:]])
        xx2 = np.minimum(x2[i], x2[order[1:]])
        yy2 = np.minimum(y2[i], y2[order[1:]])
        inter = np.maximum(xx2 - xx1, 0) * np.maximum(yy2 - yy1, 0)
        ov = inter / (area[i] + area[order[1:]] - inter + 1e-12)
        order = order[1:][ov <= iou]
    return np.array(keep, dtype=np.int64)


@dataclass(frozen=True)
class Detections:
    """Decoded boxes in original-image pixels (N,4 xyxy), scores (N,), classes (N,),
    and for segmentation the masks (N,H,W) bool in original-image pixels."""

    xyxy: FloatArray
    scores: FloatArray
    classes: NDArray[np.int64]
    masks: NDArray[np.bool_] | None = None

    def __len__(self) -> int:
        return len(self.scores)


def decode_detect(output0: NDArray[np.float32], lb: Letterbox, num_classes: int,
                  conf: float = 0.25, iou: float = 0.5, max_det: int = 50,
                  class_agnostic: bool = False) -> Detections:
    """Decode a YOLO11 detect head ``[1, 4+nc, N]``."""
    return _decode_rows(output0, lb, num_classes, conf, iou, max_det, class_agnostic)[0]


def _decode_rows(output0: NDArray[np.float32], lb: Letterbox, num_classes: int,
                 conf: float, iou: float, max_det: int, class_agnostic: bool = False
                 ) -> tuple[Detections, FloatArray]:
    """Decoded detections and their raw rows (letterboxed cx, cy, w, h, scores, …)."""
    out = np.asarray(output0)
    if out.ndim != 3 or out.shape[0] != 1 or out.shape[1] < 4 + num_classes:
        raise ValueError(f"YOLO detect output must be [1, 4+{num_classes}, N], got "
                         f"{list(out.shape)}")
    p = out[0].T.astype(float)  # (N, 4+nc[+32])
    cls_scores = p[:, 4:4 + num_classes]
    cls = np.argmax(cls_scores, axis=1)
    score = cls_scores[np.arange(len(p)), cls]
    sel = score >= conf
    p, cls, score = p[sel], cls[sel], score[sel]
    cx, cy, w, h = p[:, 0], p[:, 1], p[:, 2], p[:, 3]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    if class_agnostic:
        keep = nms(boxes, score, iou)
    else:
        keep_list: list[int] = []
        for c in np.unique(cls):
            idx = np.nonzero(cls == c)[0]
            keep_list.extend(idx[nms(boxes[idx], score[idx], iou)])
        keep = np.array(sorted(keep_list, key=lambda i: -score[i]), dtype=np.int64)
    keep = keep[:max_det]
    corners = lb.to_image(boxes[keep].reshape(-1, 2, 2)).reshape(-1, 4)
    return Detections(corners, score[keep], cls[keep].astype(np.int64)), p[keep]


def decode_segment(output0: NDArray[np.float32], output1: NDArray[np.float32], lb: Letterbox,
                   image_hw: tuple[int, int], num_classes: int, conf: float = 0.25,
                   iou: float = 0.5, max_det: int = 20) -> Detections:
    """Decode a YOLO11 segment head: boxes plus masks in original-image pixels."""
    out = np.asarray(output0)
    protos = np.asarray(output1)
    if out.ndim != 3 or out.shape[1] != 4 + num_classes + 32:
        raise ValueError(f"YOLO segment output0 must be [1, 4+{num_classes}+32, N], got "
                         f"{list(out.shape)}")
    if protos.ndim != 4 or protos.shape[:2] != (1, 32):
        raise ValueError(f"YOLO segment output1 must be [1, 32, S/4, S/4], got "
                         f"{list(protos.shape)}")
    dets, rows = _decode_rows(out, lb, num_classes, conf, iou, max_det)
    H, W = image_hw
    if not len(dets):
        return Detections(dets.xyxy, dets.scores, dets.classes, np.zeros((0, H, W), bool))
    coef = rows[:, 4 + num_classes:]
    ph, pw = protos.shape[2:]
    logits = (coef @ protos[0].reshape(32, -1)).reshape(-1, ph, pw)
    S = lb.size
    masks = np.zeros((len(dets), H, W), bool)
    for k in range(len(dets)):
        m = cv2.resize(logits[k].astype(np.float32), (S, S), interpolation=cv2.INTER_LINEAR)
        # Crop to the box (in letterboxed pixels), then undo the letterbox.
        x1, y1, x2, y2 = rows[k, 0] - rows[k, 2] / 2, rows[k, 1] - rows[k, 3] / 2, \
            rows[k, 0] + rows[k, 2] / 2, rows[k, 1] + rows[k, 3] / 2
        yy, xx = np.mgrid[0:S, 0:S]
        m = np.where((xx >= x1) & (xx < x2) & (yy >= y1) & (yy < y2), m, -1.0)
        x0, y0 = int(round(lb.pad_x)), int(round(lb.pad_y))
        nw, nh = int(round(W * lb.scale)), int(round(H * lb.scale))
        crop = m[y0:y0 + nh, x0:x0 + nw]
        masks[k] = cv2.resize(crop, (W, H), interpolation=cv2.INTER_LINEAR) > 0
    return Detections(dets.xyxy, dets.scores, dets.classes, masks)


def mask_centre(mask: NDArray[np.bool_]) -> tuple[float, float, float] | None:
    """Centre and radius of the minimum enclosing circle of a mask's outline
    (thesis §3.3.3), or None for an empty mask."""
    cnts, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cnts:
        return None
    pts = np.vstack(cnts)
    (cx, cy), r = cv2.minEnclosingCircle(pts)
    return float(cx), float(cy), float(r)
