"""Reading and writing the service's records (players, sessions, rigs, serves, results).

Plain functions over a connection; writes run in one transaction each. A
result is stored with its derived coaching values (spin type, components,
clock-face tilt, RPM, spin ratio) computed by :mod:`spinscope.derived` — the
one place they are computed.
"""

from __future__ import annotations

import hashlib
import json
import math
import sqlite3
from pathlib import Path
from typing import Any

import numpy as np

from spinscope.coaching import confidence
from spinscope.derived import breakdown
from spinscope.rig import rig_from_dict, rig_to_dict

from .db import IntegrityError, now, schema_version, transaction

PHASES = ("pre_bounce", "post_bounce")


class NotFound(LookupError):
    def __init__(self, what: str, ident: object):
        super().__init__(f"{what} {ident} does not exist")
        self.what = what


def row_dict(row: sqlite3.Row | None) -> dict[str, Any] | None:
    return dict(row) if row is not None else None


def get(conn: sqlite3.Connection, table: str, ident: int, what: str) -> dict[str, Any]:
    row = conn.execute(f"SELECT * FROM {table} WHERE id = ?", (ident,)).fetchone()
    if row is None:
        raise NotFound(what, ident)
    return dict(row)


def insert(conn: sqlite3.Connection, table: str, values: dict[str, Any]) -> int:
    cols = ", ".join(values)
    marks = ", ".join("?" for _ in values)
    with transaction(conn):
        cur = conn.execute(f"INSERT INTO {table} ({cols}) VALUES ({marks})",
                           tuple(values.values()))
    return int(cur.lastrowid or 0)


def update(conn: sqlite3.Connection, table: str, ident: int, values: dict[str, Any]) -> None:
    if not values:
        return
    sets = ", ".join(f"{k} = ?" for k in values)
    with transaction(conn):
        cur = conn.execute(f"UPDATE {table} SET {sets} WHERE id = ?",
                           (*values.values(), ident))
    if cur.rowcount == 0:
        raise NotFound(table.rstrip("s"), ident)


# -- rigs --------------------------------------------------------------------


def add_rig(conn: sqlite3.Connection, name: str, rig_obj: dict[str, Any]) -> dict[str, Any]:
    """Store a rig.json version (validated); an identical one is not duplicated."""
    rig = rig_from_dict(rig_obj)  # raises RigError naming the field
    text = json.dumps(rig_to_dict(rig), sort_keys=True)
    sha = hashlib.sha256(text.encode()).hexdigest()
    with transaction(conn):
        row = conn.execute("SELECT * FROM rigs WHERE name = ? AND sha256 = ?",
                           (name, sha)).fetchone()
        if row is not None:
            return dict(row)
        version = int(conn.execute("SELECT COALESCE(MAX(version), 0) + 1 FROM rigs "
                                   "WHERE name = ?", (name,)).fetchone()[0])
        cur = conn.execute("INSERT INTO rigs (name, version, rig_json, sha256, created_at) "
                           "VALUES (?, ?, ?, ?, ?)", (name, version, text, sha, now()))
    return get(conn, "rigs", int(cur.lastrowid or 0), "rig")


# -- machines ------------------------------------------------------------------

REFERENCE_MACHINE = "thesis OK-787 (reference)"


def ensure_reference_machine(conn: sqlite3.Connection) -> int:
    row = conn.execute("SELECT id FROM machines WHERE reference = 1").fetchone()
    if row:
        return int(row["id"])
    try:
        return insert(conn, "machines", {
            "name": REFERENCE_MACHINE, "reference": 1, "created_at": now(),
            "notes": "the 30 settings the thesis measured (its reference curves)"})
    except IntegrityError:
        return int(conn.execute("SELECT id FROM machines WHERE reference = 1").fetchone()[0])


# -- results -------------------------------------------------------------------


