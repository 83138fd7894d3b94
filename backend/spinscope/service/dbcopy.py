"""``spinscope db migrate --to postgresql://…``: a hall's SQLite database moved to
a club's PostgreSQL.

Every row of every table is copied with its id, in one PostgreSQL transaction:
either all of it arrives or none (a failure leaves the target as it was). The
target must be empty (only its schema, or nothing); the SQLite file is only
read, after its schema is brought up to date the way ``spinscope serve`` does.
The counts are compared table by table before the transaction commits, and the
identity counters are moved past the copied ids so new rows never collide.
Recordings are files, not rows: they stay where they are (the data directory's
``sessions/``), which the workers reach through the same path.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

from .db import MIGRATIONS, PgConnection, connect, is_postgres, migrate, transaction

#: every table, parents before children (the foreign keys' order)
TABLES = ("players", "users", "tokens", "rigs", "machines", "practice_sessions", "serves",
          "results", "segments", "jobs", "live", "stations")


class MigrateError(RuntimeError):
    pass


def _columns(conn: Any, table: str, postgres: bool) -> list[str]:
    if postgres:
        rows = conn.execute("SELECT column_name FROM information_schema.columns WHERE "
                            "table_name = ? AND table_schema = current_schema() "
                            "ORDER BY ordinal_position", (table,)).fetchall()
        return [str(r[0]) for r in rows]
    return [str(r[1]) for r in conn.execute(f"PRAGMA table_info({table})").fetchall()]


def migrate_sqlite_to_postgres(source: Path, target: str) -> dict[str, int]:
    """Copy the SQLite database ``source`` into the empty PostgreSQL ``target``;
    returns the rows copied per table."""
    if not is_postgres(target):
        raise MigrateError(f"--to must be a postgresql://user:password@host/db URL, got "
                           f"{target.split('://')[0]}://…")
    if not source.is_file():
        raise MigrateError(f"no SQLite database at {source}: give the data directory the "
                           f"service runs on (--data) or the file itself (--from)")
    with sqlite3.connect(f"file:{source}?mode=ro", uri=True) as probe:
        try:
            version = int(probe.execute("PRAGMA user_version").fetchone()[0])
            probe.execute("SELECT 1 FROM serves LIMIT 1")
        except sqlite3.DatabaseError as exc:
            raise MigrateError(f"{source} is not a spinscope database ({exc})") from exc
    src = connect(source)
    if version < len(MIGRATIONS):
        migrate(src)  # as `spinscope serve` would on start: forward only
    dst = connect(target)
    assert isinstance(dst, PgConnection)
    try:
        migrate(dst)
        copied: dict[str, int] = {}
        with transaction(dst):
            for table in TABLES:
                n = int(dst.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0])
                if n:
                    raise MigrateError(f"the target database already holds {n} row(s) in "
                                       f"{table}: migrate into an empty database (createdb a "
                                       f"new one); nothing was copied")
            for table in TABLES:
                src_cols = _columns(src, table, postgres=False)
                if not src_cols:
                    copied[table] = 0
                    continue
                dst_cols = set(_columns(dst, table, postgres=True))
                cols = [c for c in src_cols if c in dst_cols]
                select = ", ".join(cols)
                insert_cols = list(cols)
                if table == "tokens":  # SQLite's rowid is PostgreSQL's id column
                    select += ", rowid"
                    insert_cols.append("id")
                rows = src.execute(f"SELECT {select} FROM {table} ORDER BY rowid").fetchall()
                if rows:
                    dst.executemany(
                        f"INSERT INTO {table} ({', '.join(insert_cols)}) OVERRIDING SYSTEM "
                        f"VALUE VALUES ({', '.join('?' for _ in insert_cols)})",
                        [tuple(r) for r in rows])
                got = int(dst.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0])
                if got != len(rows):
                    raise MigrateError(f"{table}: {len(rows)} rows read, {got} written; "
                                       f"nothing was copied")
                copied[table] = got
                if "id" in dst_cols:
                    dst.execute(f"SELECT setval(pg_get_serial_sequence('{table}', 'id'), "
                                f"COALESCE((SELECT MAX(id) FROM {table}), 0) + 1, false)")
        return copied
    finally:
        dst.close()
        src.close()
