"""The service router: health without a login, storage for coaches."""

from __future__ import annotations

from api_helpers import make_session
from fastapi.testclient import TestClient

from spinscope import __version__


def test_health_and_storage(client: TestClient, coach, settings) -> None:
    h = client.get("/api/health").json()
    assert h["status"] == "ok" and h["version"] == __version__ and h["schema"] >= 3
    assert h["disk"]["free_bytes"] > 0 and h["jobs"] == {}
    sid = make_session(client, coach)
    client.post("/api/serves/capture", json={"session_id": sid, "top": 8, "bottom": 2},
                headers=coach)
    assert client.get("/api/health").json()["jobs"] == {"queued": 1}
    assert client.get("/api/storage").status_code == 401
    st = client.get("/api/storage", headers=coach).json()
    assert st["sessions"] == [{"session_id": sid, "serves": 1, "disk_bytes": 0}]
    assert st["free_bytes"] > 0 and st["warn"] is False