def _direction(result: dict[str, Any], frames: list[int] | None) -> np.ndarray | None:
    traj = [p for p in result.get("trajectory", [])
            if frames is None or frames[0] <= p["frame"] <= frames[1]]
    if len(traj) < 2:
        return None
    d = np.asarray(traj[-1]["xyz"], float) - np.asarray(traj[0]["xyz"], float)
    return d if np.linalg.norm(d) > 1e-6 else None


def segment_rows(result: dict[str, Any], radius_m: float = 0.020) -> list[dict[str, Any]]:
    """One row per segment of a result.json with the derived coaching values."""
    rows = []
    for seg in result.get("segments", []):
        if seg.get("phase") not in PHASES:
            continue
        row: dict[str, Any] = {
            "phase": seg["phase"], "spin_rps": seg.get("spin_rps"),
            "speed_mps": seg.get("speed_mps"), "markers_used": seg.get("markers_used"),
            "residual_deg": seg.get("residual_deg"),
            "confident": int(bool(seg.get("confident", seg.get("spin_rps") is not None))),
            "flags": ",".join(seg.get("flags", [])),
            "method": seg.get("method", "markers"),
            "reading": seg.get("reading"), "uncertainty_rps": seg.get("uncertainty_rps"),
        }
        axis, rps = seg.get("axis"), seg.get("spin_rps")
        if axis is not None and rps is not None:
            row.update(rpm=60.0 * rps, axis_x=axis[0], axis_y=axis[1], axis_z=axis[2])
            direction = _direction(result, seg.get("frames"))
            if direction is not None:
                try:
                    b = breakdown(np.asarray(axis) * rps, direction, seg.get("speed_mps"),
                                  radius_m)
                    row.update(spin_type=b.spin_type, topspin_rps=b.topspin_rps,
                               sidespin_rps=b.sidespin_rps, gyro_rps=b.gyro_rps,
                               clock=b.clock, clock_deg=b.clock_deg, spin_ratio=b.spin_ratio)
                except ValueError:
                    pass
        rows.append(row)
    return rows


def store_result(conn: sqlite3.Connection, serve_id: int, result: dict[str, Any],
                 result_path: Path) -> None:
    """Insert a serve's result and segments (inside the caller's transaction)."""
    skew = result.get("trigger_skew_ms")
    conn.execute("DELETE FROM results WHERE serve_id = ?", (serve_id,))
    conn.execute(
        "INSERT INTO results (serve_id, result_path, fps, frames, bounce_json, detection_json, "
        "warnings_json, trigger_skew_ms, trigger_skew_json, created_at) "
        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
        (serve_id, str(result_path), result.get("fps"), result.get("frames"),
         json.dumps(result.get("bounce")), json.dumps(result.get("detection", {})),
         json.dumps(result.get("warnings", [])),
         skew if isinstance(skew, (int, float)) and math.isfinite(skew) else None,
         json.dumps(result.get("trigger_skew_estimate")), now()))
    for row in segment_rows(result):
        cols = ["serve_id", *row]
        conn.execute(f"INSERT INTO segments ({', '.join(cols)}) VALUES "
                     f"({', '.join('?' for _ in cols)})", (serve_id, *row.values()))


def _summary(r: sqlite3.Row, segs: list[sqlite3.Row]) -> dict[str, Any]:
    out: dict[str, Any] = {
        "bounce": json.loads(r["bounce_json"]) if r["bounce_json"] else None,
        "detection": json.loads(r["detection_json"]),
        "warnings": json.loads(r["warnings_json"]),
        "trigger_skew_ms": r["trigger_skew_ms"],
        "trigger_skew_estimate": json.loads(r["trigger_skew_json"] or "null"),
        "fps": r["fps"], "frames": r["frames"],
        "segments": {},
    }
    for s in segs:
        d = dict(s)
        d.pop("serve_id")
        ax = (d.pop("axis_x"), d.pop("axis_y"), d.pop("axis_z"))
        d["axis"] = list(ax) if ax[0] is not None else None
        d["flags"] = [f for f in d["flags"].split(",") if f]
        d["confident"] = bool(d["confident"])
        d["reading"] = confidence.level(d)
        d["confidence"] = confidence.words(d)
        out["segments"][d.pop("phase")] = d
    return out


