"""A club's throughput: serves per minute with 1, 2 and 4 workers, the queue's own
cost per job, and what each extra machine would add.

    python bench/scale.py [--serves 8] [--workers 1,2,4] [--jobs 200]

On this machine, with real servers started in temporary folders (Debian's
PostgreSQL and redis-server, as the cluster tests start them) and the club's
processes (`spinscope worker`, the Dramatiq task engine):

1. One simulated serve (110 frames, top-spin) is rendered and cropped the way a
   capture station uploads it. For each worker count, ``--serves`` copies are
   queued at once to idle workers; the time from the first enqueue to the last
   stored result gives serves per minute.
2. The queue's own cost: ``--jobs`` jobs that do nothing are sent through the
   same path (enqueue with its message, delivery, claim by id, completion with
   the result's transaction) by one in-process Dramatiq worker — milliseconds
   per job, the ceiling on jobs per minute a club's queue carries — and, for
   comparison, through the built-in queue on PostgreSQL and on SQLite.
3. Per extra machine: its workers add what one worker does here per core, as
   long as the queue's ceiling is far away (it is: see 2).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "tests" / "cluster"))
sys.path.insert(0, str(ROOT / "tests" / "routes"))

PASSWORD = "bench-pass-1"


def cropped_capture(root: Path) -> Path:
    from spinscope.capture import open_capture, write_crop_stream
    from spinscope.sim.simulate import SimConfig, simulate_capture

    full = root / "full"
    simulate_capture(full, SimConfig(top=7, bottom=4, frames=110, seed=11, t_launch=0.02),
                     workers=2, frames_as="npy")
    cap = open_capture(full)
    out = root / "cropped"
    out.mkdir()
    shutil.copy(full / "rig.json", out / "rig.json")
    meta = json.loads((full / "capture.json").read_text())
    for view in ("left", "right"):
        stack = np.stack([cap.stream(view).read(i) for i in range(cap.frame_count)])
        write_crop_stream(out / f"{view}.crops.npz", stack)
        meta[view] = f"{view}.crops.npz"
    (out / "capture.json").write_text(json.dumps(meta))
    shutil.rmtree(full)
    return out


def throughput(pg, redis_url: str, capture: Path, workers: int, serves: int,
               tmp: Path) -> dict[str, float]:
    from api_helpers import zip_dir
    from fastapi.testclient import TestClient
    from procs import Procs, club_env

    from spinscope.service.app import create_app
    from spinscope.service.db import connect
    from spinscope.service.server import prepare_data
    from spinscope.service.settings import load_settings

    url = pg.new_database()
    data = tmp / f"data-{workers}"
    env = club_env(data, url, redis_url, SPINSCOPE_LEASE_S="30")
    s = load_settings({"data": data, "database_url": url, "task_engine": "dramatiq",
                       "broker_url": redis_url, "admin_password": PASSWORD, "lease_s": 30},
                      env={})
    prepare_data(s)
    client = TestClient(create_app(s))
    h = {"Authorization": "Bearer " + client.post("/api/auth/login", json={
        "username": "admin", "password": PASSWORD}).json()["token"]}
    procs = Procs(tmp / f"logs-{workers}")
    try:
        for i in range(workers):
            procs.start(f"worker{i}", ["worker", "--workers", "1"], env)
        time.sleep(8)  # the workers import and connect: not part of a serve's cost
        sid = client.post("/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
        body = zip_dir(capture)
        t0 = time.perf_counter()
        jobs = []
        for _ in range(serves):
            r = client.post(f"/api/serves/upload?session_id={sid}", content=body,
                            headers={**h, "Content-Type": "application/zip"})
            jobs.append(r.json()["job"]["id"])
        queued = time.perf_counter() - t0
        conn = connect(url)
        while True:
            rows = conn.execute("SELECT status FROM jobs").fetchall()
            if all(r[0] in ("done", "failed") for r in rows):
                break
            time.sleep(0.2)
        wall = time.perf_counter() - t0
        failed = sum(r[0] == "failed" for r in rows)
        took = [r[0] - r[1] for r in conn.execute(
            "SELECT finished_at, started_at FROM jobs WHERE status = 'done'").fetchall()]
        conn.close()
    finally:
        procs.stop_all()
    return {"workers": workers, "serves": serves, "wall_s": wall, "queued_s": queued,
            "per_min": 60 * serves / wall, "job_median_s": float(np.median(took)),
            "failed": failed}


def queue_overhead(pg, redis_url: str, jobs: int, tmp: Path) -> dict[str, float]:
    """ms per job through the queue alone: enqueue (+ message), delivery, claim by id,
    completion in its transaction; the job itself does nothing."""
    import dramatiq

    from spinscope.service.db import connect, migrate, transaction
    from spinscope.service.jobs import (
        DRAMATIQ_QUEUE,
        DramatiqJobQueue,
        SQLiteJobQueue,
        dramatiq_actor,
    )

    def serves(conn, n: int) -> list[int]:
        with transaction(conn):
            conn.execute("INSERT INTO practice_sessions (date, created_at) VALUES ('x', 0)")
            sid = conn.execute("SELECT MAX(id) FROM practice_sessions").fetchone()[0]
            return [int(conn.execute(
                "INSERT INTO serves (session_id, source, status, created_at, updated_at) "
                "VALUES (?, 'bench', 'queued', 0, 0)", (sid,)).lastrowid) for _ in range(n)]

    out: dict[str, float] = {}
    # The task engine: one in-process Dramatiq worker thread claims and completes.
    url = pg.new_database()
    conn = connect(url)
    migrate(conn)
    ids = serves(conn, jobs)
    wconn = connect(url)
    wq = DramatiqJobQueue(wconn, 30, 3, redis_url)
    done = threading.Event()
    count = [0]

    def handle(job_id: int) -> None:
        job = wq.claim("bench", job_id=job_id)
        if job is not None:
            with transaction(wconn):
                wq.complete(job.id, "bench", conn=wconn)
        count[0] += 1
        if count[0] >= jobs:
            done.set()

    actor = dramatiq_actor(redis_url, 30, fn=handle)
    engine = dramatiq.Worker(actor.broker, queues={DRAMATIQ_QUEUE}, worker_threads=1,
                             worker_timeout=100)
    engine.queue_prefetch = 1
    engine.start()
    q = DramatiqJobQueue(conn, 30, 3, redis_url)
    t0 = time.perf_counter()
    for sid in ids:
        q.enqueue(sid, "analyze", {})
    done.wait(300)
    out["dramatiq_postgres_ms"] = 1000 * (time.perf_counter() - t0) / jobs
    engine.stop()
    actor.broker.close()
    # The built-in queue, polled (what `make run` uses), on PostgreSQL and SQLite.
    for name, target in (("builtin_postgres_ms", pg.new_database()),
                         ("builtin_sqlite_ms", tmp / "bench.db")):
        c = connect(target)
        migrate(c)
        ids = serves(c, jobs)
        bq = SQLiteJobQueue(c, 30, 3)
        t0 = time.perf_counter()
        for sid in ids:
            bq.enqueue(sid, "analyze", {})
        for _ in ids:
            job = bq.claim("bench")
            assert job is not None
            with transaction(c):
                bq.complete(job.id, "bench", conn=c)
        out[name] = 1000 * (time.perf_counter() - t0) / jobs
        c.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--serves", type=int, default=8)
    ap.add_argument("--workers", default="1,2,4")
    ap.add_argument("--jobs", type=int, default=200)
    a = ap.parse_args()
    from servers import Postgres, Redis

    cores = os.cpu_count() or 1
    tmp = Path(tempfile.mkdtemp(prefix="spinscope-scale-"))
    pg = Postgres(tmp / "pg")
    redis = Redis(tmp / "redis")
    try:
        redis_v = subprocess.run(["redis-server", "--version"], capture_output=True,
                                 text=True).stdout.split()[2]
        print(f"machine: {cores} cores; PostgreSQL {pg.bin.parent.name}, redis {redis_v}")
        t = time.perf_counter()
        capture = cropped_capture(tmp)
        size = sum(p.stat().st_size for p in capture.iterdir()) / 1e6
        print(f"serve: 110 frames, cropped as a station uploads it ({size:.0f} MB), "
              f"rendered in {time.perf_counter() - t:.0f} s")
        rows = []
        for k in (int(x) for x in a.workers.split(",")):
            r = throughput(pg, redis.url, capture, k, a.serves, tmp)
            rows.append(r)
            print(f"  {k} worker(s): {r['serves']} serves in {r['wall_s']:.1f} s "
                  f"(queued in {r['queued_s']:.1f} s) → {r['per_min']:.1f} serves/min; "
                  f"a job {r['job_median_s']:.1f} s median; {r['failed']} failed", flush=True)
        ov = queue_overhead(pg, redis.url, a.jobs, tmp)
        print(f"queue's own cost per job ({a.jobs} empty jobs): Dramatiq on redis + PostgreSQL "
              f"{ov['dramatiq_postgres_ms']:.1f} ms (enqueue, message, claim, completion); "
              f"built-in queue {ov['builtin_postgres_ms']:.1f} ms on PostgreSQL, "
              f"{ov['builtin_sqlite_ms']:.1f} ms on SQLite")
        by = {r["workers"]: r["per_min"] for r in rows}
        per_core = by.get(1, rows[0]["per_min"])
        here = by.get(cores, max(by.values()))
        ceiling = 60_000 / ov["dramatiq_postgres_ms"]
        print(f"expected per extra machine: a {cores}-core machine like this one, with "
              f"{cores} workers, adds ≈ {here:.1f} serves/min (measured here, with the API, "
              f"PostgreSQL and redis on the same cores) up to ≈ {cores * per_core:.0f}/min "
              f"when they run elsewhere ({per_core:.1f}/min per worker on a core of its own); "
              f"more workers than cores add nothing (4 here: {by.get(4, float('nan')):.1f}/min)"
              f". The queue itself carries ≈ {ceiling:.0f} jobs/min: not the limit before "
              f"≈ {ceiling / per_core:.0f} busy workers")
    finally:
        pg.stop()
        redis.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
