"""The real server process: capture → result over HTTP, kill -9 of a worker, two APIs."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from server_process import Server
from spinscope.service.db import connect


@pytest.fixture
def data(tmp_path: Path) -> Path:
    return tmp_path / "data"


@pytest.fixture
def server(data: Path) -> Iterator[Server]:
    s = Server(data)
    yield s
    s.stop()


def wait_done(s: Server, job_id: int, timeout: float = 240) -> dict:
    t_end = time.time() + timeout
    while time.time() < t_end:
        job = s.get(f"/api/jobs/{job_id}").json()
        if job["status"] in ("done", "failed"):
            return job
        time.sleep(0.5)
    raise TimeoutError(f"job {job_id}: {job}")


def stage_line(s: Server, job_id: int, timeout: float = 30) -> str:
    """The worker's log line of a job's seconds per stage (written after the
    recording is trimmed, which is after the job is done)."""
    t_end = time.time() + timeout
    while time.time() < t_end:
        m = re.search(rf"job {job_id}: (.*)", Path(s.log.name).read_text(errors="replace"))
        if m:
            return m.group(1)
        time.sleep(0.3)
    raise TimeoutError(f"no stage line for job {job_id}")


# 25–56 s: the same path (a real server and worker, capture → progress events →
# a stored result within 3 % of the truth) is what tests/test_dashboard.py's
# capture drives from a browser in the default suite; make test-all runs both.
@pytest.mark.slow
def test_capture_to_result_over_http_with_progress_events(server: Server) -> None:
    sid = server.post("/api/sessions", {"machine_id": 1}).json()["id"]
    t0 = time.time()
    r = server.post("/api/serves/capture", {"session_id": sid, "top": 8, "bottom": 2,
                                            "seed": 3})
    assert r.status_code == 202, r.text
    job_id = r.json()["job"]["id"]
    stages = []
    with httpx.stream("GET", f"{server.url}/api/jobs/{job_id}/events", headers=server.h,
                      timeout=300) as resp:
        event = ""
        for line in resp.iter_lines():
            if line.startswith("event: "):
                event = line[7:]
            elif line.startswith("data: "):
                stages.append(json.loads(line[6:])["stage"])
                if event == "end":
                    break
    assert {"capture", "detect"} <= set(stages) and stages[-1] == "done", stages
    serve = server.get(f"/api/serves/{r.json()['serve']['id']}").json()
    assert serve["status"] == "done", serve
    truth = json.loads(Path(serve["capture_dir"] + ".truth.json").read_text())
    pre = serve["result"]["segments"]["pre_bounce"]
    assert pre["spin_rps"] == pytest.approx(truth["segments"][0]["spin_rps"], rel=0.03)
    print(f"capture request → stored result: {time.time() - t0:.1f} s")
    assert re.fullmatch(r"recorded in [\d.]+ s, measured in [\d.]+ s, stored in [\d.]+ s, "
                        r"trimmed in [\d.]+ s", stage_line(server, job_id))


def _import(s: Server, data: Path, src: Path, name: str, sid: int) -> dict:
    shutil.copytree(src, data / "imports" / name)
    r = s.post("/api/serves/import", {"session_id": sid, "path": name})
    assert r.status_code == 202, r.text
    return r.json()


def test_kill_9_of_a_worker_mid_job_loses_nothing(server: Server, data: Path,
                                                  short_capture) -> None:
    cap, _truth = short_capture
    sid = server.post("/api/sessions", {}).json()["id"]
    queued = _import(server, data, cap, "k9", sid)
    job_id = queued["job"]["id"]
    t_end = time.time() + 120
    while time.time() < t_end:
        job = server.get(f"/api/jobs/{job_id}").json()
        if job["status"] == "running" and job["stage"] == "detect" and (job["done"] or 0) > 10:
            break
        time.sleep(0.2)
    pid = int(job["worker"].rsplit(":", 1)[1])
    os.kill(pid, signal.SIGKILL)
    done = wait_done(server, job_id)
    assert done["status"] == "done" and done["attempts"] == 2, done
    conn = connect(data / "spinscope.db")
    assert conn.execute("SELECT COUNT(*) FROM results").fetchone()[0] == 1
    serve = server.get(f"/api/serves/{queued['serve']['id']}").json()
    assert serve["status"] == "done" and serve["result"]["segments"]["pre_bounce"]["spin_rps"]
    # The attempt that finished logs its stages (an import has no recording).
    took = stage_line(server, job_id)
    assert re.fullmatch(r"measured in [\d.]+ s, stored in [\d.]+ s, trimmed in [\d.]+ s",
                        took), took


@pytest.mark.slow  # 45 s: two API processes and a worker; make test-all runs it
def test_two_api_processes_share_one_queue_without_duplicates(server: Server, data: Path,
                                                              short_capture) -> None:
    cap, _ = short_capture
    other = Server(data)
    try:
        sid = server.post("/api/sessions", {}).json()["id"]
        jobs = [_import(s, data, cap, f"two-{k}", sid)["job"]["id"]
                for k, s in enumerate([server, other, server, other])]
        for j in jobs:
            assert wait_done(other, j)["status"] == "done"
        conn = connect(data / "spinscope.db")
        rows = conn.execute("SELECT serve_id, COUNT(*) FROM results GROUP BY serve_id").fetchall()
        assert len(rows) == 4 and all(n == 1 for _sid, n in rows)
        workers = {r[0] for r in conn.execute("SELECT DISTINCT worker FROM jobs")}
        assert conn.execute("SELECT COUNT(*) FROM jobs").fetchone()[0] == 4
        segs = conn.execute("SELECT COUNT(*) FROM segments").fetchone()[0]
        assert segs == 8, workers
    finally:
        other.stop()


def _children(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def _gone(pids: set[int], timeout: float = 20) -> bool:
    t_end = time.time() + timeout
    while time.time() < t_end:
        if not any(Path(f"/proc/{p}").exists() for p in pids):
            return True
        time.sleep(0.2)
    return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL])
def test_workers_do_not_outlive_the_server(data: Path, how: signal.Signals) -> None:
    # SIGTERM: the server shuts its workers down; kill -9: they notice the
    # parent is gone and stop (after a job in hand, none here).
    s = Server(data, workers=2)
    workers = _children(s.proc.pid)
    assert len(workers) >= 2
    os.kill(s.proc.pid, how)
    s.proc.wait(20)
    s.log.close()
    assert _gone(workers), f"workers {workers} still running after {how.name}"