def result_summary(conn: sqlite3.Connection, serve_id: int) -> dict[str, Any] | None:
    """A serve's stored result: segments by phase (with the derived values),
    bounce, detection, warnings; None before it has one."""
    return result_summaries(conn, [serve_id]).get(serve_id)


def result_summaries(conn: sqlite3.Connection, serve_ids: list[int]
                     ) -> dict[int, dict[str, Any]]:
    """:func:`result_summary` of many serves in two queries (a page of the history)."""
    if not serve_ids:
        return {}
    marks = ", ".join("?" for _ in serve_ids)
    results = conn.execute(f"SELECT * FROM results WHERE serve_id IN ({marks})",
                           serve_ids).fetchall()
    segs: dict[int, list[sqlite3.Row]] = {}
    for g in conn.execute(f"SELECT * FROM segments WHERE serve_id IN ({marks}) "
                          f"ORDER BY serve_id, phase DESC", serve_ids):
        segs.setdefault(int(g["serve_id"]), []).append(g)
    return {int(r["serve_id"]): _summary(r, segs.get(int(r["serve_id"]), [])) for r in results}


def player_named(conn: sqlite3.Connection, name: str) -> dict[str, Any] | None:
    """The player of this name (ignoring case and surrounding spaces), if any."""
    row = conn.execute("SELECT * FROM players WHERE lower(trim(name)) = lower(trim(?)) "
                       "ORDER BY id LIMIT 1", (name,)).fetchone()
    return dict(row) if row else None


# -- serves --------------------------------------------------------------------

SERVE_FILTERS = {
    "player_id": "s.player_id = ?", "session_id": "s.session_id = ?",
    "status": "s.status = ?", "top": "s.top = ?", "bottom": "s.bottom = ?",
    "angle_deg": "s.angle_deg = ?", "date_from": "s.created_at >= ?",
    "date_to": "s.created_at < ?", "label": "s.label = ?",
    "machine_id": "ps.machine_id = ?",
    "spin_type": "EXISTS (SELECT 1 FROM segments g WHERE g.serve_id = s.id AND "
                 "g.phase = 'pre_bounce' AND g.spin_type = ?)",
}


def list_serves(conn: sqlite3.Connection, filters: dict[str, Any], limit: int, offset: int
                ) -> tuple[list[dict[str, Any]], int]:
    where, args = [], []
    for k, v in filters.items():
        if v is None:
            continue
        where.append(SERVE_FILTERS[k])
        args.append(v)
    sql_where = (" WHERE " + " AND ".join(where)) if where else ""
    base = (f"FROM serves s JOIN practice_sessions ps ON ps.id = s.session_id LEFT JOIN "
            f"stations st ON st.id = s.station_id{sql_where}")
    total = int(conn.execute(f"SELECT COUNT(*) {base}", args).fetchone()[0])
    rows = conn.execute(f"SELECT s.*, st.name AS station {base} ORDER BY s.created_at DESC, "
                        f"s.id DESC LIMIT ? OFFSET ?", (*args, limit, offset)).fetchall()
    return [dict(r) for r in rows], total


def serve_with_result(conn: sqlite3.Connection, serve_id: int) -> dict[str, Any]:
    s = get(conn, "serves", serve_id, "serve")
    s["station"] = station_name(conn, s.get("station_id"))
    s["result"] = result_summary(conn, serve_id)
    job = conn.execute("SELECT id, status, stage, done, total, attempts, error FROM jobs "
                       "WHERE serve_id = ? ORDER BY id DESC LIMIT 1", (serve_id,)).fetchone()
    s["job"] = dict(job) if job else None
    return s


