"""Live session mode in a worker: the armed rig's stream cut into serves, each measured.

A coach arms the rig for a session (``POST /api/sessions/{id}/live``). One
worker takes the armed session (a lease, renewed every half second, like a
job's) and runs :func:`run_live`:

* the camera rig streams (:meth:`CameraRig.live`); :class:`spinscope.live.ServeCutter`
  finds each ball the machine fires — motion near the machine's mouth starts
  a recording, the ball leaving the view ends it;
* each serve is written as a capture folder (raw streams, capture.json with
  its timestamps, the session's player and wheel settings) and becomes a
  serve row with an ``analyze`` job in the ordinary queue, so it is never
  lost: if this worker dies, any worker measures it from disk;
* this worker's measuring thread takes those jobs in order and measures each
  from the frames it still holds in memory; serves waiting behind it show on
  the live page as ``waiting``.

Disarming (``DELETE …/live``) sets the session ``stopping``; the stream stops
within half a second, a recording in progress is dropped (not a whole serve),
and the serves already cut are still measured.
"""

from __future__ import annotations

import json
import logging
import queue
import shutil
import tempfile
import threading
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinscope.capture import (
    CROPS_SUFFIX,
    CaptureMeta,
    ServeInfo,
    to_bgr,
    write_capture_json,
    write_crop_stream,
    write_raw_stream,
)
from spinscope.live import ServeCutter, Window, mouth_window
from spinscope.rig import rig_from_dict

from . import store
from .cameras import LIVE_CAMERAS, CameraError, CaptureRequest, LiveStream, make_camera_rig
from .db import connect, transaction
from .jobs import make_queue
from .settings import Settings
from .storage import recordings

log = logging.getLogger("spinscope.live")
PRE_FRAMES = 6
MAX_HELD = 4  # serves held in memory for measuring (camera copies); more are read back


