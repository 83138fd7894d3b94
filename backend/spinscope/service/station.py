"""``spinscope station``: the computer beside one table's cameras.

It runs the cameras on (the full-rate path: frames into memory, no encoding),
cuts each ball the machine fires out of the stream the way the live session
mode does (:func:`~.live.cut_serves`: from the launch to the ball leaving the
view — the recording trimmed to the flight), crops it (a cropped stream per
view: the still hall, three full review frames, and of each frame the boxes
where something moved — about 3 % of the frames' bytes), writes it into its
**outbox** on local disk, and uploads it to the club's server, where the central workers
analyse it. Recording and uploading are separate threads: a network outage
stops neither the cameras nor the cutting; recordings wait in the outbox until
the server takes them, oldest first, and each is deleted only after the server
has made it a serve. A restart of the station resumes from the outbox, and an
upload cut half-way resumes at the offset the server holds.

The outbox: one folder per recording, ``<upload id>/``, holding ``capture/``
(while it is written), then ``recording.zip`` and ``ready.json`` (size,
SHA-256, when it was recorded). A recording the server refuses for good (not
a usable capture) moves to ``rejected/`` with the reason, never deleted.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import threading
import time
import uuid
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger("spinscope.station")

#: the chunk a station sends per request
CHUNK_BYTES = 8 << 20


class StationError(RuntimeError):
    """What a station cannot go on without (a bad key, no rig), said plainly."""


# -- the outbox -------------------------------------------------------------------------


class Outbox:
    """Recordings waiting for the server, on local disk."""

    def __init__(self, root: Path):
        self.root = root
        root.mkdir(parents=True, exist_ok=True)
        (root / "rejected").mkdir(exist_ok=True)

    def new(self) -> tuple[str, Path]:
        """A new recording's id and the folder to write its capture into."""
        upload_id = time.strftime("%Y%m%d-%H%M%S-") + uuid.uuid4().hex[:12]
        folder = self.root / upload_id / "capture"
        folder.mkdir(parents=True)
        return upload_id, folder

    def seal(self, upload_id: str, label: str = "") -> dict[str, Any]:
        """Zip a written capture and mark it ready (the zip first, then the
        marker: a station that dies in between re-zips it on start)."""
        entry = self.root / upload_id
        capture = entry / "capture"
        tmp = entry / "recording.zip.tmp"
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as zf:
            for p in sorted(capture.rglob("*")):
                if p.is_file():
                    zf.write(p, str(p.relative_to(capture)))
        with tmp.open("rb") as fh:
            digest = hashlib.file_digest(fh, "sha256")
        tmp.replace(entry / "recording.zip")
        info = {"upload_id": upload_id, "size": (entry / "recording.zip").stat().st_size,
                "sha256": digest.hexdigest(), "recorded_at": capture.stat().st_mtime,
                "label": label}
        (entry / "ready.json.tmp").write_text(json.dumps(info))
        (entry / "ready.json.tmp").replace(entry / "ready.json")
        shutil.rmtree(capture, ignore_errors=True)
        return info

    def recover(self) -> None:
        """On start: seal recordings whose capture was written but not zipped."""
        for entry in sorted(self.root.iterdir()):
            if entry.name == "rejected" or not entry.is_dir():
                continue
            if not (entry / "ready.json").is_file() and \
                    (entry / "capture" / "capture.json").is_file():
                log.info("sealing %s, recorded before the station stopped", entry.name)
                self.seal(entry.name)

    def ready(self) -> list[dict[str, Any]]:
        """The recordings waiting, oldest first."""
        out = []
        for entry in sorted(self.root.iterdir()):
            marker = entry / "ready.json"
            if entry.name != "rejected" and marker.is_file():
                out.append(json.loads(marker.read_text()))
        return out

    def zip_path(self, upload_id: str) -> Path:
        return self.root / upload_id / "recording.zip"

    def delivered(self, upload_id: str) -> None:
        shutil.rmtree(self.root / upload_id, ignore_errors=True)

    def reject(self, upload_id: str, reason: str) -> None:
        dest = self.root / "rejected" / upload_id
        shutil.move(str(self.root / upload_id), dest)
        (dest / "reason.txt").write_text(reason + "\n")


# -- talking to the server ----------------------------------------------------------------


