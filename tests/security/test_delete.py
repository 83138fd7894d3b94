"""Finding 7 (in part): there was no way to delete a recording or a serve, except by hand."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from spinscope.service.api import create_app
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings
from spinscope.service.worker import worker_main

PASSWORD = "coach-pass-1"


def test_a_coach_deletes_a_recording_then_the_serve(tmp_path: Path):
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD,
                       "sim_frames": 60}, env={})
    prepare_data(s)
    c = TestClient(create_app(s))
    h = {"Authorization": "Bearer " + c.post("/api/auth/login", json={
        "username": "admin", "password": PASSWORD}).json()["token"]}
    pid = c.post("/api/players", json={"name": "Ann"}, headers=h).json()["id"]
    c.post("/api/users", json={"username": "ann", "password": "ann-pass-123",
                               "role": "player", "player_id": pid}, headers=h)
    sid = c.post("/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
    r = c.post("/api/serves/capture", json={"session_id": sid, "player_id": pid, "top": 8,
                                            "bottom": 2, "seed": 3}, headers=h)
    serve = r.json()["serve"]["id"]
    # queued: not deletable yet
    assert c.delete(f"/api/serves/{serve}", headers=h).status_code == 409
    assert worker_main(s, max_jobs=1) == 1
    folder = Path(c.get(f"/api/serves/{serve}", headers=h).json()["capture_dir"])
    assert any(folder.rglob("*.png"))
    ph = {"Authorization": "Bearer " + c.post("/api/auth/login", json={
        "username": "ann", "password": "ann-pass-123"}).json()["token"]}
    assert c.delete(f"/api/serves/{serve}", headers=ph).status_code == 403
    r = c.delete(f"/api/serves/{serve}/recording", headers=h)
    assert r.status_code == 200 and r.json()["freed_bytes"] > 0, r.text
    assert not any(folder.rglob("*.png")) and (folder / "capture.json").is_file()
    assert c.get(f"/api/serves/{serve}", headers=h).status_code == 200  # the row stays
    r = c.delete(f"/api/serves/{serve}", headers=h)
    assert r.status_code == 200 and r.json()["deleted"] == serve
    assert not folder.exists()
    assert c.get(f"/api/serves/{serve}", headers=h).status_code == 404
    assert c.delete(f"/api/serves/{serve}", headers=h).status_code == 404
