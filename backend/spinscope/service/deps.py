"""What routes depend on: the database connection, the logged-in user, the
app's settings, its job queue, and who may see which serve.

The app's settings live in ``app.state`` (``create_app`` makes no globals).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from pathlib import Path
from queue import Empty, SimpleQueue
from typing import Annotated, Any

from fastapi import Depends, HTTPException, Request, status

from . import auth, store
from .db import connect, set_wait
from .jobs import SQLiteJobQueue, make_queue
from .settings import Settings

#: a request waits this long for another process's write lock, then gets a 503
REQUEST_BUSY_S = 10.0


def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


Conf = Annotated[Settings, Depends(get_settings)]


class ConnectionPool:
    """Open connections for requests, reused one request at a time: opening one
    (WAL, foreign keys, busy timeout) costs ~1 ms, a third of a health check."""

    def __init__(self, path: Path | str, keep: int = 16) -> None:
        self.path, self.keep = path, keep
        self._idle: SimpleQueue[sqlite3.Connection] = SimpleQueue()

    def take(self) -> sqlite3.Connection:
        try:
            conn = self._idle.get_nowait()
        except Empty:
            conn = connect(self.path, busy_s=REQUEST_BUSY_S)
        set_wait(conn, REQUEST_BUSY_S)
        return conn

    def give_back(self, conn: sqlite3.Connection) -> None:
        if conn.in_transaction or self._idle.qsize() >= self.keep:
            conn.close()  # never hand on a connection in a half-done transaction
        else:
            self._idle.put(conn)

    def close(self) -> None:
        while True:
            try:
                self._idle.get_nowait().close()
            except Empty:
                return


def db(request: Request) -> Iterator[sqlite3.Connection]:
    pool: ConnectionPool = request.app.state.db_pool
    conn = pool.take()
    try:
        yield conn
    finally:
        pool.give_back(conn)


Db = Annotated[sqlite3.Connection, Depends(db)]


def request_token(request: Request) -> str:
    """The bearer token however it was sent: the Authorization header, or ``?token=``."""
    header = request.headers.get("authorization", "")
    if header.lower().startswith("bearer "):
        return header[7:].strip()
    return request.query_params.get("token", "")


def current_user(request: Request, conn: Db) -> auth.User:
    token = request_token(request)
    user = auth.user_for_token(conn, token) if token else None
    if user is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "log in first: POST /api/auth/login",
                            headers={"WWW-Authenticate": "Bearer"})
    return user


User = Annotated[auth.User, Depends(current_user)]


def coach(user: User) -> auth.User:
    if not user.is_coach:
        raise HTTPException(status.HTTP_403_FORBIDDEN, "coaches only")
    return user


Coach = Annotated[auth.User, Depends(coach)]


def queue(conn: sqlite3.Connection, settings: Settings) -> SQLiteJobQueue:
    """The settings' queue (the built-in one or the task engine's) on this connection."""
    return make_queue(conn, settings)


def field_error(field: str, msg: str, where: str = "body") -> HTTPException:
    """A 422 naming the bad field, as FastAPI's own (``where``: body or query)."""
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT,
                         detail=[{"loc": [where, field], "msg": msg, "type": "value_error"}])


def serve_for(conn: sqlite3.Connection, serve_id: int, user: auth.User) -> dict[str, Any]:
    """A serve with its result, where ``user`` may see it (players: their own)."""
    s = store.serve_with_result(conn, serve_id)
    if not user.is_coach and s["player_id"] != user.player_id:
        raise HTTPException(403, "players see their own serves only")
    return s


def job_for(conn: sqlite3.Connection, settings: Settings, job_id: int, user: auth.User
            ) -> dict[str, Any]:
    """A job, where ``user`` may see its serve."""
    job = queue(conn, settings).get(job_id)
    if job is None:
        raise store.NotFound("job", job_id)
    serve_for(conn, job.serve_id, user)
    return job.to_dict()


ANSWERS = {
    400: "the file or folder sent is not usable: the answer says why",
    401: "not logged in, or the login expired: POST /api/auth/login",
    403: "not allowed for this login (coaches only, or another player's record)",
    404: "no such record",
    409: "the record is in a state that does not allow this: the answer says which",
    413: "the request body is larger than the limit (1 MB JSON, max_upload_mb uploads)",
    422: "a field is wrong: the answer names it",
    429: "too many failed logins: wait Retry-After seconds",
    503: "the database is busy: try again after Retry-After seconds",
    507: "the data volume is full: free disk space",
}


def answers(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for these error codes, each a :class:`~.schemas.Problem`."""
    from .schemas import Problem

    return {c: {"description": ANSWERS[c], "model": Problem} for c in codes}


#: what any route may answer: a bad field, a busy database
COMMON = (422, 503)
#: … a route that needs a login, a coach's login, or takes a JSON body
LOGIN = (*COMMON, 401)
COACH = (*LOGIN, 403)
BODY = (400, 413)


# -- capture stations -------------------------------------------------------------

STATION_HEADER = "X-Station-Key"


def station_key_hash(key: str) -> str:
    """A station key's stored form. The keys are 256 random bits, so a plain
    SHA-256 is enough: nobody can guess one to try (unlike a password)."""
    import hashlib

    return hashlib.sha256(key.encode()).hexdigest()


def current_station(request: Request, conn: Db) -> dict[str, Any]:
    key = request.headers.get(STATION_HEADER, "").strip()
    if not key:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            f"a capture station sends its key in the {STATION_HEADER} header "
                            f"(a coach creates it: POST /api/stations)")
    st = store.station_by_key(conn, station_key_hash(key))
    if st is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "unknown station key: ask a coach "
                            "for this station's key (Stations page, or POST /api/stations)")
    if st["revoked_at"] is not None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            f"the key of station {st['name']!r} was revoked: a coach gives it "
                            f"a new one (POST /api/stations/{st['id']}/key)")
    store.station_seen(conn, st["id"])
    return st


Station = Annotated[dict[str, Any], Depends(current_station)]
