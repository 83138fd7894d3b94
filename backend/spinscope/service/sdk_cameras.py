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

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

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
    pf = pixel_format.replace("Packed", "").replace("BGRA", "BGR").replace("RGBA", "RGB")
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


class _SoftwareTrigger(threading.Thread):
    """The host's triggers on their own thread, paced at ``fps`` from the
    host clock: frame ``i``'s pair fires at ``t_start + i / fps`` once both
    cameras are ready for it, whether or not frame ``i − 1`` has been
    retrieved yet. Triggering and retrieving in turn on one thread made
    every frame wait for the one before it to arrive: at 1440×1080 on
    pylon's emulator that held 226 FPS asked to 195–217. ``times[i]`` is
    when pair ``i`` was fired (host time), appended before firing, so a frame
    that arrives finds its time there; a failure is kept in ``error`` for
    the retrieving thread to raise."""

    def __init__(self, cams: Any, fps: float, frames: int | None, pylon: Any,
                 skew: list[float], t_start: float) -> None:
        super().__init__(name="software-trigger", daemon=True)
        self.cams, self.fps, self.frames, self.pylon, self.skew = cams, fps, frames, pylon, skew
        self.t_start = t_start
        self.times: list[float] = []
        self.error: BaseException | None = None
        self.done = threading.Event()

    def run(self) -> None:
        py = self.pylon
        i = 0
        try:
            while (self.frames is None or i < self.frames) and not self.done.is_set():
                wait = self.t_start + i / self.fps - time.perf_counter()
                if wait > 0 and self.done.wait(wait):
                    return
                for cam in self.cams:
                    while not cam.WaitForFrameTriggerReady(100, py.TimeoutHandling_Return):
                        if self.done.is_set():
                            return
                t_trigger = time.time()
                self.times.append(t_trigger)
                self.cams[0].ExecuteSoftwareTrigger()
                self.cams[1].ExecuteSoftwareTrigger()
                # between the middles of the two commands
                self.skew.append((time.time() - t_trigger) / 2)
                i += 1
        except Exception as exc:  # raised by the retrieving thread
            self.error = exc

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
            extra["warning"] = (f"triggered at {achieved:.1f} FPS, below the requested "
                                f"{request.fps:g}: the host could not keep up; the recorded "
                                f"timestamps are the real ones")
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


