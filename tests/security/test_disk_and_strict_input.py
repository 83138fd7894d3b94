"""Finding 7 (captures accepted with 0.0 GB free) and the strict models of
finding 5: a misspelt field, a date given as a number, and a filter outside a
level's range are refused naming the field, not silently ignored."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from spinscope.service.app import create_app
from spinscope.service.db import connect
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings

PASSWORD = "coach-pass-1"


def _client(tmp_path: Path, **extra):
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD, **extra}, env={})
    prepare_data(s)
    c = TestClient(create_app(s))
    h = {"Authorization": "Bearer " + c.post("/api/auth/login", json={
        "username": "admin", "password": PASSWORD}).json()["token"]}
    return s, c, h


def _serves(s) -> int:
    conn = connect(s.database)
    try:
        return int(conn.execute("SELECT COUNT(*) FROM serves").fetchone()[0])
    finally:
        conn.close()


def test_captures_are_refused_when_less_than_disk_warn_gb_is_free(tmp_path):
    # More than any disk holds: the volume counts as full.
    s, c, h = _client(tmp_path, disk_warn_gb=1e9)
    sid = c.post("/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
    (s.import_dir / "cap").mkdir(parents=True)
    (s.import_dir / "cap" / "capture.json").write_text("{}")
    answers = [
        c.post("/api/serves/capture", json={"session_id": sid, "top": 5, "bottom": 2},
               headers=h),
        c.post("/api/serves/import", json={"session_id": sid, "path": "cap"}, headers=h),
        c.post(f"/api/serves/upload?session_id={sid}", content=b"PK\x05\x06" + bytes(18),
               headers={**h, "Content-Type": "application/zip"}),
    ]
    for r in answers:
        assert r.status_code == 507, r.text
        detail = r.json()["detail"]
        assert "GB free" in detail and "disk_warn_gb" in detail and "nothing was recorded" \
            in detail
    assert _serves(s) == 0
    assert not any(s.sessions_dir.rglob("capture.json"))
    # The health check says so too.
    assert c.get("/api/health").json()["disk"]["warn"] is True


def test_captures_go_on_with_room_to_spare(tmp_path):
    s, c, h = _client(tmp_path, disk_warn_gb=0)
    sid = c.post("/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
    r = c.post("/api/serves/capture", json={"session_id": sid, "top": 5, "bottom": 2},
               headers=h)
    assert r.status_code == 202, r.text
    assert _serves(s) == 1


@pytest.mark.parametrize("path, body, field", [
    ("/api/players", {"name": "Ann", "nmae": "typo"}, "nmae"),
    ("/api/serves/capture", {"session_id": 1, "top": 5, "bottom": 2, "angle": 30}, "angle"),
    ("/api/sessions", {"machine_id": 1, "rig": 1}, "rig"),
    ("/api/auth/login", {"username": "admin", "password": PASSWORD, "remember": True},
     "remember"),
])
def test_a_field_the_model_does_not_name_is_refused(tmp_path, path, body, field):
    _s, c, h = _client(tmp_path)
    r = c.post(path, json=body, headers=h)
    assert r.status_code == 422, r.text
    assert any(e["loc"][-1] == field and e["type"] == "extra_forbidden"
               for e in r.json()["detail"]), r.text


@pytest.mark.parametrize("query, field", [
    ("date_to=0", "date_to"), ("date_from=1734480000", "date_from"),
    ("top=12", "top"), ("angle_deg=-90", "angle_deg"), ("player_id=0", "player_id"),
    ("date_from=2026-12-18&date_to=2026-12-01", "date_to"),
])
def test_serve_filters_outside_what_a_serve_can_hold_are_422(tmp_path, query, field):
    _s, c, h = _client(tmp_path)
    for path in ("/api/serves", "/api/serves/export.csv"):
        r = c.get(f"{path}?{query}", headers=h)
        assert r.status_code == 422, (path, r.text)
        assert any(e["loc"][-1] == field for e in r.json()["detail"]), r.text
    assert c.get("/api/serves?date_from=2026-12-01&date_to=2026-12-18",
                 headers=h).status_code == 200


def test_a_method_a_path_does_not_take_is_405_naming_the_ones_it_does(tmp_path):
    _s, c, h = _client(tmp_path)
    r = c.request("PUT", "/api/auth/login", headers=h)
    assert r.status_code == 405 and r.headers["allow"] == "POST"
    r = c.request("PATCH", "/api/serves/1", headers=h)
    assert r.status_code == 405 and r.headers["allow"] == "DELETE, GET, HEAD"
    r = c.request("OPTIONS", "/api/serves/upload", headers=h)
    assert r.status_code == 405 and r.headers["allow"] == "POST"
    assert json.loads(r.text)["detail"].startswith("OPTIONS is not allowed here")
