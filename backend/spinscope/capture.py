"""The capture folder of FORMATS.md: ``capture.json`` plus the two frame streams.

A stream is a folder of images (sorted by file name), one video file, or one
raw array file (``.npy``: the camera's own 8-bit pixels, frame after frame,
read through a memory map with nothing to decode). Frames are read lazily, one
index at a time, so a 500-frame recording never has to sit in memory.

A PNG frame of 1440×1080 costs ~30 ms to decode on one core, ten times what
the detector spends on it; a raw frame costs nothing until its pixels are
touched, and a tracked frame only touches the ball's window.

A fourth kind, the **cropped stream** (``.crops.npz``), is what a capture
station uploads: the still hall once (the median of frames spread over the
recording), a few full review frames, each frame's brightness (mains flicker),
and of every other frame only the boxes where something moved (the ball with
a margin, its shadow, a person walking by), in the camera's own pixels. Read
back, a frame is the hall at that frame's brightness with its boxes pasted
in: the recorded pixels wherever anything moved.
"""

from __future__ import annotations

import json
import math
import shutil
import threading
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np
from numpy.typing import NDArray

from .rig import Rig, RigError, load_rig, rig_to_dict

CAPTURE_FORMAT = "spinscope-capture/1"
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}
RAW_SUFFIX = ".npy"
# What an 8-bit raw stream's pixels are (capture.json ``pixel_format``, GenICam's names).
RAW_PIXEL_FORMATS = ("BGR8", "RGB8", "Mono8", "BayerRG8", "BayerBG8", "BayerGR8", "BayerGB8")
Image = NDArray[np.uint8]


class CaptureError(ValueError):
    """A capture folder that cannot be read; the message says what and where."""


@dataclass(frozen=True)
class ServeInfo:
    """The serve machine's settings for this capture (FORMATS.md ``serve``)."""

    top: float | None = None
    bottom: float | None = None
    angle_deg: float | None = None
    player: str = ""
    note: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"top": self.top, "bottom": self.bottom,
                               "angle_deg": self.angle_deg, "player": self.player,
                               "note": self.note}
        out.update(self.extra)
        return out


@dataclass(frozen=True)
class CaptureMeta:
    """Parsed ``capture.json``. ``timestamps`` maps view → (N,) seconds or is None."""

    fps: float
    frame_count: int
    left: str = "left"
    right: str = "right"
    rig: str | Mapping[str, Any] = "rig.json"
    timestamps: dict[str, NDArray[np.float64]] | None = None
    serve: ServeInfo | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    exposure_s: float | None = None  # the cameras' exposure (s), where the recorder knew it
    pixel_format: str | None = None  # raw (.npy) streams: their pixels (RAW_PIXEL_FORMATS)

    def frame_times(self, view: str = "left") -> NDArray[np.float64]:
        if self.timestamps is not None and view in self.timestamps:
            return self.timestamps[view]
        return np.arange(self.frame_count) / self.fps

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"format": CAPTURE_FORMAT, "fps": self.fps,
                               "frame_count": self.frame_count, "left": self.left,
                               "right": self.right, "rig": self.rig}
        if self.timestamps is not None:
            out["timestamps"] = {k: np.round(v, 9).tolist() for k, v in self.timestamps.items()}
        if self.serve is not None:
            out["serve"] = self.serve.to_dict()
        if self.exposure_s is not None:
            out["exposure_s"] = self.exposure_s
        if self.pixel_format is not None:
            out["pixel_format"] = self.pixel_format
        out.update(self.extra)
        return out


