"""The views router: a view is one's own; it shows only serves with a result.
(Who may open a view's page and socket: tests/security/test_viewer_access.py;
what a browser sees in it: tests/test_dashboard.py.)"""

from __future__ import annotations

from api_helpers import login, make_session
from fastapi.testclient import TestClient


def test_a_view_is_its_owner_s_and_shows_serves_with_results(client: TestClient,
                                                             coach) -> None:
    try:
        r = client.post("/api/views", headers=coach)
        assert r.status_code == 201, r.text
        v = r.json()
        assert v["url"] == f"/viser/v/{v['token']}/"
        assert "spinscope_view" in r.headers["set-cookie"]
        assert "httponly" in r.headers["set-cookie"].lower()
        sid = make_session(client, coach)
        serve = client.post("/api/serves/capture", json={"session_id": sid, "top": 8,
                                                         "bottom": 2}, headers=coach).json()
        r = client.put(f"/api/views/{v['token']}", json={"serve_ids": [serve["serve"]["id"]]},
                       headers=coach)
        assert r.status_code == 422 and "no result yet" in r.text
        r = client.put(f"/api/views/{v['token']}", json={"serve_ids": []}, headers=coach)
        assert r.status_code == 200 and r.json()["serve_ids"] == []
        assert r.json()["url"].startswith(f"/viser/v/{v['token']}/?initialCameraPosition=")
        assert r.json()["colours"] == []
        pid = client.post("/api/players", json={"name": "Ann"}, headers=coach).json()["id"]
        client.post("/api/users", json={"username": "ann", "password": "ann-pass-123",
                                        "role": "player", "player_id": pid}, headers=coach)
        ann = login(client, "ann", "ann-pass-123")
        r = client.put(f"/api/views/{v['token']}", json={"serve_ids": []}, headers=ann)
        assert r.status_code == 404  # another login's view does not exist for her
        assert client.put("/api/views/nope", json={"serve_ids": []},
                          headers=coach).status_code == 404
        r = client.put(f"/api/views/{v['token']}", json={"serve_ids": list(range(1, 10))},
                       headers=coach)
        assert r.status_code == 422  # at most 8 overlaid
    finally:
        if client.app.state.viewer is not None:
            client.app.state.viewer.close()
