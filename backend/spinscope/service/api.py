"""The spinscope HTTP API (FastAPI). Interactive docs at ``/api/docs``.

``create_app(settings)`` builds an app bound to one data directory (no global
state). Authentication: ``POST /api/auth/login`` gives a bearer token; send it
as ``Authorization: Bearer <token>`` (or ``?token=`` where a browser cannot
set headers, e.g. ``EventSource``). Coaches may do everything; players read
their own serves only. Missing or bad credentials → 401, a forbidden action →
403, an unknown id → 404, a bad field → 422 naming it.
"""

from __future__ import annotations

import asyncio
import csv
import datetime as dt
import errno
import io
import json
import logging
import math
import secrets
import shutil
import sqlite3
import tempfile
import time
import zipfile
import zlib
from collections.abc import AsyncIterator, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Depends, FastAPI, HTTPException, Query, Request, WebSocket, status
from fastapi import Path as Path_
from fastapi.concurrency import run_in_threadpool
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from spinscope import __version__
from spinscope.capture import CaptureError, open_capture, write_video_capture
from spinscope.curve import CurveError, Sample, fit_joint, fit_quadratic, plan
from spinscope.curve import reference_samples as thesis_samples
from spinscope.curve import select as select_samples
from spinscope.machine import SettingsError, validate_settings
from spinscope.rig import RigError, rig_from_dict, rig_warnings

from . import auth, storage, store
from .cameras import CaptureRequest
from .db import connect, migrate, now, passing_trouble, transaction
from .jobs import SQLiteJobQueue
from .settings import Settings

log = logging.getLogger("spinscope.service")

Level = Annotated[float, Field(ge=0.0, le=9.9, description="wheel level 0.0–9.9")]
Angle = Annotated[float, Field(ge=-45.0, le=45.0, description="head angle, degrees")]


# ---------------------------------------------------------------------------
# Request bodies


#: the largest integer a request may carry (SQLite's integers are 64-bit)
MAX_INT = 2**62


class Body(BaseModel):
    """A request body: finite numbers only (no NaN, Infinity or 1e400), and no
    integer beyond :data:`MAX_INT`."""

    model_config = ConfigDict(allow_inf_nan=False)

    @field_validator("*", mode="after")
    @classmethod
    def _bounded(cls, v: Any) -> Any:
        items = v if isinstance(v, list) else [v]
        for x in items:
            if isinstance(x, int) and not isinstance(x, bool) and abs(x) > MAX_INT:
                raise ValueError(f"an integer beyond ±2^62 is no id, count or level: {x}")
        return v


class LoginIn(Body):
    username: str
    password: str


class UserIn(Body):
    username: str = Field(min_length=1, max_length=64, description="stored trimmed and "
                          "case-folded: 'Ann' and ' ann' are one user")
    password: str = Field(min_length=10, max_length=256, description="at least 10 "
                          "characters, not blank")
    role: Literal["coach", "player"]
    player_id: int | None = None


class PlayerIn(Body):
    name: str = Field(min_length=1, max_length=100)
    handedness: Literal["left", "right"] | None = None
    notes: str = ""


class PlayerPatch(Body):
    name: str | None = Field(default=None, min_length=1, max_length=100,
                             description="leave out to keep; null is refused")
    handedness: Literal["left", "right"] | None = Field(default=None,
                                                        description="null clears it")
    notes: str | None = Field(default=None, description="leave out to keep; \"\" clears")

    @model_validator(mode="before")
    @classmethod
    def _no_null_name(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key in ("name", "notes"):
                if key in data and data[key] is None:
                    raise ValueError(f"{key} cannot be null: leave it out to keep it"
                                     + (" or send \"\" to clear it" if key == "notes" else ""))
        return data


class MachineIn(Body):
    name: str = Field(min_length=1, max_length=100)
    notes: str = ""


class RigIn(Body):
    name: str = Field(min_length=1, max_length=100)
    rig: dict[str, Any] = Field(description="a rig.json object (FORMATS.md)")


class SessionIn(Body):
    date: dt.date | None = None
    coach: str = ""
    rig_id: int | None = None
    machine_id: int | None = None
    notes: str = ""


class CaptureIn(Body):
    session_id: int
    player_id: int | None = None
    top: Level
    bottom: Level
    angle_deg: Angle = 0.0
    label: str = Field(default="", max_length=200)
    frames: int | None = Field(default=None, ge=50, le=2000)
    fps: float = Field(default=226.0, gt=0, le=10000)
    exposure_ms: float = Field(default=1.0, gt=0, le=20)
    seed: int | None = Field(default=None, ge=0, le=2**32 - 1,
                             description="simulated rig only: repeatable serve "
                                 "(default: the sim_seed setting + the serve's id, else the clock)")


class ImportIn(Body):
    session_id: int
    player_id: int | None = None
    path: str | None = Field(default=None, description="a capture folder, relative to "
                             "DATA/imports")
    left_video: str | None = Field(default=None, description="or: the left camera's video "
                                   "file, relative to DATA/imports")
    right_video: str | None = Field(default=None, description="… and the right one's")
    rig_id: int | None = Field(default=None, description="the rig of the two videos "
                               "(default: the session's)")
    fps: float | None = Field(default=None, gt=0, le=10000, description="the videos' frame "
                              "rate (default: read from the files)")
    top: Level | None = None
    bottom: Level | None = None
    angle_deg: Angle | None = None
    label: str = ""


class CornersIn(Body):
    left: list[list[float]] = Field(min_length=4, max_length=4,
                                    description="[u, v] of c0..c3 in the raw left image")
    right: list[list[float]] = Field(min_length=4, max_length=4)


class ProposeIn(Body):
    serve_id: int = Field(description="the serve whose first kept frames show the table")
    index: int | None = Field(default=None, ge=0, description="a frame index instead of the "
                              "first kept full frame")


class ViewIn(Body):
    serve_ids: list[int] = Field(max_length=8, description="serves to show, overlaid")


class PlanIn(Body):
    machine_id: int
    spin_type: Literal["topspin", "backspin", "no-spin"]
    rps: float = Field(ge=0, le=300)
    phase: Literal["pre", "post"] = "pre"
    angle_deg: Angle | None = None
    model: Literal["diff", "joint"] = "joint"
    k: int = Field(default=5, ge=1, le=50)


# ---------------------------------------------------------------------------


# ---------------------------------------------------------------------------
# Dependencies (the app's settings live in app.state)


#: a request waits this long for another process's write lock, then gets a 503
REQUEST_BUSY_S = 10.0


def db(request: Request) -> Iterator[sqlite3.Connection]:
    conn = connect(request.app.state.settings.db_path, busy_s=REQUEST_BUSY_S)
    try:
        yield conn
    finally:
        conn.close()


Db = Annotated[sqlite3.Connection, Depends(db)]


def request_token(request: Request) -> str:
    """The bearer token however it was sent: the Authorization header, or ``?token=``."""
    header = request.headers.get("authorization", "")
    if header.lower().startswith("bearer "):
        return header[7:].strip()
    return request.query_params.get("token", "")


def current_user(request: Request, conn: Db) -> auth.User:
    token = request_token(request)
    user = auth.user_for_token(conn, token) if token else None
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "log in first: POST /api/auth/login",
                            headers={"WWW-Authenticate": "Bearer"})
    return user