def _check_in_step(left: NDArray[np.float64], right: NDArray[np.float64]) -> None:
    """Frame i of both streams shows one instant (FORMATS.md), so the two
    cameras' frame intervals agree, wherever each one's clock started."""
    dl, dr = np.diff(left), np.diff(right)
    if not len(dl):
        return
    off = np.flatnonzero(np.abs(dl - dr) > 0.25 * float(np.median(dl)))
    if len(off):
        i = int(off[0])
        raise CaptureError(
            f"capture.json: the timestamps put the streams out of step at frame {i + 1}: from "
            f"frame {i} the left camera's next frame came {dl[i] * 1000:.2f} ms later, the "
            f"right's {dr[i] * 1000:.2f} ms (one camera dropped or repeated a frame, so frame "
            f"{i + 1} of the two no longer shows one instant); record again, or remove the "
            f"unpaired frame, and its timestamp, from the stream that has it")


def parse_capture_meta(obj: Any) -> CaptureMeta:
    """Validate a parsed ``capture.json`` object."""
    if not isinstance(obj, Mapping):
        raise CaptureError("capture.json: must hold a JSON object")
    if obj.get("format") != CAPTURE_FORMAT:
        raise CaptureError(f"capture.json: format must be '{CAPTURE_FORMAT}', "
                           f"got {obj.get('format')!r}")
    for key in ("fps", "frame_count"):
        if key not in obj:
            raise CaptureError(f"capture.json: missing key '{key}'")
    try:
        fps = float(obj["fps"])
        count = int(obj["frame_count"])
    except (TypeError, ValueError) as exc:
        raise CaptureError(f"capture.json: fps and frame_count must be numbers ({exc})") from exc
    if not (math.isfinite(fps) and fps > 0):
        raise CaptureError(f"capture.json: fps must be positive, got {obj['fps']}")
    if count <= 0 or count != obj["frame_count"]:
        raise CaptureError(f"capture.json: frame_count must be a positive integer, "
                           f"got {obj['frame_count']}")
    ts = None
    if obj.get("timestamps") is not None:
        ts = {}
        for view, arr in obj["timestamps"].items():
            try:
                a = np.asarray(arr, dtype=float)
            except (TypeError, ValueError):
                a = np.full(0, math.nan)
            if a.ndim != 1 or not np.all(np.isfinite(a)):
                raise CaptureError(f"capture.json: timestamps.{view} must be a list of seconds")
            if len(a) != count:
                raise CaptureError(f"capture.json: timestamps.{view} has {len(a)} entries, "
                                   f"frame_count is {count}")
            if np.any(np.diff(a) <= 0):
                raise CaptureError(f"capture.json: timestamps.{view} must increase")
            ts[view] = a
        if "left" in ts and "right" in ts:
            _check_in_step(ts["left"], ts["right"])
    serve = None
    if isinstance(obj.get("serve"), Mapping):
        s = obj["serve"]
        known = {"top", "bottom", "angle_deg", "player", "note"}

        def num(k: str) -> float | None:
            v = s.get(k)
            return None if v is None else float(v)

        serve = ServeInfo(num("top"), num("bottom"), num("angle_deg"),
                          str(s.get("player") or ""), str(s.get("note") or ""),
                          {k: v for k, v in s.items() if k not in known})
    rig = obj.get("rig", "rig.json")
    if not isinstance(rig, str | Mapping):
        raise CaptureError("capture.json: rig must be a path or an inline rig object")
    exposure = obj.get("exposure_s")
    if exposure is not None and (isinstance(exposure, bool) or
                                 not isinstance(exposure, int | float) or
                                 not 0 < exposure <= 1.0 / fps):
        raise CaptureError(f"capture.json: exposure_s must be the exposure time in seconds, "
                           f"above 0 and at most one frame (1/fps = {1.0 / fps:.6f} s), got "
                           f"{exposure!r}; leave it out if it is not known")
    pixel_format = obj.get("pixel_format")
    if pixel_format is not None and pixel_format not in RAW_PIXEL_FORMATS:
        raise CaptureError(f"capture.json: pixel_format must be one of "
                           f"{', '.join(RAW_PIXEL_FORMATS)} (what a raw .npy stream's 8-bit "
                           f"pixels are), got {pixel_format!r}")
    known_top = {"format", "fps", "frame_count", "left", "right", "rig", "timestamps", "serve",
                 "exposure_s", "pixel_format"}
    return CaptureMeta(fps=fps, frame_count=count, left=str(obj.get("left", "left")),
                       right=str(obj.get("right", "right")), rig=rig, timestamps=ts,
                       serve=serve, extra={k: v for k, v in obj.items() if k not in known_top},
                       exposure_s=None if exposure is None else float(exposure),
                       pixel_format=pixel_format)


