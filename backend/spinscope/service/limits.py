"""Request-body limits enforced while the body streams in, before anything parses it.

A body declared (Content-Length) or found (chunked) to be larger than its
route's limit is answered 413 at once: a 200 MB login body no longer costs
seconds and a gigabyte of memory before the first check.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, Collection, MutableMapping
from typing import Any

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

#: a JSON request body (a rig.json is the largest: a few kB)
JSON_LIMIT_BYTES = 1 << 20


class _TooLarge(Exception):
    pass


async def _answer(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


#: paths under these carry uploads too (a capture station's chunks)
UPLOAD_PREFIXES = ("/api/station/uploads/",)


class BodyLimit:
    """ASGI middleware: ``upload_paths`` (exact paths) may carry ``upload_bytes``,
    every other request ``json_bytes``."""

    def __init__(self, app: ASGIApp, upload_paths: Collection[str], upload_bytes: int,
                 json_bytes: int = JSON_LIMIT_BYTES) -> None:
        self.app = app
        self.upload_paths = set(upload_paths)
        self.upload_bytes = upload_bytes
        self.json_bytes = json_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope.get("path") or ""
        upload = path in self.upload_paths or path.startswith(UPLOAD_PREFIXES)
        limit = self.upload_bytes if upload else self.json_bytes
        what = (f"an upload may be at most {limit // (1 << 20)} MB (the max_upload_mb "
                f"setting)" if upload else f"a request body may be at most {limit // 1024} kB")
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None:
            try:
                n = int(declared)
            except ValueError:
                await _answer(send, 400, "Content-Length is not a number")
                return
            if n > limit:
                await _answer(send, 413, f"the body is {n} bytes: {what}")
                return
        seen = 0
        started = over = False
        detail = f"the body passed {limit} bytes: {what}"

        async def counted() -> Message:
            nonlocal seen, over
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    over = True
                    raise _TooLarge
            return msg

        async def watched(msg: Message) -> None:
            # Whatever the app makes of a body cut off (a parse error, say), the
            # answer is the 413.
            nonlocal started
            if over:
                if msg["type"] == "http.response.start" and not started:
                    started = True
                    await _answer(send, 413, detail)
                return
            if msg["type"] == "http.response.start":
                started = True
            await send(msg)

        try:
            await self.app(scope, counted, watched)
        except _TooLarge:
            if not started:
                await _answer(send, 413, detail)
