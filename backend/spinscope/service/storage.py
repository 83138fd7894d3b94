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
from functools import lru_cache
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


# -- where recordings live: a shared volume, or an S3-compatible store -------------------


class StorageError(RuntimeError):
    """A recording the store cannot give or take (it says which, and why)."""


class SharedVolume:
    """Recordings in the data directory's ``sessions/`` (a local disk, or a share
    every API and worker mounts at the same path): nothing to move."""

    remote = False

    def local(self, stored: str) -> Path:
        """Where this process keeps the recording a serve row names (its
        ``capture_dir``, as the process that made it wrote it)."""
        return Path(stored)

    def ensure_local(self, folder: Path, wait_s: float = 0.0) -> Path:
        return folder

    def publish(self, folder: Path) -> None:
        return None

    def evict(self, folder: Path) -> None:
        return None

    def fetch_to(self, folder: Path, dest: Path) -> Path:
        """Where to read the recording ``folder`` from: on a volume, the folder itself."""
        return folder

    def read_bytes(self, folder: Path, rel: str) -> bytes | None:
        """One file of a recording (None when it has none)."""
        p = folder / rel
        return p.read_bytes() if p.is_file() else None

    def names(self, folder: Path, sub: str) -> list[str]:
        """The files under ``sub`` of a recording, sorted (paths relative to it)."""
        base = folder / sub
        return sorted(p.relative_to(folder).as_posix() for p in base.rglob("*")
                      if p.is_file()) if base.is_dir() else []

    def size(self, folder: Path) -> int:
        return disk_bytes(folder)

    def delete(self, folder: Path, keep: frozenset[str] = frozenset()) -> None:
        """The recording (with ``keep``: all but those top-level names)."""
        if not folder.is_dir():
            return
        if not keep:
            shutil.rmtree(folder, ignore_errors=True)
            return
        for p in folder.iterdir():
            if p.name in keep:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)


class S3Store(SharedVolume):
    """Recordings in an S3-compatible store (AWS S3, MinIO, Ceph…), through boto3.

    The keys keep today's layout: ``<prefix>/session-00001/serve-000042/…``, the
    path under ``sessions/``. Each process keeps a local copy only while it works
    on a recording (the API while it receives one, a worker while it measures
    it): ``ensure_local`` fetches it, ``publish`` makes the store hold exactly
    the local folder (new and changed files up, files gone locally deleted —
    after a success that is the pruning ``keep_frames`` asks, the same
    retention as on a volume), ``evict`` drops the local copy. ``capture.json``
    goes up last, so a recording is in the store only once it is whole.
    Credentials: boto3's own (``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY``,
    a profile, an instance role)."""

    remote = True

    def __init__(self, url: str, sessions_dir: Path, endpoint_url: str | None = None):
        import boto3

        rest = url.removeprefix("s3://")
        self.bucket, _, prefix = rest.partition("/")
        self.prefix = prefix.strip("/")
        self.root = sessions_dir
        self.client = boto3.client("s3", endpoint_url=endpoint_url)

    def local(self, stored: str) -> Path:
        """Under this process's own ``sessions/``: the API that received a recording
        and the worker that measures it need not share a disk."""
        p = Path(stored)
        return self.root / p.parent.name / p.name

    def _key(self, folder: Path) -> str:
        rel = f"{folder.parent.name}/{folder.name}"  # session-00001/serve-000042
        return f"{self.prefix}/{rel}" if self.prefix else rel

    def _listing(self, folder: Path) -> dict[str, int]:
        base = self._key(folder) + "/"
        out: dict[str, int] = {}
        for page in self.client.get_paginator("list_objects_v2").paginate(
                Bucket=self.bucket, Prefix=base):
            for obj in page.get("Contents", []):
                out[obj["Key"][len(base):]] = int(obj["Size"])
        return out

    def ensure_local(self, folder: Path, wait_s: float = 0.0) -> Path:
        """The recording on local disk, fetched if it is not; ``wait_s``: how long
        to wait for one still being published (an API that just queued it)."""
        import time

        if (folder / "capture.json").is_file() and not (folder / ".partial").exists():
            return folder
        deadline = time.monotonic() + wait_s
        while True:
            listing = self._listing(folder)
            if "capture.json" in listing:
                break
            if time.monotonic() >= deadline:
                raise StorageError(f"the recording {self._key(folder)} is not in "
                                   f"s3://{self.bucket} (not uploaded yet, or deleted)")
            time.sleep(0.5)
        return self.fetch_to(folder, folder, listing)

    def fetch_to(self, folder: Path, dest: Path, listing: dict[str, int] | None = None) -> Path:
        """A copy of the recording ``folder`` at ``dest`` (``.partial`` while it arrives)."""
        listing = self._listing(folder) if listing is None else listing
        if "capture.json" not in listing:
            raise StorageError(f"the recording {self._key(folder)} is not in s3://{self.bucket}")
        dest.mkdir(parents=True, exist_ok=True)
        (dest / ".partial").touch()
        base = self._key(folder) + "/"
        for rel in listing:
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            self.client.download_file(self.bucket, base + rel, str(target))
        (dest / ".partial").unlink()
        return dest

    def publish(self, folder: Path) -> None:
        base = self._key(folder) + "/"
        remote = self._listing(folder)
        local = {p.relative_to(folder).as_posix(): p for p in folder.rglob("*")
                 if p.is_file() and p.name != ".partial"}
        for rel in sorted(local, key=lambda r: r == "capture.json"):  # capture.json last
            if remote.get(rel) != local[rel].stat().st_size or rel == "result.json":
                self.client.upload_file(str(local[rel]), self.bucket, base + rel)
        self._delete_keys([base + rel for rel in remote if rel not in local])

    def _delete_keys(self, keys: list[str]) -> None:
        for i in range(0, len(keys), 1000):  # (at most 1000 a request)
            self.client.delete_objects(Bucket=self.bucket, Delete={
                "Objects": [{"Key": k} for k in keys[i:i + 1000]]})

    def evict(self, folder: Path) -> None:
        shutil.rmtree(folder, ignore_errors=True)

    def read_bytes(self, folder: Path, rel: str) -> bytes | None:
        from botocore.exceptions import ClientError

        try:
            obj = self.client.get_object(Bucket=self.bucket, Key=f"{self._key(folder)}/{rel}")
        except ClientError as exc:
            if exc.response.get("Error", {}).get("Code") in ("NoSuchKey", "404"):
                return None
            raise
        return bytes(obj["Body"].read())

    def names(self, folder: Path, sub: str) -> list[str]:
        return sorted(rel for rel in self._listing(folder) if rel.startswith(sub.rstrip("/") + "/"))

    def delete(self, folder: Path, keep: frozenset[str] = frozenset()) -> None:
        super().delete(folder, keep)
        base = self._key(folder) + "/"
        self._delete_keys([base + rel for rel in self._listing(folder)
                           if rel.split("/", 1)[0] not in keep])

    def size(self, folder: Path) -> int:
        return sum(self._listing(folder).values())


def recordings(settings: Settings) -> SharedVolume:
    """The settings' recording store: the data directory's volume, or S3."""
    if settings.storage_url:
        return _s3_store(settings.storage_url, settings.sessions_dir, settings.s3_endpoint_url)
    return SharedVolume()


@lru_cache(maxsize=8)
def _s3_store(url: str, sessions_dir: Path, endpoint_url: str | None) -> S3Store:
    """One store (one boto3 client, thread-safe) per process and settings: every
    request asks for it, and making a client costs tens of milliseconds."""
    return S3Store(url, sessions_dir, endpoint_url)