class FrameStream(Protocol):
    """Random access to one camera's frames."""

    def __len__(self) -> int: ...

    def read(self, index: int) -> Image: ...


class ImageFolderStream:
    """Frames from a folder of image files, sorted by name."""

    def __init__(self, folder: Path):
        if not folder.is_dir():
            raise CaptureError(f"capture: frame folder {folder} does not exist")
        self.folder = folder
        self.files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise CaptureError(f"capture: no image files in {folder}")

    def __len__(self) -> int:
        return len(self.files)

    def read(self, index: int) -> Image:
        path = self.files[index]
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise CaptureError(f"capture: cannot read frame {index} ({path}): not an image "
                               f"OpenCV can decode, or the file is damaged")
        return np.asarray(img, dtype=np.uint8)


class VideoStream:
    """Frames from a video file; sequential reads are fast, seeks are honoured.

    Safe to read from several threads (the analysis decodes ahead on two): one
    ``cv2.VideoCapture`` is not, and two threads seeking and decoding it at
    once abort the process inside FFmpeg, so reads take turns. Threads that
    ask for nearby frames a little out of order would still make it seek back
    and forth (~30 ms a seek, four times a frame's decoding), so a frame a few
    ahead is decoded up to, and the last few decoded are kept."""

    DECODE_AHEAD = 8  # frames: nearer than this, decode forward instead of seeking
    KEEP = 6  # decoded frames kept for readers a little behind

    def __init__(self, path: Path):
        if not path.is_file():
            raise CaptureError(f"capture: video file {path} does not exist")
        self.path = path
        self.cap = cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            raise CaptureError(f"capture: OpenCV cannot open the video {path}")
        self.count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.next_index = 0
        self.seeks = 0
        self._recent: dict[int, Image] = {}
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return self.count

    def read(self, index: int) -> Image:
        with self._lock:
            kept = self._recent.get(index)
            if kept is not None:
                return kept.copy()
            if not 0 <= index - self.next_index <= self.DECODE_AHEAD:
                self.cap.set(cv2.CAP_PROP_POS_FRAMES, index)
                self.next_index = index
                self.seeks += 1
            while True:
                ok, img = self.cap.read()
                if not ok or img is None:
                    self.next_index = -1  # where the decoder is now: unknown
                    raise CaptureError(f"capture: cannot decode frame {index} of {self.path}")
                self._recent.pop(self.next_index, None)  # the newest last, dropped last
                self._recent[self.next_index] = np.asarray(img, np.uint8)
                if len(self._recent) > self.KEEP:
                    del self._recent[next(iter(self._recent))]
                self.next_index += 1
                if self.next_index > index:
                    return np.array(img, dtype=np.uint8)


