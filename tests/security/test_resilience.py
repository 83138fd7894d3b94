"""Finding 7 (in part): a held write lock made `spinscope worker` exit, and a job
failed by a full disk lost its real reason ("no space left") to "the worker
stopped … giving up"."""

from __future__ import annotations

import errno
import os
import sqlite3
import threading
from pathlib import Path

import pytest

from spinscope.service import worker as worker_mod
from spinscope.service.db import connect, migrate, transaction
from spinscope.service.jobs import SQLiteJobQueue
from spinscope.service.settings import load_settings


def _settings(tmp_path: Path):
    s = load_settings({"data": tmp_path / "data", "admin_password": "coach-pass-1"}, env={})
    s.data.mkdir(parents=True)
    conn = connect(s.database)
    migrate(conn)
    with transaction(conn):
        conn.execute("INSERT INTO practice_sessions (date, created_at) VALUES ('2026-12-18', 0)")
        conn.execute("INSERT INTO serves (session_id, source, status, created_at, updated_at) "
                     "VALUES (1, 'test', 'queued', 0, 0)")
    return s, conn


# These two replace the built-in queue's claim inside its polling loop.
BUILTIN_LOOP = pytest.mark.skipif(os.environ.get("SPINSCOPE_TEST_TASK_ENGINE") == "dramatiq",
                                  reason="the built-in queue's polling loop")


@BUILTIN_LOOP
def test_a_worker_waits_out_a_locked_database(tmp_path, monkeypatch):
    s, conn = _settings(tmp_path)
    calls = []
    real = SQLiteJobQueue.claim

    def busy_then_free(self, worker):
        calls.append(1)
        if len(calls) <= 3:
            raise sqlite3.OperationalError("database is locked")
        return real(self, worker)

    monkeypatch.setattr(SQLiteJobQueue, "claim", busy_then_free)
    monkeypatch.setattr(worker_mod, "run_job", lambda *a: None)
    SQLiteJobQueue(conn).enqueue(1, "analyze")
    stop = threading.Event()
    out: list[int] = []
    t = threading.Thread(target=lambda: out.append(worker_mod.worker_main(
        s, stop=stop, poll_s=0.05, max_jobs=1)))
    t.start()
    t.join(timeout=20)
    stop.set()
    assert not t.is_alive() and out == [1], "the worker took the job once the lock was gone"
    assert len(calls) >= 4


@BUILTIN_LOOP
def test_a_worker_still_exits_on_a_real_database_fault(tmp_path, monkeypatch):
    s, _conn = _settings(tmp_path)

    def broken(self, worker):
        raise sqlite3.OperationalError("no such table: jobs")

    monkeypatch.setattr(SQLiteJobQueue, "claim", broken)
    try:
        worker_mod.worker_main(s, stop=threading.Event(), poll_s=0.01, max_jobs=1)
    except sqlite3.OperationalError as exc:
        assert "no such table" in str(exc)
    else:
        raise AssertionError("a schema fault must not be waited out forever")


def test_a_job_failed_by_a_full_disk_keeps_that_reason(tmp_path, monkeypatch):
    s, conn = _settings(tmp_path)
    q = SQLiteJobQueue(conn)
    jid = q.enqueue(1, "analyze")

    def full(*_a, **_k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(worker_mod, "process", full)
    assert worker_mod.worker_main(s, stop=threading.Event(), poll_s=0.01, max_jobs=1) == 1
    job = conn.execute("SELECT status, error FROM jobs WHERE id = ?", (jid,)).fetchone()
    assert job["status"] == "failed" and "no space left" in job["error"].lower(), dict(job)
    serve = conn.execute("SELECT status, error FROM serves WHERE id = 1").fetchone()
    assert serve["status"] == "failed" and "no space left" in serve["error"].lower()


def test_a_request_under_a_held_write_lock_is_a_503_with_retry_after(tmp_path, monkeypatch):
    """Logins under a write lock held for 36 s returned a bare 500 after 30 s."""
    import time

    from fastapi.testclient import TestClient

    from spinscope.service import deps as api_mod
    from spinscope.service.app import create_app
    from spinscope.service.server import prepare_data

    monkeypatch.setattr(api_mod, "REQUEST_BUSY_S", 1.0)
    s = load_settings({"data": tmp_path / "data", "admin_password": "coach-pass-1"}, env={})
    prepare_data(s)
    c = TestClient(create_app(s))
    holder = connect(s.database)
    holder.execute("BEGIN IMMEDIATE")  # another process's write lock
    try:
        t = time.perf_counter()
        r = c.post("/api/auth/login", json={"username": "admin", "password": "coach-pass-1"})
        waited = time.perf_counter() - t
    finally:
        holder.execute("ROLLBACK")
    assert r.status_code == 503 and r.headers["Retry-After"] == "2", r.text
    assert "busy" in r.json()["detail"] and waited < 10
    assert c.post("/api/auth/login", json={"username": "admin",
                                           "password": "coach-pass-1"}).status_code == 200
