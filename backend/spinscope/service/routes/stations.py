"""Capture stations: the computer beside a table's cameras records serves and
uploads them here; the central workers analyse them.

A coach registers a station and gets its key once (``POST /api/stations``);
the key can be replaced or revoked at any time. A station authenticates with
the ``X-Station-Key`` header, never with a user's login, and may only upload:
it cannot read anyone's serves.

An upload is resumable: the station announces it (its own id, size, SHA-256),
sends the bytes in chunks at the offset the server reports, and finishes it.
Announcing again, resending a chunk the server already has, or finishing
twice (a station that lost the answer) changes nothing: one recording makes
one serve. A finished upload is checked (size, SHA-256, a capture inside) and
queued for analysis like any upload, in the station's session of the day.
"""

from __future__ import annotations

import datetime as dt
import json
import secrets
import shutil
import tempfile
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request

from .. import store
from ..db import IntegrityError
from ..deps import (
    BODY,
    COACH,
    COMMON,
    Coach,
    Conf,
    Db,
    Station,
    answers,
    station_key_hash,
)
from ..schemas import (
    UPLOAD_ID,
    StationHelloOut,
    StationIn,
    StationKeyOut,
    StationOut,
    UploadIn,
    UploadOut,
)
from ..uploads import safe_extract
from .serves import queue_capture_folder, refuse_when_disk_low

router = APIRouter(tags=["stations"])

#: what a station's requests may answer besides COMMON: a bad or revoked key
STATION = (*COMMON, 401)
#: the largest chunk of an upload
MAX_CHUNK = 64 << 20


def _new_key() -> tuple[str, str, str]:
    key = "sst_" + secrets.token_urlsafe(32)
    return key, station_key_hash(key), key[:10]


@router.get("/api/stations", response_model=list[StationOut], responses=answers(*COACH))
def stations(conn: Db, _c: Coach) -> list[dict[str, Any]]:
    return store.list_stations(conn)


@router.post("/api/stations", status_code=201, response_model=StationKeyOut,
             responses=answers(*COACH, *BODY, 404, 409))
def add_station(body: StationIn, conn: Db, _c: Coach) -> dict[str, Any]:
    """Register a capture station; its key is in the answer, only this once."""
    key, digest, hint = _new_key()
    try:
        sid = store.add_station(conn, body.name, body.rig_id, body.notes, digest, hint)
    except IntegrityError as exc:
        raise HTTPException(409, f"a station named {body.name!r} exists") from exc
    return {"station": store.station(conn, sid), "key": key}


@router.post("/api/stations/{station_id}/key", response_model=StationKeyOut,
             responses=answers(*COACH, 404))