class HeldPairs:
    """A cut serve's frames as the analysis reads them (FramePairs): the
    cameras' pixels, turned into BGR one frame at a time."""

    def __init__(self, left: list[np.ndarray], right: list[np.ndarray], pixel_format: str):
        self.left, self.right, self.pixel_format = left, right, pixel_format

    def __len__(self) -> int:
        return len(self.left)

    def read(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        if self.pixel_format == "BGR8":
            return self.left[index], self.right[index]
        return (to_bgr(self.left[index], self.pixel_format),
                to_bgr(self.right[index], self.pixel_format))


@dataclass
class _Figures:
    detected: int = 0
    dropped: int = 0
    recording: int = 0
    frames_seen: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def _request(conn: Any, live: dict[str, Any], settings: Settings) -> CaptureRequest:
    p = json.loads(live["payload"])
    sess = store.get(conn, "practice_sessions", live["session_id"], "session")
    rig = None
    if sess["rig_id"] is not None:
        rig = json.loads(store.get(conn, "rigs", sess["rig_id"], "rig")["rig_json"])
    player = ""
    if live["player_id"] is not None:
        player = store.get(conn, "players", live["player_id"], "player")["name"]
    seed = p.get("seed")
    if seed is None and settings.sim_seed is not None:
        seed = settings.sim_seed + 100_000 * int(live["id"])
    return CaptureRequest(top=p["top"], bottom=p["bottom"], angle_deg=p.get("angle_deg", 0.0),
                          frames=int(p.get("frames") or settings.sim_frames),
                          fps=float(p.get("fps", 226.0)),
                          exposure_s=float(p.get("exposure_ms", 1.0)) / 1000, player=player,
                          note=p.get("label", ""), seed=seed, rig=rig)


def run_live(live: dict[str, Any], settings: Settings, worker: str,
             worker_stop: threading.Event, detectors: Any = None) -> None:
    """Run one live session until it is disarmed, the worker stops or the
    camera fails (the session then reads ``failed`` with the reason)."""
    conn = connect(settings.database)
    stop = threading.Event()
    figures = _Figures()
    held: queue.Queue[tuple[int, HeldPairs | None] | None] = queue.Queue()
    error: str | None = None
    scratch = Path(tempfile.mkdtemp(prefix="spinscope-live-", dir=settings.data))

    def beat() -> None:
        c = connect(settings.database)
        while not stop.is_set():
            try:
                status = store.renew_live(c, live["id"], worker, settings.lease_s,
                                          figures.as_dict())
            except Exception:  # a busy database: next beat
                log.exception("live heartbeat")
                status = "running"
            if status != "running" or worker_stop.is_set():
                stop.set()
                break
            stop.wait(0.5)
        c.close()

    measurer = threading.Thread(target=_measure, name="live-measure", daemon=True,
                                args=(held, settings, worker, detectors))
    beater = threading.Thread(target=beat, name="live-beat", daemon=True)
    try:
        req = _request(conn, live, settings)
        camera = make_camera_rig(settings)
        if not hasattr(camera, "live"):
            raise CameraError(f"live session mode needs a camera rig that runs on "
                              f"({', '.join(LIVE_CAMERAS)}), not {settings.camera}")
        payload = json.loads(live["payload"])
        beater.start()
        measurer.start()
        sim = {"interval_s": float(payload.get("interval_s", 2.0)),
               "distinct_balls": int(payload.get("distinct_balls", 0))} \
            if settings.camera == "simulated" else {}
        stream = camera.live(req, stop, scratch, **sim)
        _cut_stream(conn, settings, live, req, stream, payload.get("window_px"), stop, figures,
                    held)
    except Exception as exc:  # the camera, the rig: the session says why it stopped
        log.exception("live session %s", live["id"])
        error = f"{type(exc).__name__}: {exc}"
    finally:
        stop.set()
        held.put(None)
        if measurer.is_alive():
            measurer.join()
        if beater.is_alive():
            beater.join()
        try:
            store.renew_live(conn, live["id"], worker, settings.lease_s, figures.as_dict())
            store.end_live(conn, live["id"], worker, error)
        finally:
            conn.close()
            shutil.rmtree(scratch, ignore_errors=True)


Frame = tuple[int, float, np.ndarray, np.ndarray]  # stream index, time (s), left, right


def cut_serves(stream: LiveStream, window_px: list[int] | None, stop: threading.Event,
               figures: Any = None) -> Iterator[tuple[list[Frame], ServeCutter]]:
    """The serves in a camera stream, each as its frames (launch to the ball
    leaving the view) with the cutter that found it; ``figures`` (if given) is
    kept up to date: frames seen, recording, dropped."""
    cutter: ServeCutter | None = None
    before: deque[Frame] = deque(maxlen=PRE_FRAMES + 2)
    kept: list[Frame] = []
    for i, (t, left, right) in enumerate(stream.frames):
        if stop.is_set():
            break
        if cutter is None:
            if stream.rig is None:
                raise CameraError("the camera rig has no calibration: set the session's rig")
            window = Window(*window_px) if window_px else mouth_window(rig_from_dict(stream.rig))
            cutter = ServeCutter(window, stream.fps, pre_frames=PRE_FRAMES,
                                 max_frames=int(1.5 * stream.fps))
        was = cutter.recording
        cut = cutter.push(i, left)
        if cutter.recording and not was:
            kept = [f for f in before if f[0] >= i - 1 - PRE_FRAMES]
        if cutter.recording or cut is not None:
            kept.append((i, t, left, right))
        else:
            before.append((i, t, left, right))
        if figures is not None:
            figures.frames_seen = i + 1
            figures.recording = int(cutter.recording)
            figures.dropped = cutter.dropped
        if cut is None:
            if not cutter.recording:
                kept = []
            continue
        frames = [f for f in kept if cut.first <= f[0] <= cut.last]
        kept = []
        yield frames, cutter


def write_cut(cap_dir: Path, stream: LiveStream, frames: list[Frame], req: CaptureRequest,
              cutter: ServeCutter, extra: dict[str, Any], crops: bool = False
              ) -> dict[str, Any]:
    """A cut serve as a capture folder: raw streams (``crops``: cropped streams,
    what a station uploads), capture.json, rig.json. Returns the cropped
    streams' figures (bytes, boxes, share kept) by view."""
    cap_dir.mkdir(parents=True, exist_ok=True)
    names, figures = {}, {}
    for k, view in ((2, "left"), (3, "right")):
        stack = np.stack([f[k] for f in frames])
        if crops:
            names[view] = f"{view}{CROPS_SUFFIX}"
            figures[view] = write_crop_stream(cap_dir / names[view], stack)
        else:
            names[view] = f"{view}.npy"
            write_raw_stream(cap_dir / names[view], stack)
    t = np.array([f[1] for f in frames])
    t = t - t[0]
    meta = CaptureMeta(
        fps=stream.fps, frame_count=len(frames), left=names["left"], right=names["right"],
        rig="rig.json", timestamps={"left": t, "right": t},
        serve=ServeInfo(req.top, req.bottom, req.angle_deg, req.player, req.note),
        exposure_s=stream.exposure_s, pixel_format=stream.pixel_format,
        extra={"live": {**extra, "stream_frames": [frames[0][0], frames[-1][0]],
                        "window_px": cutter.state()["window"]}})
    write_capture_json(cap_dir, meta, rig_from_dict(stream.rig or {}))
    return figures


def _cut_stream(conn: Any, settings: Settings, live: dict[str, Any], req: CaptureRequest,
                stream: LiveStream, window_px: list[int] | None, stop: threading.Event,
                figures: _Figures, held: queue.Queue[tuple[int, HeldPairs | None] | None]
                ) -> None:
    for frames, cutter in cut_serves(stream, window_px, stop, figures):
        serve_id, job_id = _store_cut(conn, settings, live, req, stream, frames, cutter)
        figures.detected += 1
        # Frames copied from the cameras' buffers cost memory: past a few
        # serves waiting, the later ones are measured from their files.
        keep = not stream.in_memory or held.qsize() < MAX_HELD
        held.put((job_id, HeldPairs([f[2] for f in frames], [f[3] for f in frames],
                                    stream.pixel_format) if keep else None))
        log.info("live session %s: serve %s cut (%d frames)", live["id"], serve_id, len(frames))


def _store_cut(conn: Any, settings: Settings, live: dict[str, Any], req: CaptureRequest,
               stream: LiveStream, frames: list[Frame], cutter: ServeCutter) -> tuple[int, int]:
    """Write the serve's capture folder, then its row and its analysis job."""
    with transaction(conn):
        serve_id, cap_dir = store.new_serve(conn, live["session_id"], live["player_id"],
                                            f"live-{settings.camera}",
                                            (req.top, req.bottom, req.angle_deg), req.note,
                                            settings.sessions_dir)
    write_cut(cap_dir, stream, frames, req, cutter, {"session_live_id": live["id"]})
    recordings(settings).publish(cap_dir)  # (a store's: before its measurement is queued)
    q = make_queue(conn, settings)
    with transaction(conn):
        store.set_disk_bytes(conn, serve_id, sum(p.stat().st_size for p in cap_dir.iterdir()))
    job_id = q.enqueue(serve_id, "analyze", {"live": True})
    return serve_id, job_id


def _measure(held: queue.Queue[tuple[int, HeldPairs | None] | None], settings: Settings,
             worker: str,
             detectors: Any) -> None:
    """Measure the cut serves in order, from memory; one another worker took
    first is left to it."""
    from .worker import Detectors, run_job

    conn = connect(settings.database)
    q = make_queue(conn, settings)
    dets = detectors or Detectors()
    try:
        while True:
            item = held.get()
            if item is None:
                return
            job_id, pairs = item
            job = q.claim(worker, job_id=job_id)
            if job is None:
                continue
            run_job(job, settings, q, worker, dets, frames=pairs)
    finally:
        conn.close()