User = Annotated[auth.User, Depends(current_user)]


def coach(user: User) -> auth.User:
    if not user.is_coach:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "coaches only")
    return user


Coach = Annotated[auth.User, Depends(coach)]
SpinType = Literal["topspin", "backspin", "sidespin", "mixed", "none"]
Status = Literal["queued", "capturing", "analyzing", "done", "failed"]
JobStatus = Literal["queued", "running", "done", "failed"]


def _rig_out(row: Any) -> dict[str, Any]:
    """A stored rig with its JSON and what its table corners say about it."""
    obj = json.loads(row["rig_json"])
    return {**row, "rig_json": obj, "warnings": rig_warnings(rig_from_dict(obj))}


def _logged_500(exc: BaseException) -> JSONResponse:
    """An unexpected error: logged with an id the answer gives, so a report can find it."""
    ref = secrets.token_hex(4)
    log.error("internal error %s: %r", ref, exc, exc_info=exc)
    return JSONResponse({"detail": f"internal error {ref}: logged on the server"},
                        status_code=500)


def _field_error(field: str, msg: str, where: str = "body") -> HTTPException:
    """A 422 naming the bad field, as FastAPI's own (``where``: body or query)."""
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                         detail=[{"loc": [where, field], "msg": msg, "type": "value_error"}])


FRONTEND = Path(__file__).resolve().parents[3] / "frontend"