def latest_jobs(conn: sqlite3.Connection, serve_ids: list[int]) -> dict[int, dict[str, Any]]:
    """Each serve's newest job (id, status, stage, done, total, attempts, error)."""
    if not serve_ids:
        return {}
    marks = ", ".join("?" for _ in serve_ids)
    rows = conn.execute(
        f"SELECT j.serve_id, j.id, j.status, j.stage, j.done, j.total, j.attempts, j.error "
        f"FROM jobs j WHERE j.id IN (SELECT MAX(id) FROM jobs WHERE serve_id IN ({marks}) "
        f"GROUP BY serve_id)", serve_ids).fetchall()
    return {int(r["serve_id"]): {k: r[k] for k in r.keys() if k != "serve_id"} for r in rows}


def session_disk_use(conn: sqlite3.Connection, session_id: int) -> int:
    return int(conn.execute("SELECT COALESCE(SUM(disk_bytes), 0) FROM serves "
                            "WHERE session_id = ?", (session_id,)).fetchone()[0])


def running_job(conn: sqlite3.Connection, serve_id: int) -> int | None:
    """The id of a queued or running job of this serve, if any."""
    row = conn.execute("SELECT id FROM jobs WHERE serve_id = ? AND status IN ('queued', "
                       "'running') LIMIT 1", (serve_id,)).fetchone()
    return None if row is None else int(row[0])


def delete_serve(conn: sqlite3.Connection, serve_id: int) -> None:
    """The serve's row with its jobs and segments (by the schema's cascades)."""
    with transaction(conn):
        conn.execute("DELETE FROM serves WHERE id = ?", (serve_id,))


def new_serve(conn: sqlite3.Connection, session_id: int, player_id: int | None, source: str,
              levels: tuple[float | None, float | None, float | None], label: str,
              sessions_dir: Path, station_id: int | None = None) -> tuple[int, Path]:
    """A queued serve row and its recording folder's path (inside the caller's
    transaction); the session and player must exist."""
    sess = get(conn, "practice_sessions", session_id, "session")
    if player_id is not None:
        get(conn, "players", player_id, "player")
    t = now()
    cur = conn.execute(
        "INSERT INTO serves (session_id, player_id, top, bottom, angle_deg, label, source, "
        "rig_id, station_id, status, created_at, updated_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, "
        "?, 'queued', ?, ?)", (session_id, player_id, *levels, label, source, sess["rig_id"],
                               station_id, t, t))
    serve_id = int(cur.lastrowid or 0)
    cap = sessions_dir / f"session-{session_id:05d}" / f"serve-{serve_id:06d}"
    conn.execute("UPDATE serves SET capture_dir = ? WHERE id = ?", (str(cap), serve_id))
    return serve_id, cap


def set_disk_bytes(conn: sqlite3.Connection, serve_id: int, n: int) -> None:
    """A serve's recorded size (inside the caller's transaction)."""
    conn.execute("UPDATE serves SET disk_bytes = ? WHERE id = ?", (n, serve_id))


# -- listings --------------------------------------------------------------------


def list_players(conn: sqlite3.Connection, only: int | None = None,
                 everyone: bool = True) -> list[dict[str, Any]]:
    """All players by name, or (``everyone`` False) the one with id ``only``."""
    if everyone:
        return [dict(r) for r in conn.execute("SELECT * FROM players ORDER BY name")]
    return [dict(r) for r in conn.execute("SELECT * FROM players WHERE id = ?", (only,))]


def player_names(conn: sqlite3.Connection) -> dict[int, str]:
    return {r["id"]: r["name"] for r in conn.execute("SELECT id, name FROM players")}


def list_machines(conn: sqlite3.Connection) -> list[dict[str, Any]]:
    return [dict(r) for r in conn.execute("SELECT * FROM machines ORDER BY id")]


def list_rigs(conn: sqlite3.Connection) -> list[dict[str, Any]]:
    return [dict(r) for r in conn.execute(
        "SELECT id, name, version, sha256, created_at FROM rigs ORDER BY name, version")]


def list_sessions(conn: sqlite3.Connection) -> list[dict[str, Any]]:
    """Every practice session, newest first, with its serve count and recorded bytes."""
    return [dict(r) for r in conn.execute(
        "SELECT ps.*, COUNT(s.id) AS serves, COALESCE(SUM(s.disk_bytes), 0) AS disk_bytes "
        "FROM practice_sessions ps LEFT JOIN serves s ON s.session_id = ps.id "
        "GROUP BY ps.id ORDER BY ps.date DESC, ps.id DESC")]


