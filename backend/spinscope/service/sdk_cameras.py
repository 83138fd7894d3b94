"""Real camera rigs through vendor SDKs (optional extras).

Both backends open two cameras (left = the first serial / device, right = the
second), put them in software-trigger mode, set exposure, and for every frame
trigger both together, as the thesis did, pacing the triggers at the requested
FPS from the host clock. Host timestamps of each trigger are recorded per view
(the emulators report 0 as camera timestamps). Frames are written as PNG
(fast settings) into a capture folder per FORMATS.md with the session's
calibrated rig. After configuring them, both backends read back what the
cameras run at — the exposure, and the highest frame rate their settings
allow — and capture.json keeps those (``exposure_s`` is the exposure the
left camera reports, the request's only where it reports none), with a
warning for each way the cameras do not run as asked.

* :class:`PylonCameraRig` — Basler, ``pip install pypylon``. In CI it runs on
  pylon's camera emulator (``PYLON_CAMEMU=2``), which can replay a folder of
  images (``image_dirs``): simulator frames go through the real SDK path.
* :class:`GenicamCameraRig` — any GenICam camera (FLIR included) through its
  vendor's GenTL producer (``.cti``) and ``harvesters``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from spinscope.capture import CaptureMeta, ServeInfo, frame_path, to_bgr, write_capture_json
from spinscope.rig import Rig, RigError, rig_from_dict

from .cameras import CameraError, CaptureRequest, Progress
from .storage import FAST_PNG

log = logging.getLogger("spinscope.cameras")
VIEWS = ("left", "right")


def _rig(request_rig: dict[str, Any] | None) -> Rig:
    if request_rig is None:
        raise CameraError("a real camera rig needs its calibration: add the rig.json with "
                          "POST /api/rigs and set rig_id on the practice session")
    try:
        return rig_from_dict(request_rig)
    except RigError as exc:
        raise CameraError(f"the session's rig is not usable: {exc}") from exc


class _Writer:
    """Writes frames on background threads (cv2.imwrite releases the GIL) so the
    trigger loop is not held up by PNG encoding; checks the frame size."""

    def __init__(self, out_dir: Path, size: tuple[int, int]):
        from concurrent.futures import ThreadPoolExecutor

        self.out_dir, self.size = out_dir, size
        self.pool = ThreadPoolExecutor(max_workers=2)
        self.futures: list[Any] = []
        for view in VIEWS:
            (out_dir / view).mkdir(parents=True, exist_ok=True)

    def put(self, view: str, i: int, img: np.ndarray) -> None:
        if (img.shape[1], img.shape[0]) != self.size:
            raise CameraError(f"{view} camera delivers {img.shape[1]}×{img.shape[0]} frames but "
                              f"rig.json is calibrated for {self.size[0]}×{self.size[1]}")
        self.futures.append(self.pool.submit(cv2.imwrite, str(frame_path(self.out_dir, view, i)),
                                             img, FAST_PNG))

    def close(self) -> None:
        self.pool.shutdown(wait=True)
        for f in self.futures:
            if not f.result():
                raise CameraError(f"could not write frames into {self.out_dir}")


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
            extra: dict[str, Any], running: dict[str, RunningAt] | None = None) -> Path:
    exposure, read_back, warnings = camera_report(request, running or {})
    extra.update(read_back)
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
        timestamps={v: np.asarray(stamps[v]) - t0 for v in VIEWS},
        serve=ServeInfo(request.top, request.bottom, request.angle_deg, request.player,
                        request.note), extra={"camera": extra},
        exposure_s=exposure)  # as the camera reports it runs, not as asked
    write_capture_json(out_dir, meta, rig)
    return out_dir


def running_at(get: Any) -> RunningAt:
    """What a camera runs at, through ``get(node name) -> value`` (which raises
    for a node the camera does not have): its exposure (GenICam's
    ``ExposureTime``, µs) and its frame-rate cap (``ResultingFrameRate``)."""
    exposure_us = _read_float(get, ("ExposureTime", "ExposureTimeAbs"))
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
    """Two Basler cameras, software-triggered together (pypylon)."""

    name = "pylon"

    def __init__(self, serials: tuple[str, str] | None = None,
                 image_dirs: tuple[Path, Path] | None = None):
        self.serials = serials
        self.image_dirs = image_dirs  # emulator only: replay these folders

    def capture(self, request: CaptureRequest, out_dir: Path, progress: Progress | None = None
                ) -> Path:
        try:
            from pypylon import genicam, pylon
        except ImportError as exc:
            raise CameraError("the pylon backend needs pypylon: pip install pypylon") from exc
        rig = _rig(request.rig)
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
        stamps: dict[str, list[float]] = {v: [] for v in VIEWS}
        writer = _Writer(out_dir, rig.image_size)
        fmt = ""
        running: dict[str, RunningAt] = {}
        try:
            cams.Open()
            for k, cam in enumerate(cams):
                self._configure(cam, request, k, rig.image_size)
            running = {view: self._running_at(cam) for view, cam in zip(VIEWS, cams, strict=True)}
            fmt = str(cams[0].PixelFormat.Value)
            cams.StartGrabbing(pylon.GrabStrategy_OneByOne)
            t_start = time.perf_counter()
            for i in range(request.frames):
                wait = t_start + i / request.fps - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                for cam in cams:
                    cam.WaitForFrameTriggerReady(2000, pylon.TimeoutHandling_ThrowException)
                t = time.time()
                for cam in cams:
                    cam.ExecuteSoftwareTrigger()
                for view, cam in zip(VIEWS, cams, strict=True):
                    res = cam.RetrieveResult(5000, pylon.TimeoutHandling_ThrowException)
                    try:
                        if not res.GrabSucceeded():
                            raise CameraError(f"pylon: {view} frame {i} failed: "
                                              f"{res.GetErrorDescription()}")
                        img = to_bgr(np.asarray(res.Array), fmt)
                    finally:
                        res.Release()
                    writer.put(view, i, img)
                    stamps[view].append(t)
                if progress and i % 10 == 0:
                    progress("capture", i + 1, request.frames)
        except genicam.GenericException as exc:
            raise CameraError(f"pylon: {exc}") from exc
        finally:
            if cams.IsGrabbing():
                cams.StopGrabbing()
            cams.Close()
            writer.close()
        return _finish(out_dir, request, rig, stamps, {"backend": "pylon", "pixel_format": fmt,
                                                       "trigger": "software"}, running)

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
        cam.TriggerSelector.Value = "FrameStart"
        cam.TriggerMode.Value = "On"
        cam.TriggerSource.Value = "Software"
        exposure_us = request.exposure_s * 1e6
        for node in ("ExposureTime", "ExposureTimeAbs"):
            if hasattr(cam, node):
                try:
                    getattr(cam, node).Value = exposure_us
                    break
                except Exception:  # read-only on some models
                    log.warning("pylon: cannot set %s", node)
        for fmt in ("BGR8", "BGR8Packed", "RGB8", "RGB8Packed", "BayerRG8"):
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
        writer = _Writer(out_dir, rig.image_size)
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
                        data = np.asarray(comp.data).copy()
                        shape = (comp.height, comp.width, ch) if ch > 1 else \
                            (comp.height, comp.width)
                        img = to_bgr(data.reshape(shape), fmt)
                    writer.put(view, i, img)
                    stamps[view].append(t)
                if progress and i % 10 == 0:
                    progress("capture", i + 1, request.frames)
        finally:
            for ia in ias:
                ia.stop()
                ia.destroy()
            h.reset()
            writer.close()
        return _finish(out_dir, request, rig, stamps, {
            "backend": "genicam", "pixel_format": fmt,
            "trigger": "software" if all(triggered) else "free-running (no TriggerSoftware)"},
            running)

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

        for name in ("ExposureTime", "ExposureTimeAbs"):
            if try_set(name, request.exposure_s * 1e6):
                break
        try_set("TriggerSelector", "FrameStart")
        ok = try_set("TriggerMode", "On") and try_set("TriggerSource", "Software")
        if not ok:
            log.warning("genicam: device has no software trigger; frames are free-running")
        return ok


__all__ = ["GenicamCameraRig", "PylonCameraRig", "to_bgr"]