def new_station_key(station_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
    """Give the station a new key: the old one stops working at once."""
    key, digest, hint = _new_key()
    store.set_station_key(conn, station_id, digest, hint)
    return {"station": store.station(conn, station_id), "key": key}


@router.post("/api/stations/{station_id}/revoke", response_model=StationOut,
             responses=answers(*COACH, 404))
def revoke_station(station_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
    """Revoke the station's key (a stolen laptop): its requests get 401 from now
    on. Its serves stay. A new key (POST …/key) lets it in again."""
    store.set_station_key(conn, station_id, None, None)
    return store.station(conn, station_id)


# -- what a station calls ----------------------------------------------------------------


@router.get("/api/station", response_model=StationHelloOut,
            responses=answers(*STATION, 404))
def station_hello(conn: Db, st: Station, rig_id: Annotated[int | None, Query(ge=1)] = None
                  ) -> dict[str, Any]:
    """Who this station is, and the rig.json its cameras are calibrated as (its
    own rig, or ``rig_id``)."""
    rid = rig_id if rig_id is not None else st["rig_id"]
    rig = None
    if rid is not None:
        rig = json.loads(store.get(conn, "rigs", rid, "rig")["rig_json"])
    return {"station": store.station(conn, st["id"]), "rig": rig, "rig_id": rid,
            "max_chunk_bytes": MAX_CHUNK, "server_time": dt.datetime.now(dt.UTC).timestamp()}


def _part(settings: Any, st: dict[str, Any], upload_id: str) -> Path:
    folder = settings.data / "uploads" / f"station-{st['id']:05d}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder / f"{upload_id}.part"


def _upload_out(row: dict[str, Any], part: Path, job_id: int | None = None) -> dict[str, Any]:
    received = row["size"] if row["serve_id"] is not None else \
        (part.stat().st_size if part.exists() else 0)
    return {"upload_id": row["upload_id"], "session_id": row["session_id"], "size": row["size"],
            "received": received, "serve_id": row["serve_id"], "job_id": job_id}


@router.post("/api/station/uploads", response_model=UploadOut,
             responses=answers(*STATION, *BODY, 404, 409, 507))
def announce_upload(body: UploadIn, conn: Db, settings: Conf, st: Station) -> dict[str, Any]:
    """Announce a recording (or find the one announced before: its bytes received)."""
    old = store.upload_row(conn, st["id"], body.upload_id)
    if old is not None:
        if (old["size"], old["sha256"]) != (body.size, body.sha256):
            raise HTTPException(409, f"upload {body.upload_id} was announced with another "
                                     f"size or checksum: give a new recording a new id")
        return _upload_out(old, _part(settings, st, body.upload_id))
    if body.size > settings.max_upload_mb << 20:
        raise HTTPException(413, f"the recording ({body.size >> 20} MB) is larger than "
                                 f"max_upload_mb ({settings.max_upload_mb})")
    refuse_when_disk_low(settings)
    if body.session_id is not None:
        store.get(conn, "practice_sessions", body.session_id, "session")
        session_id = body.session_id
    else:
        when = dt.datetime.fromtimestamp(body.recorded_at or dt.datetime.now(dt.UTC).timestamp(),
                                         dt.UTC)
        session_id = store.station_session(conn, st, when.date().isoformat())
    row = store.add_upload(conn, st["id"], body.upload_id, session_id, body.size, body.sha256,
                           {"label": body.label, "recorded_at": body.recorded_at})
    return _upload_out(row, _part(settings, st, body.upload_id))


def _announced(conn: Any, st: dict[str, Any], upload_id: str) -> dict[str, Any]:
    import re

    if not re.fullmatch(UPLOAD_ID[1:-1], upload_id):
        raise HTTPException(422, "upload_id: 8–64 letters, digits, '-' or '_'")
    row = store.upload_row(conn, st["id"], upload_id)
    if row is None:
        raise HTTPException(404, f"upload {upload_id} was not announced: POST "
                                 f"/api/station/uploads first")
    return row


@router.get("/api/station/uploads/{upload_id}", response_model=UploadOut,
            responses=answers(*STATION, 404))
def upload_state(upload_id: str, conn: Db, settings: Conf, st: Station) -> dict[str, Any]:
    """How much of an upload the server holds (where to resume)."""
    row = _announced(conn, st, upload_id)
    return _upload_out(row, _part(settings, st, upload_id))


@router.put("/api/station/uploads/{upload_id}", response_model=UploadOut,
            responses=answers(*STATION, *BODY, 404, 409, 507),
            openapi_extra={"requestBody": {"content": {"application/octet-stream": {
                "schema": {"type": "string", "format": "binary"}}}, "required": True}})
async def upload_chunk(upload_id: str, request: Request, conn: Db, settings: Conf, st: Station,
                       offset: Annotated[int, Query(ge=0)]) -> dict[str, Any]:
    """The bytes from ``offset`` on (at most 64 MB a request). An offset other
    than the server's is refused (409) with the offset to resume from."""
    row = _announced(conn, st, upload_id)
    part = _part(settings, st, upload_id)
    have = part.stat().st_size if part.exists() else 0
    if row["serve_id"] is not None:
        return _upload_out(row, part)
    if offset != have:
        raise HTTPException(409, f"the server holds {have} bytes of upload {upload_id}: send "
                                 f"from offset {have}")
    tmp = part.with_suffix(".chunk")
    size = 0
    with tmp.open("wb") as fh:
        async for chunk in request.stream():
            size += len(chunk)
            if size > MAX_CHUNK or have + size > row["size"]:
                tmp.unlink(missing_ok=True)
                raise HTTPException(413, f"a chunk may be at most {MAX_CHUNK >> 20} MB and "
                                         f"may not pass the announced size ({row['size']})")
            fh.write(chunk)
    # Appended only once the whole chunk arrived: a cut connection leaves no half chunk.
    with part.open("ab") as out, tmp.open("rb") as src:
        shutil.copyfileobj(src, out)
    tmp.unlink(missing_ok=True)
    return _upload_out(row, part)


class _Taken(Exception):
    pass


@router.post("/api/station/uploads/{upload_id}/finish", status_code=202,
             response_model=UploadOut, responses=answers(*STATION, *BODY, 404, 409, 507))
def finish_upload(upload_id: str, conn: Db, settings: Conf, st: Station) -> dict[str, Any]:
    """Check the whole recording and queue its analysis; finishing again answers
    the same serve."""
    import hashlib

    row = _announced(conn, st, upload_id)
    part = _part(settings, st, upload_id)
    if row["serve_id"] is not None:
        return _upload_out(row, part, store.running_job(conn, row["serve_id"]))
    have = part.stat().st_size if part.exists() else 0
    if have != row["size"]:
        raise HTTPException(409, f"the server holds {have} of {row['size']} bytes: send from "
                                 f"offset {have}, then finish")
    with part.open("rb") as fh:
        digest = hashlib.file_digest(fh, "sha256")
    if digest.hexdigest() != row["sha256"]:
        part.unlink()
        raise HTTPException(409, "the recording's SHA-256 does not match the one announced; "
                                 "the bytes were dropped: send it again from offset 0")
    meta = json.loads(row["meta"] or "{}")
    tmp_root = settings.data / "tmp"
    tmp_root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=tmp_root) as tmp:
        folder = safe_extract(part, Path(tmp) / "x", settings.max_upload_mb << 22)

        def claim(c: Any, serve_id: int) -> None:
            if not store.claim_upload(c, st["id"], upload_id, serve_id):
                raise _Taken  # another request finished it first: roll this serve back

        try:
            queued = queue_capture_folder(conn, settings, folder, row["session_id"], None,
                                          meta.get("label", ""), f"station:{st['name']}",
                                          True, station_id=st["id"], in_transaction=claim)
        except _Taken:
            row = store.upload_row(conn, st["id"], upload_id) or row
            return _upload_out(row, part, store.running_job(conn, row["serve_id"]))
    part.unlink(missing_ok=True)
    row = store.upload_row(conn, st["id"], upload_id) or row
    return _upload_out(row, part, queued["job"]["id"])