def session_serve_count(conn: sqlite3.Connection, session_id: int) -> int:
    return int(conn.execute("SELECT COUNT(*) FROM serves WHERE session_id = ?",
                            (session_id,)).fetchone()[0])


def disk_use_by_session(conn: sqlite3.Connection) -> list[dict[str, Any]]:
    return [dict(r) for r in conn.execute(
        "SELECT session_id, COUNT(*) AS serves, COALESCE(SUM(disk_bytes), 0) AS disk_bytes "
        "FROM serves GROUP BY session_id ORDER BY session_id")]


def job_ids(conn: sqlite3.Connection, status: str | None, limit: int) -> list[int]:
    """The newest jobs' ids, of one status or all."""
    sql = "SELECT id FROM jobs" + (" WHERE status = ?" if status else "") + \
        " ORDER BY id DESC LIMIT ?"
    return [int(r[0]) for r in conn.execute(sql, (status, limit) if status else (limit,))]


def confident_samples(conn: sqlite3.Connection, machine_id: int) -> list[sqlite3.Row]:
    """(top, bottom, angle_deg, phase, spin_rps, topspin_rps) of every confident segment of a
    machine's serves: the points its calibration curve is fitted to."""
    return conn.execute(
        "SELECT s.top, s.bottom, s.angle_deg, g.phase, g.spin_rps, g.topspin_rps FROM serves s "
        "JOIN practice_sessions ps ON ps.id = s.session_id JOIN segments g "
        "ON g.serve_id = s.id WHERE ps.machine_id = ? AND g.spin_rps IS NOT NULL "
        "AND g.confident = 1 AND s.top IS NOT NULL", (machine_id,)).fetchall()


# -- the service's own figures ------------------------------------------------------


def health_figures(conn: sqlite3.Connection) -> tuple[dict[str, int], int, int]:
    """Job counts per status, the recordings' bytes and the schema version: three
    indexed queries, never a walk over the files."""
    counts = {str(k): int(v) for k, v in conn.execute(
        "SELECT status, COUNT(*) FROM jobs GROUP BY status").fetchall()}
    recorded = int(conn.execute("SELECT COALESCE(SUM(disk_bytes), 0) FROM serves")
                   .fetchone()[0])
    version = schema_version(conn)
    return counts, recorded, version


# -- users and logins (auth.py decides; these read and write) -------------------------


def any_user(conn: sqlite3.Connection) -> bool:
    return conn.execute("SELECT 1 FROM users LIMIT 1").fetchone() is not None


def insert_user(conn: sqlite3.Connection, username: str, role: str, password_hash: str,
                player_id: int | None) -> int:
    with transaction(conn):
        cur = conn.execute(
            "INSERT INTO users (username, role, password_hash, player_id, created_at) "
            "VALUES (?, ?, ?, ?, ?)", (username, role, password_hash, player_id, now()))
    return int(cur.lastrowid or 0)


def user_credentials(conn: sqlite3.Connection, username: str) -> sqlite3.Row | None:
    """(id, password_hash) of a user by (normalised) name."""
    row: sqlite3.Row | None = conn.execute(
        "SELECT id, password_hash FROM users WHERE username = ?", (username,)).fetchone()
    return row


def add_token(conn: sqlite3.Connection, token_hash: str, user_id: int, expires_at: float
              ) -> None:
    """A new login; expired ones are dropped in the same transaction."""
    with transaction(conn):
        conn.execute("DELETE FROM tokens WHERE expires_at < ?", (now(),))
        conn.execute("INSERT INTO tokens (token_hash, user_id, expires_at) VALUES (?, ?, ?)",
                     (token_hash, user_id, expires_at))


