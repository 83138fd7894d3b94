"""Live session mode over the API: arm, the worker cuts and measures each ball, disarm."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from api_helpers import login, make_session

from spinscope.service.settings import load_settings
from spinscope.service.worker import worker_main

ARM = {"top": 7, "bottom": 4, "angle_deg": 0, "frames": 150, "seed": 11}


def test_arming_is_one_session_at_a_time_and_says_why_not(client, coach, tmp_path) -> None:
    a, b = make_session(client, coach), make_session(client, coach)
    assert client.get(f"/api/sessions/{a}/live", headers=coach).json()["status"] == "off"
    r = client.post(f"/api/sessions/{a}/live", json=ARM, headers=coach)
    assert r.status_code == 202 and r.json()["status"] == "armed", r.text
    assert r.json()["settings"]["top"] == 7
    again = client.post(f"/api/sessions/{b}/live", json=ARM, headers=coach)
    assert again.status_code == 409
    assert f"already armed for session {a}" in again.json()["detail"]
    # no worker has taken it: disarming stops it at once
    off = client.delete(f"/api/sessions/{a}/live", headers=coach)
    assert off.status_code == 200 and off.json()["status"] == "stopped"
    assert client.delete(f"/api/sessions/{a}/live", headers=coach).status_code == 409
    assert client.post(f"/api/sessions/{b}/live", json=ARM, headers=coach).status_code == 202
    client.delete(f"/api/sessions/{b}/live", headers=coach)
    bad = [({**ARM, "top": 9.9, "bottom": 9.9}, 422), ({**ARM, "window_px": [0, 0, 4, 4]}, 422),
           ({**ARM, "window_px": [1, 2, 3]}, 422), ({**ARM, "fps": -1}, 422),
           ({**ARM, "player_id": 999}, 404), ({**ARM, "surprise": 1}, 422)]
    for body, code in bad:
        got = client.post(f"/api/sessions/{a}/live", json=body, headers=coach)
        assert got.status_code == code, (body, got.text)
    assert client.post("/api/sessions/999/live", json=ARM, headers=coach).status_code == 404
    assert client.get("/api/sessions/999/live", headers=coach).status_code == 404
    assert client.post(f"/api/sessions/{a}/live", json=ARM).status_code == 401


def test_a_player_cannot_arm_the_rig(client, coach) -> None:
    sid = make_session(client, coach)
    pid = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
    client.post("/api/users", json={"username": "ann", "password": "ann-pass-123",
                                    "role": "player", "player_id": pid}, headers=coach)
    ann = login(client, "ann", "ann-pass-123")
    assert client.post(f"/api/sessions/{sid}/live", json=ARM, headers=ann).status_code == 403


def test_every_built_in_camera_runs_on_and_another_is_refused(tmp_path: Path,
                                                              monkeypatch) -> None:
    # GenICam runs on for live mode since 2026-12-25 (it was refused before);
    # a backend that cannot is still refused with its name.
    from fastapi.testclient import TestClient

    from spinscope.service.app import create_app
    from spinscope.service.routes import sessions
    from spinscope.service.server import prepare_data

    s = load_settings({"data": tmp_path / "d", "admin_password": "coach-pass-1",
                       "camera": "genicam", "workers": 0}, env={})
    prepare_data(s)
    c = TestClient(create_app(s))
    h = login(c)
    sid = make_session(c, h)
    r = c.post(f"/api/sessions/{sid}/live", json=ARM, headers=h)
    assert r.status_code == 202 and r.json()["status"] == "armed", r.text
    assert c.delete(f"/api/sessions/{sid}/live", headers=h).status_code == 200
    monkeypatch.setattr(sessions, "LIVE_CAMERAS", ("simulated", "pylon"))
    sid = make_session(c, h)
    r = c.post(f"/api/sessions/{sid}/live", json=ARM, headers=h)
    assert r.status_code == 409 and "camera=genicam" in r.json()["detail"]


def _disarm_and_wait(client, coach, sid: int, timeout_s: float) -> dict:
    """Disarm, then wait until the session has stopped and measured every ball it found."""
    off = client.delete(f"/api/sessions/{sid}/live", headers=coach)
    assert off.status_code == 200 and off.json()["status"] in ("stopping", "stopped"), off.text
    t_end = time.time() + timeout_s
    while time.time() < t_end:
        live = client.get(f"/api/sessions/{sid}/live", headers=coach).json()
        if live["status"] == "stopped" and live["waiting"] == live["measuring"] == 0:
            return live
        time.sleep(0.25)
    raise AssertionError(f"the live session did not stop and finish in time: {live}")


@pytest.mark.slow  # ~85 s: two balls rendered and measured (the dashboard test does one)
def test_each_ball_is_found_recorded_and_measured_with_no_button(client, coach, settings
                                                                ) -> None:
    """The simulated machine fires ball after ball; the worker finds each in
    the stream, stores it as a serve of the session and measures it."""
    sid = make_session(client, coach)
    pid = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
    r = client.post(f"/api/sessions/{sid}/live", json={**ARM, "player_id": pid}, headers=coach)
    assert r.status_code == 202, r.text
    stop = threading.Event()
    t = threading.Thread(target=worker_main, args=(settings,), kwargs={"stop": stop,
                                                                      "poll_s": 0.05})
    t.start()
    seen_running = False
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            live = client.get(f"/api/sessions/{sid}/live", headers=coach).json()
            seen_running |= live["status"] == "running"
            serves = client.get(f"/api/serves?session_id={sid}", headers=coach).json()
            done = [s for s in serves["items"] if s["status"] == "done"]
            if len(done) >= 2:
                break
            assert live["status"] in ("armed", "running"), live
            time.sleep(0.5)
        else:
            raise AssertionError(f"two live serves not measured in time: {live}, {serves}")
        live = _disarm_and_wait(client, coach, sid, 40)
    finally:
        stop.set()
        t.join(timeout=120)
    assert seen_running and live["detected"] >= 2 and live["error"] is None
    for s in done[:2]:
        assert s["source"] == "live-simulated" and s["player_id"] == pid
        full = client.get(f"/api/serves/{s['id']}", headers=coach).json()
        pre = full["result"]["segments"]["pre_bounce"]
        assert pre["spin_type"] == "topspin" and pre["spin_rps"] > 10
        cap = json.loads((Path(full["capture_dir"]) / "capture.json").read_text())
        assert cap["live"]["session_live_id"] == live["live_id"]
        assert cap["pixel_format"] == "BGR8" and cap["left"] == "left.npy"
        assert 100 <= cap["frame_count"] <= 140  # the flight in view, not the still hall


@pytest.mark.slow  # ~3 min: two balls rendered, then 20 fired in real time and measured
def test_twenty_balls_two_seconds_apart_give_twenty_results_in_order(client, coach, settings
                                                                    ) -> None:
    sid = make_session(client, coach)
    body = {**ARM, "interval_s": 2.0, "distinct_balls": 2}
    assert client.post(f"/api/sessions/{sid}/live", json=body, headers=coach).status_code == 202
    stop = threading.Event()
    t = threading.Thread(target=worker_main, args=(settings,), kwargs={"stop": stop,
                                                                      "poll_s": 0.05})
    t.start()
    most_waiting = 0
    try:
        deadline = time.time() + 600
        while time.time() < deadline:
            live = client.get(f"/api/sessions/{sid}/live", headers=coach).json()
            most_waiting = max(most_waiting, live["waiting"])
            if live["detected"] >= 20:
                break
            assert live["status"] in ("armed", "running"), live
            time.sleep(0.25)
        assert live["detected"] >= 20, live
        live = _disarm_and_wait(client, coach, sid, max(deadline - time.time(), 1))
    finally:
        stop.set()
        t.join(timeout=300)
    serves = client.get(f"/api/serves?session_id={sid}&limit=100", headers=coach).json()["items"]
    serves.sort(key=lambda s: s["id"])
    assert len(serves) == live["detected"] >= 20 and live["dropped"] == 0, (len(serves), live)
    assert all(s["status"] == "done" for s in serves), [s["status"] for s in serves]
    # in the order they were fired: each one's place in the stream after the last's,
    # about two seconds (452 frames at 226 FPS) apart
    starts = []
    for s in serves:
        full = client.get(f"/api/serves/{s['id']}", headers=coach).json()
        cap = json.loads((Path(full["capture_dir"]) / "capture.json").read_text())
        starts.append(cap["live"]["stream_frames"][0])
        assert full["result"]["segments"]["pre_bounce"]["spin_type"] == "topspin"
    gaps = np.diff(starts)
    assert np.all(np.abs(gaps - 452) <= 3), gaps
    # the two rendered balls alternate, so the readings do too
    rates = [client.get(f"/api/serves/{s['id']}", headers=coach).json()["result"]["segments"]
             ["pre_bounce"]["spin_rps"] for s in serves]
    assert max(abs(a - b) for a, b in zip(rates[::2], rates[2::2], strict=False)) < 1e-6
