"""Real camera rigs through vendor SDKs (optional extras).

Both backends open two cameras (left = the first serial / device, right = the
second), set exposure and trigger, and acquire into a preallocated ring of
the cameras' own 8-bit pixels (mono, Bayer or colour: :class:`FrameRing`) —
a copy per frame and nothing else, no conversion and no encoding in the
acquisition path. When the recording is over, each view's ring is written as
one raw stream (``left.npy``, ``right.npy``, FORMATS.md) beside capture.json
with the session's calibrated rig: no PNG to encode now or decode later.

Triggers (the ``camera_trigger`` setting):

* ``software`` (default, the thesis's way) — for every frame both cameras are
  triggered by the host, paced at the requested FPS from the host clock; the
  host time of each trigger is the frame's timestamp, and the skew between
  the two cameras is whatever the two commands take (recorded).
* ``line`` — an external pulse generator on both cameras' trigger input
  (``camera_trigger_line``, rising edge): near-zero skew.
* ``strobe`` — the left camera free-runs at the requested FPS and its output
  line (``camera_strobe_line``) gives ``ExposureActive``, wired to the right
  camera's trigger input: near-zero skew with no extra hardware.

With a hardware trigger a frame's timestamp is the camera's own where it
keeps one, else the host time the frame arrived. After configuring them, both
backends read back what the cameras run at — the exposure, and the highest
frame rate their settings allow — and capture.json keeps those
(``exposure_s`` is the exposure the left camera reports, the request's only
where it reports none), with a warning for each way the cameras do not run
as asked.

* :class:`PylonCameraRig` — Basler, ``pip install pypylon``. In CI it runs on
  pylon's camera emulator (``PYLON_CAMEMU=2``), which can replay a folder of
  images (``image_dirs``): simulator frames go through the real SDK path.
* :class:`GenicamCameraRig` — any GenICam camera (FLIR included) through its
  vendor's GenTL producer (``.cti``) and ``harvesters``.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinscope.capture import (
    RAW_PIXEL_FORMATS,
    CaptureMeta,
    ServeInfo,
    to_bgr,
    write_capture_json,
    write_raw_stream,
)
from spinscope.rig import Rig, RigError, rig_from_dict

from .cameras import CameraError, CaptureRequest, Progress

log = logging.getLogger("spinscope.cameras")
VIEWS = ("left", "right")
TRIGGERS = ("software", "line", "strobe")
# The pixel formats asked of a camera, first found first: colour at 8 bits.
PIXEL_FORMATS = ("BGR8", "BGR8Packed", "RGB8", "RGB8Packed", "BayerRG8")


def _rig(request_rig: dict[str, Any] | None) -> Rig:
    if request_rig is None:
        raise CameraError("a real camera rig needs its calibration: add the rig.json with "
                          "POST /api/rigs and set rig_id on the practice session")
    try:
        return rig_from_dict(request_rig)
    except RigError as exc:
        raise CameraError(f"the session's rig is not usable: {exc}") from exc


def raw_format(pixel_format: str) -> str:
    """The raw stream's ``pixel_format`` (capture.json) for what a camera
    delivers: GenICam's name without ``Packed``; deeper pixels are kept at 8
    bits (their top bits)."""
    pf = pixel_format.replace("Packed", "")
    for alpha, plain in (("BGRA", "BGR"), ("RGBA", "RGB"), ("BGRa", "BGR"), ("RGBa", "RGB")):
        pf = pf.replace(alpha, plain)  # SFNC's RGBA8Packed, PFNC's RGBa8
    for depth in ("10", "12", "16"):
        if pf.endswith(depth):
            pf = pf[: -len(depth)] + "8"
    return pf if pf in RAW_PIXEL_FORMATS else "Mono8"


class FrameRing:
    """One view's recording, preallocated: ``frames`` slots of the camera's
    pixels (H, W) or (H, W, 3), touched once before acquisition so that no
    page is faulted in while frames arrive. :meth:`put` is one copy (deeper
    pixels shifted to 8 bits, an alpha channel dropped)."""

    def __init__(self, view: str, frames: int, size: tuple[int, int], pixel_format: str):
        self.view, self.size = view, size
        self.pixel_format = raw_format(pixel_format)
        self.shift = next((d for b, d in (("10", 2), ("12", 4), ("16", 8))
                           if pixel_format.endswith(b)), 0)
        colour = self.pixel_format in ("BGR8", "RGB8")
        W, H = size
        need = frames * H * W * (3 if colour else 1)
        free = available_memory()
        if free is not None and 2 * need > 0.8 * free:  # two views
            raise CameraError(
                f"{frames} frames of {W}×{H} {self.pixel_format} need {2 * need / 1e9:.1f} GB "
                f"of memory for the two cameras, and {free / 1e9:.1f} GB are free: record fewer "
                f"frames, or use a mono or Bayer pixel format (a third of the memory)")
        self.frames = np.empty((frames, H, W, 3) if colour else (frames, H, W), np.uint8)
        self.frames.fill(0)
        self.count = 0

    def put(self, img: np.ndarray) -> None:
        if (img.shape[1], img.shape[0]) != self.size:
            raise CameraError(f"{self.view} camera delivers {img.shape[1]}×{img.shape[0]} "
                              f"frames but rig.json is calibrated for {self.size[0]}×"
                              f"{self.size[1]}")
        if self.count >= len(self.frames):
            raise CameraError(f"{self.view} camera: more frames than the {len(self.frames)} "
                              f"asked for")
        slot = self.frames[self.count]
        if img.ndim == 3 and slot.ndim == 3:
            img = img[..., :3]
        elif img.ndim == 3:
            img = img[..., 0]
        if self.shift:
            np.right_shift(img, self.shift, out=slot, casting="unsafe")
        else:
            np.copyto(slot, img, casting="unsafe")
        self.count += 1

    def recorded(self) -> np.ndarray:
        return self.frames[: self.count]


def available_memory() -> int | None:
    """Bytes of memory free for a new allocation (Linux's MemAvailable)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def write_rings(out_dir: Path, rings: dict[str, FrameRing]) -> None:
    """Store the recording: one raw stream per view (after acquisition, not during)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for view, ring in rings.items():
        write_raw_stream(out_dir / f"{view}.npy", ring.recorded())


# A GigE Vision camera's block ID (without the extended ID mode) counts its
# frames 1…65535 and starts again at 1 (0 means it keeps none); a USB3 Vision
# camera's counts from 0 in 64 bits (pylon's PylonGrabResult_t.BlockID).
BLOCK_ID_16_BIT = 65535
BLOCK_ID_INVALID = 2**64 - 1

# A triggered camera's frame-rate limiter is set this much above the FPS asked,
# so that it never holds back a trigger that comes on time.
LIMITER_ABOVE_FPS = 1.05

# Two software triggers are at least this share of the camera's shortest frame
# period apart where the SDK cannot say when the camera is ready again.
TRIGGER_GAP_MARGIN = 1.02

# Frames a camera may deliver incomplete (a transfer that lost packets) in a
# row before the recording stops: fewer are dropped frames, counted, and the
# other camera's partners let go.
MAX_FAILED_IN_A_ROW = 8


@dataclass
class _Grab:
    """What a pylon acquisition ran at: the pixel format, the cameras' read-back,
    the trigger skews, the frames dropped, the time and CPU it took."""

    fmt: str = ""
    running: dict[str, Any] = field(default_factory=dict)
    skew: list[float] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(VIEWS, 0))
    copy_s: float = 0.0
    elapsed: float = 0.0
    cpu_s: float = 0.0
    triggered: bool = True  # False: a camera without a trigger, free-running
    unpaired: dict[str, int] = field(default_factory=lambda: dict.fromkeys(VIEWS, 0))
    last_number: dict[str, int] = field(default_factory=dict)  # unwrapped
    last_raw: dict[str, int] = field(default_factory=dict)  # as the camera numbered it
    wrapped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(VIEWS, 0))
    first_number: dict[str, int | None] = field(default_factory=dict)
    failed: dict[str, int] = field(default_factory=lambda: dict.fromkeys(VIEWS, 0))


class _SoftwareTrigger(threading.Thread):
    """The host's triggers on their own thread, paced at ``fps`` from the
    host clock: frame ``i``'s pair fires at ``t_start + i / fps`` (once
    ``wait_ready(done)`` says both cameras are ready for it, where the SDK can
    tell), whether or not frame ``i − 1`` has been retrieved yet. Triggering
    and retrieving in turn on one thread made every frame wait for the one
    before it to arrive: at 1440×1080 on pylon's emulator that held 226 FPS
    asked to 195–217. ``fire()`` triggers both cameras, left first;
    ``times[i]`` is when pair ``i`` was fired (host time), appended before
    firing, so a frame that arrives finds its time there; a failure is kept
    in ``error`` for the retrieving thread to raise.

    Where the SDK cannot say when a camera is ready (``wait_ready`` None),
    two triggers are never fired closer than ``min_gap_s``: a trigger thread
    held up (the GIL, a loaded host) would otherwise fire the late trigger
    and the next one back to back, and a camera still reading out ignores
    the second. An ignored trigger makes no frame and leaves no gap in the
    frame numbers, so every later pair would be one trigger apart."""

    def __init__(self, fire: Callable[[], None],
                 wait_ready: Callable[[threading.Event], bool] | None, fps: float,
                 frames: int | None, skew: list[float], t_start: float,
                 min_gap_s: float = 0.0) -> None:
        super().__init__(name="software-trigger", daemon=True)
        self.fire, self.wait_ready = fire, wait_ready
        self.fps, self.frames, self.skew, self.t_start = fps, frames, skew, t_start
        self.min_gap_s = min_gap_s
        self.times: list[float] = []
        self.error: BaseException | None = None
        self.done = threading.Event()

    @classmethod
    def pylon(cls, cams: Any, pylon: Any, fps: float, frames: int | None,
              skew: list[float], t_start: float) -> _SoftwareTrigger:
        """pylon's: it waits until both cameras can take the next trigger."""
        def fire() -> None:
            cams[0].ExecuteSoftwareTrigger()
            cams[1].ExecuteSoftwareTrigger()

        def ready(done: threading.Event) -> bool:
            for cam in cams:
                while not cam.WaitForFrameTriggerReady(100, pylon.TimeoutHandling_Return):
                    if done.is_set():
                        return False
            return True

        return cls(fire, ready, fps, frames, skew, t_start)

    def run(self) -> None:
        i = 0
        try:
            last = -math.inf
            while (self.frames is None or i < self.frames) and not self.done.is_set():
                now = time.perf_counter()
                wait = max(self.t_start + i / self.fps, last + self.min_gap_s) - now
                if wait > 0 and self.done.wait(wait):
                    return
                if self.min_gap_s > 0.0:  # an Event's wait may come back a little early
                    while time.perf_counter() < last + self.min_gap_s:
                        pass
                if self.wait_ready is not None and not self.wait_ready(self.done):
                    return
                t_trigger = time.time()
                self.times.append(t_trigger)
                last = time.perf_counter()
                self.fire()
                # between the middles of the two commands
                self.skew.append((time.time() - t_trigger) / 2)
                i += 1
        except Exception as exc:  # raised by the retrieving thread
            self.error = exc

    def stop(self) -> None:
        self.done.set()
        if self.is_alive():
            self.join(timeout=5.0)

    def time_of(self, i: int) -> float:
        """When pair ``i`` was fired (it has been: its frame arrived)."""
        return self.times[i] if i < len(self.times) else time.time()


