"""Finding 4 (in part): the unauthenticated /api/health walked every file under
sessions/ on each call (974 ms median with 1,193 files)."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from spinscope.service import storage
from spinscope.service.app import create_app
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings


def test_health_never_walks_the_recordings(tmp_path: Path, monkeypatch):
    s = load_settings({"data": tmp_path / "data", "admin_password": "coach-pass-1"}, env={})
    prepare_data(s)
    many = s.sessions_dir / "session-00001" / "serve-000001" / "left"
    many.mkdir(parents=True)
    for i in range(1200):
        (many / f"{i:06d}.png").write_bytes(b"x")
    c = TestClient(create_app(s))

    def walked(*_a, **_k):
        raise AssertionError("health walked the recordings")

    monkeypatch.setattr(storage, "disk_bytes", walked)
    r = c.get("/api/health")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["status"] == "ok" and body["disk"]["free_bytes"] > 0
    assert body["disk"]["sessions_bytes"] == 0  # what the serves table records