class _Retry(Exception):
    """A passing trouble (the network, the server restarting): try again later."""


@dataclass
class Uploader:
    """Sends the outbox's recordings to the server, resumably."""

    server: str
    key: str
    outbox: Outbox
    chunk_bytes: int = CHUNK_BYTES
    timeout_s: float = 30.0
    delivered: list[dict[str, Any]] = field(default_factory=list)

    def _call(self, method: str, path: str, **kw: Any) -> Any:
        import httpx

        headers = {"X-Station-Key": self.key, **kw.pop("headers", {})}
        try:
            r = httpx.request(method, self.server.rstrip("/") + path, headers=headers,
                              timeout=self.timeout_s, **kw)
        except httpx.HTTPError as exc:  # refused, reset, timed out, DNS: the network
            raise _Retry(f"{type(exc).__name__}: {exc}") from exc
        if r.status_code >= 500:  # restarting, busy, out of disk: not this recording's fault
            raise _Retry(f"the server answered {r.status_code}: {r.text[:200]}")
        return r

    def hello(self, rig_id: int | None) -> dict[str, Any]:
        r = self._call("GET", "/api/station", params={"rig_id": rig_id} if rig_id else {})
        if r.status_code == 401:
            raise StationError(r.json()["detail"])
        if r.status_code == 404:
            raise StationError(f"the server has no rig {rig_id}: {r.json()['detail']}")
        r.raise_for_status()
        return dict(r.json())

    def send(self, info: dict[str, Any]) -> dict[str, Any]:
        """Deliver one recording (resuming where the server is); returns the server's
        answer with the serve and job ids. Raises _Retry on passing trouble."""
        uid = info["upload_id"]
        r = self._call("POST", "/api/station/uploads",
                       json={"upload_id": uid, "size": info["size"], "sha256": info["sha256"],
                             "recorded_at": info.get("recorded_at"),
                             "label": info.get("label", "")})
        self._refused(r)
        state = r.json()
        path = self.outbox.zip_path(uid)
        with path.open("rb") as fh:
            while state["serve_id"] is None and state["received"] < info["size"]:
                fh.seek(state["received"])
                chunk = fh.read(self.chunk_bytes)
                r = self._call("PUT", f"/api/station/uploads/{uid}",
                               params={"offset": state["received"]}, content=chunk,
                               headers={"Content-Type": "application/octet-stream"})
                if r.status_code == 409:  # the server holds another offset: ask it
                    r = self._call("GET", f"/api/station/uploads/{uid}")
                self._refused(r)
                state = r.json()
        r = self._call("POST", f"/api/station/uploads/{uid}/finish")
        if r.status_code == 409 and "SHA-256" in r.text:
            raise _Retry(r.json()["detail"])  # the bytes were dropped: from 0 next time
        self._refused(r)
        return dict(r.json())

    def _refused(self, r: Any) -> None:
        if r.status_code < 400:
            return
        detail = r.json().get("detail", r.text) if r.headers.get("content-type", "").startswith(
            "application/json") else r.text
        if r.status_code == 401:
            raise _Retry(f"the server refuses this station's key: {detail}")
        raise _Refused(f"{r.status_code}: {detail}")

    def run(self, stop: threading.Event, idle_s: float = 0.5) -> None:
        """Deliver until stopped: oldest first; passing trouble waits (1 s, doubling
        to 30 s) and tries again, a refusal moves the recording to rejected/."""
        delay = 1.0
        while not stop.is_set():
            (self.outbox.root / ".alive").touch()  # the container's health check reads it
            waiting = self.outbox.ready()
            if not waiting:
                stop.wait(idle_s)
                continue
            info = waiting[0]
            try:
                answer = self.send(info)
            except _Retry as exc:
                log.warning("upload %s waits (%s); %d recording(s) held, next try in %.0f s",
                            info["upload_id"], exc, len(waiting), delay)
                stop.wait(delay)
                delay = min(2 * delay, 30.0)
                continue
            except _Refused as exc:
                log.error("the server refused recording %s for good: %s (kept in %s)",
                          info["upload_id"], exc, self.outbox.root / "rejected")
                self.outbox.reject(info["upload_id"], str(exc))
                continue
            delay = 1.0
            self.outbox.delivered(info["upload_id"])
            self.delivered.append(answer)
            log.info("recording %s delivered: serve %s", info["upload_id"], answer["serve_id"])