@dataclass(frozen=True)
class RunningAt:
    """What one camera reports it runs at, read back after configuring it:
    its exposure (s) and the highest frame rate its settings allow (None where
    the camera has no such node)."""

    exposure_s: float | None
    max_fps: float | None


def camera_report(request: CaptureRequest, running: dict[str, RunningAt]
                  ) -> tuple[float, dict[str, Any], list[str]]:
    """The exposure the recording was made with (the left camera's as read
    back, else the request's), what to keep in capture.json's ``camera``, and
    a warning for each way the cameras do not run as asked."""
    warnings: list[str] = []
    got = {v: r.exposure_s for v, r in running.items() if r.exposure_s is not None}
    exposure = got.get("left", got.get("right", request.exposure_s))
    for v, e in got.items():
        if abs(e - request.exposure_s) > 0.05 * request.exposure_s:
            warnings.append(f"the {v} camera exposes {e * 1e3:.3f} ms, not the "
                            f"{request.exposure_s * 1e3:.3f} ms asked (the camera's limits)")
    if len(got) == 2 and abs(got["left"] - got["right"]) > 0.02 * max(got.values()):
        warnings.append(f"the two cameras expose differently ({got['left'] * 1e3:.3f} and "
                        f"{got['right'] * 1e3:.3f} ms): set both to one exposure")
    for v, r in running.items():
        if r.max_fps is not None and r.max_fps < 0.95 * request.fps:
            warnings.append(f"at this exposure, size and pixel format the {v} camera runs "
                            f"at most {r.max_fps:.1f} FPS, below the {request.fps:g} asked")
    extra: dict[str, Any] = {
        "exposure_s_requested": request.exposure_s,
        "exposure_s_read_back": {v: r.exposure_s for v, r in running.items()},
        "max_fps_read_back": {v: r.max_fps for v, r in running.items()}}
    return exposure, extra, warnings


