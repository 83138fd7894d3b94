"""Capture stations feeding a club's server, as processes on real PostgreSQL and
redis: through a network cut a station keeps recording and holds its recordings,
then delivers every one; two API processes, two stations and three workers on
one database give every serve once, each with the table it came from."""

from __future__ import annotations

import time

import httpx
import pytest
from api_helpers import PASSWORD
from procs import Procs, Proxy, club_env, wait_until

from spinscope.rig import rig_to_dict
from spinscope.service.db import connect
from spinscope.sim.scene import reference_rig

STATION_ARGS = ["--frames", "150", "--interval-s", "2", "--distinct-balls", "1",
                "--top", "7", "--bottom", "4", "--sim-seed", "11"]


@pytest.fixture
def club(tmp_path, postgres, redis_server):
    procs = Procs(tmp_path / "logs")
    env = club_env(tmp_path / "data", postgres.new_database(), redis_server.url)
    yield procs, env, tmp_path
    procs.stop_all()


def _coach(api: str) -> dict[str, str]:
    r = httpx.post(f"{api}/api/auth/login", json={"username": "admin", "password": PASSWORD})
    r.raise_for_status()
    return {"Authorization": f"Bearer {r.json()['token']}"}


def _register(api: str, h: dict[str, str], name: str) -> str:
    rig = httpx.post(f"{api}/api/rigs", json={"name": f"{name} rig",
                                              "rig": rig_to_dict(reference_rig())}, headers=h)
    assert rig.status_code in (200, 201), rig.text
    r = httpx.post(f"{api}/api/stations", json={"name": name, "rig_id": rig.json()["id"]},
                   headers=h)
    assert r.status_code == 201, r.text
    return str(r.json()["key"])


def _outbox_ready(folder) -> int:
    return len(list(folder.glob("*/ready.json"))) if folder.is_dir() else 0


def test_a_network_cut_holds_the_recordings_then_delivers_them_all(club) -> None:
    procs, env, tmp = club
    api = procs.api("api", env)
    h = _coach(api)
    key = _register(api, h, "table 1")
    procs.start("worker", ["worker", "--workers", "1"], env)
    port = int(api.rsplit(":", 1)[1])
    net = Proxy(port)
    outbox = tmp / "station-outbox"
    station = procs.start("station", ["station", "--server", net.url, "--outbox", str(outbox),
                                      "--serves", "3", *STATION_ARGS],
                          {**env, "SPINSCOPE_STATION_KEY": key})
    # The station has asked the server for its rig: then the network goes.
    wait_until(lambda: "station table 1 on" in procs.log("station"), 120, every_s=0.3)
    net.cut()
    wait_until(lambda: _outbox_ready(outbox) >= 2, 240, every_s=0.5)
    assert httpx.get(f"{api}/api/serves", headers=h).json()["total"] == 0
    assert station.poll() is None  # still recording
    assert "upload" in procs.log("station") and "waits" in procs.log("station")
    held = _outbox_ready(outbox)
    time.sleep(2)
    net.heal()
    assert station.wait(timeout=300) == 0, procs.log("station")[-3000:]
    assert "delivered 3 recording(s)" in procs.log("station")
    assert _outbox_ready(outbox) == 0 and held >= 2

    def analysed():
        items = httpx.get(f"{api}/api/serves", headers=h).json()["items"]
        return items if len(items) == 3 and all(s["status"] == "done" for s in items) else None

    serves = wait_until(analysed, 240, every_s=1)
    assert {s["station"] for s in serves} == {"table 1"}
    for s in serves:
        pre = s["result"]["segments"]["pre_bounce"]
        assert pre["spin_rps"] and pre["rpm"] == pytest.approx(60 * pre["spin_rps"])
    net.close()


def test_two_apis_two_stations_three_workers_on_one_database(club) -> None:
    procs, env, tmp = club
    api_a = procs.api("api-a", env)
    api_b = procs.api("api-b", env)
    h = _coach(api_a)
    keys = {"table 1": _register(api_a, h, "table 1"), "table 2": _register(api_b, h,
                                                                            "table 2")}
    for i in range(3):
        procs.start(f"worker{i}", ["worker", "--workers", "1"], env)
    stations = []
    for (name, key), api in zip(keys.items(), (api_a, api_b), strict=True):
        slug = name.replace(" ", "")
        stations.append(procs.start(f"station-{slug}", [
            "station", "--server", api, "--outbox", str(tmp / f"outbox-{slug}"),
            "--serves", "2", *STATION_ARGS], {**env, "SPINSCOPE_STATION_KEY": key}))
    for st in stations:
        assert st.wait(timeout=400) == 0

    def analysed():
        items = httpx.get(f"{api_b}/api/serves", headers=_coach(api_b)).json()["items"]
        return items if len(items) == 4 and all(s["status"] == "done" for s in items) else None

    serves = wait_until(analysed, 300, every_s=1)
    assert sorted(s["station"] for s in serves) == ["table 1", "table 1", "table 2", "table 2"]
    conn = connect(env["SPINSCOPE_DATABASE_URL"])
    jobs = conn.execute("SELECT attempts, worker FROM jobs ORDER BY id").fetchall()
    assert [j["attempts"] for j in jobs] == [1, 1, 1, 1]  # each measured once
    assert conn.execute("SELECT COUNT(*) FROM results").fetchone()[0] == 4
    conn.close()
    stations_listed = httpx.get(f"{api_a}/api/stations", headers=h).json()
    assert {s["name"]: s["serves"] for s in stations_listed} == {"table 1": 2, "table 2": 2}
