"""The auth router: logins, passwords, the first admin."""

from __future__ import annotations

from pathlib import Path

from api_helpers import PASSWORD, login
from fastapi.testclient import TestClient

from spinscope.service import auth
from spinscope.service.app import create_app
from spinscope.service.db import connect
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings


def test_unauthenticated_is_401_and_wrong_password_too(client: TestClient) -> None:
    assert client.get("/api/serves").status_code == 401
    assert client.get("/api/serves", headers={"Authorization": "Bearer nope"}).status_code == 401
    r = client.post("/api/auth/login", json={"username": "admin", "password": "wrong-one"})
    assert r.status_code == 401
    assert client.get("/api/health").status_code == 200  # the health check needs no login


def test_password_is_hashed_with_a_kdf(settings) -> None:
    conn = connect(settings.database)
    stored = conn.execute("SELECT password_hash FROM users").fetchone()[0]
    assert stored.startswith("scrypt$") and PASSWORD not in stored
    assert auth.verify_password(PASSWORD, stored) and not auth.verify_password("x", stored)


def test_first_admin_password_is_printed_once(tmp_path: Path, capsys) -> None:
    s = load_settings({"data": tmp_path / "d2"}, env={})
    prepare_data(s)
    out = capsys.readouterr().out
    assert "created user 'admin' with password" in out
    password = out.split("password ")[1].split()[0]
    prepare_data(s)
    assert "created user" not in capsys.readouterr().out
    assert login(TestClient(create_app(s)), "admin", password)


def test_me_users_and_the_live_logins(client: TestClient, coach) -> None:
    assert client.get("/api/me", headers=coach).json() == {
        "id": 1, "username": "admin", "role": "coach", "player_id": None}
    pid = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
    r = client.post("/api/users", json={"username": " Ann ", "password": "ann-pass-123",
                                        "role": "player", "player_id": pid}, headers=coach)
    assert r.status_code == 201 and r.json()["username"] == "ann", r.text
    again = client.post("/api/users", json={"username": "ANN", "password": "ann-pass-123",
                                            "role": "coach"}, headers=coach)
    assert again.status_code == 409 and "'ann' is taken" in again.json()["detail"]
    nobody = client.post("/api/users", json={"username": "bob", "password": "bob-pass-123",
                                             "role": "player"}, headers=coach)
    assert nobody.status_code == 422 and nobody.json()["detail"][0]["loc"][-1] == "player_id"
    ann = login(client, "ann", "ann-pass-123")
    assert client.get("/api/me", headers=ann).json()["player_id"] == pid
    assert client.get("/api/tokens", headers=ann).status_code == 403
    live = client.get("/api/tokens", headers=coach).json()
    assert sorted(t["username"] for t in live) == ["admin", "ann"]
    assert all("token" not in t for t in live)  # the tokens themselves never leave
    ann_login = next(t["id"] for t in live if t["username"] == "ann")
    assert client.delete(f"/api/tokens/{ann_login}", headers=coach).status_code == 204
    assert client.get("/api/me", headers=ann).status_code == 401
    assert client.delete(f"/api/tokens/{ann_login}", headers=coach).status_code == 404
    assert client.post("/api/auth/logout", headers=coach).status_code == 204
    assert client.get("/api/me", headers=coach).status_code == 401