def _finish(out_dir: Path, request: CaptureRequest, rig: Rig, stamps: dict[str, list[float]],
            extra: dict[str, Any], running: dict[str, RunningAt] | None = None,
            rings: dict[str, FrameRing] | None = None) -> Path:
    exposure, read_back, warnings = camera_report(request, running or {})
    extra.update(read_back)
    pixel_format = None
    if rings is not None:
        write_rings(out_dir, rings)
        pixel_format = rings["left"].pixel_format
    t0 = stamps["left"][0] if stamps["left"] else 0.0
    if len(stamps["left"]) > 1:
        achieved = (len(stamps["left"]) - 1) / (stamps["left"][-1] - t0)
        extra["achieved_fps"] = round(achieved, 2)
        if achieved < 0.95 * request.fps:
            how = "triggered" if not str(extra.get("trigger", "")).startswith("free") \
                else "free-running"
            extra["warning"] = (f"recorded at {achieved:.1f} FPS ({how}), below the requested "
                                f"{request.fps:g}: the host or the cameras could not keep up; "
                                f"the recorded timestamps are the real ones")
            warnings.append(extra["warning"])
    for w in warnings:
        log.warning("%s", w)
    extra["warnings"] = warnings
    meta = CaptureMeta(
        fps=request.fps, frame_count=len(stamps["left"]), rig="rig.json",
        left="left.npy" if rings else "left", right="right.npy" if rings else "right",
        pixel_format=pixel_format,
        timestamps={v: np.asarray(stamps[v]) - t0 for v in VIEWS},
        serve=ServeInfo(request.top, request.bottom, request.angle_deg, request.player,
                        request.note), extra={"camera": extra},
        exposure_s=exposure)  # as the camera reports it runs, not as asked
    write_capture_json(out_dir, meta, rig)
    return out_dir


# A camera's exposure nodes (µs), the one read back first. SFNC 2 cameras
# have ``ExposureTime`` only; older (GigE) ones ``ExposureTimeAbs``. pylon's
# emulator has both, and only ``ExposureTimeAbs`` sets its frame timing: its
# ``ExposureTime`` takes any value and changes nothing (asked for 1 ms, it
# went on exposing its default 10 ms and delivered 74 FPS of the 226 asked).
# So every one a camera has is set, and the legacy one, where there is one,
# is what is read back.
EXPOSURE_NODES = ("ExposureTimeAbs", "ExposureTime")


def running_at(get: Any) -> RunningAt:
    """What a camera runs at, through ``get(node name) -> value`` (which raises
    for a node the camera does not have): its exposure (GenICam's
    ``ExposureTime``, or ``ExposureTimeAbs`` where it has that: see
    :data:`EXPOSURE_NODES`; µs) and its frame-rate cap (``ResultingFrameRate``)."""
    exposure_us = _read_float(get, EXPOSURE_NODES)
    return RunningAt(None if exposure_us is None else exposure_us * 1e-6,
                     _read_float(get, ("ResultingFrameRate", "ResultingFrameRateAbs",
                                       "AcquisitionResultingFrameRate")))


def _read_float(get: Any, names: tuple[str, ...]) -> float | None:
    """The first of these nodes that reads as a finite number (``get(name)``
    returns the node's value or raises)."""
    for name in names:
        try:
            v = float(get(name))
        except Exception:
            continue
        if np.isfinite(v) and abs(v) < 1e300:
            return v
    return None


class _PylonNodes:
    """A pylon camera's GenICam features by their SFNC names."""

    def __init__(self, cam: Any) -> None:
        self.cam = cam

    def has(self, name: str) -> bool:
        return hasattr(self.cam, name)

    def get(self, name: str) -> Any:
        return getattr(self.cam, name).Value

    def set(self, name: str, value: Any) -> None:
        getattr(self.cam, name).Value = value

    def max(self, name: str) -> Any:
        return getattr(self.cam, name).Max


class _GenicamNodes(_PylonNodes):
    """A harvesters node map's features by their SFNC names."""

    def get(self, name: str) -> Any:
        return getattr(self.cam, name).value

    def set(self, name: str, value: Any) -> None:
        getattr(self.cam, name).value = value

    def max(self, name: str) -> Any:
        return getattr(self.cam, name).max


def set_exposure(nodes: _PylonNodes, exposure_s: float, sdk: str, k: int) -> None:
    """Every exposure node the camera has (:data:`EXPOSURE_NODES` says why)."""
    done = False
    for node in EXPOSURE_NODES:
        if nodes.has(node):
            try:
                nodes.set(node, exposure_s * 1e6)
                done = True
            except Exception:  # read-only or unavailable on some models
                pass
    if not done:
        log.warning("%s: camera %s: cannot set its exposure (%s); it runs at its own, "
                    "read back into capture.json", sdk, k, " or ".join(EXPOSURE_NODES))


