"""Finding 4: no request-body limit (a 200 MB login body took 6.9 s and 1.16 GB
before any check; the rig-calibration upload read the whole body first)."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from spinscope.service.app import create_app
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    s = load_settings({"data": tmp_path / "data", "admin_password": "coach-pass-1",
                       "max_upload_mb": 2}, env={})
    prepare_data(s)
    return TestClient(create_app(s))


def _coach(c: TestClient) -> dict[str, str]:
    r = c.post("/api/auth/login", json={"username": "admin", "password": "coach-pass-1"})
    return {"Authorization": f"Bearer {r.json()['token']}"}


def test_a_large_json_body_is_413_before_it_is_read(client):
    r = client.post("/api/auth/login", content=b"{" + b" " * (5 << 20) + b"}",
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "at most 1024 kB" in r.json()["detail"]


def test_a_chunked_body_is_cut_off_at_the_limit(client):
    sent = []

    def chunks():
        for _ in range(64):
            sent.append(1)
            yield b" " * (64 << 10)

    r = client.post("/api/auth/login", content=chunks(),
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 413


def test_uploads_have_their_own_limit(client):
    h = {**_coach(client), "Content-Type": "application/zip"}
    big = b"PK" + b"\0" * (3 << 20)
    for url in ("/api/serves/upload?session_id=1", "/api/rigs/calibrate?name=x"):
        r = client.post(url, content=big, headers=h)
        assert r.status_code == 413 and "max_upload_mb" in r.json()["detail"], url
    # a small zip goes through to the handler (which finds it is no zip)
    r = client.post("/api/rigs/calibrate?name=x", content=b"PK\0\0", headers=h)
    assert r.status_code == 400
