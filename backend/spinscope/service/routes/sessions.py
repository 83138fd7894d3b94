"""Practice sessions: a day's serves on one rig and machine."""

from __future__ import annotations

import datetime as dt
from typing import Any

from fastapi import APIRouter

from .. import store
from ..db import now
from ..deps import BODY, COACH, Coach, Db, answers
from ..schemas import SessionIn, SessionOut

router = APIRouter(tags=["sessions"])


@router.get("/api/sessions", response_model=list[SessionOut], responses=answers(*COACH))
def sessions(conn: Db, _c: Coach) -> list[dict[str, Any]]:
    """Every session, newest first, with its serve count and recorded bytes."""
    return store.list_sessions(conn)


def _session(conn: Db, session_id: int) -> dict[str, Any]:
    s = store.get(conn, "practice_sessions", session_id, "session")
    s["disk_bytes"] = store.session_disk_use(conn, session_id)
    s["serves"] = store.session_serve_count(conn, session_id)
    return s


@router.post("/api/sessions", status_code=201, response_model=SessionOut,
             responses=answers(*COACH, *BODY, 404))
def add_session(body: SessionIn, conn: Db, user: Coach) -> dict[str, Any]:
    if body.rig_id is not None:
        store.get(conn, "rigs", body.rig_id, "rig")
    if body.machine_id is not None:
        store.get(conn, "machines", body.machine_id, "machine")
    sid = store.insert(conn, "practice_sessions", {
        "date": (body.date or dt.date.today()).isoformat(),
        "coach": body.coach or user.username, "rig_id": body.rig_id,
        "machine_id": body.machine_id, "notes": body.notes, "created_at": now()})
    return _session(conn, sid)


@router.get("/api/sessions/{session_id}", response_model=SessionOut,
            responses=answers(*COACH, 404))
def get_session(session_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
    return _session(conn, session_id)