def configure_trigger(nodes: _PylonNodes, k: int, fps: float, trigger: str, trigger_line: str,
                      strobe_line: str, sdk: str) -> bool:
    """Camera ``k``'s trigger by GenICam's standard names (SFNC), as
    ``trigger`` says (the module docstring). The frame-rate limiter is set
    to the rate asked (the strobe's leader, or a camera that cannot be
    triggered) or a little above it (a triggered camera), so that it does not
    hold back triggers: the cap read back is then the camera's own.

    True where the camera is triggered (or leads the strobe); False where a
    camera without the trigger nodes was asked for ``software``: it then
    free-runs at the limiter's rate (GenICam's simulator producer has no
    trigger). A hardware trigger the camera cannot do raises, naming the lines."""
    leader = trigger == "strobe" and k == 0
    triggered = trigger != "software" or nodes.has("TriggerSoftware")
    try:
        if nodes.has("AcquisitionFrameRateEnable"):
            nodes.set("AcquisitionFrameRateEnable", True)
        for node in ("AcquisitionFrameRate", "AcquisitionFrameRateAbs"):
            if nodes.has(node):
                want = fps if leader or not triggered else LIMITER_ABOVE_FPS * fps
                nodes.set(node, min(want, float(nodes.max(node))))
                break
    except Exception:
        log.warning("%s: camera %s: cannot set its frame-rate limiter", sdk, k)
    if not triggered:
        log.warning("%s: camera %s has no software trigger (TriggerSoftware); its frames "
                    "are free-running at the frame-rate limiter's rate", sdk, k)
        if nodes.has("TriggerMode"):  # not left waiting for a trigger set up before
            try:
                nodes.set("TriggerMode", "Off")
            except Exception:
                log.warning("%s: camera %s: cannot switch its trigger off", sdk, k)
        return False
    try:
        nodes.set("TriggerSelector", "FrameStart")
        if leader:  # the left camera free-runs and strobes the right one
            nodes.set("TriggerMode", "Off")
            nodes.set("LineSelector", strobe_line)
            nodes.set("LineMode", "Output")
            nodes.set("LineSource", "ExposureActive")
            return True
        nodes.set("TriggerMode", "On")
        if trigger == "software":
            nodes.set("TriggerSource", "Software")
            return True
        nodes.set("TriggerSource", trigger_line)
        nodes.set("TriggerActivation", "RisingEdge")
        if nodes.has("LineSelector"):
            nodes.set("LineSelector", trigger_line)
            nodes.set("LineMode", "Input")
    except Exception as exc:
        raise CameraError(f"{sdk}: camera {k} cannot be set up for the {trigger} "
                          f"trigger ({exc}); check camera_trigger_line / "
                          f"camera_strobe_line name lines this model has") from exc
    return True


