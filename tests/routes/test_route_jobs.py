"""The jobs router: list, read, retry only a failed job, and follow one's events."""

from __future__ import annotations

from api_helpers import make_session
from fastapi.testclient import TestClient

from spinscope.service.db import connect
from spinscope.service.jobs import SQLiteJobQueue


def test_jobs_are_listed_retried_when_failed_and_followed(client: TestClient, coach,
                                                          settings) -> None:
    sid = make_session(client, coach)
    r = client.post("/api/serves/capture", json={"session_id": sid, "top": 8, "bottom": 2},
                    headers=coach)
    job = r.json()["job"]
    assert job["status"] == "queued" and job["kind"] == "capture"
    assert [j["id"] for j in client.get("/api/jobs", headers=coach).json()] == [job["id"]]
    assert client.get("/api/jobs?status=failed", headers=coach).json() == []
    assert client.get("/api/jobs?status=lost", headers=coach).status_code == 422
    r = client.post(f"/api/jobs/{job['id']}/retry", headers=coach)
    assert r.status_code == 409 and "only failed jobs retry" in r.json()["detail"]
    q = SQLiteJobQueue(connect(settings.database))
    claimed = q.claim("w1")
    assert claimed is not None and claimed.id == job["id"]
    q.fail(job["id"], "w1", "the camera was unplugged", retry=False)
    failed = client.get(f"/api/jobs/{job['id']}", headers=coach).json()
    assert failed["status"] == "failed" and failed["error"] == "the camera was unplugged"
    again = client.post(f"/api/jobs/{job['id']}/retry", headers=coach)
    assert again.status_code == 200 and again.json()["status"] == "queued"
    serve = client.get(f"/api/serves/{again.json()['serve_id']}", headers=coach).json()
    assert serve["status"] == "queued" and serve["error"] is None
    claimed = q.claim("w1")
    q.complete(job["id"], "w1")
    with client.stream("GET", f"/api/jobs/{job['id']}/events", headers=coach) as ev:
        text = "".join(ev.iter_text())
    assert "event: progress" in text and text.rstrip().split("\n")[-2] == "event: end"
    assert client.get("/api/jobs/999", headers=coach).status_code == 404
    assert client.post("/api/jobs/999/retry", headers=coach).status_code == 404
