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

import os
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
    describe them; ``in_memory`` says the arrays are copies held in memory (a
    camera's frames), not views of files: each serve kept costs its size."""

    frames: Iterator[tuple[float, np.ndarray, np.ndarray]]
    rig: dict[str, Any] | None
    pixel_format: str
    exposure_s: float
    fps: float
    in_memory: bool = False


def demo_look(exposure_s: float) -> Any:
    """The simulated hall's cameras: colour cameras that send their Bayer
    mosaic, as the thesis's FLIR Blackfly S BFS-U3-16S2C do at 226 FPS (USB
    3.1 carries 1440×1080 at that rate only as 8-bit Bayer). The raw
    streams hold the mosaic, a third of a BGR frame's bytes; reading a frame
    demosaics it (~1.5 ms)."""
    from spinscope.sim.render import Appearance

    return Appearance(exposure_s=exposure_s, bayer=True)


class SimulatedCameraRig:
    """Renders the requested serve with the simulator (the embedded default)."""

    name = "simulated"

    def __init__(self, workers: int | None = None, frames_as: str = "npy"):
        # The two views at once, in two threads of this process (which keeps
        # each camera's hall and ball rays from one serve to the next).
        self.workers = workers if workers is not None else min(2, os.cpu_count() or 1)
        self.frames_as = frames_as  # raw streams: nothing to encode here or decode later

    def prepare(self) -> None:
        """Ready this process for its first serve: the reference hall as both
        cameras see it and the renderer's compiled steps (a worker does this
        as it starts; a serve asked for meanwhile waits for the same halls)."""
        from spinscope.sim.simulate import SimConfig, prepare

        prepare(SimConfig(frames=1, appearance=demo_look(SimConfig().appearance.exposure_s)))

    def capture(self, request: CaptureRequest, out_dir: Path, progress: Progress | None = None
                ) -> Path:
        from spinscope.sim.physics import draw_lift
        from spinscope.sim.simulate import SimConfig, simulate_capture

        seed = request.seed if request.seed is not None else int(time.time() * 1000) % 100000
        # A real ball's lift varies from serve to serve (none to 1.2× the
        # literature's): the simulated hall draws it, seeded with the serve.
        lift = draw_lift(np.random.default_rng([seed, 7]))
        config = SimConfig(top=request.top, bottom=request.bottom, angle_deg=request.angle_deg,
                           frames=request.frames, fps=request.fps, seed=seed, flight=lift,
                           appearance=demo_look(request.exposure_s),
                           player=request.player, note=request.note)
        if progress:
            progress("capture", 0, request.frames)
        # The renderers write each frame as it is done, in other threads:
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


    def live(self, request: CaptureRequest, stop: threading.Event, scratch: Path,
             interval_s: float = 2.0, distinct_balls: int = 0) -> LiveStream:
        """The simulated hall's cameras running on, the machine firing a ball
        (the request's settings) every ``interval_s``, the empty hall seen in
        between. ``distinct_balls`` = 0: each ball is a new one (a new seed),
        fired as soon as it is rendered (rendering takes longer than the
        interval); N: N balls are rendered once and fired in turn, the stream
        then runs in real time (one frame each 1/fps), the way a machine and
        real cameras would. ``request.frames`` should cover the flight."""
        stream = LiveStream(iter(()), None, "BGR8", request.exposure_s, request.fps)
        stream.frames = self._live_frames(request, stop, scratch, stream, interval_s,
                                          distinct_balls)
        return stream

    def _live_frames(self, request: CaptureRequest, stop: threading.Event, scratch: Path,
                     stream: LiveStream, interval_s: float, distinct_balls: int
                     ) -> Iterator[tuple[float, np.ndarray, np.ndarray]]:
        import json
        import shutil

        from spinscope.capture import open_capture
        from spinscope.sim.physics import draw_lift
        from spinscope.sim.simulate import SimConfig, simulate_capture

        seed0 = request.seed if request.seed is not None else int(time.time() * 1000) % 100000
        per_ball = max(int(round(interval_s * request.fps)), request.frames + 1)
        pool: dict[int, Any] = {}

        def ball(k: int) -> Any:
            slot = k % distinct_balls if distinct_balls else k
            if slot in pool:
                return pool[slot]
            seed = seed0 + slot
            lift = draw_lift(np.random.default_rng([seed, 7]))
            config = SimConfig(top=request.top, bottom=request.bottom,
                               angle_deg=request.angle_deg, frames=request.frames,
                               fps=request.fps, seed=seed, flight=lift,
                               appearance=demo_look(request.exposure_s),
                               player=request.player, note=request.note)
            folder = scratch / f"ball-{slot:05d}"
            simulate_capture(folder, config, workers=self.workers, frames_as="npy")
            stream.rig = json.loads((folder / "rig.json").read_text())
            if not distinct_balls:  # a new ball each time: the last one's files go (the
                for old in list(pool):  # frames still held stay readable until let go)
                    shutil.rmtree(scratch / f"ball-{old:05d}", ignore_errors=True)
                    (scratch / f"ball-{old:05d}.truth.json").unlink(missing_ok=True)
                    del pool[old]
            pool[slot] = open_capture(folder)
            return pool[slot]

        if distinct_balls:
            for k in range(distinct_balls):  # rendered first: then the machine runs on time
                if stop.is_set():
                    return
                ball(k)
        t = 0.0
        n = 0
        t_wall = time.perf_counter()
        k = 0
        while not stop.is_set():
            cap = ball(k)
            empty = (np.array(cap.left.read(0)), np.array(cap.right.read(0)))
            for i in range(per_ball):  # the ball, then the empty hall (the frame before launch)
                if stop.is_set():
                    return
                if distinct_balls:  # real time
                    wait = t_wall + n / request.fps - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                if i < cap.frame_count:
                    yield t, cap.left.read(i), cap.right.read(i)
                else:
                    yield t, empty[0], empty[1]
                t += 1.0 / request.fps
                n += 1
            if not distinct_balls:
                t_wall = time.perf_counter() - n / request.fps  # rendering is not time lost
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


# The backends whose cameras run on for live session mode and stations.
LIVE_CAMERAS = ("simulated", "pylon", "genicam")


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
        return sdk_cameras.GenicamCameraRig(settings.genicam_cti, serials,
                                            trigger=settings.camera_trigger,
                                            trigger_line=settings.camera_trigger_line,
                                            strobe_line=settings.camera_strobe_line)
    raise CameraError(f"unknown camera backend {kind!r} (simulated, pylon, genicam)")
