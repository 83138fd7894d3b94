"""Finding 7 (in part): there was no way to delete a recording or a serve, except by hand."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi.testclient import TestClient

from spinscope.service import store
from spinscope.service.app import create_app
from spinscope.service.db import connect, now
from spinscope.service.jobs import SQLiteJobQueue
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings

PASSWORD = "coach-pass-1"


def test_a_coach_deletes_a_recording_then_the_serve(tmp_path: Path):
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD}, env={})
    prepare_data(s)
    c = TestClient(create_app(s))
    h = {"Authorization": "Bearer " + c.post("/api/auth/login", json={
        "username": "admin", "password": PASSWORD}).json()["token"]}
    pid = c.post("/api/players", json={"name": "Ann"}, headers=h).json()["id"]
    c.post("/api/users", json={"username": "ann", "password": "ann-pass-123",
                               "role": "player", "player_id": pid}, headers=h)
    sid = c.post("/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
    # A recorded serve on disk: frames, capture.json, rig.json, result.json.
    folder = s.sessions_dir / f"session-{sid:05d}" / "serve-000001"
    for view in ("left", "right"):
        (folder / view).mkdir(parents=True)
        for i in range(20):
            (folder / view / f"{i:06d}.png").write_bytes(b"\x89PNG" + bytes(1000))
    for name in ("capture.json", "rig.json", "result.json"):
        (folder / name).write_text(json.dumps({"name": name}))
    conn = connect(s.database)
    serve = store.insert(conn, "serves", {
        "session_id": sid, "player_id": pid, "source": "upload", "status": "queued",
        "capture_dir": str(folder), "created_at": now(), "updated_at": now()})
    job = SQLiteJobQueue(conn).enqueue(serve, "analyze")
    # queued: not deletable yet
    assert c.delete(f"/api/serves/{serve}", headers=h).status_code == 409
    conn.execute("UPDATE jobs SET status = 'done' WHERE id = ?", (job,))
    ph = {"Authorization": "Bearer " + c.post("/api/auth/login", json={
        "username": "ann", "password": "ann-pass-123"}).json()["token"]}
    assert c.delete(f"/api/serves/{serve}", headers=ph).status_code == 403
    r = c.delete(f"/api/serves/{serve}/recording", headers=h)
    assert r.status_code == 200 and r.json()["freed_bytes"] >= 40 * 1004, r.text
    assert not any(folder.rglob("*.png")) and (folder / "result.json").is_file()
    assert c.get(f"/api/serves/{serve}", headers=h).status_code == 200  # the row stays
    r = c.delete(f"/api/serves/{serve}", headers=h)
    assert r.status_code == 200 and r.json()["deleted"] == serve
    assert not folder.exists()
    assert c.get(f"/api/serves/{serve}", headers=h).status_code == 404
    assert c.delete(f"/api/serves/{serve}", headers=h).status_code == 404
