"""The rigs router: stored rig.json versions and their warnings."""

from __future__ import annotations

import json


def test_rigs_are_versioned_and_validated(client, coach, short_capture) -> None:
    cap, _truth = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    r1 = client.post("/api/rigs", json={"name": "hall", "rig": rig}, headers=coach).json()
    again = client.post("/api/rigs", json={"name": "hall", "rig": rig}, headers=coach).json()
    assert again["id"] == r1["id"] and r1["version"] == 1 and r1["warnings"] == []
    rig["T"] = [1.03 * x for x in rig["T"]]  # a baseline 3 % long: the table comes out big
    r2 = client.post("/api/rigs", json={"name": "hall", "rig": rig}, headers=coach).json()
    assert r2["version"] == 2
    assert len(r2["warnings"]) == 1 and "3.0 % larger" in r2["warnings"][0]
    assert client.get(f"/api/rigs/{r2['id']}", headers=coach).json()["warnings"] == \
        r2["warnings"]
    del rig["left"]["K"]
    bad = client.post("/api/rigs", json={"name": "hall", "rig": rig}, headers=coach)
    assert bad.status_code == 422 and "K" in json.dumps(bad.json())
