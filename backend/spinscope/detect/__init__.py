"""Learned detectors run with onnxruntime (no PyTorch, no Ultralytics at run time).

``yolo`` decodes Ultralytics YOLO11 ONNX exports (detect and segment) with
numpy: letterbox, scores, NMS, masks from prototypes.
"""