def to_bgr(img: NDArray[Any], pixel_format: str) -> Image:
    """Camera pixels → 8-bit BGR for the pipeline (mono, Bayer, RGB, BGR; 10-, 12-
    and 16-bit ones shifted down to 8)."""
    pf = pixel_format.lower()
    if img.dtype != np.uint8:
        shift = {"10": 2, "12": 4, "16": 8}.get(next((b for b in ("10", "12", "16") if b in pf),
                                                     ""), 0)
        img = (img >> shift).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] in (3, 4):  # RGB8, BGR8, RGBa8, BGRa8
        img = img[..., :3]
        return np.ascontiguousarray(img[..., ::-1] if pf.startswith("rgb") else img)
    if img.ndim == 3:
        img = img[..., 0]
    # OpenCV names a Bayer pattern by its second row: the camera's RG is OpenCV's BG.
    codes = {"bayerrg": cv2.COLOR_BayerBG2BGR, "bayerbg": cv2.COLOR_BayerRG2BGR,
             "bayergr": cv2.COLOR_BayerGB2BGR, "bayergb": cv2.COLOR_BayerGR2BGR}
    for key, code in codes.items():
        if pf.startswith(key):
            return np.asarray(cv2.cvtColor(np.ascontiguousarray(img), code))
    return np.asarray(cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_GRAY2BGR))


