"""SQLite: connections, transactions and schema migrations.

WAL mode and foreign keys on every connection; every write goes through
:func:`transaction` (``BEGIN IMMEDIATE`` … ``COMMIT``, rolled back on any
error, so a failed request or a bad file never leaves half a row). The schema
is a list of migrations applied in order, its position kept in
``PRAGMA user_version``; a database newer than this code is refused.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

MIGRATIONS: list[str] = [
    # 1 — the first schema
    """
    CREATE TABLE players (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        handedness TEXT CHECK (handedness IN ('left', 'right') OR handedness IS NULL),
        notes TEXT NOT NULL DEFAULT '',
        created_at REAL NOT NULL
    );
    CREATE TABLE users (
        id INTEGER PRIMARY KEY,
        username TEXT NOT NULL UNIQUE,
        role TEXT NOT NULL CHECK (role IN ('coach', 'player')),
        password_hash TEXT NOT NULL,
        player_id INTEGER REFERENCES players(id) ON DELETE SET NULL,
        created_at REAL NOT NULL
    );
    CREATE TABLE tokens (
        token_hash TEXT PRIMARY KEY,
        user_id INTEGER NOT NULL REFERENCES users(id) ON DELETE CASCADE,
        expires_at REAL NOT NULL
    );
    CREATE TABLE rigs (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL,
        version INTEGER NOT NULL,
        rig_json TEXT NOT NULL,
        sha256 TEXT NOT NULL,
        created_at REAL NOT NULL,
        UNIQUE (name, version)
    );
    CREATE TABLE machines (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE,
        notes TEXT NOT NULL DEFAULT '',
        reference INTEGER NOT NULL DEFAULT 0,
        created_at REAL NOT NULL
    );
    CREATE TABLE practice_sessions (
        id INTEGER PRIMARY KEY,
        date TEXT NOT NULL,
        coach TEXT NOT NULL DEFAULT '',
        rig_id INTEGER REFERENCES rigs(id),
        machine_id INTEGER REFERENCES machines(id),
        notes TEXT NOT NULL DEFAULT '',
        created_at REAL NOT NULL
    );
    CREATE TABLE serves (
        id INTEGER PRIMARY KEY,
        session_id INTEGER NOT NULL REFERENCES practice_sessions(id),
        player_id INTEGER REFERENCES players(id),
        top REAL, bottom REAL, angle_deg REAL,
        label TEXT NOT NULL DEFAULT '',
        source TEXT NOT NULL,
        capture_dir TEXT,
        rig_id INTEGER REFERENCES rigs(id),
        status TEXT NOT NULL CHECK (status IN ('queued', 'capturing', 'analyzing', 'done',
                                               'failed')),
        error TEXT,
        frames_kept TEXT NOT NULL DEFAULT 'all',
        disk_bytes INTEGER NOT NULL DEFAULT 0,
        created_at REAL NOT NULL,
        updated_at REAL NOT NULL
    );
    CREATE INDEX serves_session ON serves(session_id);
    CREATE INDEX serves_player ON serves(player_id);
    CREATE INDEX serves_created ON serves(created_at);
    CREATE TABLE results (
        serve_id INTEGER PRIMARY KEY REFERENCES serves(id) ON DELETE CASCADE,
        result_path TEXT NOT NULL,
        fps REAL, frames INTEGER,
        bounce_json TEXT, detection_json TEXT NOT NULL, warnings_json TEXT NOT NULL,
        trigger_skew_ms REAL,
        created_at REAL NOT NULL
    );
    CREATE TABLE segments (
        serve_id INTEGER NOT NULL REFERENCES results(serve_id) ON DELETE CASCADE,
        phase TEXT NOT NULL CHECK (phase IN ('pre_bounce', 'post_bounce')),
        spin_rps REAL, rpm REAL,
        axis_x REAL, axis_y REAL, axis_z REAL,
        speed_mps REAL, markers_used INTEGER, residual_deg REAL,
        confident INTEGER NOT NULL DEFAULT 0, flags TEXT NOT NULL DEFAULT '',
        spin_type TEXT, topspin_rps REAL, sidespin_rps REAL, gyro_rps REAL,
        clock TEXT, clock_deg REAL, spin_ratio REAL,
        PRIMARY KEY (serve_id, phase)
    );
    CREATE TABLE jobs (
        id INTEGER PRIMARY KEY,
        serve_id INTEGER NOT NULL REFERENCES serves(id) ON DELETE CASCADE,
        kind TEXT NOT NULL CHECK (kind IN ('capture', 'analyze')),
        status TEXT NOT NULL CHECK (status IN ('queued', 'running', 'done', 'failed')),
        payload TEXT NOT NULL DEFAULT '{}',
        attempts INTEGER NOT NULL DEFAULT 0,
        max_attempts INTEGER NOT NULL,
        error TEXT,
        stage TEXT, done INTEGER, total INTEGER,
        worker TEXT, lease_until REAL,
        created_at REAL NOT NULL, started_at REAL, finished_at REAL
    );
    CREATE INDEX jobs_status ON jobs(status, id);
    """,
    # 2 — which method measured a segment: the marker centres or the smeared images
    """
    ALTER TABLE segments ADD COLUMN method TEXT NOT NULL DEFAULT 'markers';
    """,
    # 3 — the trigger delay as estimated, with its uncertainty (result.json's
    # trigger_skew_estimate; null for results stored before)
    """
    ALTER TABLE results ADD COLUMN trigger_skew_json TEXT;
    """,
    # 4 — what a segment's number is (result.json's ``reading``: measured,
    # calculated, doubtful…) and the rate's ±; a session's name
    """
    ALTER TABLE segments ADD COLUMN reading TEXT;
    ALTER TABLE segments ADD COLUMN uncertainty_rps REAL;
    ALTER TABLE practice_sessions ADD COLUMN name TEXT NOT NULL DEFAULT '';
    UPDATE machines SET notes = 'the 30 settings the thesis measured (its reference curves)'
      WHERE reference = 1 AND notes = 'the 30 settings measured in the thesis (thesis_serves.csv)';
    """,
    # 5 — live session mode: a rig armed for a session, held by one worker
    # (a lease, like a job's) that cuts the camera stream into serves
    """
    CREATE TABLE live (
        id INTEGER PRIMARY KEY,
        session_id INTEGER NOT NULL REFERENCES practice_sessions(id) ON DELETE CASCADE,
        player_id INTEGER REFERENCES players(id),
        payload TEXT NOT NULL DEFAULT '{}',
        status TEXT NOT NULL CHECK (status IN ('armed', 'running', 'stopping', 'stopped',
                                               'failed')),
        worker TEXT, lease_until REAL,
        detected INTEGER NOT NULL DEFAULT 0,
        dropped INTEGER NOT NULL DEFAULT 0,
        recording INTEGER NOT NULL DEFAULT 0,
        frames_seen INTEGER NOT NULL DEFAULT 0,
        error TEXT,
        created_at REAL NOT NULL, started_at REAL, stopped_at REAL
    );
    CREATE INDEX live_status ON live(status);
    """,
]


class SchemaError(RuntimeError):
    pass


def connect(path: Path, busy_s: float = 30.0) -> sqlite3.Connection:
    """A connection in autocommit mode (writes use :func:`transaction`).

    ``busy_s``: how long a statement keeps retrying while another process holds
    the write lock before it fails with "database is locked" (SQLite retries
    with its own backoff). Workers wait long; a request waits a few seconds and
    is answered 503 with Retry-After."""
    path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(str(path), timeout=busy_s, isolation_level=None,
                           check_same_thread=False)
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA foreign_keys=ON")
    conn.execute(f"PRAGMA busy_timeout={int(busy_s * 1000)}")
    conn.execute("PRAGMA synchronous=NORMAL")
    return conn


def passing_trouble(exc: BaseException) -> str | None:
    """Which passing database trouble ``exc`` is: ``"busy"`` (another process holds
    the write lock), ``"disk"`` (the disk is full or failing), or None for a real
    fault. Workers wait the passing ones out; the API answers them 503 / 507."""
    if not isinstance(exc, sqlite3.OperationalError):
        return None
    msg = str(exc).lower()
    if "locked" in msg or "busy" in msg:
        return "busy"
    if "disk is full" in msg or "disk i/o" in msg:
        return "disk"
    return None


@contextmanager
def transaction(conn: sqlite3.Connection) -> Iterator[sqlite3.Connection]:
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield conn
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    conn.execute("COMMIT")


def migrate(conn: sqlite3.Connection) -> int:
    """Bring the schema up to date; returns the version. Safe to run concurrently."""
    with transaction(conn):
        version = int(conn.execute("PRAGMA user_version").fetchone()[0])
        if version > len(MIGRATIONS):
            raise SchemaError(f"database schema version {version} is newer than this "
                              f"spinscope ({len(MIGRATIONS)}): upgrade spinscope")
        for i in range(version, len(MIGRATIONS)):
            for stmt in _statements(MIGRATIONS[i]):
                conn.execute(stmt)
            conn.execute(f"PRAGMA user_version={i + 1}")
    return len(MIGRATIONS)


def _statements(script: str) -> list[str]:
    out, buf = [], []
    for line in script.splitlines():
        buf.append(line)
        joined = "\n".join(buf)
        if line.rstrip().endswith(";") and sqlite3.complete_statement(joined):
            out.append(joined.strip())
            buf = []
    if "\n".join(buf).strip():
        out.append("\n".join(buf).strip())
    return out


def now() -> float:
    return time.time()
