"""The durable job queue: atomic claims, leases, retries, lost leases, schema migrations."""

from __future__ import annotations

import sqlite3
import threading
import time
from pathlib import Path

import pytest

from spinscope.service import db, store
from spinscope.service.db import connect, migrate, now, transaction
from spinscope.service.jobs import LeaseLost, SQLiteJobQueue
from spinscope.service.store import result_summary, store_result


def _setup(path: Path, n_serves: int = 1) -> sqlite3.Connection:
    conn = connect(path)
    migrate(conn)
    with transaction(conn):
        conn.execute("INSERT INTO practice_sessions (date, created_at) VALUES ('2026-12-13', 0)")
        for _ in range(n_serves):
            conn.execute("INSERT INTO serves (session_id, source, status, created_at, "
                         "updated_at) VALUES (1, 'test', 'queued', 0, 0)")
    return conn


def test_no_double_claims_with_many_workers(tmp_path: Path) -> None:
    path = tmp_path / "q.db"
    conn = _setup(path)
    q = SQLiteJobQueue(conn)
    for _ in range(300):
        q.enqueue(1, "analyze")
    claimed: list[int] = []
    lock = threading.Lock()

    def work(k: int) -> None:
        c = connect(path)
        qq = SQLiteJobQueue(c)
        while (job := qq.claim(f"w{k}")) is not None:
            qq.complete(job.id, f"w{k}")
            with lock:
                claimed.append(job.id)
        c.close()

    threads = [threading.Thread(target=work, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(claimed) == list(range(1, 301))
    assert conn.execute("SELECT COUNT(*) FROM jobs WHERE status = 'done'").fetchone()[0] == 300


def test_a_dead_workers_job_is_requeued_then_given_up(tmp_path: Path) -> None:
    conn = _setup(tmp_path / "q.db")
    q = SQLiteJobQueue(conn, lease_s=0.2, max_attempts=2)
    jid = q.enqueue(1, "analyze")
    first = q.claim("dies")
    assert first is not None and first.attempts == 1
    assert q.claim("other") is None  # leased
    time.sleep(0.3)  # the worker was killed: no heartbeat
    second = q.claim("other")
    assert second is not None and second.id == jid and second.attempts == 2
    assert "stopped" in (second.error or "")
    with pytest.raises(LeaseLost):
        q.complete(jid, "dies")  # the dead worker's late result is refused
    time.sleep(0.3)
    assert q.claim("third") is None
    job = q.get(jid)
    assert job is not None and job.status == "failed" and "giving up" in (job.error or "")
    serve = conn.execute("SELECT status, error FROM serves WHERE id = 1").fetchone()
    assert serve["status"] == "failed" and "giving up" in serve["error"]


def test_heartbeat_keeps_the_lease(tmp_path: Path) -> None:
    conn = _setup(tmp_path / "q.db")
    q = SQLiteJobQueue(conn, lease_s=0.3)
    q.enqueue(1, "analyze")
    job = q.claim("w")
    assert job is not None
    for k in range(5):
        time.sleep(0.1)
        q.progress(job.id, "w", "detect", k, 5)
    assert q.claim("thief") is None
    got = q.get(job.id)
    assert got is not None and (got.stage, got.done, got.total) == ("detect", 4, 5)


def test_failures_retry_until_attempts_run_out(tmp_path: Path) -> None:
    conn = _setup(tmp_path / "q.db")
    q = SQLiteJobQueue(conn, max_attempts=2)
    jid = q.enqueue(1, "analyze")
    job = q.claim("w")
    assert job is not None and not q.fail(jid, "w", "flaky", retry=True)
    assert q.get(jid).status == "queued"  # type: ignore[union-attr]
    job = q.claim("w")
    assert job is not None and q.fail(jid, "w", "flaky again", retry=True)
    failed = q.get(jid)
    assert failed is not None and failed.status == "failed" and failed.error == "flaky again"
    assert q.retry(jid) and q.get(jid).status == "queued"  # type: ignore[union-attr]
    jid2 = q.enqueue(1, "analyze")
    q.claim("w")
    q.claim("w")
    assert q.fail(jid2, "w", "bad recording", retry=False)  # permanent: no retry


def test_migrations_are_versioned_and_refuse_a_newer_db(tmp_path: Path) -> None:
    conn = connect(tmp_path / "m.db")
    assert migrate(conn) == len(db.MIGRATIONS)
    assert migrate(conn) == len(db.MIGRATIONS)  # idempotent
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert conn.execute("PRAGMA foreign_keys").fetchone()[0] == 1
    conn.execute(f"PRAGMA user_version={len(db.MIGRATIONS) + 1}")
    with pytest.raises(db.SchemaError, match="newer"):
        migrate(conn)


def test_a_version_1_database_keeps_its_segments_and_gains_their_method(tmp_path: Path
                                                                        ) -> None:
    conn = connect(tmp_path / "v1.db")
    with transaction(conn):
        for stmt in db._statements(db.MIGRATIONS[0]):
            conn.execute(stmt)
        conn.execute("PRAGMA user_version=1")
        conn.execute("INSERT INTO practice_sessions (date, created_at) VALUES ('2026-12-14', 0)")
        conn.execute("INSERT INTO serves (session_id, source, status, created_at, updated_at) "
                     "VALUES (1, 'sim', 'done', 0, 0)")
        conn.execute("INSERT INTO results (serve_id, result_path, detection_json, "
                     "warnings_json, created_at) VALUES (1, 'r.json', '{}', '[]', 0)")
        conn.execute("INSERT INTO segments (serve_id, phase, spin_rps) "
                     "VALUES (1, 'pre_bounce', 80.5)")
    assert migrate(conn) == len(db.MIGRATIONS)
    row = conn.execute("SELECT spin_rps, method FROM segments").fetchone()
    assert (row["spin_rps"], row["method"]) == (80.5, "markers")


def test_a_version_3_database_gains_readings_session_names_and_a_tidy_note(tmp_path: Path
                                                                          ) -> None:
    conn = connect(tmp_path / "v3.db")
    with transaction(conn):
        for i in range(3):
            for stmt in db._statements(db.MIGRATIONS[i]):
                conn.execute(stmt)
        conn.execute("PRAGMA user_version=3")
        conn.execute("INSERT INTO machines (name, notes, reference, created_at) VALUES "
                     "('thesis OK-787 (reference)', 'the 30 settings measured in the thesis "
                     "(thesis_serves.csv)', 1, 0)")
        conn.execute("INSERT INTO practice_sessions (date, created_at) VALUES ('2026-12-17', 0)")
        conn.execute("INSERT INTO serves (session_id, source, status, created_at, updated_at) "
                     "VALUES (1, 'sim', 'done', 0, 0)")
        conn.execute("INSERT INTO results (serve_id, result_path, detection_json, "
                     "warnings_json, created_at) VALUES (1, 'r.json', '{}', '[]', 0)")
        conn.execute("INSERT INTO segments (serve_id, phase, spin_rps, confident, flags) "
                     "VALUES (1, 'pre_bounce', 80.5, 0, 'markers_near_axis')")
    assert migrate(conn) == len(db.MIGRATIONS)
    assert conn.execute("SELECT name FROM practice_sessions").fetchone()[0] == ""
    assert "csv" not in conn.execute("SELECT notes FROM machines").fetchone()[0]
    out = result_summary(conn, 1)
    assert out is not None
    seg = out["segments"]["pre_bounce"]
    # no stored reading: it is worked out from the flags, and said in words
    assert seg["reading"] == "doubtful" and seg["uncertainty_rps"] is None
    assert seg["confidence"].startswith("doubtful: The markers sit close to the spin axis")


@pytest.mark.parametrize("method", ["markers", "smear", None])
def test_the_method_of_each_segment_is_kept(tmp_path: Path, method: str | None) -> None:
    conn = _setup(tmp_path / "r.db")
    seg = {"phase": "pre_bounce", "frames": [10, 60], "spin_rps": 150.2,
           "axis": [0.0, -1.0, 0.0], "flags": [], "confident": True}
    if method is not None:
        seg["method"] = method
    with transaction(conn):
        store_result(conn, 1, {"segments": [seg], "detection": {}, "warnings": []},
                     tmp_path / "result.json")
    out = result_summary(conn, 1)
    assert out is not None
    assert out["segments"]["pre_bounce"]["method"] == (method or "markers")


def test_a_failed_write_leaves_nothing(tmp_path: Path) -> None:
    conn = _setup(tmp_path / "q.db")
    with pytest.raises(sqlite3.IntegrityError), transaction(conn):
        conn.execute("INSERT INTO players (name, created_at) VALUES ('Ann', ?)", (now(),))
        conn.execute("INSERT INTO serves (session_id, source, status, created_at, updated_at) "
                     "VALUES (99, 'x', 'queued', 0, 0)")  # no session 99: foreign key
    assert conn.execute("SELECT COUNT(*) FROM players").fetchone()[0] == 0


def test_a_capture_retry_reuses_only_a_complete_recording(short_capture, tmp_path) -> None:
    import shutil

    from spinscope.service.worker import _complete_capture

    cap, _ = short_capture
    assert _complete_capture(cap)
    partial = tmp_path / "partial"
    shutil.copytree(cap, partial)
    for p in sorted((partial / "right").glob("*.png"))[50:]:
        p.unlink()  # the worker died while recording
    assert not _complete_capture(partial)
    assert not _complete_capture(tmp_path / "nothing")


def test_a_live_session_is_held_by_one_worker_and_taken_over_when_it_dies(tmp_path: Path
                                                                          ) -> None:
    conn = _setup(tmp_path / "db.sqlite")
    sid = conn.execute("SELECT session_id FROM serves LIMIT 1").fetchone()[0]
    assert store.claim_live(conn, "w1", 0.2) is None  # nothing armed: no write either
    with transaction(conn):
        live_id = store.arm_live(conn, sid, None, {"top": 8, "bottom": 2})
    got = store.claim_live(conn, "w1", 0.2)
    assert got is not None and got["id"] == live_id and got["worker"] == "w1"
    assert store.claim_live(conn, "w2", 0.2) is None  # held
    figures = {"detected": 3, "dropped": 1, "recording": 1, "frames_seen": 900}
    assert store.renew_live(conn, live_id, "w1", 0.2, figures) == "running"
    time.sleep(0.3)  # w1 went silent past its lease
    taken = store.claim_live(conn, "w2", 5.0)
    assert taken is not None and taken["worker"] == "w2" and taken["detected"] == 3
    assert store.renew_live(conn, live_id, "w1", 0.2, figures) is None  # w1 has lost it
    with transaction(conn):
        store.disarm_live(conn, live_id)
    assert store.renew_live(conn, live_id, "w2", 5.0, figures) == "stopping"
    store.end_live(conn, live_id, "w2", None)
    row = store.latest_live(conn, sid)
    assert row is not None and row["status"] == "stopped" and row["stopped_at"]
    assert store.active_live(conn) is None