class RawStream:
    """Frames of one raw array file (``.npy``, (N, H, W) or (N, H, W, 3) uint8),
    memory-mapped: reading a BGR frame copies nothing, and only the pixels the
    detector looks at are ever brought in from disk. Mono and Bayer frames are
    turned into BGR when read (~1–2 ms a frame)."""

    def __init__(self, path: Path, pixel_format: str | None = None):
        try:
            arr = np.load(path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise CaptureError(f"capture: {path} is not a readable .npy array ({exc})") from exc
        if arr.dtype != np.uint8 or arr.ndim not in (3, 4) or \
                (arr.ndim == 4 and arr.shape[3] != 3):
            raise CaptureError(
                f"capture: {path} holds a {arr.dtype} array of shape {list(arr.shape)}; a raw "
                f"stream is uint8 frames, (frames, height, width) for mono or Bayer pixels or "
                f"(frames, height, width, 3) for colour")
        default = "BGR8" if arr.ndim == 4 else "Mono8"
        fmt = pixel_format or default
        if (arr.ndim == 4) != (fmt in ("BGR8", "RGB8")):
            channels = "3 channels" if arr.ndim == 4 else "1 channel"
            raise CaptureError(f"capture: {path} has {channels} per pixel but capture.json "
                               f"says pixel_format {fmt}")
        self.path, self.array, self.pixel_format = path, arr, fmt

    def __len__(self) -> int:
        return int(self.array.shape[0])

    def read(self, index: int) -> Image:
        frame = self.array[index]
        if self.pixel_format == "BGR8":
            return np.asarray(frame)  # a view of the map: nothing copied or decoded
        return to_bgr(np.asarray(frame), self.pixel_format)


CROPS_SUFFIX = ".crops.npz"


class CropStream:
    """A cropped stream (``.crops.npz``, see the module's docstring): frames
    rebuilt from the still hall, the review frames and each frame's boxes."""

    def __init__(self, path: Path, pixel_format: str | None = None):
        try:
            with np.load(path, allow_pickle=False) as z:
                self.background = np.asarray(z["background"])
                self.pixels = np.asarray(z["pixels"])
                self.boxes = np.asarray(z["boxes"], dtype=np.int64)
                self.review_index = np.asarray(z["review_index"], dtype=np.int64)
                self.review = np.asarray(z["review"])
                self.count = int(z["frame_count"])
                self.gains = np.asarray(z["gains"], np.float64)
        except (ValueError, OSError, KeyError) as exc:
            raise CaptureError(f"capture: {path} is not a readable cropped stream ({exc})"
                               ) from exc
        bg = self.background
        if bg.dtype != np.uint8 or bg.ndim not in (2, 3) or self.pixels.dtype != np.uint8 or \
                self.boxes.ndim != 2 or self.boxes.shape[1] != 6 or self.count <= 0 or \
                self.gains.shape != (self.count,) or not np.all(np.isfinite(self.gains)):
            raise CaptureError(f"capture: {path}: a cropped stream holds a uint8 background "
                               f"(H, W[, 3]), its pixels, boxes (frame, x, y, w, h, offset), "
                               f"frame_count and a brightness gain per frame")
        h, w = bg.shape[:2]
        ch = 1 if bg.ndim == 2 else 3
        b = self.boxes
        if len(b) and (np.any(b[:, 0] < 0) or np.any(b[:, 0] >= self.count) or
                       np.any(b[:, 1] < 0) or np.any(b[:, 2] < 0) or
                       np.any(b[:, 1] + b[:, 3] > w) or np.any(b[:, 2] + b[:, 4] > h) or
                       np.any(b[:, 5] + b[:, 3] * b[:, 4] * ch > len(self.pixels))):
            raise CaptureError(f"capture: {path}: a box lies outside the frame or its pixels")
        self.fmt = pixel_format or ("BGR8" if ch == 3 else "Mono8")
        self.path, self.channels = path, ch
        self._by_frame: dict[int, list[NDArray[np.int64]]] = {}
        for row in b:
            self._by_frame.setdefault(int(row[0]), []).append(row)
        self._review = {int(k): j for j, k in enumerate(self.review_index)}

    def __len__(self) -> int:
        return self.count

    def raw(self, index: int) -> NDArray[np.uint8]:
        """Frame ``index`` in the camera's own pixels."""
        if not 0 <= index < self.count:
            raise IndexError(index)
        if index in self._review:
            return np.asarray(self.review[self._review[index]])
        # The hall as bright as this frame was, then whatever moved in it.
        frame: NDArray[np.uint8] = np.asarray(
            cv2.convertScaleAbs(self.background, alpha=float(self.gains[index])), np.uint8)
        for _f, x, y, w, h, off in self._by_frame.get(index, []):
            n = int(w * h * self.channels)
            frame[y:y + h, x:x + w] = self.pixels[off:off + n].reshape(
                (int(h), int(w)) + ((self.channels,) if self.channels == 3 else ()))
        return frame

    def read(self, index: int) -> Image:
        frame = self.raw(index)
        return frame if self.fmt == "BGR8" else to_bgr(frame, self.fmt)


SCALE = 4  # motion is looked for at 1/4 size: noise averages out, a ball stays a blob


def _small(frame: NDArray[np.uint8]) -> NDArray[np.float32]:
    grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
    h, w = grey.shape
    return np.asarray(cv2.resize(grey, (w // SCALE, h // SCALE),
                                 interpolation=cv2.INTER_AREA), np.float32)


def motion_boxes(frames: Sequence[NDArray[np.uint8]] | NDArray[np.uint8],
                 background: NDArray[np.uint8], threshold: float = 8.0, margin: int = 32,
                 even: bool = True) -> tuple[list[list[tuple[int, int, int, int]]], list[float]]:
    """Per frame, the boxes (x, y, w, h) around whatever differs from the still
    hall, and the frame's brightness against the hall's (mains flicker swings
    a hall's light from frame to frame; that is not motion). Looked for at 1/4
    size, above ``threshold`` grey levels or six times the frame's own noise,
    whichever is more; each box grown by ``margin`` pixels and merged with those
    it then overlaps. ``even``: corners on even pixels (a Bayer mosaic keeps
    its colours)."""
    h, w = background.shape[:2]
    bg = _small(background)
    level = float(np.mean(bg)) or 1.0
    out: list[list[tuple[int, int, int, int]]] = []
    gains: list[float] = []
    for frame in frames:
        small = _small(frame)
        gain = float(np.mean(small)) / level
        diff = np.abs(small - gain * bg)
        noise = 1.4826 * float(np.median(diff))
        limit = max(threshold, 6.0 * noise)
        mask = (diff > limit).astype(np.uint8)
        n, _labels, stats, _c = cv2.connectedComponentsWithStats(mask, connectivity=8)
        boxes = []
        for k in range(1, n):
            sx, sy, _sw, _sh, area = (int(v) for v in stats[k])
            if area == 1 and diff[sy, sx] < 3 * limit:
                continue  # one speck of noise; a ball even 5 px across stands out more
            x, y, bw, bh, _area = (int(v) * (SCALE if i < 4 else 1)
                                   for i, v in enumerate(stats[k]))
            boxes.append([max(0, x - margin), max(0, y - margin),
                          min(w, x + bw + margin), min(h, y + bh + margin)])
        merged = True
        while merged and len(boxes) > 1:  # boxes that overlap become one
            merged = False
            for i in range(len(boxes)):
                for j in range(i + 1, len(boxes)):
                    a, b = boxes[i], boxes[j]
                    if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                        boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]),
                                    max(a[3], b[3])]
                        del boxes[j]
                        merged = True
                        break
                if merged:
                    break
        fb = []
        for x0, y0, x1, y1 in boxes:
            if even:
                x0, y0 = x0 & ~1, y0 & ~1
                x1, y1 = min(w, x1 + (x1 & 1)), min(h, y1 + (y1 & 1))
            fb.append((x0, y0, x1 - x0, y1 - y0))
        out.append(fb)
        gains.append(gain)
    return out, gains


