"""Practice sessions: a day's serves on one rig and machine."""

from __future__ import annotations

import csv
import datetime as dt
import io
import json
from typing import Any

from fastapi import APIRouter, HTTPException
from fastapi.responses import Response

from spinscope.coaching.summary import SUMMARY_CSV_HEADER, session_summary, summary_rows

from .. import store
from ..cameras import LIVE_CAMERAS
from ..db import now, transaction
from ..deps import BODY, COACH, Coach, Conf, Db, answers, field_error
from ..export import csv_cell
from ..schemas import LiveIn, LiveOut, SessionIn, SessionOut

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
        "name": body.name, "date": (body.date or dt.date.today()).isoformat(),
        "coach": body.coach or user.username, "rig_id": body.rig_id,
        "machine_id": body.machine_id, "notes": body.notes, "created_at": now()})
    return _session(conn, sid)


@router.get("/api/sessions/{session_id}", response_model=SessionOut,
            responses=answers(*COACH, 404))
def get_session(session_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
    return _session(conn, session_id)


def _summary(conn: Db, session_id: int) -> dict[str, Any]:
    sess = _session(conn, session_id)
    serves, _total = store.list_serves(conn, {"session_id": session_id}, 100_000, 0)
    results = store.result_summaries(conn, [s["id"] for s in serves])
    for s in serves:
        s["result"] = results.get(s["id"])
    players = store.player_names(conn)
    return {"session": sess, **session_summary(serves, players)}


@router.get("/api/sessions/{session_id}/summary", response_model=dict[str, Any],
            responses=answers(*COACH, 404))
def get_summary(session_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
    """The session summed up per machine setting and per player: serves, the
    spin's mean ± SD (measured readings only), the axis's mean clock and
    spread, the consistency (CV %) and the share of readings in doubt."""
    return _summary(conn, session_id)


@router.get("/api/sessions/{session_id}/summary.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}}}, **answers(*COACH, 404)})
def summary_csv(session_id: int, conn: Db, _c: Coach) -> Response:
    """The summary's numbers as CSV: one row for the session, one per setting,
    one per player."""
    summ = _summary(conn, session_id)
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(SUMMARY_CSV_HEADER)
    for row in summary_rows(summ):
        w.writerow([csv_cell(v) for v in row])
    return Response(buf.getvalue(), media_type="text/csv; charset=utf-8", headers={
        "Content-Disposition": f'attachment; filename="spinscope-session-{session_id}.csv"'})


def _live_out(conn: Db, session_id: int) -> dict[str, Any]:
    row = store.latest_live(conn, session_id)
    out: dict[str, Any] = {"session_id": session_id, "status": "off",
                           **store.waiting_in_session(conn, session_id)}
    if row is None:
        return out
    out.update(status=row["status"], live_id=row["id"], settings=json.loads(row["payload"]),
               detected=row["detected"], dropped=row["dropped"],
               recording=bool(row["recording"]) and row["status"] == "running",
               frames_seen=row["frames_seen"], worker=row["worker"], error=row["error"],
               started_at=row["started_at"], stopped_at=row["stopped_at"])
    return out


@router.post("/api/sessions/{session_id}/live", status_code=202, response_model=LiveOut,
             responses=answers(*COACH, *BODY, 404, 409, 507))
def arm_live(session_id: int, body: LiveIn, conn: Db, settings: Conf, _c: Coach
             ) -> dict[str, Any]:
    """Arm the rig for this session (live session mode): from now on every ball
    the machine fires is found in the camera stream, recorded and measured,
    with no button per ball. One session at a time; 409 names the one armed."""
    from spinscope.machine import SettingsError, validate_settings

    from .serves import refuse_when_disk_low

    store.get(conn, "practice_sessions", session_id, "session")
    try:
        validate_settings(body.top, body.bottom, body.angle_deg)
    except SettingsError as exc:
        raise field_error(exc.field, str(exc)) from exc
    if body.player_id is not None:
        store.get(conn, "players", body.player_id, "player")
    if settings.camera not in LIVE_CAMERAS:
        raise HTTPException(409, f"live session mode needs a camera rig that runs on "
                                 f"(camera={' or '.join(LIVE_CAMERAS)}); this service has "
                                 f"camera={settings.camera}")
    refuse_when_disk_low(settings)
    with transaction(conn):
        active = store.active_live(conn)
        if active is not None:
            raise HTTPException(409, f"the rig is already armed for session "
                                     f"{active['session_id']} (live {active['id']}, "
                                     f"{active['status']}): disarm it first with DELETE "
                                     f"/api/sessions/{active['session_id']}/live")
        payload = body.model_dump(exclude={"player_id"})
        store.arm_live(conn, session_id, body.player_id, payload)
    return _live_out(conn, session_id)


@router.get("/api/sessions/{session_id}/live", response_model=LiveOut,
            responses=answers(*COACH, 404))
def get_live(session_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
    """The session's live mode: armed or not, serves found, one in flight now,
    and how many of the session's serves wait to be measured."""
    store.get(conn, "practice_sessions", session_id, "session")
    return _live_out(conn, session_id)


@router.delete("/api/sessions/{session_id}/live", response_model=LiveOut,
               responses=answers(*COACH, 404, 409))
def disarm_live(session_id: int, conn: Db, _c: Coach) -> dict[str, Any]:
    """Disarm: the stream stops within a second; serves already found are
    still measured."""
    store.get(conn, "practice_sessions", session_id, "session")
    row = store.latest_live(conn, session_id)
    if row is None or row["status"] not in store.LIVE_ACTIVE:
        raise HTTPException(409, f"session {session_id} is not armed")
    with transaction(conn):
        store.disarm_live(conn, row["id"])
    return _live_out(conn, session_id)
