"""The database: connections, transactions and schema migrations.

SQLite is the embedded default: WAL mode and foreign keys on every connection;
every write goes through :func:`transaction` (``BEGIN IMMEDIATE`` … ``COMMIT``,
rolled back on any error, so a failed request or a bad file never leaves half a
row). The schema is a list of migrations applied in order, its position kept in
``PRAGMA user_version``; a database newer than this code is refused.

A club's shared database is PostgreSQL (``SPINSCOPE_DATABASE_URL=postgresql://…``),
through psycopg 3. The store's SQL is written once, in SQLite's dialect, and a
:class:`PgConnection` runs it on PostgreSQL: ``?`` placeholders become ``%s``,
an ``INSERT`` into a table with an ``id`` answers it as ``lastrowid``, rows read
by name and by position as :class:`sqlite3.Row` does. The same migrations build
the same schema (types translated: 64-bit integers, double precision, identity
keys), their position kept in the table ``spinscope_schema``. And the same
guarantee as SQLite's ``BEGIN IMMEDIATE``: a write transaction takes one
cluster-wide advisory lock first, so writes are serialised as on one machine —
a read-then-write (the next rig version, a job's claim) can never interleave.
Writes are small (the analysis runs outside any transaction), so this costs a
club nothing; reads never wait for it.
"""

from __future__ import annotations

import re
import sqlite3
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any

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
    # 6 — capture stations: the computer beside a table's cameras, with its own
    # revocable key, uploading recordings the central workers analyse; each serve
    # keeps the station (table) it came from; an upload is received once. When a
    # job's message was last handed to the task engine (sent_at; null: never)
    """
    CREATE TABLE stations (
        id INTEGER PRIMARY KEY,
        name TEXT NOT NULL UNIQUE,
        rig_id INTEGER REFERENCES rigs(id),
        key_hash TEXT NOT NULL UNIQUE,
        key_hint TEXT NOT NULL,
        notes TEXT NOT NULL DEFAULT '',
        created_at REAL NOT NULL,
        last_seen_at REAL,
        revoked_at REAL
    );
    ALTER TABLE serves ADD COLUMN station_id INTEGER REFERENCES stations(id);
    CREATE TABLE uploads (
        station_id INTEGER NOT NULL REFERENCES stations(id) ON DELETE CASCADE,
        upload_id TEXT NOT NULL,
        session_id INTEGER NOT NULL REFERENCES practice_sessions(id) ON DELETE CASCADE,
        size INTEGER NOT NULL,
        sha256 TEXT NOT NULL,
        meta TEXT NOT NULL DEFAULT '{}',
        serve_id INTEGER REFERENCES serves(id) ON DELETE SET NULL,
        created_at REAL NOT NULL,
        finished_at REAL,
        PRIMARY KEY (station_id, upload_id)
    );
    ALTER TABLE jobs ADD COLUMN sent_at REAL;
    """,
]


class SchemaError(RuntimeError):
    pass


def is_postgres(target: object) -> bool:
    """Whether a database target (a path or a URL) is PostgreSQL."""
    return isinstance(target, str) and target.startswith(("postgresql://", "postgres://"))


def connect(path: Path | str, busy_s: float = 30.0) -> Any:
    """A connection in autocommit mode (writes use :func:`transaction`): SQLite for
    a path, PostgreSQL (a :class:`PgConnection`) for a ``postgresql://`` URL.

    ``busy_s``: how long a statement keeps retrying while another process holds
    the write lock before it fails with "database is locked" (SQLite retries
    with its own backoff; PostgreSQL waits on the lock). Workers wait long; a
    request waits a few seconds and is answered 503 with Retry-After."""
    if is_postgres(path):
        return PgConnection(str(path), busy_s)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(str(path), timeout=busy_s, isolation_level=None,
                           check_same_thread=False)
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA foreign_keys=ON")
    conn.execute(f"PRAGMA busy_timeout={int(busy_s * 1000)}")
    conn.execute("PRAGMA synchronous=NORMAL")
    return conn


def set_wait(conn: Any, busy_s: float) -> None:
    """How long this connection's statements wait for another's write lock."""
    if isinstance(conn, PgConnection):
        conn.set_wait(busy_s)
    else:
        conn.execute(f"PRAGMA busy_timeout={int(busy_s * 1000)}")


def passing_trouble(exc: BaseException) -> str | None:
    """Which passing database trouble ``exc`` is: ``"busy"`` (another process holds
    the write lock, or the database server cannot be reached), ``"disk"`` (the
    disk is full or failing), or None for a real fault. Workers wait the
    passing ones out; the API answers them 503 / 507."""
    if _psycopg is not None and isinstance(exc, _psycopg.Error):
        state = getattr(exc, "sqlstate", None) or ""
        if state.startswith("53"):  # insufficient resources: disk full, out of memory
            return "disk"
        if state in ("55P03", "57014", "40001", "40P01") or \
                isinstance(exc, _psycopg.OperationalError):
            return "busy"  # a lock or statement timeout, a conflict, the server gone
        return None
    if not isinstance(exc, sqlite3.OperationalError):
        return None
    msg = str(exc).lower()
    if "locked" in msg or "busy" in msg:
        return "busy"
    if "disk is full" in msg or "disk i/o" in msg:
        return "disk"
    return None


