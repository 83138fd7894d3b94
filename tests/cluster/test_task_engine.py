"""The Dramatiq task engine behind the job queue, on a real PostgreSQL and a real
redis, with worker processes as a club runs them: a worker killed with ``kill -9``
in the middle of a job loses no job and makes no second result."""

from __future__ import annotations

import os
import signal

import httpx
import pytest
from api_helpers import PASSWORD, zip_dir
from procs import Procs, club_env, wait_until

from spinscope.service.db import connect


@pytest.fixture
def club(tmp_path, postgres, redis_server):
    procs = Procs(tmp_path / "logs")
    env = club_env(tmp_path / "data", postgres.new_database(), redis_server.url)
    yield procs, env
    procs.stop_all()


def _login(api: str) -> dict[str, str]:
    r = httpx.post(f"{api}/api/auth/login", json={"username": "admin", "password": PASSWORD})
    r.raise_for_status()
    return {"Authorization": f"Bearer {r.json()['token']}"}


def _upload(api: str, h: dict[str, str], cap) -> dict:
    sid = httpx.post(f"{api}/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
    r = httpx.post(f"{api}/api/serves/upload?session_id={sid}", content=zip_dir(cap),
                   headers={**h, "Content-Type": "application/zip"}, timeout=60)
    assert r.status_code == 202, r.text
    return r.json()


def test_kill_9_of_a_worker_mid_job_gives_exactly_one_result(club, short_capture) -> None:
    procs, env = club
    cap, truth = short_capture
    api = procs.api("api", env)
    h = _login(api)
    workers = {procs.start(f"worker{i}", ["worker", "--workers", "1"], env).pid: f"worker{i}"
               for i in (1, 2)}
    queued = _upload(api, h, cap)
    job_id, serve_id = queued["job"]["id"], queued["serve"]["id"]

    def running():
        j = httpx.get(f"{api}/api/jobs/{job_id}", headers=h).json()
        return j if j["status"] == "running" and j["stage"] not in (None, "starting") else None

    first = wait_until(running, 90)
    holder = int(first["worker"].rsplit(":", 1)[1])
    assert holder in workers
    os.kill(holder, signal.SIGKILL)  # mid-job: its stage was already past starting

    def finished():
        j = httpx.get(f"{api}/api/jobs/{job_id}", headers=h).json()
        return j if j["status"] in ("done", "failed") else None

    job = wait_until(finished, 120, every_s=0.3)
    assert job["status"] == "done", (job, procs.log("worker1")[-2000:],
                                     procs.log("worker2")[-2000:])
    assert job["attempts"] == 2 and int(job["worker"].rsplit(":", 1)[1]) != holder
    conn = connect(env["SPINSCOPE_DATABASE_URL"])
    assert conn.execute("SELECT COUNT(*) FROM results WHERE serve_id = ?",
                        (serve_id,)).fetchone()[0] == 1
    assert conn.execute("SELECT COUNT(*) FROM segments WHERE serve_id = ?",
                        (serve_id,)).fetchone()[0] >= 1
    conn.close()
    serve = httpx.get(f"{api}/api/serves/{serve_id}", headers=h).json()
    assert serve["status"] == "done"
    pre = serve["result"]["segments"]["pre_bounce"]
    assert pre["spin_rps"] == pytest.approx(truth["segments"][0]["spin_rps"], rel=0.02)
    survivor = next(n for pid, n in workers.items() if pid != holder)
    assert "attempt 2" in procs.log(survivor)
