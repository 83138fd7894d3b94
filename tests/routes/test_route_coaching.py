"""What issue 25 added to the API: names that stay tidy, named sessions, a
session summary whose numbers are worked out by hand here, confidence in
words (API and CSV), signed calibration points and a planner that knows the
machine's reach."""

from __future__ import annotations

import csv
import io
import math
import statistics
import time

import pytest
from api_helpers import make_session

from spinscope.service.db import connect, transaction
from spinscope.service.store import store_result


def _serve(settings, session_id: int, player_id: int | None, top: float, bottom: float,
           pre: dict, post: dict | None = None, angle: float = 0.0) -> int:
    """A stored serve with a result: ``pre``/``post`` are result.json segments
    (the flight runs along −x, so ω = −ŷ·rate is topspin)."""
    conn = connect(settings.database)
    with transaction(conn):
        cur = conn.execute(
            "INSERT INTO serves (session_id, player_id, top, bottom, angle_deg, source, status, "
            "created_at, updated_at) VALUES (?, ?, ?, ?, ?, 'simulated', 'done', ?, ?)",
            (session_id, player_id, top, bottom, angle, time.time(), time.time()))
        sid = int(cur.lastrowid)
        traj = [{"frame": f, "xyz": [2.6 - 0.03 * f, 0.76, 0.3]} for f in range(0, 100)]
        segs = [dict(pre, phase="pre_bounce", frames=[0, 40])]
        if post is not None:
            segs.append(dict(post, phase="post_bounce", frames=[50, 99]))
        store_result(conn, sid, {"segments": segs, "detection": {}, "warnings": [],
                                 "trajectory": traj}, settings.sessions_dir / f"r{sid}.json")
    conn.close()
    return sid


def _seg(rps: float, axis=(0.0, -1.0, 0.0), **kw) -> dict:
    return {"spin_rps": rps, "axis": list(axis), "speed_mps": 8.0, "flags": [],
            "confident": True, "reading": "measured", "method": "markers", **kw}


def test_player_names_are_trimmed_required_and_unique_unless_meant(client, coach) -> None:
    r = client.post("/api/players", json={"name": "  Alice   Chen "}, headers=coach)
    assert r.status_code == 201 and r.json()["name"] == "Alice Chen", r.text
    r = client.post("/api/players", json={"name": "   "}, headers=coach)
    assert r.status_code == 422 and "must not be blank" in r.text
    r = client.post("/api/players", json={"name": "alice chen"}, headers=coach)
    assert r.status_code == 409 and "Alice Chen" in r.json()["detail"] and \
        "allow_duplicate" in r.json()["detail"]
    r = client.post("/api/players", json={"name": "Alice Chen", "allow_duplicate": True},
                    headers=coach)
    assert r.status_code == 201
    bob = client.post("/api/players", json={"name": "Bob"}, headers=coach).json()
    r = client.patch(f"/api/players/{bob['id']}", json={"name": " ALICE chen"}, headers=coach)
    assert r.status_code == 409
    r = client.patch(f"/api/players/{bob['id']}", json={"name": "Bob  Li"}, headers=coach)
    assert r.status_code == 200 and r.json()["name"] == "Bob Li"
    r = client.post("/api/machines", json={"name": "  "}, headers=coach)
    assert r.status_code == 422


def test_sessions_are_named_and_keep_their_machine_and_rig(client, coach) -> None:
    r = client.post("/api/sessions", json={"name": "  Tuesday  squad ", "machine_id": 1},
                    headers=coach)
    assert r.status_code == 201, r.text
    s = r.json()
    assert s["name"] == "Tuesday squad" and s["machine_id"] == 1
    assert client.get(f"/api/sessions/{s['id']}", headers=coach).json()["name"] == \
        "Tuesday squad"
    r = client.post("/api/sessions", json={"machine_id": 999}, headers=coach)
    assert r.status_code == 404


def test_session_summary_equals_the_numbers_worked_out_by_hand(client, coach, settings) -> None:
    sid = make_session(client, coach)
    ann = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
    bob = client.post("/api/players", json={"name": "Bob"}, headers=coach).json()["id"]
    tops = [80.0, 84.0, 88.0]
    for rate in tops:
        _serve(settings, sid, ann, 8, 2, _seg(rate), _seg(rate * 0.8))
    # a doubtful reading at the same setting: counted, not averaged
    _serve(settings, sid, ann, 8, 2, _seg(300.0, flags=["alias_ambiguous"], confident=False,
                                          reading="doubtful"), _seg(60.0))
    # a backspin setting, and a calculated post-bounce reading
    _serve(settings, sid, bob, 2, 8, _seg(30.0, axis=(0.0, 1.0, 0.0)),
           _seg(20.0, axis=(0.0, 1.0, 0.0), method="bounce", reading="calculated",
                flags=["from_bounce"], confident=False, uncertainty_rps=2.5))
    r = client.get(f"/api/sessions/{sid}/summary", headers=coach)
    assert r.status_code == 200, r.text
    summ = r.json()
    assert summ["serves"] == 5 and summ["done"] == 5
    by_setting = {(g["top"], g["bottom"]): g for g in summ["settings"]}
    top = by_setting[(8.0, 2.0)]["pre_bounce"]
    assert top["measured"] == 3 and top["doubtful"] == 1 and top["segments"] == 4
    assert top["rps_mean"] == pytest.approx(statistics.mean(tops), abs=1e-3)
    assert top["rps_sd"] == pytest.approx(statistics.stdev(tops), abs=1e-3)
    assert top["consistency_cv_pct"] == pytest.approx(
        100 * statistics.stdev(tops) / statistics.mean(tops), abs=0.01)
    assert top["flagged_share"] == pytest.approx(0.25)
    assert top["clock_mean"] == "9:00"  # topspin, seen from behind the server
    back = by_setting[(2.0, 8.0)]
    assert back["pre_bounce"]["clock_mean"] == "3:00"
    assert back["post_bounce"]["calculated"] == 1 and back["post_bounce"]["rps_mean"] is None
    players = {g["player"]: g for g in summ["players"]}
    assert players["Ann"]["serves"] == 4 and players["Bob"]["serves"] == 1
    assert players["Ann"]["post_bounce"]["rps_mean"] == pytest.approx(
        statistics.mean([64.0, 67.2, 70.4, 60.0]), abs=1e-3)
    # the CSV holds exactly these numbers
    r = client.get(f"/api/sessions/{sid}/summary.csv", headers=coach)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    row = next(x for x in rows if x["group"] == "setting" and x["top level"] == "8.0")
    assert float(row["pre spin mean (rps)"]) == top["rps_mean"]
    assert float(row["pre spin SD (rps)"]) == top["rps_sd"]
    assert float(row["pre flagged share"]) == top["flagged_share"]
    assert row["pre axis mean clock"] == "9:00"
    assert [x["group"] for x in rows] == ["session", "setting", "setting", "player", "player"]
    assert client.get("/api/sessions/999/summary", headers=coach).status_code == 404