def user_by_token(conn: sqlite3.Connection, token_hash: str) -> sqlite3.Row | None:
    """The user of a live (unexpired, unrevoked) login."""
    row: sqlite3.Row | None = conn.execute(
        "SELECT u.id, u.username, u.role, u.player_id FROM tokens t JOIN users u "
        "ON u.id = t.user_id WHERE t.token_hash = ? AND t.expires_at > ?",
        (token_hash, now())).fetchone()
    return row


def delete_token_hash(conn: sqlite3.Connection, token_hash: str) -> None:
    with transaction(conn):
        conn.execute("DELETE FROM tokens WHERE token_hash = ?", (token_hash,))


def live_tokens(conn: sqlite3.Connection) -> list[dict[str, object]]:
    """The live logins (never the tokens themselves): id, user, expiry."""
    return [dict(r) for r in conn.execute(
        "SELECT t.rowid AS id, u.id AS user_id, u.username, u.role, t.expires_at "
        "FROM tokens t JOIN users u ON u.id = t.user_id WHERE t.expires_at > ? "
        "ORDER BY t.expires_at", (now(),)).fetchall()]


def delete_token(conn: sqlite3.Connection, token_id: int) -> bool:
    with transaction(conn):
        cur = conn.execute("DELETE FROM tokens WHERE rowid = ?", (token_id,))
    return cur.rowcount > 0


# -- what the workers write ------------------------------------------------------------


def mark_done(conn: sqlite3.Connection, serve_id: int, rig_id: int) -> None:
    """A serve analysed with this rig version (inside the caller's transaction)."""
    conn.execute("UPDATE serves SET status = 'done', error = NULL, updated_at = ?, "
                 "rig_id = ? WHERE id = ?", (now(), rig_id, serve_id))


def session_rig_name(conn: sqlite3.Connection, session_id: int) -> str | None:
    row = conn.execute("SELECT r.name FROM practice_sessions ps JOIN rigs r ON r.id = ps.rig_id "
                       "WHERE ps.id = ?", (session_id,)).fetchone()
    return None if row is None else str(row["name"])


def job_row(conn: sqlite3.Connection, job_id: int) -> dict[str, Any] | None:
    return row_dict(conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone())


# -- live session mode ------------------------------------------------------------

LIVE_ACTIVE = ("armed", "running", "stopping")


def active_live(conn: sqlite3.Connection) -> dict[str, Any] | None:
    """The rig's live session that is armed, running or stopping, if any."""
    return row_dict(conn.execute(
        "SELECT * FROM live WHERE status IN ('armed', 'running', 'stopping') ORDER BY id DESC "
        "LIMIT 1").fetchone())


def latest_live(conn: sqlite3.Connection, session_id: int) -> dict[str, Any] | None:
    return row_dict(conn.execute("SELECT * FROM live WHERE session_id = ? ORDER BY id DESC "
                                 "LIMIT 1", (session_id,)).fetchone())


def arm_live(conn: sqlite3.Connection, session_id: int, player_id: int | None,
             payload: dict[str, Any]) -> int:
    """Arm the rig for a session (inside the caller's transaction)."""
    return int(conn.execute(
        "INSERT INTO live (session_id, player_id, payload, status, created_at) VALUES "
        "(?, ?, ?, 'armed', ?)", (session_id, player_id, json.dumps(payload), now())
    ).lastrowid or 0)


def disarm_live(conn: sqlite3.Connection, live_id: int) -> None:
    """Ask the live session to stop: one not yet taken by a worker stops at once."""
    t = now()
    conn.execute("UPDATE live SET status = 'stopped', stopped_at = ? WHERE id = ? AND "
                 "status = 'armed'", (t, live_id))
    conn.execute("UPDATE live SET status = 'stopping' WHERE id = ? AND status = 'running'",
                 (live_id,))


