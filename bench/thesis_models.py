"""Export the thesis's detector architecture to ONNX, for bench/speed.py.

    pip install ultralytics torch   # optional: only this script needs them
    python bench/thesis_models.py --out /tmp/thesis-models

YOLO11n (detect, one class, 640) and YOLO11n-seg (ball, dot, X; 128), built
from Ultralytics' own model definitions with untrained weights (nothing is
downloaded), exported as ``detect.onnx`` and ``segment.onnx`` with the
``classes.json`` that spinscope's ``yolo11`` detector reads. Inference costs
the same whatever the weights: these time the architecture, they find nothing.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    import tempfile

    import yaml
    from ultralytics import YOLO
    from ultralytics.nn.tasks import yaml_model_load

    a.out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp())
    for cfg, name, size, nc in (("yolo11n.yaml", "detect.onnx", 640, 1),
                                ("yolo11n-seg.yaml", "segment.onnx", 128, 3)):
        spec = yaml_model_load(cfg)  # Ultralytics' own definition, the class count ours
        spec["nc"] = nc
        spec.pop("yaml_file", None)
        (tmp / cfg).write_text(yaml.safe_dump(spec))
        model = YOLO(str(tmp / cfg))
        path = Path(model.export(format="onnx", imgsz=size, dynamic=False, simplify=False,
                                 opset=17))
        shutil.move(str(path), a.out / name)
    (a.out / "classes.json").write_text(json.dumps({
        "detect": {"ball": 0}, "segment": {"ball": 0, "dot": 1, "x": 2},
        "detect_size": 640, "segment_size": 128, "crop_scale": 2.0}) + "\n")
    print(f"wrote {a.out}/detect.onnx, segment.onnx, classes.json")


if __name__ == "__main__":
    main()
