"""Serves: record, import or upload one, list and export them, read one's
result and frames, delete one or its recording."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
import re
import shutil
import sqlite3
import tempfile
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, Response
from pydantic import BeforeValidator

from spinscope.capture import CaptureError, open_capture, write_video_capture
from spinscope.machine import (
    ANGLE_MAX_DEG,
    LEVEL_MAX,
    LEVEL_MIN,
    SettingsError,
    validate_settings,
)
from spinscope.rig import RigError, rig_from_dict

from .. import auth, storage, store
from ..cameras import CaptureRequest
from ..db import now, transaction
from ..deps import BODY, COACH, LOGIN, Coach, Conf, Db, User, answers, field_error, queue, serve_for
from ..export import CSV_HEADER, csv_row
from ..schemas import (
    MAX_INT,
    CaptureIn,
    ImportIn,
    QueuedOut,
    RecordingDeleted,
    ServeDeleted,
    ServeListOut,
    ServeOut,
    SpinType,
    Status,
)
from ..settings import Settings
from ..uploads import receive, safe_extract

router = APIRouter(tags=["serves"])

#: what a route that records a serve may answer besides its own codes
RECORDS = (*COACH, 404, 507)


def refuse_when_disk_low(settings: Settings) -> None:
    """A 507 before anything is recorded when the data volume has less than
    ``disk_warn_gb`` free: a recording then could fill it mid-serve."""
    disk = storage.disk_status(settings, sessions_bytes=0)  # only the free space counts
    if disk["warn"]:
        raise HTTPException(507, f"only {disk['free_bytes'] / 1e9:.1f} GB free under "
                                 f"{settings.data} (the disk_warn_gb setting is "
                                 f"{settings.disk_warn_gb:g}): nothing was recorded; delete old "
                                 f"recordings (DELETE /api/serves/{{id}}/recording) or archive "
                                 f"sessions, then try again")


def _queued(conn: sqlite3.Connection, settings: Settings, serve_id: int, job_id: int
            ) -> dict[str, Any]:
    disk = storage.disk_status(settings, sessions_bytes=0)  # only the free space counts
    return {"serve": store.serve_with_result(conn, serve_id),
            "job": queue(conn, settings).get(job_id).to_dict(),  # type: ignore[union-attr]
            "warnings": [disk["message"]] if disk["warn"] else []}


@router.post("/api/serves/capture", status_code=202, response_model=QueuedOut,
             responses=answers(*RECORDS, *BODY))
def capture(body: CaptureIn, conn: Db, settings: Conf, _c: Coach) -> dict[str, Any]:
    """Record a serve with the configured rig and queue its analysis."""
    try:
        validate_settings(body.top, body.bottom, body.angle_deg)
    except SettingsError as exc:
        raise field_error(exc.field, str(exc)) from exc
    player = ""
    if body.player_id is not None:
        player = store.get(conn, "players", body.player_id, "player")["name"]
    sess = store.get(conn, "practice_sessions", body.session_id, "session")
    rig = None
    if sess["rig_id"] is not None:
        rig = json.loads(store.get(conn, "rigs", sess["rig_id"], "rig")["rig_json"])
    refuse_when_disk_low(settings)
    with transaction(conn):
        serve_id, _cap = store.new_serve(conn, body.session_id, body.player_id,
                                         settings.camera,
                                         (body.top, body.bottom, body.angle_deg), body.label,
                                         settings.sessions_dir)
        seed = body.seed
        if seed is None and settings.sim_seed is not None:
            seed = settings.sim_seed + serve_id
        req = CaptureRequest(top=body.top, bottom=body.bottom, angle_deg=body.angle_deg,
                             frames=body.frames or settings.sim_frames, fps=body.fps,
                             exposure_s=body.exposure_ms / 1000, player=player,
                             note=body.label, seed=seed, rig=rig)
        q = queue(conn, settings)
        job_id = q.enqueue(serve_id, "capture", {"request": req.__dict__}, conn)
    q.dispatch()
    return _queued(conn, settings, serve_id, job_id)


def queue_capture_folder(conn: sqlite3.Connection, settings: Settings, src: Path,
                         session_id: int, player_id: int | None, label: str, source: str,
                         move: bool, station_id: int | None = None,
                         in_transaction: Callable[[Any, int], None] | None = None
                         ) -> dict[str, Any]:
    """Store a capture folder as a new serve and queue its analysis.

    The files are copied (or moved) beside the sessions first, outside any
    transaction, so a large folder never holds the database's write lock; the
    transaction then only renames them into place. ``in_transaction(conn,
    serve_id)`` runs inside it (raising rolls the serve back, files and all)."""
    try:
        cap = open_capture(src, confine=[src])
    except (CaptureError, RigError) as exc:
        raise HTTPException(400, f"not a usable capture: {exc}") from exc
    store.get(conn, "practice_sessions", session_id, "session")
    if player_id is not None:
        store.get(conn, "players", player_id, "player")
    serve_info = cap.meta.serve
    levels = (serve_info.top, serve_info.bottom, serve_info.angle_deg) if serve_info else \
        (None, None, None)
    staging_root = settings.sessions_dir / ".incoming"
    staging_root.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=staging_root)) / "capture"
    dest: Path | None = None
    try:
        if move:
            shutil.move(str(src), staging)
        else:
            shutil.copytree(src, staging)
        size = storage.disk_bytes(staging)
        try:
            with transaction(conn):
                serve_id, dest = store.new_serve(conn, session_id, player_id, source, levels,
                                                 label, settings.sessions_dir, station_id)
                if in_transaction is not None:
                    in_transaction(conn, serve_id)
                dest.parent.mkdir(parents=True, exist_ok=True)
                staging.rename(dest)
                store.set_disk_bytes(conn, serve_id, size)
                q = queue(conn, settings)
                job_id = q.enqueue(serve_id, "analyze", {}, conn)
            q.dispatch()
        except BaseException:
            if dest is not None and dest.exists() and not staging.exists():
                shutil.rmtree(dest, ignore_errors=True)  # a rolled-back serve keeps no files
            raise
    finally:
        shutil.rmtree(staging.parent, ignore_errors=True)
    recordings = storage.recordings(settings)
    if recordings.remote:  # into the store (its worker waits for it), then off this disk
        recordings.publish(dest)
        recordings.evict(dest)
    return _queued(conn, settings, serve_id, job_id)


@router.post("/api/serves/import", status_code=202, response_model=QueuedOut,
             responses=answers(*RECORDS, *BODY))
def import_folder(body: ImportIn, conn: Db, settings: Conf, _c: Coach) -> dict[str, Any]:
    """Copy a capture folder (or two videos) from ``DATA/imports`` and queue its
    analysis."""
    root = settings.import_dir.resolve()

    def inside(field: str, rel: str) -> Path:
        if "\x00" in rel or len(rel) > 1024:
            raise field_error(field, "a path of at most 1024 characters, without NUL "
                                     "bytes, relative to the imports folder")
        try:
            p = (root / rel).resolve()
        except (OSError, ValueError, RuntimeError) as exc:
            raise field_error(field, f"not a usable path: {exc}") from exc
        if not p.is_relative_to(root):
            raise field_error(field, f"only files under {root} can be imported")
        if not p.exists():
            raise field_error(field, f"{rel} does not exist under {root}")
        return p

    refuse_when_disk_low(settings)
    if body.path is not None:
        src = inside("path", body.path)
        if not src.is_dir():
            raise field_error("path", f"{body.path} is not a folder under {root}")
        return queue_capture_folder(conn, settings, src, body.session_id, body.player_id,
                                    body.label, "import", move=False)
    if body.left_video is None or body.right_video is None:
        raise field_error("path", "give a capture folder (path) or two videos "
                                  "(left_video and right_video)")
    left, right = inside("left_video", body.left_video), inside("right_video",
                                                                body.right_video)
    sess = store.get(conn, "practice_sessions", body.session_id, "session")
    rig_id = body.rig_id if body.rig_id is not None else sess["rig_id"]
    if rig_id is None:
        raise field_error("rig_id", "two videos need their rig: pass rig_id or set one "
                                    "on the session")
    rig = json.loads(store.get(conn, "rigs", rig_id, "rig")["rig_json"])
    with tempfile.TemporaryDirectory(dir=settings.data) as tmp:
        folder = Path(tmp) / "capture"
        try:
            write_video_capture(folder, left, right, rig_from_dict(rig), body.fps,
                                (body.top, body.bottom, body.angle_deg))
        except (CaptureError, ValueError) as exc:
            raise HTTPException(400, f"not a usable capture: {exc}") from exc
        return queue_capture_folder(conn, settings, folder, body.session_id, body.player_id,
                                    body.label, "import-video", move=True)


@router.post("/api/serves/upload", status_code=202, response_model=QueuedOut,
             responses=answers(*RECORDS, *BODY),
             openapi_extra={"requestBody": {"content": {"application/zip": {
                 "schema": {"type": "string", "format": "binary"}}}, "required": True}})
async def upload(request: Request, session_id: int, conn: Db, settings: Conf, _c: Coach,
                 player_id: int | None = None,
                 label: Annotated[str, Query(max_length=200)] = "") -> dict[str, Any]:
    """Upload a zip of one capture folder (capture.json at its root or in one folder)."""
    refuse_when_disk_low(settings)
    limit = settings.max_upload_mb * 1024 * 1024
    tmp_root = settings.data / "tmp"
    tmp_root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=tmp_root) as tmp:
        zpath = Path(tmp) / "upload.zip"
        await receive(request, zpath, settings.max_upload_mb)
        folder = await run_in_threadpool(safe_extract, zpath, Path(tmp) / "x", limit * 4)
        return await run_in_threadpool(queue_capture_folder, conn, settings, folder,
                                       session_id, player_id, label, "upload", True)


def _serve_filters(player_id: int | None, session_id: int | None, status_: str | None,
                   date_from: dt.date | None, date_to: dt.date | None, top: float | None,
                   bottom: float | None, angle_deg: float | None, spin_type: str | None,
                   machine_id: int | None, user: auth.User) -> dict[str, Any]:
    if not user.is_coach:
        if player_id is not None and player_id != user.player_id:
            raise HTTPException(403, "players see their own serves only")
        player_id = user.player_id if user.player_id is not None else -1
    if date_from is not None and date_to is not None and date_to < date_from:
        raise field_error("date_to", f"date_to ({date_to}) is before date_from "
                                     f"({date_from})", "query")

    def ts(d: dt.date | None, end: bool) -> float | None:
        if d is None:
            return None
        t = datetime(d.year, d.month, d.day, tzinfo=UTC).timestamp()
        return t + 86400 if end else t

    return {"player_id": player_id, "session_id": session_id, "status": status_,
            "date_from": ts(date_from, False), "date_to": ts(date_to, True), "top": top,
            "bottom": bottom, "angle_deg": angle_deg, "spin_type": spin_type,
            "machine_id": machine_id}


def _iso_date(v: Any) -> Any:
    """Only ``YYYY-MM-DD`` is a date here (not a number of seconds)."""
    if isinstance(v, str) and not re.fullmatch(r"\d{4}-\d{2}-\d{2}", v):
        raise ValueError("a date as YYYY-MM-DD")
    return v


DateQ = Annotated[dt.date | None, BeforeValidator(_iso_date)]
Level = Annotated[float | None, Query(ge=LEVEL_MIN, le=LEVEL_MAX)]
AngleQ = Annotated[float | None, Query(ge=-ANGLE_MAX_DEG, le=ANGLE_MAX_DEG)]
IdQ = Annotated[int | None, Query(ge=1, le=MAX_INT)]
StatusQ = Annotated[Status | None, Query(alias="status")]


@router.get("/api/serves", response_model=ServeListOut, responses=answers(*LOGIN, 403))
def serves(conn: Db, user: User, player_id: IdQ = None, session_id: IdQ = None,
           status_: StatusQ = None, date_from: DateQ = None,
           date_to: DateQ = None, top: Level = None, bottom: Level = None,
           angle_deg: AngleQ = None, spin_type: SpinType | None = None,
           machine_id: IdQ = None, limit: Annotated[int, Query(ge=1, le=500)] = 50,
           offset: Annotated[int, Query(ge=0, le=MAX_INT)] = 0) -> dict[str, Any]:
    """Serves, newest first, filtered (players: their own only)."""
    f = _serve_filters(player_id, session_id, status_, date_from, date_to, top, bottom,
                       angle_deg, spin_type, machine_id, user)
    items, total = store.list_serves(conn, f, limit, offset)
    results = store.result_summaries(conn, [it["id"] for it in items])
    jobs = store.latest_jobs(conn, [it["id"] for it in items])
    for it in items:
        it["result"] = results.get(it["id"])
        it["job"] = jobs.get(it["id"])
    return {"items": items, "total": total, "limit": limit, "offset": offset}


@router.get("/api/serves/export.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}}, "description": "the CSV report"},
                       **answers(*LOGIN, 403)})
def export_csv(conn: Db, user: User, player_id: IdQ = None, session_id: IdQ = None,
               status_: StatusQ = None, date_from: DateQ = None,
               date_to: DateQ = None, top: Level = None, bottom: Level = None,
               angle_deg: AngleQ = None, spin_type: SpinType | None = None,
               machine_id: IdQ = None) -> Response:
    """One row per serve, pre- and post-bounce columns, units in the header."""
    f = _serve_filters(player_id, session_id, status_, date_from, date_to, top, bottom,
                       angle_deg, spin_type, machine_id, user)
    items, _ = store.list_serves(conn, f, 1_000_000, 0)
    names = store.player_names(conn)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(CSV_HEADER)
    for start in range(0, len(items), 500):
        page = items[start:start + 500]
        results = store.result_summaries(conn, [s["id"] for s in page])
        for s in page:
            w.writerow(csv_row(s, results.get(s["id"]), names.get(s["player_id"], "")))
    return Response(buf.getvalue(), media_type="text/csv; charset=utf-8", headers={
        "Content-Disposition": 'attachment; filename="spinscope-serves.csv"'})


@router.get("/api/serves/{serve_id}", response_model=ServeOut,
            responses=answers(*LOGIN, 403, 404))
def get_serve(serve_id: int, conn: Db, user: User) -> dict[str, Any]:
    return serve_for(conn, serve_id, user)


def _not_busy(conn: sqlite3.Connection, serve_id: int) -> dict[str, Any]:
    s = store.get(conn, "serves", serve_id, "serve")
    job = store.running_job(conn, serve_id)
    if job is not None:
        raise HTTPException(409, f"serve {serve_id} is being processed (job {job}); "
                                 f"wait for it to finish, then delete")
    return s


def _inside_sessions(settings: Settings, path_text: str | None) -> Path | None:
    if not path_text:
        return None
    p = storage.recordings(settings).local(path_text).resolve()
    root = settings.sessions_dir.resolve()
    return p if p.is_relative_to(root) and p != root else None


@router.delete("/api/serves/{serve_id}", response_model=ServeDeleted,
               responses=answers(*COACH, 404, 409))
def delete_serve(serve_id: int, conn: Db, settings: Conf, _c: Coach) -> dict[str, Any]:
    """Delete a serve: its recording, its result and its row (coach only)."""
    s = _not_busy(conn, serve_id)
    folder = _inside_sessions(settings, s["capture_dir"])
    recordings = storage.recordings(settings)
    freed = recordings.size(folder) if folder is not None else 0
    store.delete_serve(conn, serve_id)
    if folder is not None:
        recordings.delete(folder)
    return {"deleted": serve_id, "freed_bytes": freed}


@router.delete("/api/serves/{serve_id}/recording", response_model=RecordingDeleted,
               responses=answers(*COACH, 404, 409))
def delete_recording(serve_id: int, conn: Db, settings: Conf, _c: Coach) -> dict[str, Any]:
    """Delete a serve's frames (coach only), keeping its result and its row; the
    serve can no longer be re-analysed."""
    s = _not_busy(conn, serve_id)
    folder = _inside_sessions(settings, s["capture_dir"])
    recordings = storage.recordings(settings)
    if folder is None or not (folder.is_dir() or recordings.remote):
        return {"serve": serve_id, "freed_bytes": 0}
    before = recordings.size(folder)
    recordings.delete(folder, keep=frozenset({"capture.json", "rig.json", "result.json"}))
    after = recordings.size(folder)
    store.update(conn, "serves", serve_id, {"disk_bytes": after, "updated_at": now()})
    return {"serve": serve_id, "freed_bytes": before - after}


@router.get("/api/serves/{serve_id}/result.json", response_class=FileResponse,
            responses={200: {"content": {"application/json": {}},
                             "description": "the serve's result.json (FORMATS.md)"},
                       **answers(*LOGIN, 403, 404)})
def get_result(serve_id: int, conn: Db, settings: Conf, user: User) -> Response:
    s = serve_for(conn, serve_id, user)
    data = storage.recordings(settings).read_bytes(Path(s["capture_dir"] or ""), "result.json") \
        if s["result"] is not None and s["capture_dir"] else None
    if data is None:
        raise HTTPException(404, f"serve {serve_id} has no result yet (status {s['status']})")
    return Response(data, media_type="application/json", headers={
        "Content-Disposition": f'attachment; filename="serve-{serve_id}-result.json"'})


def serve_frame_bgr(conn: sqlite3.Connection, serve_id: int, view: str, user: auth.User,
                    index: int | None, settings: Settings) -> Any:
    """A full frame of a serve as a BGR array (404 when none is kept)."""
    import cv2

    s = serve_for(conn, serve_id, user)
    recordings = storage.recordings(settings)
    cap_dir = recordings.local(s["capture_dir"] or "")
    full = recordings.names(cap_dir, f"review/full/{view}")

    def kept() -> Any:
        data = recordings.read_bytes(cap_dir, full[0])
        return cv2.imdecode(np.frombuffer(data or b"", np.uint8), cv2.IMREAD_COLOR) \
            if data else None

    img = None
    if index is None and full:
        img = kept()
    else:
        try:
            with tempfile.TemporaryDirectory() as tmp:  # (a recording in a store: fetched)
                where = recordings.fetch_to(cap_dir, Path(tmp) / "capture")
                img = open_capture(where, confine=[where]).stream(view).read(index or 0)
        except (CaptureError, RigError, IndexError, ValueError, OSError,
                storage.StorageError) as exc:
            if full:
                img = kept()
            else:
                raise HTTPException(404, f"serve {serve_id} keeps no full frames: {exc}"
                                    ) from exc
    if img is None:
        raise HTTPException(404, f"serve {serve_id}: the kept frame cannot be read")
    return img


@router.get("/api/serves/{serve_id}/frame/{view}.png", response_class=Response,
            responses={200: {"content": {"image/png": {}}, "description": "the frame"},
                       **answers(*LOGIN, 403, 404)})
def serve_frame(serve_id: int, view: Literal["left", "right"], conn: Db, settings: Conf,
                user: User, index: Annotated[int | None, Query(ge=0, le=1_000_000)] = None
                ) -> Response:
    """A full frame of a serve (for clicking table corners, or review)."""
    import cv2

    img = serve_frame_bgr(conn, serve_id, view, user, index, settings)
    _ok, png = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    return Response(png.tobytes(), media_type="image/png")
