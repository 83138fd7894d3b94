"""Real labelled frames in the standard YOLO dataset layout, as training samples.

What labelling tools (CVAT, Label Studio, Roboflow, …) export::

    FOLDER/images/<any/subfolders>/<name>.png|jpg
    FOLDER/labels/<same subfolders>/<name>.txt
    FOLDER/data.yaml                      # names: [ball, dot, x]  (optional)

Detect labels (stage 1): one line per object, ``class cx cy w h`` normalised to
0–1. Segment labels (stage 2): ``class x1 y1 x2 y2 …`` polygon, normalised.
Class names come from ``data.yaml`` (``names:`` as a list or a mapping); without
it ball = 0, dot = 1, x = 2. Centres follow the thesis: the centre of the
minimum enclosing circle of the polygon. Label every marker you can see: a
frame's ball without a dot polygon teaches that no dot faces the camera.

Stage 1 also needs each frame's background: the frames of one subfolder are
taken to be one recording and their flicker-normalised median is its
background (as the runtime computes it); a subfolder of fewer than three frames
falls back to a plain median of them, which leaves the difference channels
near zero (the network then relies on appearance).
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import simdata

from spinscope.detect.learned import ViewBackground, shrink

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp"}


class DatasetError(ValueError):
    pass


def class_ids(folder: Path) -> dict[str, int]:
    ids = {"ball": 0, "dot": 1, "x": 2}
    yaml = folder / "data.yaml"
    if not yaml.is_file():
        return ids
    text = yaml.read_text()
    m = re.search(r"^names:\s*\[(.*?)\]", text, re.M | re.S)
    if m:
        names = [n.strip().strip("'\"") for n in m.group(1).split(",") if n.strip()]
        found = {n.lower(): i for i, n in enumerate(names)}
    else:
        found = {name.strip().strip("'\"").lower(): int(i) for i, name in
                 re.findall(r"^\s+(\d+)\s*:\s*(\S+)\s*$", text, re.M)}
    if "ball" not in found:
        raise DatasetError(f"{yaml}: no class named 'ball' in names ({sorted(found)})")
    ids.update({k: v for k, v in found.items() if k in ids})
    return ids


def _pairs(folder: Path) -> list[tuple[Path, Path]]:
    images = folder / "images"
    if not images.is_dir():
        raise DatasetError(f"{folder}: no images/ folder (YOLO layout: images/ + labels/)")
    out = []
    for img in sorted(p for p in images.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES):
        lab = folder / "labels" / img.relative_to(images).with_suffix(".txt")
        out.append((img, lab))  # a missing label file = a frame without objects
    if not out:
        raise DatasetError(f"{images}: no images")
    return out


def _read(img: Path) -> np.ndarray:
    frame = cv2.imread(str(img), cv2.IMREAD_COLOR)
    if frame is None:
        raise DatasetError(f"{img}: cannot be read as an image")
    return frame


def _rows(lab: Path) -> list[tuple[int, np.ndarray]]:
    if not lab.is_file():
        return []
    rows = []
    for n, line in enumerate(lab.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            vals = np.array([float(v) for v in parts[1:]])
            rows.append((int(parts[0]), vals))
        except ValueError as exc:
            raise DatasetError(f"{lab}:{n}: not 'class x y …' numbers ({exc})") from exc
        if len(vals) < 4 or len(vals) % 2:
            raise DatasetError(f"{lab}:{n}: expected 'class cx cy w h' or a polygon")
    return rows


def load_detect(folder: Path) -> dict[str, np.ndarray]:
    """Stage-1 samples (same keys as ``simdata.render_serve``'s ``s1_*``)."""
    ids = class_ids(folder)
    pairs = _pairs(folder)
    groups: dict[Path, list[tuple[Path, Path]]] = {}
    for img, lab in pairs:
        groups.setdefault(img.parent, []).append((img, lab))
    small, bgs, means, labs = [], [], [], []
    for items in groups.values():
        smalls = [shrink(_read(img), simdata.DOWNSCALE) for img, _ in items]
        if len(smalls) >= 3:
            bg = ViewBackground.from_samples(smalls)
        else:
            bg = ViewBackground(np.median(np.stack(smalls), 0).astype(np.float32),
                                np.asarray(smalls[0].reshape(-1, 3).mean(0), float))
        for (_img, lab), s in zip(items, smalls, strict=True):
            H, W = s.shape[0] * simdata.DOWNSCALE, s.shape[1] * simdata.DOWNSCALE
            balls = [v for c, v in _rows(lab) if c == ids["ball"] and len(v) == 4]
            row = [0.0, 0.0, 0.0, 0.0]
            if balls:
                cx, cy, w, h = balls[0]
                row = [1.0, cx * W, cy * H, 0.25 * (w * W + h * H)]
            small.append(s)
            bgs.append(bg.small.astype(np.float16))
            means.append(bg.mean)
            labs.append(row)
    return {"s1_small": np.stack(small), "s1_bg": np.stack(bgs), "s1_mean": np.stack(means),
            "s1_lab": np.asarray(labs, np.float32)}


def load_segment(folder: Path, crops_per_ball: int = 6, seed: int = 0
                 ) -> dict[str, np.ndarray]:
    """Stage-2 samples (``s2_*`` keys) from ball / dot / X polygons."""
    ids = class_ids(folder)
    rng = np.random.default_rng(seed)
    crops, labs = [], []
    for img, lab in _pairs(folder):
        frame = _read(img)
        H, W = frame.shape[:2]
        found: dict[str, tuple[float, float, float]] = {}
        for c, v in _rows(lab):
            pts = (v.reshape(-1, 2) * [W, H]).astype(np.float32)
            if len(pts) == 2:  # a box row in a segment set: use its circle
                (cx, cy), (w, h) = pts[0], pts[1]
                circle = (float(cx), float(cy), 0.25 * float(w + h))
            else:
                (cx, cy), r = cv2.minEnclosingCircle(pts)
                circle = (float(cx), float(cy), float(r))
            for name in ("ball", "dot", "x"):
                if c == ids[name] and name not in found:
                    found[name] = circle
        if "ball" not in found:
            label = None
        else:
            u, v, r = found["ball"]
            label = {"u": u, "v": v, "r": r}
            for name in ("dot", "x"):
                label[name] = (found[name][0], found[name][1], 1.0) if name in found \
                    else (0.0, 0.0, -1.0)  # hidden (crop label state 0 via cos −1)
        for crop, clab in simdata.crops_for(frame, label, rng, crops_per_ball):
            crops.append(crop)
            labs.append(clab)
    if not crops:
        raise DatasetError(f"{folder}: no usable frames")
    return {"s2_crop": np.stack(crops), "s2_lab": np.stack(labs)}


def merge(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    out = dict(a)
    for k, v in b.items():
        out[k] = np.concatenate([a[k], v]) if k in a else v
    return out