def claim_live(conn: sqlite3.Connection, worker: str, lease_s: float) -> dict[str, Any] | None:
    """Take an armed live session — or one whose worker went silent past its
    lease — for ``worker``. A read first: workers poll this twice a second,
    and an idle rig costs no write."""
    t = now()
    if conn.execute("SELECT 1 FROM live WHERE status = 'armed' OR (status IN ('running', "
                    "'stopping') AND lease_until < ?) LIMIT 1", (t,)).fetchone() is None:
        return None
    with transaction(conn):
        row = conn.execute(
            "UPDATE live SET status = 'running', worker = ?, lease_until = ?, "
            "started_at = COALESCE(started_at, ?) WHERE id = (SELECT id FROM live WHERE "
            "status = 'armed' OR (status = 'running' AND lease_until < ?) ORDER BY id LIMIT 1) "
            "RETURNING *", (worker, t + lease_s, t, t)).fetchone()
        conn.execute("UPDATE live SET status = 'stopped', stopped_at = ? WHERE "
                     "status = 'stopping' AND lease_until < ?", (t, t))
    return row_dict(row)


def renew_live(conn: sqlite3.Connection, live_id: int, worker: str, lease_s: float,
               figures: dict[str, int]) -> str | None:
    """Renew a held live session's lease and publish its counts; returns its
    status ('running', 'stopping') or None when another worker holds it now."""
    with transaction(conn):
        row = conn.execute(
            "UPDATE live SET lease_until = ?, detected = ?, dropped = ?, recording = ?, "
            "frames_seen = ? WHERE id = ? AND worker = ? AND status IN ('running', 'stopping') "
            "RETURNING status",
            (now() + lease_s, figures.get("detected", 0), figures.get("dropped", 0),
             figures.get("recording", 0), figures.get("frames_seen", 0), live_id, worker)
        ).fetchone()
    return None if row is None else str(row["status"])


def end_live(conn: sqlite3.Connection, live_id: int, worker: str, error: str | None) -> None:
    with transaction(conn):
        conn.execute("UPDATE live SET status = ?, error = ?, stopped_at = ?, lease_until = NULL "
                     "WHERE id = ? AND worker = ?",
                     ("failed" if error else "stopped", error, now(), live_id, worker))


def waiting_in_session(conn: sqlite3.Connection, session_id: int) -> dict[str, int]:
    """A session's serves by where their measurement is: queued, being measured."""
    rows = conn.execute(
        "SELECT status, COUNT(*) AS n FROM serves WHERE session_id = ? AND status IN "
        "('queued', 'capturing', 'analyzing') GROUP BY status", (session_id,)).fetchall()
    got = {r["status"]: int(r["n"]) for r in rows}
    return {"waiting": got.get("queued", 0), "measuring": got.get("analyzing", 0) +
            got.get("capturing", 0)}


# -- capture stations ---------------------------------------------------------------

STATION_COLUMNS = "id, name, rig_id, key_hint, notes, created_at, last_seen_at, revoked_at"


def station_name(conn: sqlite3.Connection, station_id: int | None) -> str | None:
    if station_id is None:
        return None
    row = conn.execute("SELECT name FROM stations WHERE id = ?", (station_id,)).fetchone()
    return None if row is None else str(row["name"])


def add_station(conn: sqlite3.Connection, name: str, rig_id: int | None, notes: str,
                key_hash: str, key_hint: str) -> int:
    if rig_id is not None:
        get(conn, "rigs", rig_id, "rig")
    return insert(conn, "stations", {"name": name, "rig_id": rig_id, "notes": notes,
                                     "key_hash": key_hash, "key_hint": key_hint,
                                     "created_at": now()})


def list_stations(conn: sqlite3.Connection, station_id: int | None = None
                  ) -> list[dict[str, Any]]:
    """Every station (or the one ``station_id``; never a key), with how many serves
    it recorded and how many of its uploads are still arriving."""
    one = " WHERE st.id = ?" if station_id is not None else ""
    return [dict(r) for r in conn.execute(
        f"SELECT {', '.join('st.' + c for c in STATION_COLUMNS.split(', '))}, "
        "(SELECT COUNT(*) FROM serves s WHERE s.station_id = st.id) AS serves, "
        "(SELECT COUNT(*) FROM uploads u WHERE u.station_id = st.id AND u.serve_id IS NULL) "
        f"AS uploads_open FROM stations st{one} ORDER BY st.name",
        () if station_id is None else (station_id,))]


