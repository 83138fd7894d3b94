"""Finding 1: the 3D view was open to anyone with its link (no login, another
player's login, a foreign Origin, after logout, for a day; and viser's loopback
port answered the bare token)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from spinscope.service import viewer as viewer_mod
from spinscope.service.app import create_app
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings

PASSWORD = "coach-pass-1"


@pytest.fixture(scope="module")
def shared_viewer():
    from spinscope.service.viewer import Viewer

    v = Viewer(0)
    yield v
    v.close()


@pytest.fixture
def api(tmp_path: Path, shared_viewer):
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD}, env={})
    prepare_data(s)
    app = create_app(s, viewer=shared_viewer)
    owner = TestClient(app)
    r = owner.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
    h = {"Authorization": f"Bearer {r.json()['token']}"}
    pid = owner.post("/api/players", json={"name": "Bob"}, headers=h).json()["id"]
    owner.post("/api/users", json={"username": "bob", "password": "bob-pass-123",
                                   "role": "player", "player_id": pid}, headers=h)
    view = owner.post("/api/views", headers=h)
    assert view.status_code == 201, view.text
    assert "httponly" in view.headers["set-cookie"].lower()
    assert "samesite=strict" in view.headers["set-cookie"].lower()
    return app, owner, h, view.json()["token"], shared_viewer


def _ws(client: TestClient, token: str, origin: str | None = "http://testserver"):
    import viser

    headers = {"origin": origin} if origin else {}
    # the subprotocol viser's own browser client asks for
    return client.websocket_connect(f"/viser/v/{token}", headers=headers,
                                    subprotocols=[f"viser-v{viser.__version__}"])


def test_the_owner_opens_the_view_page_and_its_socket(api):
    _app, owner, _h, token, viewer = api
    assert owner.get(f"/viser/v/{token}/").status_code == 200
    live = viewer.server._websock_server._live_connections
    with _ws(owner, token):
        deadline = time.time() + 10
        paths: list[str] = []
        while not paths and time.time() < deadline:
            time.sleep(0.1)
            paths = [c.request.path.strip("/") for c in list(live.values())]
        # the proxy reached viser, on the view's secret upstream path, not its token
        assert viewer.view(token).upstream in paths and token not in paths, paths


def test_no_login_no_view(api):
    app, _owner, _h, token, _v = api
    stranger = TestClient(app)
    assert stranger.get(f"/viser/v/{token}/").status_code == 404
    with pytest.raises(WebSocketDisconnect) as e, _ws(stranger, token):
        pass
    assert e.value.code == 4404


def test_another_players_login_opens_nothing(api):
    app, _owner, _h, token, _v = api
    bob = TestClient(app)
    r = bob.post("/api/auth/login", json={"username": "bob", "password": "bob-pass-123"})
    bh = {"Authorization": f"Bearer {r.json()['token']}"}
    assert bob.get(f"/viser/v/{token}/", headers=bh).status_code == 404
    assert bob.put(f"/api/views/{token}", json={"serve_ids": []}, headers=bh).status_code == 404


def test_a_foreign_origin_is_refused(api):
    _app, owner, _h, token, _v = api
    with pytest.raises(WebSocketDisconnect) as e, _ws(owner, token, "http://evil.example"):
        pass
    assert e.value.code == 4403


def test_logout_closes_the_view(api):
    _app, owner, h, token, _v = api
    assert owner.get(f"/viser/v/{token}/").status_code == 200
    assert owner.post("/api/auth/logout", headers=h).status_code == 204
    assert owner.get(f"/viser/v/{token}/").status_code == 404
    with pytest.raises(WebSocketDisconnect), _ws(owner, token):
        pass


def test_an_idle_view_expires(api, monkeypatch):
    _app, owner, _h, token, viewer = api
    viewer.view(token).last_used = time.time() - viewer_mod.VIEW_IDLE_S - 1
    assert owner.get(f"/viser/v/{token}/").status_code == 404


def test_the_loopback_port_does_not_answer_the_bare_token(api, monkeypatch):
    """viser hands a scene only to a connection on a view's upstream path: the
    token a browser sees (in the page's URL) opens nothing on the loopback port."""
    from unittest.mock import MagicMock

    _app, _owner, _h, token, viewer = api
    v = viewer.view(token)
    for path, expect in ((token, 0), ("", 0), (v.upstream, 1)):
        client = MagicMock()
        monkeypatch.setattr(viewer, "_token_of", lambda _c, p=path: p)
        viewer._connect(client)
        assert len(v.clients) == expect, path
    v.clients.clear()
