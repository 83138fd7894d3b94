"""Live session mode: cut a continuous stereo stream into serves, with no button per ball.

The rig is armed for a session and its cameras run on. :class:`ServeCutter`
watches the left view:

* **start** — something moves in a small window near the machine's mouth
  (:func:`mouth_window`: where the ball leaves the machine, projected into the
  left view): a ball was fired. The recording starts ``pre_frames`` before,
  so the launch is in it.
* **end** — the ball is followed from the window: each frame, the moving
  blob nearest where its last step says it will be (within three steps,
  at least 24 px, growing a quarter for each frame it is not seen), of
  about its size (within 3×). When no such
  blob is there for ``quiet_frames``
  frames the ball has left the view (or lies still). Other movement — a
  person walking behind, another ball rolling on the floor — is elsewhere
  and does not keep the recording going. A recording also ends at
  ``max_frames``.
* a recording shorter than ``min_frames`` is dropped (a flicker of light, a
  hand near the machine), and none starts while the window keeps moving from
  the last one.

Motion is a difference from the still hall, in grey: the background is a
running average of the frames while nothing is recorded, frozen while a
ball flies, and scaled to each frame's mean brightness first (mains flicker
swings a hall's light by 10–35 % from frame to frame, which is not motion).
A difference from the frame before would not do: a ball served towards the
cameras moves ~1 px a frame in the image at first. Only the window and, once
a ball flies, a box around where it should be next are looked at, at full
size (8 changed pixels start a recording: a ball at the machine's mouth seen
from a rig behind the far end is only ~5 px across). Costs ~1–3 ms a frame
on one core (OpenCV), most of it the grey conversion and the background.

Pure: frames in, :class:`Cut` (first and last frame index) out. The service's
live runner (:mod:`spinscope.service.live`) keeps the frames and queues each
serve's measurement.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .rig import Rig, project

# Where a serve machine's ball leaves it, in the table frame (m): 10 cm
# behind the far end line, over the centre line, 35 cm up.
MOUTH_WORLD = (2.84, 0.7625, 0.35)


@dataclass(frozen=True)
class Window:
    """A box in left-view pixels: x, y (top left), width, height."""

    x: int
    y: int
    w: int
    h: int

    def clipped(self, size: tuple[int, int]) -> Window:
        W, H = size
        x0, y0 = max(0, min(self.x, W - 1)), max(0, min(self.y, H - 1))
        x1, y1 = max(x0 + 1, min(self.x + self.w, W)), max(y0 + 1, min(self.y + self.h, H))
        return Window(x0, y0, x1 - x0, y1 - y0)


@dataclass(frozen=True)
class Cut:
    """One serve in the stream: frames ``first`` … ``last`` (inclusive)."""

    first: int
    last: int

    @property
    def frames(self) -> int:
        return self.last - self.first + 1


def mouth_window(rig: Rig, mouth_world: tuple[float, float, float] = MOUTH_WORLD,
                 half_m: tuple[float, float] = (0.35, 0.30)) -> Window:
    """The left-view box around the machine's mouth: ``half_m`` = (across the
    table, up and down) metres either side of ``mouth_world``, projected."""
    mx, my, mz = mouth_world
    across, up = half_m
    pts = np.array([[mx, my + sy * across, mz + sz * up] for sy in (-1, 1) for sz in (-1, 1)],
                   float)
    uv = project(rig, pts, "left")
    if not np.all(np.isfinite(uv)):
        raise ValueError("the machine's mouth is behind the left camera: set the live "
                         "window by hand (window_px)")
    x0, y0 = np.floor(uv.min(axis=0)).astype(int)
    x1, y1 = np.ceil(uv.max(axis=0)).astype(int)
    return Window(int(x0), int(y0), int(x1 - x0), int(y1 - y0)).clipped(rig.image_size)


def moving_blobs(background: NDArray[np.float32], cur: NDArray[np.uint8], threshold: int,
                 min_pixels: int, gain: float = 1.0) -> NDArray[np.float64]:
    """(K, 3): centroid x, y and area of each connected region of ``cur`` that
    differs from ``background`` × ``gain`` by more than ``threshold``, of at
    least ``min_pixels``."""
    scaled = cv2.convertScaleAbs(background, alpha=gain)
    _t, mask = cv2.threshold(cv2.absdiff(scaled, cur), threshold, 255, cv2.THRESH_BINARY)
    _n, _labels, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA].astype(float)
    keep = area >= min_pixels
    return np.column_stack([cents[1:][keep], area[keep]]).reshape(-1, 3)


class ServeCutter:
    """Finds serves in a continuous stream (the module docstring); feed it the
    left view's frames in order with :meth:`push`."""

    def __init__(self, window: Window, fps: float, pre_frames: int = 6,
                 quiet_frames: int | None = None, min_frames: int = 20,
                 max_frames: int | None = None, threshold: int = 24, min_pixels: int = 4,
                 window_pixels: int = 8):
        self.window, self.fps = window, fps
        self.pre_frames = pre_frames
        self.quiet_frames = quiet_frames if quiet_frames is not None else \
            max(4, int(round(0.04 * fps)))
        self.min_frames = min_frames
        self.max_frames = max_frames if max_frames is not None else int(round(2.0 * fps))
        self.threshold, self.min_pixels = threshold, min_pixels
        self.window_pixels = window_pixels
        self._bg: NDArray[np.float32] | None = None  # the still hall, grey
        self._start: int | None = None
        self._last_motion = -1
        self._window_busy_until = -1
        self._track: list[NDArray[np.float64]] = []  # the ball's last (x, y, area)
        self.dropped = 0  # cuts too short to be a serve

    @property
    def recording(self) -> bool:
        return self._start is not None

    def push(self, index: int, left: NDArray[np.uint8]) -> Cut | None:
        """The next left frame; returns a serve when one has just ended."""
        grey: NDArray[np.uint8] = np.asarray(
            left if left.ndim == 2 else cv2.cvtColor(left, cv2.COLOR_BGR2GRAY), np.uint8)
        w = self.window
        if self._bg is None:
            self._bg = grey.astype(np.float32)
            return None
        # the hall's brightness now against the background's, from a sixteenth
        # of the frame's pixels (flicker lights the whole room)
        gain = float(grey[::4, ::4].mean()) / max(float(self._bg[::4, ::4].mean()), 1.0)
        if self._start is None:
            bg_win = self._bg[w.y:w.y + w.h, w.x:w.x + w.w]
            win = np.ascontiguousarray(grey[w.y:w.y + w.h, w.x:w.x + w.w])
            blobs = moving_blobs(bg_win, win, self.threshold, 1, gain)
            in_window = int(blobs[:, 2].sum()) if len(blobs) else 0
            if in_window >= self.window_pixels and index > self._window_busy_until:
                self._start = max(0, index - 1 - self.pre_frames)
                self._last_motion = index
                k = int(np.argmax(blobs[:, 2]))
                self._track = [np.array([blobs[k, 0] + w.x, blobs[k, 1] + w.y, blobs[k, 2]])]
                return None
            if in_window >= self.window_pixels:
                self._window_busy_until = index + self.quiet_frames
            cv2.accumulateWeighted(grey, self._bg, 0.1)  # the hall as it is now
            return None
        last = self._track[-1]
        step = (self._track[-1] - self._track[-2])[:2] if len(self._track) > 1 else np.zeros(2)
        gap = index - self._last_motion
        # where its last step says it is, give or take three steps (a bounce
        # turns it), a little more for each frame it has not been seen
        radius = min(max(24.0, 3.0 * float(np.hypot(*step))) * (1 + 0.25 * (gap - 1)), 300.0)
        found = self._follow(grey, last[:2] + step * gap, radius, last[2], gain)
        if found is not None:
            self._track = [*self._track[-3:], found]
            self._last_motion = index
        ended = index - self._last_motion >= self.quiet_frames
        if not ended and index - self._start + 1 < self.max_frames:
            return None
        cut = Cut(self._start, min(index, self._last_motion + self.quiet_frames // 2 + 1))
        self._start = None
        if not ended:  # cut off at max_frames: whatever still differs is the hall now
            self._bg = grey.astype(np.float32)
        # The window may still move from this serve (the machine's head): a new
        # serve needs it still first.
        self._window_busy_until = index + self.quiet_frames
        if cut.frames < self.min_frames:
            self.dropped += 1
            return None
        return cut

    def _follow(self, grey: NDArray[np.uint8], want: NDArray[np.float64], radius: float,
                area: float, gain: float) -> NDArray[np.float64] | None:
        """The ball in this frame: the moving blob nearest ``want`` within
        ``radius`` whose area is within 3× of the ball's last (a person or
        anything else that moves is far bigger); (x, y, area) or None."""
        assert self._bg is not None
        H, W = grey.shape
        x0, y0 = max(int(want[0] - radius), 0), max(int(want[1] - radius), 0)
        x1, y1 = min(int(want[0] + radius) + 1, W), min(int(want[1] + radius) + 1, H)
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None  # predicted out of the view
        blobs = moving_blobs(self._bg[y0:y1, x0:x1], np.ascontiguousarray(grey[y0:y1, x0:x1]),
                             self.threshold, self.min_pixels, gain)
        if not len(blobs):
            return None
        blobs[:, 0] += x0
        blobs[:, 1] += y0
        ok = (blobs[:, 2] <= 3.0 * area + 60) & (blobs[:, 2] >= area / 3.0)
        d = np.where(ok, np.hypot(blobs[:, 0] - want[0], blobs[:, 1] - want[1]), np.inf)
        k = int(np.argmin(d))
        return blobs[k] if d[k] <= radius else None

    def state(self) -> dict[str, Any]:
        return {"recording": self.recording, "dropped": self.dropped,
                "window": [self.window.x, self.window.y, self.window.w, self.window.h]}


__all__ = ["Cut", "ServeCutter", "Window", "mouth_window", "moving_blobs"]