class _TriggeredRig:
    """What both SDK backends share: the trigger settings, recording into the
    ring and live streaming over one acquisition loop (``_grab``), and the
    messages for a frame that never came."""

    name = "sdk"

    def __init__(self, serials: tuple[str, str] | None, trigger: str, trigger_line: str,
                 strobe_line: str) -> None:
        if trigger not in TRIGGERS:
            raise CameraError(f"camera_trigger must be one of {', '.join(TRIGGERS)}, "
                              f"got {trigger!r}")
        self.serials = serials
        self.trigger, self.trigger_line, self.strobe_line = trigger, trigger_line, strobe_line
        self.last_stats: dict[str, Any] = {}

    def _grab(self, request: CaptureRequest, rig: Rig, grab: _Grab, sink: Any, ready: Any,
              frames: int | None = None, stop: Any = None
              ) -> Iterator[tuple[int, dict[str, float]]]:
        """Open, configure and run both cameras; for each frame pair hand each
        view's buffer to ``sink(view, array)`` while the SDK holds it (one
        copy, no conversion), then yield ``(index, {view: timestamp s})`` —
        ``frames`` pairs, or until ``stop`` is set. ``ready(pixel formats)``
        runs before the first frame; ``grab`` collects what it ran at."""
        raise NotImplementedError

    def capture(self, request: CaptureRequest, out_dir: Path, progress: Progress | None = None
                ) -> Path:
        rig = _rig(request.rig)
        grab = _Grab()
        rings: dict[str, FrameRing] = {}
        stamps: dict[str, list[float]] = {v: [] for v in VIEWS}

        def ready(formats: dict[str, str]) -> None:  # before the first frame
            rings.update({v: FrameRing(v, request.frames, rig.image_size, f)
                          for v, f in formats.items()})

        for i, t in self._grab(request, rig, grab, lambda v, a: rings[v].put(a), ready,
                               frames=request.frames):
            for view in VIEWS:
                stamps[view].append(t[view])
            if progress and i % 10 == 0:
                progress("capture", i + 1, request.frames)
        n = max(request.frames, 1)
        self.last_stats = {"frames": request.frames, "dropped": grab.dropped,
                           "unpaired": grab.unpaired,
                           "seconds": round(grab.elapsed, 4),
                           "cpu_ms_per_frame": round(1e3 * grab.cpu_s / n, 3),
                           "copy_ms_per_frame": round(1e3 * grab.copy_s / n, 3)}
        trigger = self.trigger if grab.triggered else "free-running (no TriggerSoftware)"
        extra: dict[str, Any] = {"backend": self.name, "pixel_format": grab.fmt,
                                 "trigger": trigger, "frames_dropped": grab.dropped,
                                 "frames_unpaired": grab.unpaired,
                                 "frames_failed": grab.failed,
                                 "acquisition_cpu_ms_per_frame":
                                     self.last_stats["cpu_ms_per_frame"]}
        if grab.skew:
            extra["trigger_skew_ms"] = {"median": round(1e3 * float(np.median(grab.skew)), 4),
                                        "max": round(1e3 * float(np.max(grab.skew)), 4)}
        if self.trigger == "line":
            extra["trigger_line"] = self.trigger_line
        if self.trigger == "strobe":
            extra["strobe"] = {"from": "left", "output": self.strobe_line,
                               "into": self.trigger_line}
        return _finish(out_dir, request, rig, stamps, extra, grab.running, rings)

    def live(self, request: CaptureRequest, stop: Any, scratch: Path) -> Any:
        """Both cameras running on at the request's FPS until ``stop`` is set
        (live session mode), software-triggered or as ``camera_trigger`` says."""
        from .cameras import LiveStream

        rig = _rig(request.rig)
        stream = LiveStream(iter(()), request.rig, "Mono8", request.exposure_s, request.fps,
                            in_memory=True)

        def frames() -> Any:
            held: dict[str, np.ndarray] = {}

            def ready(formats: dict[str, str]) -> None:
                stream.pixel_format = raw_format(formats["left"])

            def keep(view: str, arr: np.ndarray) -> None:
                held[view] = arr.copy()

            for _i, t in self._grab(request, rig, _Grab(), keep, ready, stop=stop):
                yield t["left"], held["left"], held["right"]

        stream.frames = frames()
        return stream

    def _no_frame(self, view: str, i: int, timeout_ms: int) -> str:
        wait = f"no {view} frame {i} within {timeout_ms / 1000:g} s"
        if self.trigger == "line":
            return (f"{self.name}: {wait} on the hardware trigger: no pulse reached "
                    f"{self.trigger_line} of the {view} camera — check the trigger generator "
                    f"and its cable, or set camera_trigger=software")
        if self.trigger == "strobe":
            return (f"{self.name}: {wait}: the right camera waits for the left camera's strobe "
                    f"on its {self.trigger_line} — check the cable from the left camera's "
                    f"{self.strobe_line} to the right camera's {self.trigger_line}, or set "
                    f"camera_trigger=software")
        return f"{self.name}: {wait} after its software trigger"

    @staticmethod
    def _stamp(trigger: _SoftwareTrigger | None, grab: _Grab, view: str, number: int | None,
               i: int, camera_ns: int, t_pair: float) -> float:
        """A frame's time: its software trigger's (found by the camera's frame
        number, which counts triggers; without one, a frame lost before this
        one shifts it to a later trigger), else the camera's own clock, else
        ``t_pair``, the host time the loop began to wait for the pair (one
        time for both views: which view's buffer is fetched first says
        nothing of when either was exposed)."""
        if trigger is not None:
            first = grab.first_number.get(view)
            k = number - first if number is not None and first is not None else \
                i + grab.dropped[view]
            return trigger.time_of(k)
        return camera_ns * 1e-9 if camera_ns > 0 else t_pair

    @staticmethod
    def _take(fetch: Callable[[str], tuple[int | None, Any]], grab: _Grab, view: str
              ) -> tuple[int | None, Any]:
        """The next frame of ``view``; gaps in its frame numbers are frames the
        camera dropped. A number lower than the last is the counter wrapping
        (a GigE camera's 16-bit block ID runs 1…65535, then 1 again), and is
        unwrapped, so numbers keep counting triggers across it."""
        number, handle = fetch(view)
        if number is None:
            return None, handle
        last_raw = grab.last_raw.get(view)
        if last_raw is not None and number < last_raw:
            grab.wrapped[view] += BLOCK_ID_16_BIT if last_raw <= BLOCK_ID_16_BIT else 2**32
        grab.last_raw[view] = number
        number += grab.wrapped[view]
        last = grab.last_number.get(view)
        if last is not None and number > last + 1:
            grab.dropped[view] += number - last - 1
        grab.last_number[view] = number
        return number, handle

    def _pair(self, fetch: Callable[[str], tuple[int | None, Any]],
              release: Callable[[Any], None], grab: _Grab) -> dict[str, tuple[int | None, Any]]:
        """The next two frames of one instant. ``fetch(view)`` gives a
        view's next ``(frame number or None, SDK buffer)``. The frame numbers
        count triggers (from each camera's first frame of the recording), so
        where one camera dropped a frame the other's frame of that trigger
        has no partner: it is released (``grab.unpaired``) and the pair is
        the next frame both have. Without that, every frame after a drop
        paired two instants one trigger apart, and capture.json's timestamps
        (rightly) made the recording unreadable as out of step."""
        got = {v: self._take(fetch, grab, v) for v in VIEWS}
        if not grab.first_number:
            grab.first_number = {v: got[v][0] for v in VIEWS}
        first = grab.first_number
        while all(got[v][0] is not None and first[v] is not None for v in VIEWS):
            ahead = (got["left"][0] - first["left"]) - (got["right"][0] - first["right"])  # type: ignore[operator]
            if ahead == 0:
                break
            behind = "right" if ahead > 0 else "left"
            release(got[behind][1])
            grab.unpaired[behind] += 1
            got[behind] = self._take(fetch, grab, behind)
        return got

    def _record(self, fetch: Callable[[int, str], tuple[int | None, Any]],
                release: Callable[[Any], None], pixels: Callable[[Any], Any],
                camera_ns: Callable[[Any], int], grab: _Grab, sink: Any,
                trigger: _SoftwareTrigger | None, t_start: float, frames: int | None,
                stop: Any) -> Iterator[tuple[int, dict[str, float]]]:
        """The recording loop both SDKs share, once their cameras grab: pair
        ``i``'s two frames (:meth:`_pair`), each handed to ``sink`` as the
        SDK's own array (``pixels(handle)``, a context manager) and stamped
        (:meth:`_stamp`), then given back to the SDK (``release``), until
        ``frames`` pairs or ``stop`` is set. ``fetch(i, view)`` gives a view's
        next ``(frame number or None, SDK handle)``, raising where none came."""
        cpu0 = time.process_time()
        i = 0
        while (frames is None or i < frames) and not (stop is not None and stop.is_set()):
            stamps: dict[str, float] = {}
            t_pair = time.time()
            pair = self._pair(functools.partial(fetch, i), release, grab)
            try:
                for view in VIEWS:
                    number, handle = pair[view]
                    c0 = time.perf_counter()
                    with pixels(handle) as arr:
                        sink(view, arr)
                    grab.copy_s += time.perf_counter() - c0
                    stamps[view] = self._stamp(trigger, grab, view, number, i,
                                               camera_ns(handle), t_pair)
            finally:
                for _n, handle in pair.values():
                    release(handle)
            grab.elapsed = time.perf_counter() - t_start
            grab.cpu_s = time.process_time() - cpu0
            yield i, stamps
            i += 1