def station(conn: sqlite3.Connection, station_id: int) -> dict[str, Any]:
    found = list_stations(conn, station_id)
    if not found:
        raise NotFound("station", station_id)
    return found[0]


def station_by_key(conn: sqlite3.Connection, key_hash: str) -> dict[str, Any] | None:
    """The station with this key, revoked or not (the caller tells them apart)."""
    return row_dict(conn.execute(f"SELECT {STATION_COLUMNS} FROM stations WHERE key_hash = ?",
                                 (key_hash,)).fetchone())


def station_seen(conn: sqlite3.Connection, station_id: int) -> None:
    """Note a station's request (at most one write every 10 s per station)."""
    t = now()
    row = conn.execute("SELECT last_seen_at FROM stations WHERE id = ?", (station_id,)
                       ).fetchone()
    if row is not None and (row["last_seen_at"] or 0) > t - 10:
        return
    with transaction(conn):
        conn.execute("UPDATE stations SET last_seen_at = ? WHERE id = ?", (t, station_id))


def set_station_key(conn: sqlite3.Connection, station_id: int, key_hash: str | None,
                    key_hint: str | None) -> None:
    """A new key (the old one stops working), or with None: revoke the station."""
    with transaction(conn):
        if key_hash is None:
            cur = conn.execute("UPDATE stations SET revoked_at = ? WHERE id = ?",
                               (now(), station_id))
        else:
            cur = conn.execute("UPDATE stations SET key_hash = ?, key_hint = ?, "
                               "revoked_at = NULL WHERE id = ?",
                               (key_hash, key_hint, station_id))
    if cur.rowcount == 0:
        raise NotFound("station", station_id)


def station_session(conn: sqlite3.Connection, st: dict[str, Any], date: str) -> int:
    """The practice session a station's serves of ``date`` (YYYY-MM-DD) go to:
    one per station and day, on the station's rig, made at its first serve."""
    name = f"{st['name']} {date}"
    with transaction(conn):
        row = conn.execute("SELECT id FROM practice_sessions WHERE name = ? AND date = ? "
                           "ORDER BY id LIMIT 1", (name, date)).fetchone()
        if row is not None:
            return int(row["id"])
        cur = conn.execute(
            "INSERT INTO practice_sessions (date, coach, rig_id, notes, name, created_at) "
            "VALUES (?, '', ?, ?, ?, ?)",
            (date, st["rig_id"], f"recorded by capture station {st['name']}", name, now()))
    return int(cur.lastrowid or 0)


def upload_row(conn: sqlite3.Connection, station_id: int, upload_id: str
               ) -> dict[str, Any] | None:
    return row_dict(conn.execute("SELECT * FROM uploads WHERE station_id = ? AND "
                                 "upload_id = ?", (station_id, upload_id)).fetchone())


def add_upload(conn: sqlite3.Connection, station_id: int, upload_id: str, session_id: int,
               size: int, sha256: str, meta: dict[str, Any]) -> dict[str, Any]:
    """Announce an upload; announcing it again (a station retrying) changes nothing."""
    with transaction(conn):
        conn.execute("INSERT INTO uploads (station_id, upload_id, session_id, size, sha256, "
                     "meta, created_at) VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT DO NOTHING",
                     (station_id, upload_id, session_id, size, sha256, json.dumps(meta),
                      now()))
    row = upload_row(conn, station_id, upload_id)
    assert row is not None
    return row


def claim_upload(conn: sqlite3.Connection, station_id: int, upload_id: str, serve_id: int
                 ) -> bool:
    """Give a finished upload its serve (inside the caller's transaction); False
    when another request already did: the caller rolls its serve back."""
    cur = conn.execute("UPDATE uploads SET serve_id = ?, finished_at = ? WHERE station_id = ? "
                       "AND upload_id = ? AND serve_id IS NULL",
                       (serve_id, now(), station_id, upload_id))
    return cur.rowcount == 1
