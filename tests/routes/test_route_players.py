"""The players router: add, read, change; a player sees only their own record."""

from __future__ import annotations

from api_helpers import login
from fastapi.testclient import TestClient


def test_players_are_added_read_and_changed(client: TestClient, coach) -> None:
    r = client.post("/api/players", json={"name": "Ann", "handedness": "left"}, headers=coach)
    assert r.status_code == 201, r.text
    ann = r.json()
    assert (ann["name"], ann["handedness"], ann["notes"]) == ("Ann", "left", "")
    bob = client.post("/api/players", json={"name": "Bob"}, headers=coach).json()
    r = client.patch(f"/api/players/{ann['id']}", json={"notes": "pen-hold"}, headers=coach)
    assert r.status_code == 200 and r.json()["notes"] == "pen-hold"
    assert r.json()["handedness"] == "left"  # what was not sent stays
    r = client.patch(f"/api/players/{ann['id']}", json={"handedness": None}, headers=coach)
    assert r.json()["handedness"] is None
    r = client.patch(f"/api/players/{ann['id']}", json={"name": None}, headers=coach)
    assert r.status_code == 422 and "cannot be null" in r.text
    assert client.patch("/api/players/999", json={"notes": "x"}, headers=coach
                        ).status_code == 404
    assert [p["name"] for p in client.get("/api/players", headers=coach).json()] == \
        ["Ann", "Bob"]
    client.post("/api/users", json={"username": "ann", "password": "ann-pass-123",
                                    "role": "player", "player_id": ann["id"]}, headers=coach)
    ph = login(client, "ann", "ann-pass-123")
    assert [p["id"] for p in client.get("/api/players", headers=ph).json()] == [ann["id"]]
    assert client.get(f"/api/players/{bob['id']}", headers=ph).status_code == 403
    assert client.get(f"/api/players/{ann['id']}", headers=ph).status_code == 200
    assert client.patch(f"/api/players/{ann['id']}", json={"notes": "x"},
                        headers=ph).status_code == 403
