"""``spinscope db migrate --to postgresql://…``: a hall's SQLite database, made by
this release through its own API and worker, moved to a real PostgreSQL; the
service then runs on it with every serve, result, user and login intact."""

from __future__ import annotations

import sqlite3

import pytest
from api_helpers import PASSWORD, login, make_session, zip_dir
from fastapi.testclient import TestClient

from spinscope.cli import main
from spinscope.service.app import create_app
from spinscope.service.db import connect
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings
from spinscope.service.worker import worker_main


def test_sqlite_to_postgres_keeps_every_serve_result_user_and_login(
        tmp_path, postgres, short_capture, capsys) -> None:
    cap, _ = short_capture
    data = tmp_path / "hall"
    s = load_settings({"data": data, "admin_password": PASSWORD}, env={})
    prepare_data(s)
    client = TestClient(create_app(s))
    coach = login(client)
    pid = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
    r = client.post("/api/users", json={"username": "ann", "password": "ann-pass-12",
                                             "role": "player", "player_id": pid}, headers=coach)
    assert r.status_code == 201, r.text
    ann = login(client, "ann", "ann-pass-12")
    sid = make_session(client, coach)
    r = client.post(f"/api/serves/upload?session_id={sid}&player_id={pid}&label=drill",
                    content=zip_dir(cap, "serve/"),
                    headers={**coach, "Content-Type": "application/zip"})
    assert r.status_code == 202, r.text
    analysed = r.json()["serve"]["id"]
    assert worker_main(s, max_jobs=1) == 1
    queued = client.post(f"/api/serves/upload?session_id={sid}", content=zip_dir(cap),
                         headers={**coach, "Content-Type": "application/zip"}).json()
    before = client.get(f"/api/serves/{analysed}", headers=coach).json()
    assert before["status"] == "done" and before["result"]["segments"]["pre_bounce"]["spin_rps"]
    csv_before = client.get("/api/serves/export.csv", headers=coach).text
    with sqlite3.connect(s.db_path) as c:
        counts = {t: c.execute(f"SELECT COUNT(*) FROM {t}").fetchone()[0]
                  for t in ("players", "users", "tokens", "serves", "results", "segments",
                            "jobs", "rigs", "machines", "practice_sessions")}

    target = postgres.new_database()
    assert main(["db", "migrate", "--data", str(data), "--to", target]) == 0
    out = capsys.readouterr().out
    assert f"{sum(counts.values())} rows copied" in out
    pg = connect(target)
    for table, n in counts.items():
        assert pg.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0] == n, table
    pg.close()

    # The club's service on PostgreSQL, the same data directory (the recordings).
    club = load_settings({"data": data, "database_url": target}, env={})
    api = TestClient(create_app(club))
    after = api.get(f"/api/serves/{analysed}", headers=coach).json()  # the old login
    assert after["result"] == before["result"] and after["label"] == "drill"
    assert api.get("/api/serves/export.csv", headers=coach).text == csv_before
    mine = api.get("/api/serves", headers=ann).json()
    assert [x["id"] for x in mine["items"]] == [analysed]
    assert login(api, "ann", "ann-pass-12")
    # New rows continue after the copied ids, and the copied queued job still runs.
    nxt = api.post(f"/api/serves/upload?session_id={sid}", content=zip_dir(cap),
                   headers={**coach, "Content-Type": "application/zip"}).json()
    assert nxt["serve"]["id"] > queued["serve"]["id"]
    assert nxt["job"]["id"] > queued["job"]["id"]
    assert worker_main(club, max_jobs=1) == 1
    done = api.get(f"/api/jobs/{queued['job']['id']}", headers=coach).json()
    assert done["status"] == "done", done


def test_a_target_that_holds_data_is_refused_and_left_as_it_was(tmp_path, postgres,
                                                                 capsys) -> None:
    data = tmp_path / "hall"
    s = load_settings({"data": data, "admin_password": PASSWORD}, env={})
    prepare_data(s)
    target = postgres.new_database()
    assert main(["db", "migrate", "--data", str(data), "--to", target]) == 0
    capsys.readouterr()
    assert main(["db", "migrate", "--data", str(data), "--to", target]) == 1
    err = capsys.readouterr().err
    assert "already holds" in err and "nothing was copied" in err
    pg = connect(target)
    assert pg.execute("SELECT COUNT(*) FROM users").fetchone()[0] == 1
    pg.close()


@pytest.mark.parametrize("args, says", [
    (["--to", "mysql://x/y"], "postgresql://"),
    (["--from", "/nonexistent/spinscope.db", "--to", "postgresql://a@127.0.0.1:1/x"],
     "no SQLite database"),
])
def test_bad_arguments_say_what_is_wrong(args, says, capsys, tmp_path) -> None:
    assert main(["db", "migrate", "--data", str(tmp_path), *args] if "--from" not in args
                else ["db", "migrate", *args]) == 1
    assert says in capsys.readouterr().err


def test_an_unreachable_server_is_named(tmp_path, capsys) -> None:
    s = load_settings({"data": tmp_path, "admin_password": PASSWORD}, env={})
    prepare_data(s)
    assert main(["db", "migrate", "--data", str(tmp_path),
                 "--to", "postgresql://u:secret@127.0.0.1:1/x"]) == 1
    err = capsys.readouterr().err
    assert "cannot reach the database" in err and "secret" not in err