class PylonCameraRig:
    """Two Basler cameras (pypylon), triggered together: by the host
    (``software``), an external pulse (``line``) or the left camera's strobe
    (``strobe``) — the module docstring."""

    name = "pylon"

    def __init__(self, serials: tuple[str, str] | None = None,
                 image_dirs: tuple[Path, Path] | None = None, trigger: str = "software",
                 trigger_line: str = "Line1", strobe_line: str = "Line2",
                 test_image: str | None = None, pixel_format: str | None = None):
        if trigger not in TRIGGERS:
            raise CameraError(f"camera_trigger must be one of {', '.join(TRIGGERS)}, "
                              f"got {trigger!r}")
        self.serials = serials
        self.image_dirs = image_dirs  # emulator only: replay these folders
        self.test_image = test_image  # emulator only: its generated test image (Testimage1)
        self.trigger, self.trigger_line, self.strobe_line = trigger, trigger_line, strobe_line
        self.pixel_format = pixel_format  # None: the first of PIXEL_FORMATS the camera has
        self.last_stats: dict[str, Any] = {}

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
                           "seconds": round(grab.elapsed, 4),
                           "cpu_ms_per_frame": round(1e3 * grab.cpu_s / n, 3),
                           "copy_ms_per_frame": round(1e3 * grab.copy_s / n, 3)}
        extra: dict[str, Any] = {"backend": "pylon", "pixel_format": grab.fmt,
                                 "trigger": self.trigger, "frames_dropped": grab.dropped,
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

    def _grab(self, request: CaptureRequest, rig: Rig, grab: _Grab, sink: Any, ready: Any,
              frames: int | None = None, stop: Any = None) -> Any:
        """Open, configure and run both cameras; for each frame pair hand each
        view's buffer to ``sink(view, array)`` while the SDK holds it (one
        copy, no conversion), then yield ``(index, {view: timestamp s})`` —
        ``frames`` pairs, or until ``stop`` is set. ``ready(pixel formats)``
        runs before the first frame; ``grab`` collects what it ran at."""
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
            cpu0 = time.process_time()
            if not hardware:
                trigger = _SoftwareTrigger(cams, request.fps, frames, pylon, grab.skew, t_start)
                trigger.start()
            last_number = dict.fromkeys(VIEWS, 0)
            i = 0
            while (frames is None or i < frames) and not (stop is not None and stop.is_set()):
                stamps: dict[str, float] = {}
                for view, cam in zip(VIEWS, cams, strict=True):
                    res = cam.RetrieveResult(timeout_ms, pylon.TimeoutHandling_Return)
                    if res is None or not res.IsValid():
                        if trigger is not None and trigger.error is not None:
                            # its time is appended before it fires
                            raise CameraError(f"pylon: triggering frame {len(trigger.times) - 1} "
                                              f"failed: {trigger.error}") from trigger.error
                        raise CameraError(self._no_frame(view, i, timeout_ms))
                    try:
                        if not res.GrabSucceeded():
                            raise CameraError(f"pylon: {view} frame {i} failed: "
                                              f"{res.GetErrorDescription()}")
                        number = int(res.ImageNumber)
                        if last_number[view] and number > last_number[view] + 1:
                            grab.dropped[view] += number - last_number[view] - 1
                        last_number[view] = number
                        c0 = time.perf_counter()
                        with res.GetArrayZeroCopy() as arr:
                            sink(view, arr)
                        grab.copy_s += time.perf_counter() - c0
                        stamp = int(res.TimeStamp)
                    finally:
                        res.Release()
                    # A frame lost before this one shifts it to a later trigger.
                    stamps[view] = trigger.time_of(i + grab.dropped[view]) \
                        if trigger is not None else \
                        (stamp * 1e-9 if stamp > 0 else time.time())
                grab.elapsed = time.perf_counter() - t_start
                grab.cpu_s = time.process_time() - cpu0
                yield i, stamps
                i += 1
        except genicam.GenericException as exc:
            raise CameraError(f"pylon: {exc}") from exc
        finally:
            if trigger is not None:
                trigger.done.set()
                trigger.join(timeout=5.0)
            if cams.IsGrabbing():
                cams.StopGrabbing()
            cams.Close()

    def _no_frame(self, view: str, i: int, timeout_ms: int) -> str:
        wait = f"no {view} frame {i} within {timeout_ms / 1000:g} s"
        if self.trigger == "line":
            return (f"pylon: {wait} on the hardware trigger: no pulse reached "
                    f"{self.trigger_line} of the {view} camera — check the trigger generator "
                    f"and its cable, or set camera_trigger=software")
        if self.trigger == "strobe":
            return (f"pylon: {wait}: the right camera waits for the left camera's strobe on "
                    f"its {self.trigger_line} — check the cable from the left camera's "
                    f"{self.strobe_line} to the right camera's {self.trigger_line}, or set "
                    f"camera_trigger=software")
        return f"pylon: {wait} after its software trigger"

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
        exposure_us = request.exposure_s * 1e6
        exposure_set = False
        for node in EXPOSURE_NODES:  # all it has (EXPOSURE_NODES says why)
            if hasattr(cam, node):
                try:
                    getattr(cam, node).Value = exposure_us
                    exposure_set = True
                except Exception:  # read-only or unavailable on some models
                    pass
        if not exposure_set:
            log.warning("pylon: camera %s: cannot set its exposure (%s); it runs at its own, "
                        "read back into capture.json", k, " or ".join(EXPOSURE_NODES))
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
        """Trigger nodes by GenICam's standard names (SFNC). The frame-rate
        limiter is set to the rate asked (the strobe's leader) or a little
        above it (a triggered camera), so that it does not hold back triggers:
        the cap read back is then the camera's own."""
        leader = self.trigger == "strobe" and k == 0
        try:
            if hasattr(cam, "AcquisitionFrameRateEnable"):
                cam.AcquisitionFrameRateEnable.Value = True
                for node in ("AcquisitionFrameRate", "AcquisitionFrameRateAbs"):
                    if hasattr(cam, node):
                        rate = getattr(cam, node)
                        rate.Value = min(fps if leader else 1.05 * fps, rate.Max)
                        break
        except Exception:
            log.warning("pylon: camera %s: cannot set its frame-rate limiter", k)
        try:
            cam.TriggerSelector.Value = "FrameStart"
            if leader:  # the left camera free-runs and strobes the right one
                cam.TriggerMode.Value = "Off"
                cam.LineSelector.Value = self.strobe_line
                cam.LineMode.Value = "Output"
                cam.LineSource.Value = "ExposureActive"
                return
            cam.TriggerMode.Value = "On"
            if self.trigger == "software":
                cam.TriggerSource.Value = "Software"
                return
            cam.TriggerSource.Value = self.trigger_line
            cam.TriggerActivation.Value = "RisingEdge"
            if hasattr(cam, "LineSelector"):
                cam.LineSelector.Value = self.trigger_line
                cam.LineMode.Value = "Input"
        except Exception as exc:
            raise CameraError(f"pylon: camera {k} cannot be set up for the {self.trigger} "
                              f"trigger ({exc}); check camera_trigger_line / "
                              f"camera_strobe_line name lines this model has") from exc


class GenicamCameraRig:
    """Two GenICam cameras through a GenTL producer (harvesters)."""

    name = "genicam"

    def __init__(self, cti: Path | None = None, serials: tuple[str, str] | None = None):
        self.cti = cti
        self.serials = serials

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

    def capture(self, request: CaptureRequest, out_dir: Path, progress: Progress | None = None
                ) -> Path:
        try:
            from harvesters.core import Harvester
        except ImportError as exc:
            raise CameraError("the genicam backend needs harvesters: "
                              "pip install harvesters") from exc
        rig = _rig(request.rig)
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
        ias = [h.create(k) for k in order]
        triggered = [self._configure(ia.remote_device.node_map, request) for ia in ias]
        running = {view: self._running_at(ia.remote_device.node_map)
                   for view, ia in zip(VIEWS, ias, strict=True)}
        stamps: dict[str, list[float]] = {v: [] for v in VIEWS}
        rings: dict[str, FrameRing] = {}
        fmt = ""
        try:
            for ia in ias:
                ia.start()
            t_start = time.perf_counter()
            for i in range(request.frames):
                wait = t_start + i / request.fps - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                t = time.time()
                for ia, trig in zip(ias, triggered, strict=True):
                    if trig:
                        ia.remote_device.node_map.TriggerSoftware.execute()
                for view, ia in zip(VIEWS, ias, strict=True):
                    with ia.fetch(timeout=5.0) as buf:
                        comp = buf.payload.components[0]
                        fmt = str(comp.data_format)
                        ch = int(comp.num_components_per_pixel or 1)
                        shape = (comp.height, comp.width, ch) if ch > 1 else \
                            (comp.height, comp.width)
                        if view not in rings:
                            rings[view] = FrameRing(view, request.frames, rig.image_size, fmt)
                        rings[view].put(np.asarray(comp.data).reshape(shape))
                    stamps[view].append(t)
                if progress and i % 10 == 0:
                    progress("capture", i + 1, request.frames)
        finally:
            for ia in ias:
                ia.stop()
                ia.destroy()
            h.reset()
        return _finish(out_dir, request, rig, stamps, {
            "backend": "genicam", "pixel_format": fmt,
            "trigger": "software" if all(triggered) else "free-running (no TriggerSoftware)"},
            running, rings)

    @staticmethod
    def _running_at(nm: Any) -> RunningAt:
        return running_at(lambda name: getattr(nm, name).value)

    @staticmethod
    def _configure(nm: Any, request: CaptureRequest) -> bool:
        """Software trigger and exposure where the device has them; True if triggered."""
        def try_set(name: str, value: Any) -> bool:
            try:
                getattr(nm, name).value = value
                return True
            except Exception:
                return False

        for name in EXPOSURE_NODES:  # all it has (EXPOSURE_NODES says why)
            try_set(name, request.exposure_s * 1e6)
        try_set("TriggerSelector", "FrameStart")
        ok = try_set("TriggerMode", "On") and try_set("TriggerSource", "Software")
        if not ok:
            log.warning("genicam: device has no software trigger; frames are free-running")
        return ok


__all__ = ["FrameRing", "GenicamCameraRig", "PylonCameraRig", "raw_format", "to_bgr"]
