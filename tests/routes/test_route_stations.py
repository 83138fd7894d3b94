"""Capture stations over the API: a coach's registry with keys shown once and
revocable, and the resumable upload a station delivers its recordings by."""

from __future__ import annotations

import hashlib
import io
import json
import zipfile

import pytest
from api_helpers import zip_dir
from fastapi.testclient import TestClient

from spinscope.rig import rig_to_dict
from spinscope.sim.scene import reference_rig


def _station(client, coach, name="table 3", rig_id=None) -> tuple[dict, dict]:
    r = client.post("/api/stations", json={"name": name, "rig_id": rig_id}, headers=coach)
    assert r.status_code == 201, r.text
    return r.json()["station"], {"X-Station-Key": r.json()["key"]}


def _announce(client, key, data: bytes, upload_id="rec-0001", **extra):
    return client.post("/api/station/uploads", headers=key, json={
        "upload_id": upload_id, "size": len(data), "sha256": hashlib.sha256(data).hexdigest(),
        **extra})


def test_a_key_is_shown_once_works_and_stops_working_when_revoked(client, coach) -> None:
    rig = client.post("/api/rigs", json={"name": "table 3 rig", "rig": rig_to_dict(
        reference_rig())}, headers=coach).json()
    st, key = _station(client, coach, rig_id=rig["id"])
    assert key["X-Station-Key"].startswith("sst_") and st["key_hint"] == \
        key["X-Station-Key"][:10]
    listed = client.get("/api/stations", headers=coach).json()
    assert [s["name"] for s in listed] == ["table 3"]
    assert key["X-Station-Key"] not in json.dumps(listed)  # never shown again
    hello = client.get("/api/station", headers=key)
    assert hello.status_code == 200 and hello.json()["rig_id"] == rig["id"]
    assert hello.json()["rig"]["image_size"] == rig_to_dict(reference_rig())["image_size"]
    assert client.get("/api/station", headers=key).json()["station"]["last_seen_at"]
    # A station key is not a login, and a login is not a station key.
    assert client.get("/api/serves", headers=key).status_code == 401
    assert client.get("/api/station", headers=coach).status_code == 401
    assert client.get("/api/station", headers={"X-Station-Key": "sst_guess"}).status_code == 401
    assert client.post("/api/stations", json={"name": "table 3"}, headers=coach
                       ).status_code == 409
    revoked = client.post(f"/api/stations/{st['id']}/revoke", headers=coach)
    assert revoked.status_code == 200 and revoked.json()["revoked_at"]
    r = client.get("/api/station", headers=key)
    assert r.status_code == 401 and "revoked" in r.json()["detail"]
    fresh = client.post(f"/api/stations/{st['id']}/key", headers=coach).json()
    assert client.get("/api/station", headers={"X-Station-Key": fresh["key"]}
                      ).status_code == 200
    assert client.get("/api/station", headers=key).status_code == 401  # the old one: still no


def test_only_coaches_manage_stations(client, coach) -> None:
    pid = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
    client.post("/api/users", json={"username": "ann", "password": "ann-pass-123",
                                    "role": "player", "player_id": pid}, headers=coach)
    from api_helpers import login

    ann = login(client, "ann", "ann-pass-123")
    assert client.get("/api/stations", headers=ann).status_code == 403
    assert client.post("/api/stations", json={"name": "x"}, headers=ann).status_code == 403
    assert client.post("/api/stations", json={"name": "x", "rig_id": 999},
                       headers=coach).status_code == 404


