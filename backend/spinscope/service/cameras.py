"""Camera rigs: something that records one serve into a capture folder.

:class:`CameraRig` is the interface; the service picks a backend by the
``camera`` setting:

* ``simulated`` (default) — the simulator renders the serve the coach set up
  (wheel levels, angle) through the configured rig: no hardware needed.
* ``pylon`` — two Basler cameras through ``pypylon`` (optional extra).
* ``genicam`` — two GenICam cameras (FLIR included, via the vendor's GenTL
  producer ``.cti``) through ``harvesters`` (optional extra).

The hardware backends trigger both cameras together for every frame (by the
host, as the thesis did, or by a hardware line), set frame count, FPS and
exposure, acquire into memory and store raw streams; they live in
:mod:`spinscope.service.sdk_cameras`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .settings import Settings

Progress = Callable[[str, int, int], None]


class CameraError(RuntimeError):
    """The rig cannot record (not connected, not configured, SDK missing)."""


@dataclass(frozen=True)
class CaptureRequest:
    top: float
    bottom: float
    angle_deg: float
    frames: int = 300
    fps: float = 226.0
    exposure_s: float = 1.0e-3
    player: str = ""
    note: str = ""
    seed: int | None = None
    rig: dict[str, Any] | None = None  # the session's calibrated rig (real cameras)


class CameraRig(Protocol):
    name: str

    def capture(self, request: CaptureRequest, out_dir: Path, progress: Progress | None = None
                ) -> Path: ...


@dataclass
class LiveStream:
    """A camera rig running on (live session mode): ``frames`` yields
    ``(timestamp s, left, right)`` in the cameras' own pixels until ``stop``
    is set. ``rig`` (rig.json's object), ``pixel_format`` and ``exposure_s``
    describe them; ``reused`` says the arrays are the SDK's buffers, to be
    copied by whoever keeps them."""

    frames: Iterator[tuple[float, np.ndarray, np.ndarray]]
    rig: dict[str, Any] | None
    pixel_format: str
    exposure_s: float
    fps: float
    reused: bool = False


class SimulatedCameraRig:
    """Renders the requested serve with the simulator (the embedded default)."""

    name = "simulated"

    def __init__(self, workers: int = 1, frames_as: str = "npy"):
        self.workers = workers
        self.frames_as = frames_as  # raw streams: nothing to encode here or decode later

    def capture(self, request: CaptureRequest, out_dir: Path, progress: Progress | None = None
                ) -> Path:
        from spinscope.sim.physics import draw_lift
        from spinscope.sim.render import Appearance
        from spinscope.sim.simulate import SimConfig, simulate_capture

        seed = request.seed if request.seed is not None else int(time.time() * 1000) % 100000
        # A real ball's lift varies from serve to serve (none to 1.2× the
        # literature's): the simulated hall draws it, seeded with the serve.
        lift = draw_lift(np.random.default_rng([seed, 7]))
        config = SimConfig(top=request.top, bottom=request.bottom, angle_deg=request.angle_deg,
                           frames=request.frames, fps=request.fps, seed=seed, flight=lift,
                           appearance=Appearance(exposure_s=request.exposure_s),
                           player=request.player, note=request.note)
        if progress:
            progress("capture", 0, request.frames)
        # The renderers write each frame as it is done, in other processes:
        # count them so the coach sees the recording move.
        stop = threading.Event()
        counter = threading.Thread(target=_count_frames, daemon=True,
                                   args=(out_dir, request.frames, progress, stop))
        if progress:
            counter.start()
        try:
            res = simulate_capture(out_dir, config, workers=self.workers,
                                   frames_as=self.frames_as)
        finally:
            stop.set()
            if counter.is_alive():
                counter.join()
        if progress:
            progress("capture", request.frames, request.frames)
        return res.capture_dir


    def live(self, request: CaptureRequest, stop: threading.Event, scratch: Path) -> LiveStream:
        """The simulated hall's cameras running on: the machine fires a ball
        (the request's settings, a new seed each) as soon as the last one is
        rendered, and the empty hall is seen for 0.2 s after each ball.
        ``request.frames`` should cover the flight (300: 1.3 s)."""
        stream = LiveStream(iter(()), None, "BGR8", request.exposure_s, request.fps)
        stream.frames = self._live_frames(request, stop, scratch, stream)
        return stream

    def _live_frames(self, request: CaptureRequest, stop: threading.Event, scratch: Path,
                     stream: LiveStream) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
        import json
        import shutil

        from spinscope.capture import open_capture
        from spinscope.sim.physics import draw_lift
        from spinscope.sim.render import Appearance
        from spinscope.sim.simulate import SimConfig, simulate_capture

        seed0 = request.seed if request.seed is not None else int(time.time() * 1000) % 100000
        t = 0.0
        k = 0
        while not stop.is_set():
            seed = seed0 + k
            lift = draw_lift(np.random.default_rng([seed, 7]))
            config = SimConfig(top=request.top, bottom=request.bottom,
                               angle_deg=request.angle_deg, frames=request.frames,
                               fps=request.fps, seed=seed, flight=lift,
                               appearance=Appearance(exposure_s=request.exposure_s),
                               player=request.player, note=request.note)
            ball = scratch / f"ball-{k:05d}"
            shutil.rmtree(ball, ignore_errors=True)
            shutil.rmtree(ball.with_name(ball.name + ".truth.json"), ignore_errors=True)
            simulate_capture(ball, config, workers=self.workers, frames_as="npy")
            stream.rig = json.loads((ball / "rig.json").read_text())
            cap = open_capture(ball)
            for i in range(cap.frame_count):
                if stop.is_set():
                    return
                yield t, cap.left.read(i), cap.right.read(i)
                t += 1.0 / request.fps
            # The ball has gone: the empty hall (the frame before the launch)
            empty = (np.array(cap.left.read(0)), np.array(cap.right.read(0)))
            for _ in range(int(0.2 * request.fps)):
                if stop.is_set():
                    return
                yield t, empty[0], empty[1]
                t += 1.0 / request.fps
            del cap
            shutil.rmtree(ball, ignore_errors=True)
            (scratch / f"{ball.name}.truth.json").unlink(missing_ok=True)
            k += 1


def _count_frames(out_dir: Path, total: int, progress: Progress | None,
                  stop: threading.Event, every_s: float = 0.5) -> None:
    """Report ``capture`` progress as the frames both views have written
    (the slower view's count) until ``stop`` is set."""
    from spinscope.sim.simulate import rendered_count

    while not stop.wait(every_s):
        try:
            done = min(rendered_count(out_dir, v) for v in ("left", "right"))
        except OSError:
            continue
        if progress:
            progress("capture", min(done, total), total)


def make_camera_rig(settings: Settings) -> CameraRig:
    """The camera rig the settings name (``camera``, ``camera_serials``, ``genicam_cti``)."""
    kind = settings.camera
    serials = (settings.camera_serials[0], settings.camera_serials[1]) \
        if settings.camera_serials else None
    if kind == "simulated":
        return SimulatedCameraRig()
    from . import sdk_cameras

    if kind == "pylon":
        return sdk_cameras.PylonCameraRig(serials, trigger=settings.camera_trigger,
                                          trigger_line=settings.camera_trigger_line,
                                          strobe_line=settings.camera_strobe_line)
    if kind == "genicam":
        return sdk_cameras.GenicamCameraRig(settings.genicam_cti, serials)
    raise CameraError(f"unknown camera backend {kind!r} (simulated, pylon, genicam)")