def still_hall(frames: NDArray[np.uint8], samples: int = 9) -> NDArray[np.uint8]:
    """The hall without what moves: the per-pixel median of ``samples`` frames
    spread over the recording (a ball covers a pixel in one or two of them)."""
    idx = np.unique(np.linspace(0, len(frames) - 1, min(samples, len(frames))).astype(int))
    return np.median(np.stack([frames[i] for i in idx]), axis=0).astype(np.uint8)


def write_crop_stream(path: str | Path, frames: NDArray[np.uint8], review: int = 3,
                      threshold: float = 8.0, margin: int = 32) -> dict[str, Any]:
    """Write (N, H, W[, 3]) uint8 frames as a cropped stream; returns its figures
    (bytes, boxes, the share of the full frames' bytes kept)."""
    p = Path(path)
    background = still_hall(frames)
    boxes, gains = motion_boxes(frames, background, threshold, margin)
    n = len(frames)
    review_index = np.unique(np.linspace(0, n - 1, min(review, n)).astype(np.int64)) \
        if review else np.zeros(0, np.int64)
    rows, chunks, offset = [], [], 0
    in_review = set(review_index.tolist())
    for i, fb in enumerate(boxes):
        if i in in_review:
            continue
        for x, y, w, h in fb:
            px = np.ascontiguousarray(frames[i][y:y + h, x:x + w]).reshape(-1)
            rows.append((i, x, y, w, h, offset))
            chunks.append(px)
            offset += len(px)
    pixels = np.concatenate(chunks) if chunks else np.zeros(0, np.uint8)
    tmp = p.with_name(p.name + ".part.npz")
    np.savez(tmp, background=background, pixels=pixels,
             boxes=np.asarray(rows, np.int64).reshape(-1, 6), review_index=review_index,
             review=np.stack([frames[i] for i in review_index]) if len(review_index) else
             np.zeros((0, *frames.shape[1:]), np.uint8), frame_count=np.int64(n),
             gains=np.asarray(gains, np.float64))
    tmp.replace(p)
    size = p.stat().st_size
    return {"bytes": size, "boxes": len(rows), "kept": size / max(1, frames.nbytes)}


def write_raw_stream(path: str | Path, frames: NDArray[np.uint8]) -> Path:
    """Write a raw stream (``.npy``) of (N, H, W[, 3]) uint8 frames; the file
    appears whole or not at all."""
    frames = np.asarray(frames)
    with RawStreamWriter(path, len(frames), frames.shape[1:]) as stream:
        for f in frames:
            stream.write(f)
    return Path(path)