class _Refused(Exception):
    pass


# -- recording --------------------------------------------------------------------------


def record(settings: Any, request: Any, outbox: Outbox, stop: threading.Event,
           serves: int | None = None, interval_s: float = 2.0, distinct_balls: int = 0,
           window_px: list[int] | None = None, full_frames: bool = False) -> int:
    """Run the cameras on and put each ball they see into the outbox (``serves``:
    stop after that many); returns how many were recorded. Each recording is
    cropped (the still hall, review frames, the boxes where something moved:
    ~3 % of the frames' bytes) unless ``full_frames``."""
    import tempfile

    from .cameras import LIVE_CAMERAS, CameraError, make_camera_rig
    from .live import cut_serves, write_cut

    camera = make_camera_rig(settings)
    if not hasattr(camera, "live"):
        raise StationError(f"a station needs cameras that run on ({', '.join(LIVE_CAMERAS)}), "
                           f"not {settings.camera}")
    scratch = Path(tempfile.mkdtemp(prefix="station-", dir=outbox.root))
    n = 0
    try:
        sim = {"interval_s": interval_s, "distinct_balls": distinct_balls} \
            if settings.camera == "simulated" else {}
        stream = camera.live(request, stop, scratch, **sim)
        for frames, cutter in cut_serves(stream, window_px, stop):
            upload_id, folder = outbox.new()
            write_cut(folder, stream, frames, request, cutter, {"station": True},
                      crops=not full_frames)
            info = outbox.seal(upload_id, request.note)
            n += 1
            log.info("recorded %s (%d frames, %.1f MB to send)", upload_id, len(frames),
                     info["size"] / 1e6)
            if serves is not None and n >= serves:
                break
    except CameraError as exc:
        raise StationError(str(exc)) from exc
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return n


def run_station(settings: Any, server: str, key: str, rig_id: int | None, outbox_dir: Path,
                request_args: dict[str, Any], serves: int | None = None,
                interval_s: float = 2.0, distinct_balls: int = 0,
                stop: threading.Event | None = None, record_serves: bool = True,
                full_frames: bool = False) -> int:
    """A station until stopped (or, with ``serves``, until that many are recorded
    and every recording is delivered). Returns the recordings delivered."""
    from .cameras import CaptureRequest

    stop = stop or threading.Event()
    outbox = Outbox(outbox_dir)
    outbox.recover()
    uploader = Uploader(server, key, outbox)
    rig_cache = outbox_dir / "rig.json"
    rig = None
    # The rig: from the server, or as it answered last time (the network may be down).
    while record_serves and rig is None and not stop.is_set():
        try:
            hello = uploader.hello(rig_id)
            rig = hello["rig"]
            if rig is None:
                raise StationError("the station has no rig: give --rig ID (a rig stored on "
                                   "the server) or set the station's rig")
            rig_cache.write_text(json.dumps({"rig_id": hello["rig_id"], "rig": rig}))
            log.info("station %s on %s, rig %s", hello["station"]["name"], server,
                     hello["rig_id"])
        except _Retry as exc:
            if rig_cache.is_file():
                cached = json.loads(rig_cache.read_text())
                if rig_id is None or cached["rig_id"] == rig_id:
                    rig = cached["rig"]
                    log.warning("server unreachable (%s): recording with the rig it gave "
                                "last time", exc)
                    break
            log.warning("server unreachable (%s) and no rig cached: trying again", exc)
            stop.wait(2.0)
    sender = threading.Thread(target=uploader.run, args=(stop,), name="station-upload",
                              daemon=True)
    sender.start()
    try:
        if record_serves and rig is not None:
            req = CaptureRequest(rig=rig, **request_args)
            record(settings, req, outbox, stop, serves, interval_s, distinct_balls,
                   full_frames=full_frames)
        # With a count of serves, or only uploading: until everything held is delivered.
        while (serves is not None or not record_serves) and not stop.is_set() and \
                outbox.ready():
            stop.wait(0.2)
        if serves is None and record_serves:
            stop.wait()
    finally:
        stop.set()
        sender.join(timeout=60)
    return len(uploader.delivered)