def create_app(settings: Settings, viewer: Any = None) -> FastAPI:
    """The app for one data directory. ``viewer`` (a :class:`~.viewer.Viewer`) is
    started on first use when not given; pass one to share it."""
    settings.data.mkdir(parents=True, exist_ok=True)
    settings.sessions_dir.mkdir(parents=True, exist_ok=True)
    boot = connect(settings.db_path)
    migrate(boot)
    store.ensure_reference_machine(boot)
    boot.close()

    app = FastAPI(title="spinscope", version=__version__, docs_url="/api/docs",
                  openapi_url="/api/openapi.json", redoc_url=None,
                  description=__doc__)
    from .limits import BodyLimit

    app.add_middleware(BodyLimit, upload_paths={"/api/serves/upload", "/api/rigs/calibrate"},
                       upload_bytes=settings.max_upload_mb << 20)
    app.state.settings = settings
    app.state.viewer = viewer
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors_origins),
                           allow_methods=["*"], allow_headers=["*"])

    def queue(conn: sqlite3.Connection) -> SQLiteJobQueue:
        return SQLiteJobQueue(conn, settings.lease_s, settings.max_attempts)

    @app.exception_handler(store.NotFound)
    async def not_found(_request: Request, exc: store.NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(RequestValidationError)
    async def invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        """FastAPI's 422, with the offending input made printable (a NaN or an
        infinity in it would make the answer itself fail)."""

        def clean(v: Any) -> Any:
            if isinstance(v, float) and not math.isfinite(v):
                return str(v)
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, list | tuple):
                return [clean(x) for x in v]
            return v

        errors = [{k: clean(v) for k, v in e.items() if k != "ctx"} | (
            {"ctx": {k: str(v) for k, v in e["ctx"].items()}} if "ctx" in e else {})
            for e in exc.errors()]
        return JSONResponse({"detail": jsonable_encoder(errors)}, status_code=422)

    # Errors that bad input or a busy host cause, answered with their reason
    # rather than a bare 500.
    @app.exception_handler(OverflowError)
    async def too_large(_request: Request, exc: OverflowError) -> JSONResponse:
        return JSONResponse({"detail": f"a number in the request is too large ({exc}); ids "
                                       f"and counts are below 2^62"}, status_code=422)

    @app.exception_handler(RecursionError)
    async def too_deep(_request: Request, _exc: RecursionError) -> JSONResponse:
        return JSONResponse({"detail": "the JSON is nested too deeply to be a spinscope "
                                       "document"}, status_code=400)

    @app.exception_handler(sqlite3.OperationalError)
    async def db_trouble(_request: Request, exc: sqlite3.OperationalError) -> JSONResponse:
        trouble = passing_trouble(exc)
        if trouble == "busy":
            return JSONResponse({"detail": "the database is busy; try again shortly"},
                                status_code=503, headers={"Retry-After": "2"})
        if trouble == "disk":
            return JSONResponse({"detail": f"the database cannot write: {exc}; free disk "
                                           f"space on the data volume"}, status_code=507)
        return _logged_500(exc)

    @app.exception_handler(OSError)
    async def os_trouble(_request: Request, exc: OSError) -> JSONResponse:
        if exc.errno == errno.ENOSPC:
            return JSONResponse({"detail": "the data volume is full: free disk space (delete "
                                           "old recordings) and try again"}, status_code=507)
        return _logged_500(exc)

    # -- health & auth ------------------------------------------------------------

    @app.get("/api/health", tags=["service"])
    def health(conn: Db) -> dict[str, Any]:
        """Liveness for a monitor (no login): job counts and disk space, from the
        database and one statvfs, never a walk over the recordings."""
        counts = dict(conn.execute("SELECT status, COUNT(*) FROM jobs GROUP BY status")
                      .fetchall())
        recorded = int(conn.execute("SELECT COALESCE(SUM(disk_bytes), 0) FROM serves")
                       .fetchone()[0])
        return {"status": "ok", "version": __version__, "schema": int(
            conn.execute("PRAGMA user_version").fetchone()[0]), "jobs": counts,
            "disk": storage.disk_status(settings, sessions_bytes=recorded)}

    backoff = auth.Backoff()
    app.state.login_backoff = backoff

    @app.post("/api/auth/login", tags=["auth"],
              responses={401: {"description": "wrong username or password"},
                         429: {"description": "too many failed logins: wait Retry-After "
                                              "seconds"}})
    def login(body: LoginIn, request: Request, conn: Db) -> dict[str, Any]:
        name = auth.normalise_username(body.username)
        address = request.client.host if request.client else "?"
        wait = backoff.retry_after(name, address)
        if wait > 0:
            raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                                f"too many failed logins for this user or address: try again "
                                f"in {auth.retry_after_header(wait)} s",
                                headers={"Retry-After": auth.retry_after_header(wait)})
        token = auth.login(conn, body.username, body.password, settings.token_hours)
        if token is None:
            backoff.failed(name, address)
            raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
        backoff.succeeded(name)
        user = auth.user_for_token(conn, token)
        assert user is not None
        return {"token": token, "token_type": "bearer", "role": user.role,
                "expires_in_s": int(settings.token_hours * 3600)}

    @app.post("/api/auth/logout", tags=["auth"], status_code=204)
    def logout(request: Request, conn: Db, _user: User) -> Response:
        """Revoke the token this request was made with (header or ``?token=``)."""
        auth.logout(conn, request_token(request))
        return Response(status_code=204)

    @app.get("/api/tokens", tags=["auth"])
    def tokens(conn: Db, _c: Coach) -> list[dict[str, Any]]:
        """The live logins (never the tokens themselves), for a coach to revoke."""
        return auth.list_tokens(conn)

    @app.delete("/api/tokens/{token_id}", tags=["auth"], status_code=204,
                responses={404: {"description": "no such live login"}})
    def revoke(token_id: Annotated[int, Path_(ge=1, le=2**62)], conn: Db,
               _c: Coach) -> Response:
        if not auth.revoke_token(conn, token_id):
            raise HTTPException(404, f"no live login {token_id}")
        return Response(status_code=204)

    @app.get("/api/me", tags=["auth"])
    def me(user: User) -> dict[str, Any]:
        return {"id": user.id, "username": user.username, "role": user.role,
                "player_id": user.player_id}

    @app.post("/api/users", tags=["auth"], status_code=201)
    def create_user(body: UserIn, conn: Db, _c: Coach) -> dict[str, Any]:
        if body.role == "player":
            if body.player_id is None:
                raise _field_error("player_id", "a player account needs the player it belongs to")
            store.get(conn, "players", body.player_id, "player")
        try:
            u = auth.create_user(conn, body.username, body.password, body.role, body.player_id)
        except sqlite3.IntegrityError as exc:
            raise HTTPException(409, f"username {auth.normalise_username(body.username)!r} is "
                                     f"taken") from exc
        except ValueError as exc:
            field = "password" if "password" in str(exc) else "username"
            raise _field_error(field, str(exc)) from exc
        return {"id": u.id, "username": u.username, "role": u.role, "player_id": u.player_id}

    # -- players, machines, rigs, sessions -----------------------------------------

    @app.get("/api/players", tags=["players"])
    def players(conn: Db, user: User) -> list[dict[str, Any]]:
        if user.is_coach:
            return [dict(r) for r in conn.execute("SELECT * FROM players ORDER BY name")]
        return [dict(r) for r in conn.execute("SELECT * FROM players WHERE id = ?",
                                              (user.player_id,))]

    @app.post("/api/players", tags=["players"], status_code=201)
    def add_player(body: PlayerIn, conn: Db, _c: Coach) -> dict[str, Any]:
        pid = store.insert(conn, "players", {**body.model_dump(), "created_at": now()})
        return store.get(conn, "players", pid, "player")

    @app.get("/api/players/{player_id}", tags=["players"])
    def get_player(player_id: int, conn: Db, user: User) -> dict[str, Any]:
        if not user.is_coach and user.player_id != player_id:
            raise HTTPException(403, "players see their own record only")
        return store.get(conn, "players", player_id, "player")

    @app.patch("/api/players/{player_id}", tags=["players"])
    def patch_player(player_id: int, body: PlayerPatch, conn: Db, _c: Coach) -> dict[str, Any]:
        store.update(conn, "players", player_id, body.model_dump(exclude_unset=True))
        return store.get(conn, "players", player_id, "player")

    @app.get("/api/machines", tags=["machines"])
    def machines(conn: Db, _u: User) -> list[dict[str, Any]]:
        return [dict(r) for r in conn.execute("SELECT * FROM machines ORDER BY id")]

    @app.post("/api/machines", tags=["machines"], status_code=201)
    def add_machine(body: MachineIn, conn: Db, _c: Coach) -> dict[str, Any]:
        try:
            mid = store.insert(conn, "machines", {**body.model_dump(), "created_at": now()})
        except sqlite3.IntegrityError as exc:
            raise HTTPException(409, f"machine {body.name!r} exists") from exc
        return store.get(conn, "machines", mid, "machine")

    @app.get("/api/rigs", tags=["rigs"])
    def rigs(conn: Db, _u: User) -> list[dict[str, Any]]:
        return [dict(r) for r in conn.execute(
            "SELECT id, name, version, sha256, created_at FROM rigs ORDER BY name, version")]

    @app.post("/api/rigs", tags=["rigs"], status_code=201)
    def add_rig(body: RigIn, conn: Db, _c: Coach) -> dict[str, Any]:
        try:
            row = store.add_rig(conn, body.name, body.rig)
        except RigError as exc:
            raise _field_error("rig", str(exc)) from exc
        return _rig_out(row)

    @app.get("/api/rigs/{rig_id}", tags=["rigs"])
    def get_rig(rig_id: int, conn: Db, _u: User) -> dict[str, Any]:
        return _rig_out(store.get(conn, "rigs", rig_id, "rig"))

    @app.get("/api/sessions", tags=["sessions"])
    def sessions(conn: Db, _c: Coach) -> list[dict[str, Any]]:
        return [dict(r) for r in conn.execute(
            "SELECT ps.*, COUNT(s.id) AS serves, COALESCE(SUM(s.disk_bytes), 0) AS disk_bytes "
            "FROM practice_sessions ps LEFT JOIN serves s ON s.session_id = ps.id "
            "GROUP BY ps.id ORDER BY ps.date DESC, ps.id DESC")]

    @app.post("/api/sessions", tags=["sessions"], status_code=201)
    def add_session(body: SessionIn, conn: Db, user: Coach) -> dict[str, Any]:
        if body.rig_id is not None:
            store.get(conn, "rigs", body.rig_id, "rig")
        if body.machine_id is not None:
            store.get(conn, "machines", body.machine_id, "machine")
        sid = store.insert(conn, "practice_sessions", {
            "date": (body.date or dt.date.today()).isoformat(),
            "coach": body.coach or user.username, "rig_id": body.rig_id,
            "machine_id": body.machine_id, "notes": body.notes, "created_at": now()})
        return store.get(conn, "practice_sessions", sid, "session")

    @app.get("/api/sessions/{session_id}", tags=["sessions"])
    def get_session(session_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
        s = store.get(conn, "practice_sessions", session_id, "session")
        s["disk_bytes"] = store.session_disk_use(conn, session_id)
        s["serves"] = int(conn.execute("SELECT COUNT(*) FROM serves WHERE session_id = ?",
                                       (session_id,)).fetchone()[0])
        return s

    # -- serves ------------------------------------------------------------------------

    def _new_serve(conn: sqlite3.Connection, session_id: int, player_id: int | None,
                   source: str, settings_: tuple[float | None, float | None, float | None],
                   label: str) -> tuple[int, Path]:
        sess = store.get(conn, "practice_sessions", session_id, "session")
        if player_id is not None:
            store.get(conn, "players", player_id, "player")
        t = now()
        cur = conn.execute(
            "INSERT INTO serves (session_id, player_id, top, bottom, angle_deg, label, source, "
            "rig_id, status, created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'queued', "
            "?, ?)", (session_id, player_id, *settings_, label, source, sess["rig_id"], t, t))
        serve_id = int(cur.lastrowid or 0)
        cap = settings.sessions_dir / f"session-{session_id:05d}" / f"serve-{serve_id:06d}"
        conn.execute("UPDATE serves SET capture_dir = ? WHERE id = ?", (str(cap), serve_id))
        return serve_id, cap

    def _queued(conn: sqlite3.Connection, serve_id: int, job_id: int) -> dict[str, Any]:
        disk = storage.disk_status(settings, sessions_bytes=0)  # only the free space counts
        return {"serve": store.serve_with_result(conn, serve_id),
                "job": queue(conn).get(job_id).to_dict(),  # type: ignore[union-attr]
                "warnings": [disk["message"]] if disk["warn"] else []}

    @app.post("/api/serves/capture", tags=["serves"], status_code=202)
    def capture(body: CaptureIn, conn: Db, _c: Coach) -> dict[str, Any]:
        """Record a serve with the configured rig and queue its analysis."""
        try:
            validate_settings(body.top, body.bottom, body.angle_deg)
        except SettingsError as exc:
            raise _field_error(exc.field, str(exc)) from exc
        player = ""
        if body.player_id is not None:
            player = store.get(conn, "players", body.player_id, "player")["name"]
        sess = store.get(conn, "practice_sessions", body.session_id, "session")
        rig = None
        if sess["rig_id"] is not None:
            rig = json.loads(store.get(conn, "rigs", sess["rig_id"], "rig")["rig_json"])
        with transaction(conn):
            serve_id, _cap = _new_serve(conn, body.session_id, body.player_id, settings.camera,
                                        (body.top, body.bottom, body.angle_deg), body.label)
            seed = body.seed
            if seed is None and settings.sim_seed is not None:
                seed = settings.sim_seed + serve_id
            req = CaptureRequest(top=body.top, bottom=body.bottom, angle_deg=body.angle_deg,
                                 frames=body.frames or settings.sim_frames, fps=body.fps,
                                 exposure_s=body.exposure_ms / 1000, player=player,
                                 note=body.label, seed=seed, rig=rig)
            job_id = queue(conn).enqueue(serve_id, "capture", {"request": req.__dict__}, conn)
        return _queued(conn, serve_id, job_id)

    def _queue_capture_folder(conn: sqlite3.Connection, src: Path, session_id: int,
                              player_id: int | None, label: str, source: str,
                              move: bool) -> dict[str, Any]:
        try:
            cap = open_capture(src, confine=[src])
        except (CaptureError, RigError) as exc:
            raise HTTPException(400, f"not a usable capture: {exc}") from exc
        serve_info = cap.meta.serve
        s = (serve_info.top, serve_info.bottom, serve_info.angle_deg) if serve_info else \
            (None, None, None)
        with transaction(conn):
            serve_id, dest = _new_serve(conn, session_id, player_id, source, s, label)
            dest.parent.mkdir(parents=True, exist_ok=True)
            if move:
                shutil.move(str(src), dest)
            else:
                shutil.copytree(src, dest)
            conn.execute("UPDATE serves SET disk_bytes = ? WHERE id = ?",
                         (storage.disk_bytes(dest), serve_id))
            job_id = queue(conn).enqueue(serve_id, "analyze", {}, conn)
        return _queued(conn, serve_id, job_id)

    @app.post("/api/serves/import", tags=["serves"], status_code=202)
    def import_folder(body: ImportIn, conn: Db, _c: Coach) -> dict[str, Any]:
        """Copy a capture folder from ``DATA/imports`` and queue its analysis."""
        root = settings.import_dir.resolve()

        def inside(field: str, rel: str) -> Path:
            if "\x00" in rel or len(rel) > 1024:
                raise _field_error(field, "a path of at most 1024 characters, without NUL "
                                          "bytes, relative to the imports folder")
            try:
                p = (root / rel).resolve()
            except (OSError, ValueError, RuntimeError) as exc:
                raise _field_error(field, f"not a usable path: {exc}") from exc
            if not p.is_relative_to(root):
                raise _field_error(field, f"only files under {root} can be imported")
            if not p.exists():
                raise _field_error(field, f"{rel} does not exist under {root}")
            return p

        if body.path is not None:
            src = inside("path", body.path)
            if not src.is_dir():
                raise _field_error("path", f"{body.path} is not a folder under {root}")
            return _queue_capture_folder(conn, src, body.session_id, body.player_id,
                                         body.label, "import", move=False)
        if body.left_video is None or body.right_video is None:
            raise _field_error("path", "give a capture folder (path) or two videos "
                                       "(left_video and right_video)")
        left, right = inside("left_video", body.left_video), inside("right_video",
                                                                    body.right_video)
        sess = store.get(conn, "practice_sessions", body.session_id, "session")
        rig_id = body.rig_id if body.rig_id is not None else sess["rig_id"]
        if rig_id is None:
            raise _field_error("rig_id", "two videos need their rig: pass rig_id or set one "
                                         "on the session")
        rig = json.loads(store.get(conn, "rigs", rig_id, "rig")["rig_json"])
        with tempfile.TemporaryDirectory(dir=settings.data) as tmp:
            folder = Path(tmp) / "capture"
            try:
                write_video_capture(folder, left, right, rig_from_dict(rig), body.fps,
                                    (body.top, body.bottom, body.angle_deg))
            except (CaptureError, ValueError) as exc:
                raise HTTPException(400, f"not a usable capture: {exc}") from exc
            return _queue_capture_folder(conn, folder, body.session_id, body.player_id,
                                         body.label, "import-video", move=True)

    @app.post("/api/serves/upload", tags=["serves"], status_code=202,
              openapi_extra={"requestBody": {"content": {"application/zip": {
                  "schema": {"type": "string", "format": "binary"}}}, "required": True}})
    async def upload(request: Request, session_id: int, conn: Db, _c: Coach,
                     player_id: int | None = None, label: str = "") -> dict[str, Any]:
        """Upload a zip of one capture folder (capture.json at its root or in one folder)."""
        limit = settings.max_upload_mb * 1024 * 1024
        tmp_root = settings.data / "tmp"
        tmp_root.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=tmp_root) as tmp:
            zpath = Path(tmp) / "upload.zip"
            size = 0
            with zpath.open("wb") as fh:
                async for chunk in request.stream():
                    size += len(chunk)
                    if size > limit:
                        raise HTTPException(413, f"upload larger than {settings.max_upload_mb} "
                                                 f"MB (max_upload_mb)")
                    fh.write(chunk)
            folder = await run_in_threadpool(_safe_extract, zpath, Path(tmp) / "x", limit * 4)
            return await run_in_threadpool(_queue_capture_folder, conn, folder, session_id,
                                           player_id, label, "upload", True)

    def _serve_filters(player_id: int | None, session_id: int | None, status_: str | None,
                       date_from: dt.date | None, date_to: dt.date | None, top: float | None,
                       bottom: float | None, angle_deg: float | None, spin_type: str | None,
                       machine_id: int | None, user: auth.User) -> dict[str, Any]:
        if not user.is_coach:
            if player_id is not None and player_id != user.player_id:
                raise HTTPException(403, "players see their own serves only")
            player_id = user.player_id if user.player_id is not None else -1

        def ts(d: dt.date | None, end: bool) -> float | None:
            if d is None:
                return None
            t = datetime(d.year, d.month, d.day, tzinfo=UTC).timestamp()
            return t + 86400 if end else t

        return {"player_id": player_id, "session_id": session_id, "status": status_,
                "date_from": ts(date_from, False), "date_to": ts(date_to, True), "top": top,
                "bottom": bottom, "angle_deg": angle_deg, "spin_type": spin_type,
                "machine_id": machine_id}


    @app.get("/api/serves", tags=["serves"])
    def serves(conn: Db, user: User, player_id: int | None = None,
               session_id: int | None = None,
               status_: Annotated[Status | None, Query(alias="status")] = None,
               date_from: dt.date | None = None, date_to: dt.date | None = None,
               top: float | None = None, bottom: float | None = None,
               angle_deg: float | None = None, spin_type: SpinType | None = None,
               machine_id: int | None = None, limit: Annotated[int, Query(ge=1, le=500)] = 50,
               offset: Annotated[int, Query(ge=0)] = 0) -> dict[str, Any]:
        f = _serve_filters(player_id, session_id, status_, date_from, date_to, top, bottom,
                           angle_deg, spin_type, machine_id, user)
        items, total = store.list_serves(conn, f, limit, offset)
        for it in items:
            it["result"] = store.result_summary(conn, it["id"])
        return {"items": items, "total": total, "limit": limit, "offset": offset}

    @app.get("/api/serves/export.csv", tags=["serves"], response_class=Response)
    def export_csv(conn: Db, user: User, player_id: int | None = None,
                   session_id: int | None = None,
                   status_: Annotated[Status | None, Query(alias="status")] = None,
                   date_from: dt.date | None = None, date_to: dt.date | None = None,
                   top: float | None = None, bottom: float | None = None,
                   angle_deg: float | None = None, spin_type: SpinType | None = None,
                   machine_id: int | None = None) -> Response:
        """One row per serve, pre- and post-bounce columns, units in the header."""
        f = _serve_filters(player_id, session_id, status_, date_from, date_to, top, bottom,
                           angle_deg, spin_type, machine_id, user)
        items, _ = store.list_serves(conn, f, 1_000_000, 0)
        names = {r["id"]: r["name"] for r in conn.execute("SELECT id, name FROM players")}
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(CSV_HEADER)
        for s in items:
            res = store.result_summary(conn, s["id"])
            w.writerow(csv_row(s, res, names.get(s["player_id"], "")))
        return Response(buf.getvalue(), media_type="text/csv; charset=utf-8", headers={
            "Content-Disposition": 'attachment; filename="spinscope-serves.csv"'})

    def _serve_for(conn: sqlite3.Connection, serve_id: int, user: auth.User) -> dict[str, Any]:
        s = store.serve_with_result(conn, serve_id)
        if not user.is_coach and s["player_id"] != user.player_id:
            raise HTTPException(403, "players see their own serves only")
        return s

    @app.get("/api/serves/{serve_id}", tags=["serves"])
    def get_serve(serve_id: int, conn: Db, user: User) -> dict[str, Any]:
        return _serve_for(conn, serve_id, user)

    def _not_busy(conn: sqlite3.Connection, serve_id: int) -> dict[str, Any]:
        s = store.get(conn, "serves", serve_id, "serve")
        job = store.running_job(conn, serve_id)
        if job is not None:
            raise HTTPException(409, f"serve {serve_id} is being processed (job {job}); "
                                     f"wait for it to finish, then delete")
        return s

    def _inside_sessions(path_text: str | None) -> Path | None:
        if not path_text:
            return None
        p = Path(path_text).resolve()
        root = settings.sessions_dir.resolve()
        return p if p.is_relative_to(root) and p != root else None

    @app.delete("/api/serves/{serve_id}", tags=["serves"],
                responses={404: {"description": "no such serve"},
                           409: {"description": "the serve is being processed"}})
    def delete_serve(serve_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
        """Delete a serve: its recording, its result and its row (coach only)."""
        s = _not_busy(conn, serve_id)
        folder = _inside_sessions(s["capture_dir"])
        freed = storage.disk_bytes(folder) if folder is not None else 0
        store.delete_serve(conn, serve_id)
        if folder is not None:
            shutil.rmtree(folder, ignore_errors=True)
        return {"deleted": serve_id, "freed_bytes": freed}

    @app.delete("/api/serves/{serve_id}/recording", tags=["serves"],
                responses={404: {"description": "no such serve"},
                           409: {"description": "the serve is being processed"}})
    def delete_recording(serve_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
        """Delete a serve's frames (coach only), keeping its result and its row; the
        serve can no longer be re-analysed."""
        s = _not_busy(conn, serve_id)
        folder = _inside_sessions(s["capture_dir"])
        if folder is None or not folder.is_dir():
            return {"serve": serve_id, "freed_bytes": 0}
        keep = {"capture.json", "rig.json", "result.json"}
        before = storage.disk_bytes(folder)
        for p in folder.iterdir():
            if p.name in keep:
                continue
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
        after = storage.disk_bytes(folder)
        store.update(conn, "serves", serve_id, {"disk_bytes": after, "updated_at": now()})
        return {"serve": serve_id, "freed_bytes": before - after}

    @app.get("/api/serves/{serve_id}/result.json", tags=["serves"])
    def get_result(serve_id: int, conn: Db, user: User) -> FileResponse:
        s = _serve_for(conn, serve_id, user)
        path = Path(s["capture_dir"] or "") / "result.json"
        if s["result"] is None or not path.is_file():
            raise HTTPException(404, f"serve {serve_id} has no result yet (status {s['status']})")
        return FileResponse(path, media_type="application/json",
                            filename=f"serve-{serve_id}-result.json")

    # -- jobs --------------------------------------------------------------------------

    @app.get("/api/jobs", tags=["jobs"])
    def jobs(conn: Db, _c: Coach,
             status_: Annotated[JobStatus | None, Query(alias="status")] = None,
             limit: Annotated[int, Query(ge=1, le=500)] = 50) -> list[dict[str, Any]]:
        sql = "SELECT id FROM jobs" + (" WHERE status = ?" if status_ else "") + \
            " ORDER BY id DESC LIMIT ?"
        ids = [r[0] for r in conn.execute(sql, (status_, limit) if status_ else (limit,))]
        q = queue(conn)
        return [q.get(i).to_dict() for i in ids]  # type: ignore[union-attr]

    def _job_for(conn: sqlite3.Connection, job_id: int, user: auth.User) -> dict[str, Any]:
        job = queue(conn).get(job_id)
        if job is None:
            raise store.NotFound("job", job_id)
        _serve_for(conn, job.serve_id, user)
        return job.to_dict()

    @app.get("/api/jobs/{job_id}", tags=["jobs"])
    def get_job(job_id: int, conn: Db, user: User) -> dict[str, Any]:
        return _job_for(conn, job_id, user)

    @app.post("/api/jobs/{job_id}/retry", tags=["jobs"])
    def retry_job(job_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
        job = queue(conn).get(job_id)
        if job is None:
            raise store.NotFound("job", job_id)
        if not queue(conn).retry(job_id):
            raise HTTPException(409, f"job {job_id} is {job.status}; only failed jobs retry")
        store.update(conn, "serves", job.serve_id, {"status": "queued", "error": None,
                                                    "updated_at": now()})
        return _job_for(conn, job_id, _c)

    @app.get("/api/jobs/{job_id}/events", tags=["jobs"])
    async def job_events(job_id: int, conn: Db, user: User) -> StreamingResponse:
        """Server-sent events: ``progress`` on every change, then ``end``."""
        _job_for(conn, job_id, user)

        async def gen() -> AsyncIterator[str]:
            c = connect(settings.db_path)
            last = None
            try:
                while True:
                    job = queue(c).get(job_id)
                    if job is None:
                        return
                    d = job.to_dict()
                    key = (d["status"], d["stage"], d["done"], d["total"], d["attempts"])
                    if key != last:
                        last = key
                        yield f"event: progress\ndata: {json.dumps(d)}\n\n"
                    if d["status"] in ("done", "failed"):
                        yield f"event: end\ndata: {json.dumps(d)}\n\n"
                        return
                    await asyncio.sleep(0.3)
            finally:
                c.close()

        return StreamingResponse(gen(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache"})

    # -- calibration curves ---------------------------------------------------------------

    def _machine_samples(conn: sqlite3.Connection, machine_id: int) -> list[Sample]:
        m = store.get(conn, "machines", machine_id, "machine")
        if m["reference"]:
            return thesis_samples()
        rows = conn.execute(
            "SELECT s.top, s.bottom, s.angle_deg, g.phase, g.spin_rps FROM serves s "
            "JOIN practice_sessions ps ON ps.id = s.session_id JOIN segments g "
            "ON g.serve_id = s.id WHERE ps.machine_id = ? AND g.spin_rps IS NOT NULL "
            "AND g.confident = 1 AND s.top IS NOT NULL", (machine_id,)).fetchall()
        return [Sample(r["top"], r["bottom"], r["angle_deg"] or 0.0,
                       "pre" if r["phase"] == "pre_bounce" else "post", r["spin_rps"])
                for r in rows]

    @app.get("/api/curves", tags=["curves"])
    def curves(conn: Db, _u: User, machine_id: int, phase: Literal["pre", "post"] = "pre",
               angle_deg: float | None = None) -> dict[str, Any]:
        """Spin against the wheel settings for a machine (confident serves only)."""
        sel = select_samples(_machine_samples(conn, machine_id), phase, angle_deg)
        out: dict[str, Any] = {"machine_id": machine_id, "phase": phase,
                               "angle_deg": angle_deg, "n": len(sel),
                               "points": [{"top": s.top, "bottom": s.bottom, "diff": s.diff,
                                           "angle_deg": s.angle_deg, "rps": s.rps}
                                          for s in sel]}
        for name, fit in (("quadratic", fit_quadratic), ("joint", fit_joint)):
            try:
                out[name] = fit(sel).to_dict()
            except CurveError as exc:
                out[name] = {"error": str(exc)}
        return out

    @app.post("/api/curves/plan", tags=["curves"])
    def plan_settings(body: PlanIn, conn: Db, _u: User) -> dict[str, Any]:
        """Settings that give a wanted spin type and rate, best first."""
        sel = select_samples(_machine_samples(conn, body.machine_id), body.phase,
                             body.angle_deg)
        try:
            fit = fit_joint(sel) if body.model == "joint" else fit_quadratic(sel)
            plans = plan(fit, body.spin_type, body.rps, body.k)
        except CurveError as exc:
            raise HTTPException(409, f"cannot plan for machine {body.machine_id}: {exc}") from exc
        return {"fit": fit.to_dict(), "plans": [p.to_dict() for p in plans]}

    # -- machine limits, rig set-up --------------------------------------------------------

    @app.get("/api/machine/limits", tags=["machines"])
    def machine_limits(_u: User) -> dict[str, Any]:
        """What the serve machine accepts (the dashboard checks as the user types)."""
        from spinscope.machine import ANGLE_MAX_DEG, LEVEL_LIMITS, LEVEL_MAX, LEVEL_MIN

        return {"level_min": LEVEL_MIN, "level_max": LEVEL_MAX, "angle_max_deg": ANGLE_MAX_DEG,
                "limits": {k: {"top_max": t, "bottom_max": b}
                           for k, (t, b) in LEVEL_LIMITS.items()}}

    def _frame(conn: Any, serve_id: int, view: str, user: Any, index: int | None) -> Any:
        """A full frame of a serve as a BGR array (404 when none is kept)."""
        import cv2

        s = _serve_for(conn, serve_id, user)
        cap_dir = Path(s["capture_dir"] or "")
        img = None
        full = sorted((cap_dir / "review" / "full" / view).glob("*.png"))
        if index is None and full:
            img = cv2.imread(str(full[0]))
        else:
            try:
                img = open_capture(cap_dir, confine=[cap_dir]).stream(view).read(index or 0)
            except (CaptureError, RigError, IndexError, ValueError) as exc:
                if full:
                    img = cv2.imread(str(full[0]))
                else:
                    raise HTTPException(404, f"serve {serve_id} keeps no full frames: {exc}"
                                        ) from exc
        if img is None:
            raise HTTPException(404, f"serve {serve_id}: the kept frame cannot be read")
        return img

    @app.get("/api/serves/{serve_id}/frame/{view}.png", tags=["rigs"],
             response_class=Response)
    def serve_frame(serve_id: int, view: Literal["left", "right"], conn: Db, user: User,
                    index: int | None = None) -> Response:
        """A full frame of a serve (for clicking table corners, or review)."""
        import cv2

        img = _frame(conn, serve_id, view, user, index)
        _ok, png = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
        return Response(png.tobytes(), media_type="image/png")

    @app.get("/api/rigs/{rig_id}/check", tags=["rigs"])
    def rig_check(rig_id: int, conn: Db, _u: User,
                  fps: Annotated[float, Query(gt=0, le=100000)] = 226.0,
                  exposure_ms: Annotated[float, Query(gt=0, le=1000)] = 1.0) -> dict[str, Any]:
        """The rig check: ball size, depth error, table in view, fastest spin at the
        exposure, aliasing rates, table size and the calibration's report, with advice."""
        from spinscope.calibrate.check import check_rig

        rig = rig_from_dict(json.loads(store.get(conn, "rigs", rig_id, "rig")["rig_json"]))
        try:
            return check_rig(rig, fps, exposure_ms / 1000.0).to_dict()
        except ValueError as exc:
            raise _field_error("exposure_ms", str(exc), "query") from exc

    @app.post("/api/rigs/{rig_id}/corners/propose", tags=["rigs"])
    async def rig_corners_propose(rig_id: int, body: ProposeIn, conn: Db,
                                  user: User) -> dict[str, Any]:
        """Table corners proposed from a serve's left and right frames, for the user to
        confirm or drag before the world frame is fitted (``POST .../corners``)."""
        from spinscope.calibrate.table import CornerProposalError, propose_corners

        rig = rig_from_dict(json.loads(store.get(conn, "rigs", rig_id, "rig")["rig_json"]))
        left = _frame(conn, body.serve_id, "left", user, body.index)
        right = _frame(conn, body.serve_id, "right", user, body.index)
        try:
            prop = await run_in_threadpool(propose_corners, rig, left, right)
        except CornerProposalError as exc:
            raise HTTPException(422, f"no table corners found: {exc}; click them instead"
                                ) from exc
        return prop.to_dict()

    @app.post("/api/rigs/{rig_id}/corners", tags=["rigs"], status_code=201)
    def rig_corners(rig_id: int, body: CornersIn, conn: Db, _c: Coach) -> dict[str, Any]:
        """World frame from the four clicked table corners: a new version of the rig."""
        from spinscope.rig import rig_to_dict, with_world_from_left, world_from_corners

        row = store.get(conn, "rigs", rig_id, "rig")
        rig = rig_from_dict(json.loads(row["rig_json"]))
        try:
            fit = world_from_corners(rig, body.left, body.right)
        except RigError as exc:
            raise _field_error("left", str(exc)) from exc
        obj = rig_to_dict(with_world_from_left(rig, fit.world_from_left))
        obj["table_corners_px"] = {"left": body.left, "right": body.right}
        new = store.add_rig(conn, row["name"], obj)
        return {"rig": {k: v for k, v in new.items() if k != "rig_json"},
                "residual_mm": [round(float(r), 2) for r in fit.residual_mm],
                "rms_mm": round(fit.rms_mm, 2),
                "reprojection_px": [round(float(r), 2) for r in fit.reprojection_px],
                "table_scale": round(fit.scale, 5),
                "warnings": rig_warnings(rig_from_dict(obj))}

    @app.post("/api/rigs/calibrate", tags=["rigs"], status_code=201,
              openapi_extra={"requestBody": {"content": {"application/zip": {
                  "schema": {"type": "string", "format": "binary"}}}, "required": True}})
    async def rig_calibrate(request: Request, conn: Db, _c: Coach, name: str,
                            board: str = "9x6", square_mm: float = 25.0,
                            force: bool = False) -> dict[str, Any]:
        """Stereo calibration from a zip of board pairs (``left/`` and ``right/``).

        ``board`` is a chessboard's inner corners (``9x6``, with ``square_mm``) or
        ``charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT``. A rig that fails its checks
        (stereo or epipolar RMS over 1 px) is refused with the report, unless
        ``force``: then it is stored with the warning in it.
        """
        from spinscope.calibrate import CalibrationError, calibrate_folders, parse_board
        from spinscope.rig import rig_to_dict

        try:
            spec = parse_board(board, square_mm)
        except (CalibrationError, ValueError) as exc:
            raise _field_error("board", str(exc), "query") from exc
        body = await request.body()
        if len(body) > settings.max_upload_mb * 1024 * 1024:
            raise HTTPException(413, f"upload larger than {settings.max_upload_mb} MB")
        (settings.data / "tmp").mkdir(exist_ok=True)
        with tempfile.TemporaryDirectory(dir=settings.data / "tmp") as tmp:
            z = Path(tmp) / "boards.zip"
            z.write_bytes(body)
            root = _safe_extract_dir(z, Path(tmp) / "x", settings.max_upload_mb * 4 << 20)
            left = next((p for p in root.rglob("left") if p.is_dir()), None)
            right = next((p for p in root.rglob("right") if p.is_dir()), None)
            if left is None or right is None:
                raise HTTPException(400, "the zip needs a left/ and a right/ folder of "
                                         "board images, paired by file name")
            try:
                rep = await run_in_threadpool(calibrate_folders, left, right, spec, None,
                                              None, force)
            except CalibrationError as exc:
                raise HTTPException(400, str(exc)) from exc
        row = store.add_rig(conn, name, rig_to_dict(rep.rig))
        return {"rig": {k: v for k, v in row.items() if k != "rig_json"},
                **rep.to_dict(), "summary": rep.summary()}

    # -- 3D views (viser, proxied) ---------------------------------------------------------

    def get_viewer() -> Any:
        if app.state.viewer is None:
            from .viewer import Viewer

            app.state.viewer = Viewer(settings.viewer_port)
        return app.state.viewer

    def view_open(token: str, cookie: str | None, conn: sqlite3.Connection) -> Any:
        """The view, when this browser may open it: its credential cookie, and the
        login it was made with still live (logout closes it) and not idle."""
        v = get_viewer().view(token)
        if v is None or not cookie or not secrets.compare_digest(cookie, v.credential):
            return None
        row = conn.execute("SELECT user_id FROM tokens WHERE token_hash = ? AND expires_at > ?",
                           (v.login_hash, now())).fetchone()
        if row is None or row["user_id"] != v.user_id or v.idle():
            return None
        v.last_used = time.time()
        return v

    def origin_allowed(headers: Any) -> bool:
        origin = headers.get("origin")
        if origin is None:
            return True  # not a browser: the credential cookie still has to match
        host = headers.get("host", "")
        own = {f"http://{host}", f"https://{host}"}
        return origin in own or origin in settings.cors_origins

    @app.post("/api/views", tags=["views"], status_code=201)
    def new_view(request: Request, user: User) -> JSONResponse:
        """A 3D view of one's own: embed ``url`` in a frame, then PUT serves into it.

        The answer sets the view's credential as an HttpOnly, SameSite=Strict
        cookie on the view's path; the page and its websocket need it and the
        login it was made with (logging out closes the view, as do 10 idle
        minutes)."""
        v = get_viewer().new_view(user.id, auth.token_hash(request_token(request)))
        resp = JSONResponse({"token": v.token, "url": f"/viser/v/{v.token}/"},
                            status_code=201)
        resp.set_cookie("spinscope_view", v.credential, path=f"/viser/v/{v.token}",
                        httponly=True, samesite="strict", max_age=int(settings.token_hours
                                                                      * 3600))
        return resp

    @app.put("/api/views/{token}", tags=["views"])
    def set_view(token: str, body: ViewIn, conn: Db, user: User) -> dict[str, Any]:
        v = get_viewer().view(token)
        if v is None or v.user_id != user.id:
            raise HTTPException(404, f"view {token} does not exist (create one: POST /api/views)")
        serves = []
        for sid in body.serve_ids:
            s = _serve_for(conn, sid, user)
            path = Path(s["capture_dir"] or "") / "result.json"
            if s["result"] is None or not path.is_file():
                raise _field_error("serve_ids", f"serve {sid} has no result yet")
            rig = None
            if s["rig_id"] is not None:
                rig = json.loads(store.get(conn, "rigs", s["rig_id"], "rig")["rig_json"])
            serves.append({"id": sid, "result": json.loads(path.read_text()), "rig": rig})
        get_viewer().show(token, serves)
        return {"token": token, "serve_ids": body.serve_ids, "clients": len(v.clients)}

    @app.get("/viser/v/{token}/", include_in_schema=False)
    def viser_page(token: str, request: Request, conn: Db) -> FileResponse:
        if view_open(token, request.cookies.get("spinscope_view"), conn) is None:
            raise HTTPException(404, "no such view for this login (open the serve again)")
        import viser

        return FileResponse(Path(viser.__file__).parent / "client" / "build" / "index.html")

    @app.websocket("/viser/v/{token}")
    async def viser_socket(ws: WebSocket, token: str) -> None:
        """Relay a view's websocket to the loopback viser server."""
        import websockets

        viewer = get_viewer()
        if not origin_allowed(ws.headers):
            await ws.close(code=4403)
            return
        conn = connect(settings.db_path)
        try:
            v = view_open(token, ws.cookies.get("spinscope_view"), conn)
        finally:
            conn.close()
        if v is None:
            await ws.close(code=4404)
            return
        proto = ws.headers.get("sec-websocket-protocol")
        protos = [p.strip() for p in proto.split(",")] if proto else None
        async with websockets.connect(f"ws://127.0.0.1:{viewer.port}/{v.upstream}",
                                      subprotocols=protos,  # type: ignore[arg-type]
                                      max_size=None, compression=None) as up:
            await ws.accept(subprotocol=up.subprotocol)

            async def down() -> None:
                async for m in up:
                    if isinstance(m, bytes):
                        await ws.send_bytes(m)
                    else:
                        await ws.send_text(m)

            async def upward() -> None:
                while True:
                    msg = await ws.receive()
                    v.last_used = time.time()
                    if msg["type"] == "websocket.disconnect":
                        return
                    if msg.get("bytes") is not None:
                        await up.send(msg["bytes"])
                    elif msg.get("text") is not None:
                        await up.send(msg["text"])

            tasks = [asyncio.create_task(down()), asyncio.create_task(upward())]
            _done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in pending:
                t.cancel()

    # -- storage -----------------------------------------------------------------------------

    @app.get("/api/storage", tags=["service"])
    def storage_use(conn: Db, _c: Coach) -> dict[str, Any]:
        per = [dict(r) for r in conn.execute(
            "SELECT session_id, COUNT(*) AS serves, COALESCE(SUM(disk_bytes), 0) AS disk_bytes "
            "FROM serves GROUP BY session_id ORDER BY session_id")]
        return {**storage.disk_status(settings), "sessions": per}

    mount_frontend(app)
    return app


def mount_frontend(app: FastAPI) -> None:
    """The dashboard (static files) at ``/`` and its charting library at ``/vendor``."""
    from fastapi.staticfiles import StaticFiles

    vendor = FRONTEND / "node_modules" / "chart.js" / "dist"
    if vendor.is_dir():
        app.mount("/vendor/chart.js", StaticFiles(directory=vendor), name="vendor-chartjs")
    if (FRONTEND / "src" / "index.html").is_file():
        app.mount("/", StaticFiles(directory=FRONTEND / "src", html=True), name="dashboard")


# ---------------------------------------------------------------------------
# CSV


SEG_COLS = [("spin (rps)", "spin_rps"), ("spin (rpm)", "rpm"), ("axis x", "axis_x"),
            ("axis y", "axis_y"), ("axis z", "axis_z"), ("spin type", "spin_type"),
            ("topspin (rps)", "topspin_rps"), ("sidespin (rps)", "sidespin_rps"),
            ("gyro (rps)", "gyro_rps"), ("axis clock", "clock"), ("speed (m/s)", "speed_mps"),
            ("spin ratio wr/v", "spin_ratio"), ("markers used", "markers_used"),
            ("residual (deg)", "residual_deg"), ("confident", "confident"), ("flags", "flags"),
            ("method", "method")]
CSV_HEADER = ["serve id", "time (UTC)", "session id", "player", "top level", "bottom level",
              "angle (deg)", "label", "status",
              *[f"{ph} {name}" for ph in ("pre", "post") for name, _ in SEG_COLS],
              "bounce x (m)", "bounce y (m)", "bounce frame", "warnings"]


#: a text cell starting with one of these is a formula to a spreadsheet (OWASP's
#: CSV-injection rule); it goes out with a leading apostrophe, which spreadsheets
#: show as text
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(v: Any) -> Any:
    """A value as a CSV cell: text that a spreadsheet would run is neutralised;
    numbers stay numbers (a negative axis component is not a formula)."""
    if isinstance(v, str) and v.startswith(FORMULA_STARTS):
        return "'" + v
    return v


def csv_row(s: dict[str, Any], res: dict[str, Any] | None, player: str) -> list[Any]:
    return [csv_cell(v) for v in _csv_values(s, res, player)]


def _csv_values(s: dict[str, Any], res: dict[str, Any] | None, player: str) -> list[Any]:
    row: list[Any] = [s["id"], datetime.fromtimestamp(s["created_at"], UTC).isoformat(
        timespec="seconds"), s["session_id"], player, s["top"], s["bottom"], s["angle_deg"],
        s["label"], s["status"]]
    segs = (res or {}).get("segments", {})
    for ph in ("pre_bounce", "post_bounce"):
        seg = segs.get(ph) or {}
        for _name, key in SEG_COLS:
            if key.startswith("axis_"):
                ax = seg.get("axis")
                v = ax["xyz".index(key[-1])] if ax else None
            else:
                v = seg.get(key)
            if isinstance(v, list):
                v = ";".join(v)
            if isinstance(v, float):
                v = round(v, 4)
            row.append("" if v is None else v)
    b = (res or {}).get("bounce")
    row += [round(b["xyz"][0], 4) if b else "", round(b["xyz"][1], 4) if b else "",
            b["frame"] if b else "", " | ".join((res or {}).get("warnings", []))]
    return row


def _safe_extract(zpath: Path, dest: Path, max_bytes: int) -> Path:
    """Extract a capture zip; returns the folder holding capture.json."""
    _safe_extract_dir(zpath, dest, max_bytes)
    if (dest / "capture.json").is_file():
        return dest
    subs = [p for p in dest.iterdir() if p.is_dir() and (p / "capture.json").is_file()]
    if len(subs) == 1:
        return subs[0]
    raise HTTPException(400, "the zip holds no capture.json (at its root or in one folder): "
                             "zip the capture folder itself")


def _safe_extract_dir(zpath: Path, dest: Path, max_bytes: int) -> Path:
    """Extract a zip, refusing anything that could escape ``dest``."""
    try:
        zf = zipfile.ZipFile(zpath)
    except zipfile.BadZipFile as exc:
        raise HTTPException(400, "the upload is not a zip file") from exc
    with zf:
        total = 0
        for info in zf.infolist():
            name = info.filename
            parts = Path(name).parts
            if name.startswith(("/", "\\")) or ".." in parts or (parts and ":" in parts[0]):
                raise HTTPException(400, f"zip entry {name!r} points outside the capture; "
                                         f"nothing was written")
            if (info.external_attr >> 16) & 0o170000 == 0o120000:
                raise HTTPException(400, f"zip entry {name!r} is a symbolic link; not accepted")
            total += info.file_size
            if total > max_bytes:
                raise HTTPException(413, "the zip unpacks to more than the upload limit allows")
        dest.mkdir(parents=True)
        try:
            zf.extractall(dest)
        except (zipfile.BadZipFile, zlib.error, EOFError, ValueError,
                NotImplementedError) as exc:
            shutil.rmtree(dest, ignore_errors=True)
            raise HTTPException(400, f"the zip is damaged ({exc}); nothing was kept") from exc
    return dest