class RawStreamWriter:
    """A raw stream (``.npy``) written frame by frame as the frames come:
    the header for ``count`` frames of ``shape`` (H, W[, 3]) uint8, then each
    frame with a plain write into the page cache (a memory map faulted each
    new page in, then its flush waited for the disk). The file appears whole
    (``close`` after exactly ``count`` frames) or not at all."""

    def __init__(self, path: str | Path, count: int, shape: tuple[int, ...]):
        self.path = Path(path)
        self.count, self.shape = int(count), tuple(int(n) for n in shape)
        if len(self.shape) not in (2, 3) or self.count < 0:
            raise ValueError(f"raw stream {self.path.name}: {count} frames of {shape}; "
                             f"frames are (H, W) or (H, W, 3)")
        self.written = 0
        self._part = self.path.with_name(self.path.name + ".part")
        self._fh = open(self._part, "wb")  # closed by close or abort
        np.lib.format.write_array_header_1_0(
            self._fh, {"descr": "|u1", "fortran_order": False,
                       "shape": (self.count, *self.shape)})

    def write(self, frame: NDArray[np.uint8]) -> None:
        if frame.shape != self.shape or frame.dtype != np.uint8:
            raise ValueError(f"{self.path.name} frame {self.written}: {frame.dtype} "
                             f"{frame.shape}, the stream holds uint8 {self.shape}")
        if self.written >= self.count:
            raise ValueError(f"{self.path.name}: frame {self.written + 1} of a stream of "
                             f"{self.count}")
        self._fh.write(np.ascontiguousarray(frame).data)
        self.written += 1

    def close(self) -> Path:
        self._fh.close()
        if self.written != self.count:
            self._part.unlink(missing_ok=True)
            raise ValueError(f"{self.path.name}: {self.written} of {self.count} frames "
                             f"written; the stream is not kept")
        self._part.replace(self.path)
        return self.path

    def abort(self) -> None:
        self._fh.close()
        self._part.unlink(missing_ok=True)

    def __enter__(self) -> RawStreamWriter:
        return self

    def __exit__(self, kind: object, *_: object) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


def confined_path(base: Path, name: str, field: str,
                  roots: Sequence[Path] | None) -> Path:
    """``base / name`` resolved (links followed); with ``roots``, it must lie inside one
    of them, or :class:`CaptureError` names the field."""
    path = (base / name).resolve()
    if roots is not None:
        allowed = [Path(r).resolve() for r in roots]
        if not any(path == r or path.is_relative_to(r) for r in allowed):
            raise CaptureError(
                f"capture.json: {field} ({name!r}) points outside the capture folder; a "
                f"capture given to the service must hold its own frames and rig (a path "
                f"relative to capture.json, without '..' out of it)")
    return path


def open_stream(base: Path, name: str, field: str = "frames",
                roots: Sequence[Path] | None = None,
                pixel_format: str | None = None) -> FrameStream:
    path = confined_path(base, name, field, roots)
    if path.is_dir():
        return ImageFolderStream(path)
    if path.is_file() and path.suffix.lower() == RAW_SUFFIX:
        return RawStream(path, pixel_format)
    if path.is_file() and path.name.lower().endswith(CROPS_SUFFIX):
        return CropStream(path, pixel_format)
    if path.is_file():
        return VideoStream(path)
    raise CaptureError(f"capture: '{name}' is neither a frame folder nor a video file in {base}")


@dataclass
class Capture:
    """An opened capture: metadata, rig and both frame streams."""

    folder: Path
    meta: CaptureMeta
    rig: Rig
    left: FrameStream
    right: FrameStream

    @property
    def frame_count(self) -> int:
        return min(len(self.left), len(self.right), self.meta.frame_count)

    def stream(self, view: str) -> FrameStream:
        return self.left if view == "left" else self.right

    def frames(self) -> Iterator[tuple[int, Image, Image]]:
        for i in range(self.frame_count):
            yield i, self.left.read(i), self.right.read(i)


