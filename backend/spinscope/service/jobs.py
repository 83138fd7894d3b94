"""The durable job queue.

:class:`JobQueue` is the small interface the service uses; :class:`SQLiteJobQueue`
is the embedded default, a table in the service's own database. A worker
*claims* a job atomically (one ``UPDATE … RETURNING``, so two workers never get
the same job) and holds a lease it renews with every progress report. A job
whose worker died (``kill -9``, power cut) keeps ``running`` until its lease
runs out; the next claim puts it back in the queue, or fails it for good after
``max_attempts`` tries, with the reason kept. A deployment that outgrows one
machine uses :class:`DramatiqJobQueue`: the same table, with the Dramatiq task
engine (on redis) delivering its jobs to workers on any machine.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Protocol

from .db import now, transaction


@dataclass(frozen=True)
class Job:
    id: int
    serve_id: int
    kind: str
    status: str
    payload: dict[str, Any]
    attempts: int
    max_attempts: int
    error: str | None
    stage: str | None
    done: int | None
    total: int | None
    worker: str | None
    created_at: float
    started_at: float | None
    finished_at: float | None

    @staticmethod
    def from_row(row: sqlite3.Row) -> Job:
        d = dict(row)
        d["payload"] = json.loads(d.pop("payload") or "{}")
        d.pop("lease_until", None)
        d.pop("sent_at", None)
        return Job(**d)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class LeaseLost(RuntimeError):
    """The job was taken away from this worker (its lease ran out)."""


class JobQueue(Protocol):
    def enqueue(self, serve_id: int, kind: str, payload: dict[str, Any] | None = None,
                conn: sqlite3.Connection | None = None) -> int: ...

    def claim(self, worker: str, job_id: int | None = None) -> Job | None: ...

    def progress(self, job_id: int, worker: str, stage: str, done: int, total: int) -> None: ...

    def complete(self, job_id: int, worker: str) -> None: ...

    def fail(self, job_id: int, worker: str, error: str, retry: bool) -> bool: ...

    def get(self, job_id: int) -> Job | None: ...


class SQLiteJobQueue:
    """:class:`JobQueue` on the service's SQLite database (WAL, one host)."""

    def __init__(self, conn: sqlite3.Connection, lease_s: float = 60.0, max_attempts: int = 3):
        self.conn = conn
        self.lease_s = lease_s
        self.max_attempts = max_attempts

    def enqueue(self, serve_id: int, kind: str, payload: dict[str, Any] | None = None,
                conn: sqlite3.Connection | None = None) -> int:
        """Queue a job; pass ``conn`` to make it part of the caller's open transaction."""
        c = conn or self.conn
        sql = ("INSERT INTO jobs (serve_id, kind, status, payload, max_attempts, created_at) "
               "VALUES (?, ?, 'queued', ?, ?, ?)")
        args = (serve_id, kind, json.dumps(payload or {}), self.max_attempts, now())
        if conn is not None:
            return int(c.execute(sql, args).lastrowid or 0)
        with transaction(c):
            return int(c.execute(sql, args).lastrowid or 0)

    def _reap(self) -> None:
        """Requeue (or give up on) running jobs whose lease has run out."""
        t = now()
        dead = self.conn.execute(
            "UPDATE jobs SET status = 'failed', finished_at = ?, worker = NULL, "
            "error = 'the worker stopped (killed or crashed) during attempt ' || attempts || "
            "' of ' || max_attempts || '; giving up' "
            "WHERE status = 'running' AND lease_until < ? AND attempts >= max_attempts "
            "RETURNING serve_id, error", (t, t)).fetchall()
        for row in dead:  # the job's serve fails with it (the recording stays)
            self.conn.execute("UPDATE serves SET status = 'failed', error = ?, updated_at = ? "
                              "WHERE id = ?", (row["error"], t, row["serve_id"]))
        self.conn.execute(
            "UPDATE jobs SET status = 'queued', worker = NULL, lease_until = NULL, "
            "error = 'the worker stopped (killed or crashed) during attempt ' || attempts "
            "WHERE status = 'running' AND lease_until < ?", (t,))

    def claim(self, worker: str, job_id: int | None = None) -> Job | None:
        """The oldest queued job — or job ``job_id``, if it is still queued (a
        live session's worker measuring the serve it holds in memory)."""
        pick = "SELECT id FROM jobs WHERE status = 'queued' ORDER BY id LIMIT 1" \
            if job_id is None else "SELECT id FROM jobs WHERE status = 'queued' AND id = ?"
        with transaction(self.conn):
            self._reap()
            row = self.conn.execute(
                "UPDATE jobs SET status = 'running', worker = ?, attempts = attempts + 1, "
                "lease_until = ?, started_at = ?, stage = 'starting', done = 0, total = 0 "
                f"WHERE id = ({pick}) RETURNING *",
                (worker, now() + self.lease_s, now(), *(() if job_id is None else (job_id,)))
            ).fetchone()
        return Job.from_row(row) if row else None

    def _owned(self, job_id: int, worker: str) -> None:
        self._owned_on(self.conn, job_id, worker)

    def progress(self, job_id: int, worker: str, stage: str, done: int, total: int) -> None:
        with transaction(self.conn):
            self._owned(job_id, worker)
            self.conn.execute("UPDATE jobs SET stage = ?, done = ?, total = ?, lease_until = ? "
                              "WHERE id = ?", (stage, done, total, now() + self.lease_s, job_id))

    def complete(self, job_id: int, worker: str, conn: sqlite3.Connection | None = None) -> None:
        """Mark done; with ``conn`` inside the caller's transaction (with the result)."""
        c = conn or self.conn

        def run() -> None:
            self._owned_on(c, job_id, worker)
            c.execute("UPDATE jobs SET status = 'done', stage = 'done', finished_at = ?, "
                      "lease_until = NULL, error = NULL WHERE id = ?", (now(), job_id))

        if conn is not None:
            run()
        else:
            with transaction(c):
                run()

    @staticmethod
    def _owned_on(c: sqlite3.Connection, job_id: int, worker: str) -> None:
        row = c.execute("SELECT status, worker FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None or row["status"] != "running" or row["worker"] != worker:
            raise LeaseLost(f"job {job_id} is no longer held by {worker}")

    def fail(self, job_id: int, worker: str, error: str, retry: bool) -> bool:
        """Record a failure; requeue when ``retry`` and attempts are left.
        Returns True when the job failed for good."""
        with transaction(self.conn):
            self._owned(job_id, worker)
            row = self.conn.execute("SELECT attempts, max_attempts FROM jobs WHERE id = ?",
                                    (job_id,)).fetchone()
            final = not retry or row["attempts"] >= row["max_attempts"]
            self.conn.execute(
                "UPDATE jobs SET status = ?, error = ?, worker = NULL, lease_until = NULL, "
                "finished_at = ? WHERE id = ?",
                ("failed" if final else "queued", error, now() if final else None, job_id))
        return final

    def dispatch(self) -> None:
        """Hand the jobs queued in the caller's transaction to the task engine
        (after it committed): nothing to do for this queue, its workers poll."""

    def get(self, job_id: int) -> Job | None:
        row = self.conn.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return Job.from_row(row) if row else None

    def retry(self, job_id: int) -> bool:
        """Put a failed job back in the queue with fresh attempts (a coach's retry)."""
        with transaction(self.conn):
            cur = self.conn.execute(
                "UPDATE jobs SET status = 'queued', attempts = 0, error = NULL, "
                "finished_at = NULL, stage = NULL WHERE id = ? AND status = 'failed'", (job_id,))
        return cur.rowcount == 1


# -- a club's queue: the Dramatiq task engine ----------------------------------------

#: the Dramatiq queue and actor every spinscope job message goes through
DRAMATIQ_QUEUE = "spinscope"
DRAMATIQ_ACTOR = "spinscope_job"


class DramatiqJobQueue(SQLiteJobQueue):
    """:class:`JobQueue` for a club: the jobs table stays the record (status,
    attempts and their reasons, progress, the lease that fences a result to
    one worker), and the Dramatiq task engine on redis delivers each job's id
    to a worker on any machine, at least once.

    * A message is sent when the job's transaction has committed (``dispatch``;
      a job queued inside a caller's transaction waits for it). Each worker
      also re-sends, every few seconds, jobs queued without a message (the API
      died between its commit and the send) — a duplicate is harmless: a
      worker takes a job only through :meth:`claim` by id, atomic.
    * A worker killed mid-job stops sending Dramatiq's heartbeat; after
      ``lease_s`` the broker gives its unacknowledged message to another
      worker, whose claim finds the lease run out and takes the job (attempt
      2, the reason kept). A message that arrives while the job's lease still
      runs is sent back with a delay until the lease ends or the job is done.
    * A retry (a failure worth trying again) is a new message, delayed
      2^attempts seconds; a coach's retry too, at once.
    """

    def __init__(self, conn: Any, lease_s: float, max_attempts: int, broker_url: str):
        super().__init__(conn, lease_s, max_attempts)
        self.actor = _sender(broker_url, lease_s)
        self.pending: list[int] = []

    def enqueue(self, serve_id: int, kind: str, payload: dict[str, Any] | None = None,
                conn: Any = None) -> int:
        job_id = super().enqueue(serve_id, kind, payload, conn)
        if conn is None:
            self.send(job_id)
        else:
            self.pending.append(job_id)  # sent by dispatch(), after the caller commits
        return job_id

    def dispatch(self) -> None:
        while self.pending:
            self.send(self.pending.pop(0))

    def send(self, job_id: int, delay_s: float = 0.0) -> None:
        self.actor.send_with_options(args=(job_id,), delay=int(delay_s * 1000) or None)
        with transaction(self.conn):
            self.conn.execute("UPDATE jobs SET sent_at = ? WHERE id = ?", (now(), job_id))

    def fail(self, job_id: int, worker: str, error: str, retry: bool) -> bool:
        final = super().fail(job_id, worker, error, retry)
        if not final:
            job = self.get(job_id)
            self.send(job_id, delay_s=2.0 ** (job.attempts if job else 1))
        return final

    def retry(self, job_id: int) -> bool:
        ok = super().retry(job_id)
        if ok:
            self.send(job_id)
        return ok

    def resend_unsent(self, older_than_s: float = 2.0, lost_after_s: float | None = None
                      ) -> int:
        """Send the jobs queued without a message for ``older_than_s``, those
        whose message went ``lost_after_s`` ago without a worker taking them (a
        broker restarted without its data), and those whose worker died with no
        message left to hand on (its lease out for another ``lease_s``); returns
        how many."""
        t = now()
        lost = lost_after_s if lost_after_s is not None else max(600.0, 10 * self.lease_s)
        ids = [int(r[0]) for r in self.conn.execute(
            "SELECT id FROM jobs WHERE (status = 'queued' AND ((sent_at IS NULL AND "
            "created_at < ?) OR sent_at < ?)) OR (status = 'running' AND lease_until < ? "
            "AND (sent_at IS NULL OR sent_at < ?)) ORDER BY id LIMIT 100",
            (t - older_than_s, t - lost, t - self.lease_s, t - self.lease_s)).fetchall()]
        for job_id in ids:
            self.send(job_id)
        return len(ids)


def dramatiq_actor(broker_url: str, lease_s: float, fn: Any = None) -> Any:
    """The Dramatiq actor of spinscope's jobs on the redis at ``broker_url``: its
    ``send_with_options`` queues a job id; ``fn`` (a worker's) runs one."""
    import dramatiq
    from dramatiq.brokers.redis import MAINTENANCE_SCALE, RedisBroker

    broker = RedisBroker(url=broker_url, heartbeat_timeout=int(lease_s * 1000),
                         maintenance_chance=MAINTENANCE_SCALE // 10,
                         dead_message_ttl=7 * 86400 * 1000)
    return dramatiq.Actor(fn or _never_here, broker=broker, actor_name=DRAMATIQ_ACTOR,
                          queue_name=DRAMATIQ_QUEUE, priority=0,
                          options={"max_retries": 0, "time_limit": 6 * 3600 * 1000})


@lru_cache(maxsize=4)
def _sender(broker_url: str, lease_s: float) -> Any:
    """One broker connection per process for sending (a request builds a queue)."""
    return dramatiq_actor(broker_url, lease_s)


def _never_here(job_id: int) -> None:  # pragma: no cover - an API process runs no jobs
    raise RuntimeError("the API process does not run jobs")


def make_queue(conn: Any, settings: Any) -> SQLiteJobQueue:
    """The queue the settings choose: the built-in one, or Dramatiq's."""
    if settings.task_engine == "dramatiq":
        return DramatiqJobQueue(conn, settings.lease_s, settings.max_attempts,
                                settings.broker_url)
    return SQLiteJobQueue(conn, settings.lease_s, settings.max_attempts)
