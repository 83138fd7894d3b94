"""The serves router: capture, import, upload, listing, CSV export, results."""

from __future__ import annotations

import csv
import io
import json
import shutil
import zipfile
from dataclasses import replace
from pathlib import Path

import pytest
from api_helpers import PASSWORD, login, make_session, zip_dir
from fastapi.testclient import TestClient

from spinscope.service.app import create_app
from spinscope.service.db import connect
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings
from spinscope.service.worker import worker_main


def _outside(settings) -> set[Path]:
    return set(settings.data.parent.rglob("*")) - set(settings.data.rglob("*"))


def test_player_reads_own_serves_only(client: TestClient, coach, settings) -> None:
    ann = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
    bob = client.post("/api/players", json={"name": "Bob"}, headers=coach).json()["id"]
    r = client.post("/api/users", json={"username": "ann", "password": "ann-pass-1",
                                        "role": "player", "player_id": ann}, headers=coach)
    assert r.status_code == 201, r.text
    sid = make_session(client, coach)
    ids = {}
    for who in (ann, bob):
        r = client.post("/api/serves/capture", json={"session_id": sid, "player_id": who,
                                                     "top": 8, "bottom": 2}, headers=coach)
        assert r.status_code == 202, r.text
        ids[who] = r.json()["serve"]["id"]
    ph = login(client, "ann", "ann-pass-1")
    mine = client.get("/api/serves", headers=ph).json()
    assert [s["id"] for s in mine["items"]] == [ids[ann]]
    assert client.get(f"/api/serves/{ids[bob]}", headers=ph).status_code == 403
    assert client.get(f"/api/serves?player_id={bob}", headers=ph).status_code == 403
    assert client.post("/api/players", json={"name": "Eve"}, headers=ph).status_code == 403
    assert client.post("/api/serves/capture", json={"session_id": sid, "top": 8, "bottom": 2},
                       headers=ph).status_code == 403
    rows = list(csv.reader(io.StringIO(client.get("/api/serves/export.csv", headers=ph).text)))
    assert len(rows) == 2 and rows[1][0] == str(ids[ann])


def test_sim_seed_makes_simulated_serves_repeatable(tmp_path: Path) -> None:
    """Serve N of the simulated rig is seeded sim_seed + N; a seed in the request wins."""
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD, "sim_seed": 500},
                      env={})
    prepare_data(s)
    client = TestClient(create_app(s))
    h = login(client)
    sid = make_session(client, h)
    ids = []
    for body in ({}, {}, {"seed": 7}):
        r = client.post("/api/serves/capture", json={"session_id": sid, "top": 8, "bottom": 2,
                                                     **body}, headers=h)
        assert r.status_code == 202, r.text
        ids.append(r.json()["serve"]["id"])
    conn = connect(s.database)
    seeds = [json.loads(p)["request"]["seed"] for (p,) in conn.execute(
        "SELECT payload FROM jobs WHERE kind = 'capture' ORDER BY id")]
    conn.close()
    assert seeds == [500 + ids[0], 500 + ids[1], 7]


@pytest.mark.parametrize("body, field", [
    ({"top": 10.5, "bottom": 2}, "top"),
    ({"top": 8, "bottom": -1}, "bottom"),
    ({"top": 8, "bottom": 8}, "bottom"),  # allowed levels, forbidden combination
    ({"top": 8, "bottom": 2, "angle_deg": 60}, "angle_deg"),
    ({"top": "fast", "bottom": 2}, "top"),
])
def test_bad_settings_are_422_naming_the_field(client, coach, body, field) -> None:
    sid = make_session(client, coach)
    r = client.post("/api/serves/capture", json={"session_id": sid, **body}, headers=coach)
    assert r.status_code == 422
    assert any(d["loc"][-1] == field for d in r.json()["detail"]), r.json()


def test_unknown_ids_are_404(client, coach) -> None:
    assert client.get("/api/serves/999", headers=coach).status_code == 404
    assert client.get("/api/jobs/999", headers=coach).status_code == 404
    assert client.get("/api/players/999", headers=coach).status_code == 404
    r = client.post("/api/serves/capture", json={"session_id": 999, "top": 8, "bottom": 2},
                    headers=coach)
    assert r.status_code == 404 and "session 999" in r.json()["detail"]


def test_bad_uploads_are_4xx_and_write_nothing(client, coach, settings) -> None:
    sid = make_session(client, coach)
    before = _outside(settings)
    url = f"/api/serves/upload?session_id={sid}"
    hz = {**coach, "Content-Type": "application/zip"}
    assert client.post(url, content=b"not a zip", headers=hz).status_code == 400
    evil = io.BytesIO()
    with zipfile.ZipFile(evil, "w") as zf:
        zf.writestr("capture.json", "{}")
        zf.writestr("../../escaped.txt", "gotcha")
    r = client.post(url, content=evil.getvalue(), headers=hz)
    assert r.status_code == 400 and "outside" in r.json()["detail"]
    empty = io.BytesIO()
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("notes.txt", "hello")
    r = client.post(url, content=empty.getvalue(), headers=hz)
    assert r.status_code == 400 and "capture.json" in r.json()["detail"]
    broken = io.BytesIO()
    with zipfile.ZipFile(broken, "w") as zf:
        zf.writestr("capture.json", json.dumps({"format": "spinscope-capture/1", "fps": 226,
                                                 "frame_count": 3}))
    r = client.post(url, content=broken.getvalue(), headers=hz)
    assert r.status_code == 400 and "not a usable capture" in r.json()["detail"]
    small = TestClient(create_app(replace(settings, max_upload_mb=1)))
    r = small.post(url, content=b"0" * (2 * 1024 * 1024), headers=hz)
    assert r.status_code == 413 and "max_upload_mb" in r.json()["detail"]
    assert _outside(settings) == before
    assert not list(settings.sessions_dir.rglob("capture.json"))
    assert client.get("/api/serves", headers=coach).json()["total"] == 0