def open_capture(folder: str | Path, confine: Sequence[str | Path] | None = None) -> Capture:
    """Open and check a capture folder; raises :class:`CaptureError` with the reason.

    With ``confine`` (folders), the frames and rig that capture.json names must
    resolve inside one of them: the service passes the capture folder itself, so
    an uploaded capture.json cannot point at the host's files.
    """
    base = Path(folder)
    roots = [Path(r) for r in confine] if confine is not None else None
    meta_path = base / "capture.json"
    if not meta_path.is_file():
        raise CaptureError(f"capture: {base} has no capture.json — is this a capture folder?")
    try:
        obj = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise CaptureError(f"capture.json: not valid JSON ({exc})") from exc
    except RecursionError as exc:
        raise CaptureError("capture.json: nested too deeply to be a capture description"
                           ) from exc
    meta = parse_capture_meta(obj)
    try:
        rig = load_rig(meta.rig if isinstance(meta.rig, Mapping)
                       else confined_path(base, meta.rig, "rig", roots))
    except RigError as exc:
        raise CaptureError(str(exc)) from exc
    left = open_stream(base, meta.left, "left", roots, meta.pixel_format)
    right = open_stream(base, meta.right, "right", roots, meta.pixel_format)
    if len(left) != len(right):
        raise CaptureError(f"capture: left has {len(left)} frames but right has {len(right)}; "
                           f"frame i of both streams must be the same instant. Cut the longer "
                           f"stream to the shorter's length (two recordings started a few "
                           f"frames apart are then found and re-paired by the analysis)")
    if len(left) != meta.frame_count:
        raise CaptureError(f"capture: capture.json says frame_count {meta.frame_count} but the "
                           f"streams hold {len(left)} frames")
    return Capture(base, meta, rig, left, right)


def frame_path(folder: str | Path, view: str, index: int, suffix: str = ".png") -> Path:
    return Path(folder) / view / f"{index:06d}{suffix}"


def write_capture_json(folder: str | Path, meta: CaptureMeta, rig: Rig | None = None) -> None:
    """Write ``capture.json`` (and ``rig.json`` when the meta names a rig file)."""
    base = Path(folder)
    base.mkdir(parents=True, exist_ok=True)
    if rig is not None and isinstance(meta.rig, str):
        (base / meta.rig).write_text(json.dumps(rig_to_dict(rig), indent=2) + "\n")
    (base / "capture.json").write_text(json.dumps(meta.to_dict(), indent=2) + "\n")


def write_video_capture(folder: Path, left: Path, right: Path, rig: Rig, fps: float | None,
                        serve: tuple[float | None, ...]) -> None:
    """Make ``folder`` a capture (FORMATS.md) of two video files (copied in) and a rig.

    ``fps`` defaults to the videos' own; ``serve`` is (top, bottom, angle_deg).
    """
    folder.mkdir(parents=True)
    counts, rates = [], []
    for view, src in (("left", left), ("right", right)):
        dest = folder / f"{view}{src.suffix.lower()}"
        shutil.copyfile(src, dest)
        vc = cv2.VideoCapture(str(dest))
        if not vc.isOpened():
            raise CaptureError(f"{src.name}: OpenCV cannot open it as a video")
        counts.append(int(vc.get(cv2.CAP_PROP_FRAME_COUNT)))
        rates.append(float(vc.get(cv2.CAP_PROP_FPS)))
        vc.release()
    if counts[0] != counts[1]:
        raise CaptureError(f"the left video has {counts[0]} frames, the right {counts[1]}")
    rate = fps or rates[0]
    if not rate or rate <= 0:
        raise CaptureError("the videos do not say their frame rate: pass fps")
    top, bottom, angle = serve
    info = ServeInfo(top, bottom, angle or 0.0) if top is not None and bottom is not None \
        else None
    meta = CaptureMeta(fps=rate, frame_count=counts[0], left=f"left{left.suffix.lower()}",
                       right=f"right{right.suffix.lower()}", rig="rig.json", serve=info)
    write_capture_json(folder, meta, rig)
