"""Finding 2: an uploaded or imported capture.json could point anywhere on the host.

Every path a capture names (its left and right frames, its rig) must resolve inside
the capture folder; otherwise the request is a 400 naming the field, and nothing
is stored or queued.
"""

from __future__ import annotations

import io
import json
import shutil
import zipfile
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from spinscope.capture import CaptureError, open_capture
from spinscope.service.app import create_app
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings

PASSWORD = "coach-pass-1"


@pytest.fixture
def service(tmp_path: Path):
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD}, env={})
    prepare_data(s)
    c = TestClient(create_app(s))
    r = c.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
    h = {"Authorization": f"Bearer {r.json()['token']}"}
    sid = c.post("/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
    return c, h, sid, s


def _zip(folder: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, "serve/" + str(p.relative_to(folder)))
    return buf.getvalue()


def _pointing(short_capture, tmp_path: Path, **fields: str) -> Path:
    """A copy of the short capture whose capture.json names other paths."""
    cap, _ = short_capture
    dest = tmp_path / "evil"
    shutil.copytree(cap, dest)
    meta = json.loads((dest / "capture.json").read_text())
    meta.update(fields)
    (dest / "capture.json").write_text(json.dumps(meta))
    return dest


@pytest.mark.parametrize("field, target", [
    ("left", "ABS"), ("left", "../../../../../../../../etc"), ("right", "ABS"),
    ("rig", "../outside-rig.json"),
])
def test_a_capture_pointing_outside_itself_is_refused(service, short_capture, tmp_path,
                                                      field, target):
    c, h, sid, settings = service
    cap, _ = short_capture
    if target == "ABS":  # the real frames, by an absolute path outside the upload
        target = str((cap / field).resolve())
    if field == "rig":
        shutil.copy(cap / "rig.json", tmp_path / "outside-rig.json")
    evil = _pointing(short_capture, tmp_path, **{field: target})
    before = c.get("/api/serves", headers=h).json()["total"]
    r = c.post(f"/api/serves/upload?session_id={sid}", content=_zip(evil),
               headers={**h, "Content-Type": "application/zip"})
    assert r.status_code == 400, r.text
    assert f"capture.json: {field}" in r.json()["detail"] and "outside" in r.json()["detail"]
    assert c.get("/api/serves", headers=h).json()["total"] == before
    # the same folder dropped into DATA/imports is refused the same way
    dest = settings.import_dir / "evil"
    shutil.copytree(evil, dest)
    r = c.post("/api/serves/import", json={"session_id": sid, "path": "evil"}, headers=h)
    assert r.status_code == 400 and f"capture.json: {field}" in r.json()["detail"], r.text


def test_open_capture_confines_only_when_asked(short_capture, tmp_path):
    cap, _ = short_capture
    evil = _pointing(short_capture, tmp_path, left=str((cap / "left").resolve()))
    assert len(open_capture(evil).left) > 0  # the command line trusts its own files
    with pytest.raises(CaptureError, match="left .* points outside the capture folder"):
        open_capture(evil, confine=[evil])


def test_a_link_inside_the_capture_to_outside_is_refused(short_capture, tmp_path):
    cap, _ = short_capture
    evil = _pointing(short_capture, tmp_path)
    shutil.rmtree(evil / "left")
    (evil / "left").symlink_to((cap / "left").resolve())
    with pytest.raises(CaptureError, match="points outside"):
        open_capture(evil, confine=[evil])


@pytest.mark.parametrize("path", ["imports\x00/serve", "x" * 5000])
def test_an_import_path_with_nul_or_5000_characters_is_422(service, path):
    c, h, sid, _ = service
    r = c.post("/api/serves/import", json={"session_id": sid, "path": path}, headers=h)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][-1] == "path"
