"""Finding 3: unlimited password guessing, usernames told apart by timing, weak
passwords, look-alike usernames, a logout that left its token working."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from spinscope.service import auth
from spinscope.service.app import create_app
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings

PASSWORD = "coach-pass-1"


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD}, env={})
    prepare_data(s)
    return TestClient(create_app(s))


def _login(c: TestClient, user: str = "admin", password: str = PASSWORD):
    return c.post("/api/auth/login", json={"username": user, "password": password})


def _coach(c: TestClient) -> dict[str, str]:
    return {"Authorization": f"Bearer {_login(c).json()['token']}"}


def test_guessing_a_password_is_slowed_then_refused_with_retry_after(client):
    codes = [_login(client, password=f"guess-{i:04d}").status_code for i in range(8)]
    assert codes[:5] == [401] * 5  # five free tries
    assert 429 in codes[5:]
    r = _login(client, password="guess-x")
    assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1
    assert "too many failed logins" in r.json()["detail"]
    # even the right password waits: the guesser cannot tell it was right
    assert _login(client).status_code == 429


def test_the_backoff_expires_and_a_success_clears_it():
    b = auth.Backoff(free_per_user=2, window_s=60)
    for _ in range(3):
        b.failed("ann", "1.2.3.4")
    assert b.retry_after("ann", "1.2.3.4") > 0
    assert b.retry_after("bob", "5.6.7.8") == 0  # another user from elsewhere
    b.succeeded("ann")
    assert b.retry_after("ann", "5.6.7.8") == 0
    b2 = auth.Backoff(free_per_user=100, free_per_address=3)
    for i in range(5):
        b2.failed(f"user{i}", "9.9.9.9")  # one address spraying many usernames
    assert b2.retry_after("someone-else", "9.9.9.9") > 0


def test_an_unknown_user_costs_the_same_work_as_a_known_one(client):
    _login(client, "nobody-0", "warm-up-pass")  # the dummy hash is made once
    # The two users' tries interleaved, the fastest of each kept: a busy
    # moment of the machine (a CI run's other processes) slows one try, not
    # one user's.
    times: dict[str, list[float]] = {"admin": [], "nobody-at-all": []}
    for i in range(3):  # as many failures as before: within the address's allowance
        for user, got in times.items():
            t = time.perf_counter()
            assert _login(client, user, f"wrong-pass-{i}").status_code in (401, 429)
            got.append(time.perf_counter() - t)
    known, unknown = min(times["admin"]), min(times["nobody-at-all"])
    assert 0.5 < unknown / known < 1.6, (known, unknown)


@pytest.mark.parametrize("password, why", [
    (" " * 12, "blank"), ("short-pw1", "at least 10"), ("", "at least 10"),
])
def test_weak_passwords_are_refused(client, password, why):
    r = client.post("/api/users", json={"username": "ann", "password": password,
                                        "role": "coach"}, headers=_coach(client))
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][-1] == "password"
    assert why in r.text or "at least 10 characters" in r.text


@pytest.mark.parametrize("name", ["Admin", " admin", "ADMIN ", "admin\t"])
def test_look_alike_usernames_are_the_same_user(client, name):
    h = _coach(client)
    r = client.post("/api/users", json={"username": name, "password": "another-pass-1",
                                        "role": "coach"}, headers=h)
    assert r.status_code == 409 and "'admin' is taken" in r.text
    assert _login(client, name, PASSWORD).status_code == 200  # and log in as admin


def test_logout_revokes_the_token_however_it_was_sent(client):
    for how in ("header", "query"):
        token = _login(client).json()["token"]
        if how == "header":
            r = client.post("/api/auth/logout", headers={"Authorization": f"Bearer {token}"})
        else:
            r = client.post(f"/api/auth/logout?token={token}")
        assert r.status_code == 204
        assert client.get("/api/me", headers={"Authorization": f"Bearer {token}"}
                          ).status_code == 401, how
        assert client.get(f"/api/me?token={token}").status_code == 401, how


def test_a_coach_lists_and_revokes_logins(client):
    h = _coach(client)
    other = _login(client).json()["token"]
    live = client.get("/api/tokens", headers=h).json()
    assert len(live) == 2 and all("token" not in t and t["username"] == "admin" for t in live)
    target = live[-1]["id"]
    assert client.delete(f"/api/tokens/{target}", headers=h).status_code == 204
    still = [client.get("/api/me", headers=hh).status_code
             for hh in (h, {"Authorization": f"Bearer {other}"})]
    assert sorted(still) == [200, 401]
    assert client.delete("/api/tokens/999999", headers=h).status_code in (401, 404)