class PylonCameraRig(_TriggeredRig):
    """Two Basler cameras (pypylon), triggered together: by the host
    (``software``), an external pulse (``line``) or the left camera's strobe
    (``strobe``) — the module docstring."""

    name = "pylon"

    def __init__(self, serials: tuple[str, str] | None = None,
                 image_dirs: tuple[Path, Path] | None = None, trigger: str = "software",
                 trigger_line: str = "Line1", strobe_line: str = "Line2",
                 test_image: str | None = None, pixel_format: str | None = None):
        super().__init__(serials, trigger, trigger_line, strobe_line)
        self.image_dirs = image_dirs  # emulator only: replay these folders
        self.test_image = test_image  # emulator only: its generated test image (Testimage1)
        self.pixel_format = pixel_format  # None: the first of PIXEL_FORMATS the camera has

    def _grab(self, request: CaptureRequest, rig: Rig, grab: _Grab, sink: Any, ready: Any,
              frames: int | None = None, stop: Any = None
              ) -> Iterator[tuple[int, dict[str, float]]]:
        try:
            from pypylon import genicam, pylon
        except ImportError as exc:
            raise CameraError("the pylon backend needs pypylon: pip install pypylon") from exc
        tlf = pylon.TlFactory.GetInstance()
        devices = list(tlf.EnumerateDevices())
        if self.serials:
            by_serial = {d.GetSerialNumber(): d for d in devices}
            missing = [s for s in self.serials if s not in by_serial]
            if missing:
                raise CameraError(f"pylon: camera(s) {', '.join(missing)} not found "
                                  f"(found {', '.join(by_serial) or 'none'})")
            devices = [by_serial[s] for s in self.serials]
        if len(devices) < 2:
            raise CameraError(f"pylon: found {len(devices)} camera(s), need 2 (left, right)")
        cams = pylon.InstantCameraArray(2)
        for cam, dev in zip(cams, devices[:2], strict=False):
            cam.Attach(tlf.CreateDevice(dev))
        hardware = self.trigger != "software"
        timeout_ms = int(max(2000.0, 20_000.0 / request.fps))
        trigger: _SoftwareTrigger | None = None
        try:
            cams.Open()
            for k, cam in enumerate(cams):
                self._configure(cam, request, k, rig.image_size)
            grab.running = {view: self._running_at(cam)
                            for view, cam in zip(VIEWS, cams, strict=True)}
            grab.fmt = str(cams[0].PixelFormat.Value)
            ready({v: str(c.PixelFormat.Value) for v, c in zip(VIEWS, cams, strict=True)})
            # The triggered camera waits for the one that triggers it.
            for cam in reversed(list(cams)) if self.trigger == "strobe" else cams:
                cam.StartGrabbing(pylon.GrabStrategy_OneByOne)
            t_start = time.perf_counter()
            if not hardware:
                # Fired until stopped: a frame a camera drops is made up by a later trigger.
                trigger = _SoftwareTrigger.pylon(cams, pylon, request.fps, None, grab.skew,
                                                 t_start)
                trigger.start()
            by_view = dict(zip(VIEWS, cams, strict=True))
            gige = {v: "gige" in str(c.GetDeviceInfo().GetDeviceClass()).lower()
                    for v, c in by_view.items()}
            numbering: dict[str, str] = {}

            def fetch(i: int, view: str) -> tuple[int | None, Any]:
                def none_came() -> CameraError:
                    _raise_trigger_error(self.name, trigger)
                    return CameraError(self._no_frame(view, i, timeout_ms))

                res = _pylon_retrieve(lambda: by_view[view].RetrieveResult(
                    timeout_ms, pylon.TimeoutHandling_Return), view, i, grab, none_came)
                return _pylon_number(res, gige[view], numbering, view), res

            yield from self._record(fetch, lambda r: r.Release(),
                                    lambda r: r.GetArrayZeroCopy(), lambda r: int(r.TimeStamp),
                                    grab, sink, trigger, t_start, frames, stop)
        except genicam.GenericException as exc:
            raise CameraError(f"pylon: {exc}") from exc
        finally:
            if trigger is not None:
                trigger.stop()
            if cams.IsGrabbing():
                cams.StopGrabbing()
            cams.Close()

    @staticmethod
    def _running_at(cam: Any) -> RunningAt:
        return running_at(lambda name: getattr(cam, name).Value)

    def _configure(self, cam: Any, request: CaptureRequest, k: int,
                   size: tuple[int, int]) -> None:
        try:
            cam.Width.Value, cam.Height.Value = size
        except Exception as exc:
            raise CameraError(f"pylon: camera {k} cannot deliver {size[0]}×{size[1]} frames, "
                              f"the image size in rig.json ({exc})") from exc
        set_exposure(_PylonNodes(cam), request.exposure_s, "pylon", k)
        if self.pixel_format is not None:
            if self.pixel_format not in cam.PixelFormat.Symbolics:
                raise CameraError(f"pylon: camera {k} has no pixel format {self.pixel_format} "
                                  f"(it has {', '.join(cam.PixelFormat.Symbolics)})")
            cam.PixelFormat.Value = self.pixel_format
        for fmt in PIXEL_FORMATS if self.pixel_format is None else ():
            try:
                if fmt in cam.PixelFormat.Symbolics:
                    cam.PixelFormat.Value = fmt
                    break
            except Exception:
                break
        if self.image_dirs is not None and hasattr(cam, "ImageFileMode"):
            cam.TestImageSelector.Value = "Off"
            cam.ImageFileMode.Value = "On"
            cam.ImageFilename.Value = str(self.image_dirs[k])
        elif self.test_image is not None and hasattr(cam, "TestImageSelector"):
            cam.TestImageSelector.Value = self.test_image
        self._configure_trigger(cam, k, request.fps)

    def _configure_trigger(self, cam: Any, k: int, fps: float) -> None:
        configure_trigger(_PylonNodes(cam), k, fps, self.trigger, self.trigger_line,
                          self.strobe_line, "pylon")


