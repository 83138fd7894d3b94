"""The machines router: the reference machine, a hall's own, and the limits."""

from __future__ import annotations

from fastapi.testclient import TestClient

from spinscope.machine import LEVEL_MAX


def test_machines_and_their_limits(client: TestClient, coach) -> None:
    listed = client.get("/api/machines", headers=coach).json()
    assert len(listed) == 1 and listed[0]["reference"] == 1
    r = client.post("/api/machines", json={"name": "hall 2"}, headers=coach)
    assert r.status_code == 201 and r.json()["reference"] == 0
    dup = client.post("/api/machines", json={"name": "hall 2"}, headers=coach)
    assert dup.status_code == 409 and "exists" in dup.json()["detail"]
    assert [m["name"] for m in client.get("/api/machines", headers=coach).json()][1] == \
        "hall 2"
    lim = client.get("/api/machine/limits", headers=coach).json()
    assert lim["level_max"] == LEVEL_MAX and lim["limits"]
    assert all(set(v) == {"top_max", "bottom_max"} for v in lim["limits"].values())
