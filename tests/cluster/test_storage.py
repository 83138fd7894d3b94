"""Recordings in an S3-compatible store: the API and the worker share no disk
(each has its own data directory), only the database, the broker and the store.
The worker fetches the upload, measures it, and leaves in the store what a
volume would keep (the ball crops and review frames, not the full frames)."""

from __future__ import annotations

import httpx
import pytest
from api_helpers import PASSWORD, zip_dir
from procs import Procs, club_env, wait_until


def test_a_recording_in_the_store_is_measured_by_a_worker_on_another_disk(
        tmp_path, postgres, redis_server, s3_server, short_capture) -> None:
    cap, truth = short_capture
    procs = Procs(tmp_path / "logs")
    db = postgres.new_database()
    store = {"SPINSCOPE_STORAGE_URL": f"s3://{s3_server.bucket}/club",
             "SPINSCOPE_S3_ENDPOINT_URL": s3_server.url, **s3_server.env}
    api_env = club_env(tmp_path / "api-disk", db, redis_server.url, **store)
    worker_env = club_env(tmp_path / "worker-disk", db, redis_server.url, **store)
    try:
        api = procs.api("api", api_env)
        h = {"Authorization": "Bearer " + httpx.post(f"{api}/api/auth/login", json={
            "username": "admin", "password": PASSWORD}).json()["token"]}
        sid = httpx.post(f"{api}/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
        r = httpx.post(f"{api}/api/serves/upload?session_id={sid}", content=zip_dir(cap),
                       headers={**h, "Content-Type": "application/zip"}, timeout=120)
        assert r.status_code == 202, r.text
        serve_id, job_id = r.json()["serve"]["id"], r.json()["job"]["id"]
        prefix = f"club/session-{sid:05d}/serve-{serve_id:06d}/"
        keys = s3_server.keys(prefix)
        assert prefix + "capture.json" in keys and any("/left/" in k for k in keys)
        # Off the API's disk once it is in the store.
        assert not list((tmp_path / "api-disk" / "sessions").glob("session-*/serve-*/*"))
        procs.start("worker", ["worker", "--workers", "1"], worker_env)

        def finished():
            j = httpx.get(f"{api}/api/jobs/{job_id}", headers=h).json()
            return j if j["status"] in ("done", "failed") else None

        job = wait_until(finished, 240, every_s=0.5)
        assert job["status"] == "done", (job, procs.log("worker")[-3000:])

        def pruned():  # (after its result is stored, the worker cuts the recording down)
            s = httpx.get(f"{api}/api/serves/{serve_id}", headers=h).json()
            return s if s["frames_kept"] == "crops" else None

        serve = wait_until(pruned, 60, every_s=0.5)
        assert serve["result"]["segments"]["pre_bounce"]["spin_rps"] == pytest.approx(
            truth["segments"][0]["spin_rps"], rel=0.02)
        # The same retention as on a volume: result, crops and review frames; no full frames.
        kept = s3_server.keys(prefix)
        assert prefix + "result.json" in kept and prefix + "review/index.json" in kept
        assert not any(k.startswith((prefix + "left/", prefix + "right/")) for k in kept)
        # The worker keeps no copy; the API reads the result and a review frame from the store.
        assert not list((tmp_path / "worker-disk" / "sessions").glob("session-*/serve-*/*"))
        res = httpx.get(f"{api}/api/serves/{serve_id}/result.json", headers=h)
        assert res.status_code == 200 and res.json()["format"] == "spinscope-result/1"
        frame = httpx.get(f"{api}/api/serves/{serve_id}/frame/left.png", headers=h)
        assert frame.status_code == 200 and frame.content[:4] == b"\x89PNG"
        # Deleting the serve deletes it from the store.
        gone = httpx.delete(f"{api}/api/serves/{serve_id}", headers=h)
        assert gone.status_code == 200 and gone.json()["freed_bytes"] > 0
        assert s3_server.keys(prefix) == []
    finally:
        procs.stop_all()