def _take_complete(sdk: str, take: Callable[[], tuple[Any, int, str]], view: str, i: int,
                   grab: _Grab, none_came: Callable[[], Exception]) -> Any:
    """``view``'s next complete frame from ``take()``, which gives the frame's
    handle (None where none came), how many frames it let go as incomplete
    (a transfer that lost packets) and why. Those are counted in
    ``grab.failed`` and the next one taken: each is a dropped frame, and the
    pairing lets the other camera's go. More than :data:`MAX_FAILED_IN_A_ROW`
    of them in a row stop the recording, saying what to check; no frame and
    none let go raises ``none_came()``."""
    in_a_row, why = 0, ""
    while True:
        handle, lost, why_now = take()
        if lost:
            why = why_now or why
            grab.failed[view] += lost
            in_a_row += lost
            log.warning("%s: %s frame %d arrived incomplete (%s)", sdk, view, i, why)
            if in_a_row > MAX_FAILED_IN_A_ROW:
                raise CameraError(_too_many_incomplete(sdk, view, i, why))
        if handle is not None:
            return handle
        if not lost:
            raise none_came()


def _pylon_retrieve(retrieve: Callable[[], Any], view: str, i: int, grab: _Grab,
                    none_came: Callable[[], Exception]) -> Any:
    """``view``'s next complete pylon grab result (:func:`_take_complete`): an
    incomplete one is released and let go."""
    def take() -> tuple[Any, int, str]:
        res = retrieve()
        if res is None or not res.IsValid():
            return None, 0, ""
        if res.GrabSucceeded():
            return res, 0, ""
        why = str(res.GetErrorDescription())
        res.Release()
        return None, 1, why

    return _take_complete("pylon", take, view, i, grab, none_came)


def _too_many_incomplete(sdk: str, view: str, i: int, why: str) -> str:
    return (f"{sdk}: {MAX_FAILED_IN_A_ROW + 1} {view} frames in a row arrived incomplete at "
            f"frame {i} ({why}): the link cannot carry the frames — check the cable and the "
            f"USB/network port the camera is on (one camera per port), or ask for a lower "
            f"fps or a smaller image")


def _count_incomplete(ias: list[Any]) -> dict[str, int]:
    """Per view, how many buffers harvesters has let go as incomplete so far
    (its ``try_fetch`` then returns None as if no frame had come; its
    INCOMPLETE_BUFFER event tells the two apart)."""
    seen = dict.fromkeys(VIEWS, 0)
    try:
        from harvesters.core import Callback, ImageAcquirer
    except ImportError:
        return seen

    class _Incomplete(Callback):
        def __init__(self, view: str) -> None:
            self.view = view

        def emit(self, context: object | None = None) -> None:
            seen[self.view] += 1

    for view, ia in zip(VIEWS, ias, strict=True):
        ia.add_callback(ImageAcquirer.Events.INCOMPLETE_BUFFER, _Incomplete(view))
    return seen


def _pylon_number(res: Any, gige: bool, numbering: dict[str, str], view: str) -> int | None:
    """A pylon frame's number: the camera's block ID, which counts the frames
    it sent, so frames lost on the way leave a gap (pylon's ImageNumber
    counts those the host retrieved, and never shows one). Where the camera
    keeps no block ID (a GigE camera's 0), the host's count; an invalid one
    gives no number (the frame is paired by its place)."""
    if view not in numbering:
        numbering[view] = "host" if gige and int(res.BlockID) == 0 else "camera"
    if numbering[view] == "host":
        return int(res.ImageNumber)
    block = int(res.BlockID)
    return None if block == BLOCK_ID_INVALID else block


def _raise_trigger_error(sdk: str, trigger: _SoftwareTrigger | None) -> None:
    """A frame that did not come because its trigger failed says so."""
    if trigger is not None and trigger.error is not None:
        # its time is appended before it fires
        raise CameraError(f"{sdk}: triggering frame {len(trigger.times) - 1} failed: "
                          f"{trigger.error}") from trigger.error