def test_import_only_from_the_imports_folder(client, coach, settings, tmp_path) -> None:
    sid = make_session(client, coach)
    r = client.post("/api/serves/import", json={"session_id": sid, "path": "../../etc"},
                    headers=coach)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "path"


def test_upload_then_analysis_then_csv(client, coach, settings, short_capture) -> None:
    cap, truth = short_capture
    sid = make_session(client, coach)
    pid = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
    r = client.post(f"/api/serves/upload?session_id={sid}&player_id={pid}&label=drill-1",
                    content=zip_dir(cap, "serve/"),
                    headers={**coach, "Content-Type": "application/zip"})
    assert r.status_code == 202, r.text
    serve_id, job_id = r.json()["serve"]["id"], r.json()["job"]["id"]
    assert worker_main(settings, max_jobs=1) == 1
    job = client.get(f"/api/jobs/{job_id}", headers=coach).json()
    assert job["status"] == "done", job
    s = client.get(f"/api/serves/{serve_id}", headers=coach).json()
    pre = s["result"]["segments"]["pre_bounce"]
    true_pre = truth["segments"][0]
    assert pre["spin_rps"] == pytest.approx(true_pre["spin_rps"], rel=0.02)
    assert pre["spin_type"] == "topspin" and pre["clock"].startswith(("8:", "9:"))
    assert pre["rpm"] == pytest.approx(60 * pre["spin_rps"])
    result = client.get(f"/api/serves/{serve_id}/result.json", headers=coach).json()
    assert result["format"] == "spinscope-result/1"
    # After success the recording is cut down to ball crops + a few full frames.
    assert s["frames_kept"] == "crops"
    capdir = Path(s["capture_dir"])
    assert not (capdir / "left").exists() and (capdir / "review" / "index.json").is_file()
    index = json.loads((capdir / "review" / "index.json").read_text())
    assert len(index["full"]) == settings.keep_full_frames and len(index["crops"]) > 30
    text = client.get("/api/serves/export.csv", headers=coach).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert rows[0]["pre spin (rps)"] and rows[0]["player"] == "Ann"
    assert rows[0]["label"] == "drill-1"
    assert "post speed (m/s)" in rows[0]
    listed = client.get("/api/serves?spin_type=topspin", headers=coach).json()
    assert listed["total"] == 1
    assert client.get("/api/serves?spin_type=backspin", headers=coach).json()["total"] == 0
    sess = client.get(f"/api/sessions/{sid}", headers=coach).json()
    assert sess["disk_bytes"] == s["disk_bytes"] > 0


def test_corrupt_capture_fails_with_its_reason_and_keeps_the_recording(
        client, coach, settings, short_capture) -> None:
    cap, _ = short_capture
    src = settings.import_dir / "broken"
    shutil.copytree(cap, src)
    (src / "left" / "000050.png").write_bytes(b"garbage")
    sid = make_session(client, coach)
    r = client.post("/api/serves/import", json={"session_id": sid, "path": "broken"},
                    headers=coach)
    assert r.status_code == 202, r.text
    worker_main(settings, max_jobs=1)
    s = client.get(f"/api/serves/{r.json()['serve']['id']}", headers=coach).json()
    assert s["status"] == "failed" and "000050" in s["error"]
    assert s["job"]["attempts"] == 1  # a bad recording is not retried
    assert len(list((Path(s["capture_dir"]) / "left").glob("*.png"))) == 110


def test_two_videos_and_a_rig_import_as_one_capture(client, coach, settings, short_capture,
                                                    write_videos):
    cap, _ = short_capture
    write_videos(cap, settings.import_dir, frames=20)
    sid = make_session(client, coach)
    body = {"session_id": sid, "left_video": "left.avi", "right_video": "right.avi",
            "top": 7, "bottom": 4}
    r = client.post("/api/serves/import", json=body, headers=coach)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "rig_id"
    rig = json.loads((cap / "rig.json").read_text())
    rid = client.post("/api/rigs", json={"name": "hall", "rig": rig}, headers=coach).json()["id"]
    r = client.post("/api/serves/import", json={**body, "rig_id": rid}, headers=coach)
    assert r.status_code == 202, r.text
    serve = r.json()["serve"]
    assert (serve["top"], serve["bottom"]) == (7.0, 4.0) and serve["source"] == "import-video"
    from spinscope.capture import open_capture

    c = open_capture(Path(serve["capture_dir"]))
    assert c.frame_count == 20 and c.meta.fps == pytest.approx(226.0)
    assert c.stream("right").read(5).shape == (1080, 1440, 3)
    r = client.post("/api/serves/import", json={**body, "rig_id": rid,
                                                "right_video": "../../x.avi"}, headers=coach)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "right_video"
