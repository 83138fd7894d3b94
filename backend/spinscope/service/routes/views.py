"""3D views: a viser scene per login, proxied so that only that login's
browser (its credential cookie, its live login, its origin) can open it."""

from __future__ import annotations

import asyncio
import json
import secrets
import sqlite3
import time
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import FileResponse, JSONResponse

from .. import auth, storage, store
from ..db import connect
from ..deps import BODY, LOGIN, Conf, Db, User, answers, field_error, request_token, serve_for
from ..schemas import ViewIn, ViewOut, ViewSet

router = APIRouter(tags=["views"])


def get_viewer(request: Request | WebSocket) -> Any:
    """The app's viewer (a :class:`~..viewer.Viewer`), started on first use."""
    state = request.app.state
    if state.viewer is None:
        from ..viewer import Viewer

        state.viewer = Viewer(state.settings.viewer_port)
    return state.viewer


def view_open(viewer: Any, token: str, cookie: str | None, conn: sqlite3.Connection) -> Any:
    """The view, when this browser may open it: its credential cookie, and the
    login it was made with still live (logout closes it) and not idle."""
    v = viewer.view(token)
    if v is None or not cookie or not secrets.compare_digest(cookie, v.credential):
        return None
    login = store.user_by_token(conn, v.login_hash)
    if login is None or login["id"] != v.user_id or v.idle():
        return None
    v.last_used = time.time()
    return v


def origin_allowed(headers: Any, cors_origins: tuple[str, ...] | list[str]) -> bool:
    origin = headers.get("origin")
    if origin is None:
        return True  # not a browser: the credential cookie still has to match
    host = headers.get("host", "")
    own = {f"http://{host}", f"https://{host}"}
    return origin in own or origin in cors_origins


@router.post("/api/views", status_code=201, response_model=ViewOut,
             responses=answers(*LOGIN))
def new_view(request: Request, settings: Conf, user: User) -> JSONResponse:
    """A 3D view of one's own: embed ``url`` in a frame, then PUT serves into it.

    The answer sets the view's credential as an HttpOnly, SameSite=Strict
    cookie on the view's path; the page and its websocket need it and the
    login it was made with (logging out closes the view, as do 10 idle
    minutes)."""
    v = get_viewer(request).new_view(user.id, auth.token_hash(request_token(request)))
    resp = JSONResponse({"token": v.token, "url": f"/viser/v/{v.token}/"}, status_code=201)
    resp.set_cookie("spinscope_view", v.credential, path=f"/viser/v/{v.token}",
                    httponly=True, samesite="strict",
                    max_age=int(settings.token_hours * 3600))
    return resp


@router.put("/api/views/{token}", response_model=ViewSet,
            responses=answers(*LOGIN, *BODY, 403, 404))
def set_view(token: str, body: ViewIn, request: Request, conn: Db, settings: Conf,
             user: User) -> dict[str, Any]:
    """Show these serves (overlaid) in one's view."""
    viewer = get_viewer(request)
    v = viewer.view(token)
    if v is None or v.user_id != user.id:
        raise HTTPException(404, f"view {token} does not exist (create one: POST /api/views)")
    serves = []
    recordings = storage.recordings(settings)
    for sid in body.serve_ids:
        s = serve_for(conn, sid, user)
        data = recordings.read_bytes(Path(s["capture_dir"] or ""), "result.json") \
            if s["result"] is not None and s["capture_dir"] else None
        if data is None:
            raise field_error("serve_ids", f"serve {sid} has no result yet")
        rig = None
        if s["rig_id"] is not None:
            rig = json.loads(store.get(conn, "rigs", s["rig_id"], "rig")["rig_json"])
        serves.append({"id": sid, "result": json.loads(data), "rig": rig})
    viewer.show(token, serves)
    from ..viewer import overlay_colour, view_url

    colours = [overlay_colour(k, len(serves)) for k in range(len(serves))]
    return {"token": token, "serve_ids": body.serve_ids, "clients": len(v.clients),
            "colours": ["#{:02x}{:02x}{:02x}".format(*c) for c in colours if c is not None],
            "url": view_url(token, [s["result"] for s in serves])}


@router.get("/viser/v/{token}/", include_in_schema=False)
def viser_page(token: str, request: Request, conn: Db) -> FileResponse:
    if view_open(get_viewer(request), token, request.cookies.get("spinscope_view"),
                 conn) is None:
        raise HTTPException(404, "no such view for this login (open the serve again)")
    import viser

    return FileResponse(Path(viser.__file__).parent / "client" / "build" / "index.html")


@router.websocket("/viser/v/{token}")
async def viser_socket(ws: WebSocket, token: str) -> None:
    """Relay a view's websocket to the loopback viser server."""
    import websockets

    settings = ws.app.state.settings
    viewer = get_viewer(ws)
    if not origin_allowed(ws.headers, settings.cors_origins):
        await ws.close(code=4403)
        return
    conn = connect(settings.database)
    try:
        v = view_open(viewer, token, ws.cookies.get("spinscope_view"), conn)
    finally:
        conn.close()
    if v is None:
        await ws.close(code=4404)
        return
    proto = ws.headers.get("sec-websocket-protocol")
    protos = [p.strip() for p in proto.split(",")] if proto else None
    async with websockets.connect(f"ws://127.0.0.1:{viewer.port}/{v.upstream}",
                                  subprotocols=protos,  # type: ignore[arg-type]
                                  max_size=None, compression=None) as up:
        await ws.accept(subprotocol=up.subprotocol)

        async def down() -> None:
            async for m in up:
                if isinstance(m, bytes):
                    await ws.send_bytes(m)
                else:
                    await ws.send_text(m)

        async def upward() -> None:
            while True:
                msg = await ws.receive()
                v.last_used = time.time()
                if msg["type"] == "websocket.disconnect":
                    return
                if msg.get("bytes") is not None:
                    await up.send(msg["bytes"])
                elif msg.get("text") is not None:
                    await up.send(msg["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(upward())]
        _done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for t in pending:
            t.cancel()