class GenicamCameraRig(_TriggeredRig):
    """Two GenICam cameras (FLIR included) through their vendor's GenTL
    producer (``.cti``) and harvesters, triggered together as
    ``camera_trigger`` says, like :class:`PylonCameraRig`. A camera without a
    software trigger (GenICam's simulator producer) free-runs at the FPS
    asked, and capture.json says so."""

    name = "genicam"

    def __init__(self, cti: Path | None = None, serials: tuple[str, str] | None = None,
                 trigger: str = "software", trigger_line: str = "Line1",
                 strobe_line: str = "Line2", buffers: int = 32):
        super().__init__(serials, trigger, trigger_line, strobe_line)
        self.cti = cti
        self.buffers = buffers  # the producer's queue: frames that wait for the loop

    def _producer(self) -> Path:
        import os

        if self.cti is not None:
            if not self.cti.is_file():
                raise CameraError(f"genicam: GenTL producer {self.cti} does not exist")
            return self.cti
        for d in os.environ.get("GENICAM_GENTL64_PATH", "").split(os.pathsep):
            if d and Path(d).is_dir():
                found = sorted(Path(d).glob("*.cti"))
                if found:
                    return found[0]
        raise CameraError("genicam: no GenTL producer (.cti): set genicam_cti or "
                          "GENICAM_GENTL64_PATH to your camera vendor's producer")

    def _open(self) -> tuple[Any, list[Any]]:
        try:
            from harvesters.core import Harvester
        except ImportError as exc:
            raise CameraError("the genicam backend needs harvesters: "
                              "pip install harvesters") from exc
        h = Harvester()
        h.add_file(str(self._producer()))
        h.update()
        infos = list(h.device_info_list)
        if len(infos) < 2:
            h.reset()
            raise CameraError(f"genicam: found {len(infos)} camera(s), need 2 (left, right)")
        order = list(range(2))
        if self.serials:
            serials = [getattr(d, "serial_number", "") for d in infos]
            try:
                order = [serials.index(s) for s in self.serials]
            except ValueError as exc:
                h.reset()
                raise CameraError(f"genicam: cameras {self.serials} not all found "
                                  f"(found {serials})") from exc
        return h, [h.create(k) for k in order]

    def _grab(self, request: CaptureRequest, rig: Rig, grab: _Grab, sink: Any, ready: Any,
              frames: int | None = None, stop: Any = None
              ) -> Iterator[tuple[int, dict[str, float]]]:
        h, ias = self._open()
        nodes = [_GenicamNodes(ia.remote_device.node_map) for ia in ias]
        timeout_ms = int(max(2000.0, 20_000.0 / request.fps))
        trigger: _SoftwareTrigger | None = None
        started: list[Any] = []
        try:
            for k, n in enumerate(nodes):
                self._configure(n, request, k, rig.image_size)
            grab.triggered = all([configure_trigger(  # every camera, not the first only
                n, k, request.fps, self.trigger, self.trigger_line, self.strobe_line,
                "genicam") for k, n in enumerate(nodes)])
            grab.running = {view: running_at(n.get) for view, n in zip(VIEWS, nodes,
                                                                        strict=True)}
            formats = {v: str(n.get("PixelFormat")) if n.has("PixelFormat") else "Mono8"
                       for v, n in zip(VIEWS, nodes, strict=True)}
            grab.fmt = formats["left"]
            ready(formats)
            for ia in ias:
                try:
                    ia.num_buffers = max(int(ia.num_buffers), self.buffers)
                except Exception:
                    log.warning("genicam: cannot set the producer's buffer count")
            # The triggered camera waits for the one that triggers it.
            for ia in reversed(ias) if self.trigger == "strobe" else ias:
                ia.start()
                started.append(ia)
            t_start = time.perf_counter()
            if self.trigger == "software" and grab.triggered:
                execs = [n.cam.TriggerSoftware for n in nodes]

                def fire() -> None:
                    execs[0].execute()
                    execs[1].execute()

                # Fired until stopped: a frame a camera drops is made up by a later
                # trigger. Never faster than the slower camera can take them.
                caps = [r.max_fps for r in grab.running.values() if r.max_fps]
                cap = min(caps) if caps else LIMITER_ABOVE_FPS * request.fps
                trigger = _SoftwareTrigger(fire, None, request.fps, None, grab.skew, t_start,
                                           min_gap_s=TRIGGER_GAP_MARGIN / cap)
                trigger.start()
            by_view = dict(zip(VIEWS, ias, strict=True))

            incomplete = _count_incomplete(ias)

            def fetch(i: int, view: str) -> tuple[int | None, Any]:
                def take() -> tuple[Any, int, str]:
                    before = incomplete[view]
                    buf = by_view[view].try_fetch(timeout=timeout_ms / 1000)
                    return buf, incomplete[view] - before, "harvesters: incomplete buffers"

                def none_came() -> CameraError:
                    _raise_trigger_error(self.name, trigger)
                    return CameraError(self._no_frame(view, i, timeout_ms))

                buf = _take_complete("genicam", take, view, i, grab, none_came)
                return _frame_id(buf), buf

            yield from self._record(fetch, lambda b: b.queue(),  # back to the producer
                                    _pixels, _timestamp_ns, grab, sink, trigger, t_start,
                                    frames, stop)
        finally:
            if trigger is not None:
                trigger.stop()
            for ia in started:
                try:
                    ia.stop()
                except Exception:
                    log.exception("genicam: stopping a camera")
            for ia in ias:
                ia.destroy()
            h.reset()

    @staticmethod
    def _configure(nodes: _GenicamNodes, request: CaptureRequest, k: int,
                   size: tuple[int, int]) -> None:
        """Image size and exposure (the trigger is :func:`configure_trigger`'s)."""
        try:
            if (int(nodes.get("Width")), int(nodes.get("Height"))) != tuple(size):
                nodes.set("Width", size[0])
                nodes.set("Height", size[1])
        except Exception as exc:
            try:
                w, h = nodes.get("Width"), nodes.get("Height")
            except Exception:
                w = h = "?"
            raise CameraError(f"genicam: camera {k} delivers {w}×{h} frames and cannot be set "
                              f"to {size[0]}×{size[1]}, the image size in rig.json: calibrate "
                              f"the rig at the cameras' size ({exc})") from exc
        set_exposure(nodes, request.exposure_s, "genicam", k)


def _frame_id(buf: Any) -> int | None:
    """The producer's frame number of a harvesters buffer (None where it keeps none)."""
    try:
        return int(buf.module.frame_id)
    except Exception:
        return None


def _pixels(buf: Any) -> contextlib.nullcontext[NDArray[Any]]:
    """A harvesters buffer's pixels, (H, W) or (H, W, channels), not copied."""
    comp = buf.payload.components[0]
    ch = int(comp.num_components_per_pixel or 1)
    shape = (comp.height, comp.width, ch) if ch > 1 else (comp.height, comp.width)
    return contextlib.nullcontext(np.asarray(comp.data).reshape(shape))


def _timestamp_ns(buf: Any) -> int:
    """The camera's timestamp of a buffer in ns (0 where it keeps none)."""
    try:
        ts, hz = int(buf.timestamp), int(buf.timestamp_frequency)
    except Exception:
        return 0
    return ts * 1_000_000_000 // hz if ts > 0 and hz > 0 else 0


__all__ = ["FrameRing", "GenicamCameraRig", "PylonCameraRig", "raw_format", "to_bgr"]
