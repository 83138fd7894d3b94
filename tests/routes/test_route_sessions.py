"""The sessions router: a session names existing rigs and machines, and counts
its serves and their bytes."""

from __future__ import annotations

from fastapi.testclient import TestClient


def test_sessions_check_what_they_name_and_count_their_serves(client: TestClient,
                                                              coach) -> None:
    r = client.post("/api/sessions", json={"machine_id": 99}, headers=coach)
    assert r.status_code == 404 and "machine 99" in r.json()["detail"]
    r = client.post("/api/sessions", json={"rig_id": 5}, headers=coach)
    assert r.status_code == 404 and "rig 5" in r.json()["detail"]
    r = client.post("/api/sessions", json={"machine_id": 1, "date": "2026-12-18"},
                    headers=coach)
    assert r.status_code == 201, r.text
    s = r.json()
    assert (s["date"], s["coach"], s["serves"], s["disk_bytes"]) == \
        ("2026-12-18", "admin", 0, 0)
    client.post("/api/serves/capture", json={"session_id": s["id"], "top": 8, "bottom": 2},
                headers=coach)
    assert client.get(f"/api/sessions/{s['id']}", headers=coach).json()["serves"] == 1
    listed = client.get("/api/sessions", headers=coach).json()
    assert [x["id"] for x in listed] == [s["id"]] and listed[0]["serves"] == 1
    assert client.get("/api/sessions/999", headers=coach).status_code == 404
    bad = client.post("/api/sessions", json={"date": "18.12.2026"}, headers=coach)
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"][-1] == "date"