def test_a_resumed_upload_makes_one_serve_however_often_it_is_retried(
        client, coach, settings, tiny_capture) -> None:
    cap = tiny_capture
    st, key = _station(client, coach)
    data = zip_dir(cap)
    r = _announce(client, key, data, recorded_at=1766448000.0, label="drill")
    assert r.status_code == 200 and r.json()["received"] == 0, r.text
    session_id = r.json()["session_id"]
    assert _announce(client, key, data).json()["session_id"] == session_id  # again: the same
    assert _announce(client, key, data[:-1]).status_code == 409  # same id, other bytes
    third = len(data) // 3
    url = "/api/station/uploads/rec-0001"
    first = client.put(f"{url}?offset=0", content=data[:third], headers=key)
    assert first.status_code == 200 and first.json()["received"] == third, first.text
    # A chunk resent at an old offset (the answer was lost) is refused with where to go on.
    again = client.put(f"{url}?offset=0", content=data[:third], headers=key)
    assert again.status_code == 409 and f"offset {third}" in again.json()["detail"]
    early = client.post(f"{url}/finish", headers=key)
    assert early.status_code == 409 and f"send from offset {third}" in early.json()["detail"]
    assert client.get(url, headers=key).json()["received"] == third
    assert client.put(f"{url}?offset={third}", content=data[third:], headers=key
                      ).json()["received"] == len(data)
    done = client.post(f"{url}/finish", headers=key)
    assert done.status_code == 202, done.text
    serve_id = done.json()["serve_id"]
    assert done.json()["job_id"]
    twice = client.post(f"{url}/finish", headers=key)
    assert twice.status_code == 202 and twice.json()["serve_id"] == serve_id
    assert _announce(client, key, data).json()["serve_id"] == serve_id
    serves = client.get("/api/serves", headers=coach).json()
    assert serves["total"] == 1
    s = serves["items"][0]
    assert s["station"] == "table 3" and s["station_id"] == st["id"]
    assert s["source"] == "station:table 3" and s["label"] == "drill"
    sess = client.get(f"/api/sessions/{session_id}", headers=coach).json()
    assert sess["name"] == "table 3 2025-12-23"
    assert client.get("/api/stations", headers=coach).json()[0]["serves"] == 1


def test_damaged_or_false_uploads_are_refused_and_lose_nothing(client, coach,
                                                               tiny_capture) -> None:
    cap = tiny_capture
    _st, key = _station(client, coach)
    data = zip_dir(cap)
    _announce(client, key, data, upload_id="rec-bad-sum")
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF
    client.put("/api/station/uploads/rec-bad-sum?offset=0", content=bytes(flipped), headers=key)
    r = client.post("/api/station/uploads/rec-bad-sum/finish", headers=key)
    assert r.status_code == 409 and "SHA-256" in r.json()["detail"]
    assert client.get("/api/station/uploads/rec-bad-sum", headers=key).json()["received"] == 0
    too_long = client.put("/api/station/uploads/rec-bad-sum?offset=0", content=data + b"x",
                          headers=key)
    assert too_long.status_code == 413
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("notes.txt", "no capture here")
    junk = buf.getvalue()
    _announce(client, key, junk, upload_id="rec-no-capture")
    client.put("/api/station/uploads/rec-no-capture?offset=0", content=junk, headers=key)
    r = client.post("/api/station/uploads/rec-no-capture/finish", headers=key)
    assert r.status_code == 400 and "capture.json" in r.json()["detail"]
    assert client.get("/api/serves", headers=coach).json()["total"] == 0
    for bad in ("x", "../../etc", "a" * 65):
        assert client.get(f"/api/station/uploads/{bad}", headers=key).status_code in (404, 422)
    assert client.put("/api/station/uploads/never-announced?offset=0", content=b"x",
                      headers=key).status_code == 404
    assert _announce(client, key, data, upload_id="bad id!").status_code == 422


@pytest.mark.parametrize("missing", ["sha256", "size"])
def test_an_announcement_must_say_what_is_coming(client, coach, missing) -> None:
    _st, key = _station(client, coach)
    body = {"upload_id": "rec-00001", "size": 10, "sha256": "0" * 64}
    body.pop(missing)
    r = client.post("/api/station/uploads", json=body, headers=key)
    assert r.status_code == 422 and missing in r.text


def test_station_routes_answer_within_the_schema(client: TestClient) -> None:
    paths = client.get("/api/openapi.json").json()["paths"]
    assert {"/api/stations", "/api/station", "/api/station/uploads",
            "/api/station/uploads/{upload_id}", "/api/station/uploads/{upload_id}/finish",
            "/api/stations/{station_id}/revoke", "/api/stations/{station_id}/key"} <= set(paths)