def test_confidence_in_words_in_the_api_and_the_csv(client, coach, settings) -> None:
    sid = make_session(client, coach)
    s1 = _serve(settings, sid, None, 8, 2, _seg(80.0),
                _seg(61.0, method="bounce", reading="calculated", flags=["from_bounce"],
                     confident=False, uncertainty_rps=2.14))
    _serve(settings, sid, None, 8, 2, _seg(113.0, flags=["markers_near_axis"], confident=False,
                                           reading="doubtful"))
    segs = client.get(f"/api/serves/{s1}", headers=coach).json()["result"]["segments"]
    assert segs["pre_bounce"]["confidence"] == "measured"
    assert segs["post_bounce"]["confidence"] == "calculated from the bounce (± 2.1 rps)"
    assert segs["post_bounce"]["uncertainty_rps"] == 2.14
    flags = client.get("/api/flags", headers=coach).json()
    assert "markers_near_axis" in flags["flags"] and flags["flags"]["alias_ambiguous"]["fix"]
    rows = list(csv.DictReader(io.StringIO(
        client.get("/api/serves/export.csv", headers=coach).text)))
    doubtful = next(r for r in rows if r["pre spin (rps)"] == "113.0")
    assert doubtful["pre reading"] == "doubtful"
    assert doubtful["pre confidence"].startswith("doubtful: The markers sit close to the spin")
    assert "What" not in doubtful["pre confidence"] and "Re-ink" in doubtful["pre confidence"]
    calc = next(r for r in rows if r["pre spin (rps)"] == "80.0")
    assert calc["post confidence"] == "calculated from the bounce (± 2.1 rps)"


def test_serve_list_carries_each_serves_latest_job(client, coach, settings) -> None:
    sid = make_session(client, coach)
    r = client.post("/api/serves/capture", json={"session_id": sid, "top": 8, "bottom": 2},
                    headers=coach)
    assert r.status_code == 202
    items = client.get("/api/serves", headers=coach).json()["items"]
    assert items[0]["job"]["id"] == r.json()["job"]["id"] and \
        items[0]["job"]["status"] == "queued"


def test_calibration_points_are_signed_and_the_planner_knows_the_reach(client, coach,
                                                                       settings) -> None:
    m = client.post("/api/machines", json={"name": "hall"}, headers=coach).json()["id"]
    sid = client.post("/api/sessions", json={"machine_id": m}, headers=coach).json()["id"]
    # backspin serves: rate grows with bottom − top; topspin ones too
    for top, bottom, rate in ((2, 5, 20.0), (2, 7, 35.0), (1, 8, 45.0), (2, 6, 28.0),
                              (5, 2, 25.0), (7, 2, 40.0)):
        axis = (0.0, 1.0, 0.0) if bottom > top else (0.0, -1.0, 0.0)
        _serve(settings, sid, None, top, bottom, _seg(rate, axis=axis))
    r = client.get(f"/api/curves?machine_id={m}&phase=pre&source=own", headers=coach).json()
    signed = {(p["top"], p["bottom"]): p["signed_rps"] for p in r["points"]}
    assert signed[(2.0, 7.0)] == -35.0 and signed[(7.0, 2.0)] == 40.0
    assert all(p["source"] == "own" for p in r["points"])
    assert r["range"] == {"diff_min": -7.0, "diff_max": 5.0}
    ref = client.get("/api/curves?machine_id=1&phase=pre&source=reference", headers=coach).json()
    assert ref["n"] == 30 and min(p["signed_rps"] for p in ref["points"]) < 0
    own_on_ref = client.get("/api/curves?machine_id=1&phase=pre&source=own",
                            headers=coach).json()
    assert own_on_ref["n"] == 0  # the reference machine's own serves: none yet
    r = client.post("/api/curves/plan", json={"machine_id": m, "spin_type": "backspin",
                                             "rps": 200, "source": "own"}, headers=coach)
    assert r.status_code == 409, r.text
    assert "reaches about" in r.json()["detail"] and "backspin" in r.json()["detail"]
    r = client.post("/api/curves/plan", json={"machine_id": m, "spin_type": "backspin",
                                             "rps": 30, "source": "own"}, headers=coach)
    assert r.status_code == 200 and r.json()["reach"]["rps"] > 30
    assert math.isfinite(r.json()["plans"][0]["rps"])