@contextmanager
def transaction(conn: Any) -> Iterator[Any]:
    conn.execute("BEGIN IMMEDIATE")
    try:
        yield conn
    except BaseException:
        conn.execute("ROLLBACK")
        raise
    conn.execute("COMMIT")


def migrate(conn: Any) -> int:
    """Bring the schema up to date; returns the version. Safe to run concurrently
    (the write lock: two processes starting at once wait in turn)."""
    pg = isinstance(conn, PgConnection)
    with transaction(conn):
        if pg:
            conn.execute("CREATE TABLE IF NOT EXISTS spinscope_schema (version BIGINT NOT NULL)")
        version = schema_version(conn)
        if version > len(MIGRATIONS):
            raise SchemaError(f"database schema version {version} is newer than this "
                              f"spinscope ({len(MIGRATIONS)}): upgrade spinscope")
        for i in range(version, len(MIGRATIONS)):
            for stmt in _statements(pg_ddl(MIGRATIONS[i]) if pg else MIGRATIONS[i]):
                conn.execute(stmt)
        if version < len(MIGRATIONS):
            if pg:
                conn.execute("DELETE FROM spinscope_schema")
                conn.execute("INSERT INTO spinscope_schema (version) VALUES (?)",
                             (len(MIGRATIONS),))
            else:
                conn.execute(f"PRAGMA user_version={len(MIGRATIONS)}")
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


def schema_version(conn: Any) -> int:
    if isinstance(conn, PgConnection):
        row = conn.execute("SELECT version FROM spinscope_schema").fetchone()
        return 0 if row is None else int(row[0])
    return int(conn.execute("PRAGMA user_version").fetchone()[0])


def now() -> float:
    return time.time()


# -- PostgreSQL ----------------------------------------------------------------------

try:  # the cluster extra: pip install 'spinscope[cluster]'
    import psycopg as _psycopg
    from psycopg.adapt import Dumper as _Dumper
    from psycopg.adapt import Loader as _Loader
except ImportError:  # pragma: no cover - the embedded default needs none of it
    _psycopg = None  # type: ignore[assignment]

#: what a failed unique or foreign-key constraint raises, on either database
IntegrityError: tuple[type[Exception], ...] = (sqlite3.IntegrityError,)
#: what passing trouble (a lock, a lost server, a full disk) raises, on either database
OperationalError: tuple[type[Exception], ...] = (sqlite3.OperationalError,)
if _psycopg is not None:
    IntegrityError += (_psycopg.IntegrityError,)
    OperationalError += (_psycopg.OperationalError, _psycopg.errors.LockNotAvailable,
                         _psycopg.errors.QueryCanceled, _psycopg.errors.DiskFull)

#: the one advisory lock every write transaction takes (SQLite's write lock)
WRITE_LOCK = 0x5350494E  # "SPIN"
#: tables whose rows have an ``id`` (an INSERT into them answers it as lastrowid)
ID_TABLES = frozenset({"players", "users", "rigs", "machines", "practice_sessions",
                       "serves", "jobs", "live", "stations"})
_INSERT = re.compile(r"^\s*INSERT\s+INTO\s+(\w+)", re.IGNORECASE)


@lru_cache(maxsize=1024)
def pg_sql(sql: str, with_params: bool = True) -> tuple[str, bool]:
    """A statement in SQLite's dialect as PostgreSQL runs it, and whether it was
    given a ``RETURNING id`` (for lastrowid). ``with_params``: whether it is run
    with parameters (then ``?`` marks them and a ``%`` is written ``%%``)."""
    out, quoted = [], False
    for ch in sql:
        if ch == "'":
            quoted = not quoted
        if ch == "?" and not quoted and with_params:
            out.append("%s")
        elif ch == "%" and with_params:
            out.append("%%")
        else:
            out.append(ch)
    text = re.sub(r"\browid\b", "id", "".join(out))
    m = _INSERT.match(text)
    wants_id = bool(m and m.group(1).lower() in ID_TABLES and
                    not re.search(r"\bRETURNING\b", text, re.IGNORECASE))
    return (text.rstrip().rstrip(";") + " RETURNING id") if wants_id else text, wants_id


