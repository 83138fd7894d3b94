"""Disk use of recordings: what is kept after a successful analysis.

A 500-frame stereo recording is gigabytes. Until its analysis has succeeded
the whole recording is kept (a failed job never loses frames). After success,
``keep_frames`` decides:

* ``all``   — keep everything.
* ``crops`` — (default) keep, per view, the ball crop of every frame where the
  ball was detected (side = ``crop_margin`` × ball diameter, at least 48 px),
  plus ``keep_full_frames`` full frames spread over the flight (first, bounce,
  last, …), under ``review/``; frames before the ball appears and after it
  leaves are dropped with the rest. ``review/index.json`` says where each
  crop sits in its frame. Crops are PNG with fast filter settings.
* ``none``  — keep only ``capture.json``, the rig and ``result.json``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from spinscope.capture import open_capture

from .settings import Settings

FAST_PNG = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]


def disk_bytes(path: Path) -> int:
    if not path.exists():
        return 0
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def free_bytes(path: Path) -> int:
    p = path
    while not p.exists():
        p = p.parent
    return shutil.disk_usage(p).free


def disk_status(settings: Settings, sessions_bytes: int | None = None) -> dict[str, Any]:
    """Free space and what the recordings take. ``sessions_bytes`` from the database
    (each serve's recorded size) spares walking every file; without it the folder
    is walked."""
    free = free_bytes(settings.data)
    warn = free < settings.disk_warn_gb * 1e9
    if sessions_bytes is None:
        sessions_bytes = disk_bytes(settings.sessions_dir)
    return {"free_bytes": free, "sessions_bytes": sessions_bytes,
            "warn": warn, "message": (f"only {free / 1e9:.1f} GB free under {settings.data}: "
                                      f"delete or archive old sessions") if warn else None}


def _frame_folders(capture_dir: Path) -> list[Path]:
    meta = json.loads((capture_dir / "capture.json").read_text())
    out = []
    for view in ("left", "right"):
        p = capture_dir / str(meta.get(view, view))
        if p.exists() and p.resolve().is_relative_to(capture_dir.resolve()):
            out.append(p)
    return out


def prune_after_success(capture_dir: Path, result: dict[str, Any], settings: Settings
                        ) -> tuple[str, int]:
    """Apply ``keep_frames`` to an analysed recording; returns (kept, bytes on disk)."""
    mode = settings.keep_frames
    if mode == "all":
        return "all", disk_bytes(capture_dir)
    if mode == "crops":
        _write_review(capture_dir, result, settings)
    for p in _frame_folders(capture_dir):
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()
    return mode, disk_bytes(capture_dir)


def _write_review(capture_dir: Path, result: dict[str, Any], settings: Settings) -> None:
    cap = open_capture(capture_dir, confine=[capture_dir])
    dets = {d["frame"]: d for d in result.get("detections", [])}
    frames = sorted(f for f, d in dets.items()
                    if d["left"].get("ball") is not None or d["right"].get("ball") is not None)
    review = capture_dir / "review"
    tmp = capture_dir / "review.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    index: dict[str, Any] = {"crop_margin": settings.crop_margin, "crops": {}, "full": []}
    full: list[int] = []
    if frames:
        marks = [frames[0], frames[-1]]
        if result.get("bounce"):
            marks.append(int(result["bounce"]["frame"]))
        extra = np.linspace(frames[0], frames[-1], max(settings.keep_full_frames, 2))
        for f in [*marks, *extra.round().astype(int).tolist()]:
            if f not in full and len(full) < settings.keep_full_frames:
                full.append(int(f))
    for f in frames:
        entry = {}
        for view in ("left", "right"):
            ball = dets[f][view].get("ball")
            if ball is None:
                continue
            img = cap.stream(view).read(f)
            H, W = img.shape[:2]
            half = max(24, int(settings.crop_margin * ball[2] + 0.5))
            x0, y0 = max(int(ball[0]) - half, 0), max(int(ball[1]) - half, 0)
            x1, y1 = min(int(ball[0]) + half, W), min(int(ball[1]) + half, H)
            path = tmp / "crops" / view / f"{f:06d}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), img[y0:y1, x0:x1], FAST_PNG)
            entry[view] = [x0, y0, x1 - x0, y1 - y0]
        index["crops"][str(f)] = entry
    for f in full:
        if not 0 <= f < cap.frame_count:
            continue
        for view in ("left", "right"):
            path = tmp / "full" / view / f"{f:06d}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(path), cap.stream(view).read(f), FAST_PNG)
        index["full"].append(f)
    tmp.mkdir(exist_ok=True)
    (tmp / "index.json").write_text(json.dumps(index) + "\n")
    shutil.rmtree(review, ignore_errors=True)
    tmp.replace(review)
