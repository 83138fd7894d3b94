"""Finding 5: bad input answered 500 instead of a 4xx with its reason."""

from __future__ import annotations

import io
import json
import struct
import zipfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from spinscope.service.app import create_app
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings

PASSWORD = "coach-pass-1"
BIG = 2**63


@pytest.fixture
def api(tmp_path: Path):
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD}, env={})
    prepare_data(s)
    c = TestClient(create_app(s), raise_server_exceptions=False)
    r = c.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
    h = {"Authorization": f"Bearer {r.json()['token']}", "Content-Type": "application/json"}
    sid = c.post("/api/sessions", content="{}", headers=h).json()["id"]
    return c, h, sid


@pytest.mark.parametrize("value", ["NaN", "Infinity", "-Infinity", "1e400"])
def test_non_finite_floats_are_422(api, value):
    c, h, sid = api
    body = f'{{"session_id": {sid}, "top": {value}, "bottom": 2}}'
    r = c.post("/api/serves/capture", content=body, headers=h)
    assert r.status_code == 422, r.text
    body = (f'{{"left": [[1, 2], [3, 4], [5, 6], [7, {value}]], '
            f'"right": [[1, 2], [3, 4], [5, 6], [7, 8]]}}')
    assert c.post("/api/rigs/1/corners", content=body, headers=h).status_code in (404, 422)


def test_integers_beyond_64_bits_are_4xx_in_body_path_and_query(api):
    c, h, _ = api
    r = c.post("/api/serves/capture", content=json.dumps(
        {"session_id": BIG, "top": 8, "bottom": 2}), headers=h)
    assert r.status_code == 422, r.text
    for url in (f"/api/serves/{BIG}", f"/api/players/{BIG}", f"/api/jobs/{BIG}",
                f"/api/serves?player_id={BIG}", f"/api/serves?session_id={BIG}"):
        r = c.get(url, headers=h)
        assert r.status_code in (404, 422), (url, r.status_code, r.text)


def test_patching_a_name_to_null_is_422(api):
    c, h, _ = api
    pid = c.post("/api/players", content='{"name": "Ann"}', headers=h).json()["id"]
    r = c.patch(f"/api/players/{pid}", content='{"name": null}', headers=h)
    assert r.status_code == 422 and "cannot be null" in r.text
    r = c.patch(f"/api/players/{pid}", content='{"handedness": null}', headers=h)
    assert r.status_code == 200  # null clears what may be cleared
    assert c.get(f"/api/players/{pid}", headers=h).json()["name"] == "Ann"


def test_a_negative_seed_is_422_not_a_failed_job(api):
    c, h, sid = api
    r = c.post("/api/serves/capture", content=json.dumps(
        {"session_id": sid, "top": 8, "bottom": 2, "seed": -1}), headers=h)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "seed"


def _lying_zip() -> bytes:
    """A zip whose headers say its one file is 10 bytes long; it holds 2,000."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        zf.writestr("serve/capture.json", "x" * 2000)
    data = bytearray(buf.getvalue())
    local = data.find(b"PK\x03\x04")
    central = data.find(b"PK\x01\x02")
    struct.pack_into("<I", data, local + 22, 10)  # uncompressed size, local header
    struct.pack_into("<I", data, central + 24, 10)  # and in the central directory
    return bytes(data)


def test_a_zip_that_lies_about_a_size_is_400(api):
    c, h, sid = api
    r = c.post(f"/api/serves/upload?session_id={sid}", content=_lying_zip(),
               headers={**h, "Content-Type": "application/zip"})
    assert r.status_code == 400 and "damaged" in r.text, r.text


def test_a_capture_json_nested_100000_deep_is_400(api):
    c, h, sid = api
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("serve/capture.json", "[" * 100_000 + "]" * 100_000)
    r = c.post(f"/api/serves/upload?session_id={sid}", content=buf.getvalue(),
               headers={**h, "Content-Type": "application/zip"})
    assert r.status_code == 400 and "nested too deeply" in r.text, r.text


def test_a_json_body_nested_100000_deep_is_4xx(api):
    c, h, _ = api
    body = '{"name": "x", "rig": ' + "[" * 100_000 + "]" * 100_000 + "}"
    r = c.post("/api/rigs", content=body, headers=h)
    assert 400 <= r.status_code < 500, r.text