def pg_ddl(script: str) -> str:
    """A migration written for SQLite as PostgreSQL builds it: integers 64-bit (as
    SQLite's are), REAL as double precision (PostgreSQL's REAL is 32-bit: a
    timestamp would lose its seconds), ``INTEGER PRIMARY KEY`` an identity
    column, and the logins table given the ``id`` SQLite's rowid is."""
    s = re.sub(r"\bINTEGER PRIMARY KEY\b", "BIGINT GENERATED BY DEFAULT AS IDENTITY PRIMARY KEY",
               script)
    s = re.sub(r"\bINTEGER\b", "BIGINT", s)
    s = re.sub(r"\bREAL\b", "DOUBLE PRECISION", s)
    return s.replace("token_hash TEXT PRIMARY KEY,",
                     "token_hash TEXT PRIMARY KEY,\n"
                     "        id BIGINT GENERATED BY DEFAULT AS IDENTITY UNIQUE,")


class PgRow(tuple):
    """A row read by position or by column name, and ``dict(row)``: as sqlite3.Row."""

    _index: dict[str, int]

    def __new__(cls, values: Sequence[Any], index: dict[str, int]) -> PgRow:
        row = super().__new__(cls, values)
        row._index = index
        return row

    def __getitem__(self, key: Any) -> Any:
        return tuple.__getitem__(self, self._index[key] if isinstance(key, str) else key)

    def keys(self) -> list[str]:
        return list(self._index)


class PgCursor:
    """A psycopg cursor with sqlite3's ``lastrowid``."""

    def __init__(self, cur: Any, wants_id: bool):
        self._cur, self.lastrowid = cur, None
        if wants_id:
            row = cur.fetchone()
            self.lastrowid = None if row is None else int(row[0])

    @property
    def rowcount(self) -> int:
        return int(self._cur.rowcount)

    def fetchone(self) -> Any:
        return self._cur.fetchone() if self._cur.description is not None else None

    def fetchall(self) -> list[Any]:
        return list(self._cur.fetchall()) if self._cur.description is not None else []

    def __iter__(self) -> Iterator[Any]:
        return iter(self.fetchall())


def _row_factory(cursor: Any) -> Any:
    if cursor.description is None:
        return tuple
    index = {c.name: i for i, c in enumerate(cursor.description)}
    return lambda values: PgRow(values, index)


if _psycopg is not None:
    class _NumericLoader(_Loader):
        """SUM and AVG answer numeric: integral ones as int, the rest as float
        (never Decimal, which JSON and numpy do not take)."""

        def load(self, data: Any) -> Any:
            text = bytes(data).decode()
            try:
                return int(text)
            except ValueError:
                return float(text)

    class _BoolDumper(_Dumper):
        """A Python bool into an integer column, as SQLite stores it."""

        oid = _psycopg.adapters.types["int8"].oid

        def dump(self, obj: Any) -> bytes:
            return b"1" if obj else b"0"


class PgConnection:
    """A PostgreSQL connection that runs the store's SQL as a sqlite3 connection
    would (see the module's docstring): autocommit, explicit transactions."""

    def __init__(self, url: str, busy_s: float = 30.0):
        if _psycopg is None:
            raise SchemaError("a postgresql:// database needs psycopg: "
                              "pip install 'spinscope[cluster]'")
        try:
            self._conn = _psycopg.connect(url, autocommit=True, row_factory=_row_factory,
                                          connect_timeout=10)
        except _psycopg.OperationalError as exc:
            raise _psycopg.OperationalError(
                f"cannot reach the database at {_redact(url)}: {str(exc).strip()}") from exc
        self._conn.adapters.register_loader("numeric", _NumericLoader)
        self._conn.adapters.register_dumper(bool, _BoolDumper)
        self.set_wait(busy_s)

    def set_wait(self, busy_s: float) -> None:
        self._conn.execute(f"SET lock_timeout = {int(busy_s * 1000)}")

    def execute(self, sql: str, params: Sequence[Any] = ()) -> PgCursor:
        head = sql.lstrip()[:16].upper()
        if head.startswith("BEGIN"):
            self._conn.execute("BEGIN")
            try:
                self._conn.execute("SELECT pg_advisory_xact_lock(%s)", (WRITE_LOCK,))
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            return PgCursor(self._conn.cursor(), False)
        text, wants_id = pg_sql(sql, bool(params))
        return PgCursor(self._conn.execute(text, tuple(params) or None), wants_id)

    def executemany(self, sql: str, rows: Sequence[Sequence[Any]]) -> None:
        text, _ = pg_sql(sql, True)
        with self._conn.cursor() as cur:
            cur.executemany(text, [tuple(r) for r in rows])

    @property
    def in_transaction(self) -> bool:
        return bool(self._conn.info.transaction_status != _psycopg.pq.TransactionStatus.IDLE)

    def close(self) -> None:
        self._conn.close()


def _redact(url: str) -> str:
    return re.sub(r"//([^:/@]+):[^@]*@", r"//\1:***@", url)
