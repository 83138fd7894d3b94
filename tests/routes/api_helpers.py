"""Helpers the route tests share (their fixtures are in conftest.py)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

from fastapi.testclient import TestClient

PASSWORD = "coach-pass-1"


def login(client: TestClient, user: str = "admin", password: str = PASSWORD) -> dict[str, str]:
    r = client.post("/api/auth/login", json={"username": user, "password": password})
    assert r.status_code == 200, r.text
    return {"Authorization": f"Bearer {r.json()['token']}"}


def make_session(client: TestClient, h: dict[str, str]) -> int:
    r = client.post("/api/sessions", json={"machine_id": 1, "notes": "test"}, headers=h)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def zip_dir(folder: Path, prefix: str = "") -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, prefix + str(p.relative_to(folder)))
    return buf.getvalue()
