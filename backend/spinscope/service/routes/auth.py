"""Logins: log in and out, the live logins, and user accounts."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Request, Response, status
from fastapi import Path as Path_

from .. import auth, store
from ..db import IntegrityError
from ..deps import (
    BODY,
    COACH,
    COMMON,
    LOGIN,
    Coach,
    Conf,
    Db,
    User,
    answers,
    field_error,
    request_token,
)
from ..schemas import MAX_INT, LoginIn, LoginOut, TokenOut, UserIn, UserOut

router = APIRouter(tags=["auth"])


@router.post("/api/auth/login", response_model=LoginOut,
             responses=answers(*COMMON, *BODY, 401, 429))
def login(body: LoginIn, request: Request, conn: Db, settings: Conf) -> LoginOut:
    """A bearer token for ``Authorization: Bearer <token>``. Failed logins back
    off per username and per address (429 with ``Retry-After``)."""
    backoff: auth.Backoff = request.app.state.login_backoff
    name = auth.normalise_username(body.username)
    address = request.client.host if request.client else "?"
    wait = backoff.retry_after(name, address)
    if wait > 0:
        raise HTTPException(status.HTTP_429_TOO_MANY_REQUESTS,
                            f"too many failed logins for this user or address: try again "
                            f"in {auth.retry_after_header(wait)} s",
                            headers={"Retry-After": auth.retry_after_header(wait)})
    token = auth.login(conn, body.username, body.password, settings.token_hours)
    if token is None:
        backoff.failed(name, address)
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "wrong username or password")
    backoff.succeeded(name)
    user = auth.user_for_token(conn, token)
    assert user is not None
    return LoginOut(token=token, token_type="bearer", role=user.role,  # type: ignore[arg-type]
                    expires_in_s=int(settings.token_hours * 3600))


@router.post("/api/auth/logout", status_code=204, response_class=Response,
             responses=answers(*LOGIN))
def logout(request: Request, conn: Db, _user: User) -> Response:
    """Revoke the token this request was made with (header or ``?token=``)."""
    auth.logout(conn, request_token(request))
    return Response(status_code=204)


@router.get("/api/tokens", response_model=list[TokenOut], responses=answers(*COACH))
def tokens(conn: Db, _c: Coach) -> list[dict[str, object]]:
    """The live logins (never the tokens themselves), for a coach to revoke."""
    return auth.list_tokens(conn)


@router.delete("/api/tokens/{token_id}", status_code=204, response_class=Response,
               responses=answers(*COACH, 404))
def revoke(token_id: Annotated[int, Path_(ge=1, le=MAX_INT)], conn: Db,
           _c: Coach) -> Response:
    """Revoke a live login: its token stops working at once."""
    if not auth.revoke_token(conn, token_id):
        raise HTTPException(404, f"no live login {token_id}")
    return Response(status_code=204)


@router.get("/api/me", response_model=UserOut, responses=answers(*LOGIN))
def me(user: User) -> UserOut:
    return UserOut(id=user.id, username=user.username, role=user.role,  # type: ignore[arg-type]
                   player_id=user.player_id)


@router.post("/api/users", status_code=201, response_model=UserOut,
             responses=answers(*COACH, *BODY, 404, 409))
def create_user(body: UserIn, conn: Db, _c: Coach) -> UserOut:
    """A login for a coach, or for a player (tied to the player's record)."""
    if body.role == "player":
        if body.player_id is None:
            raise field_error("player_id", "a player account needs the player it belongs to")
        store.get(conn, "players", body.player_id, "player")
    try:
        u = auth.create_user(conn, body.username, body.password, body.role, body.player_id)
    except IntegrityError as exc:
        raise HTTPException(409, f"username {auth.normalise_username(body.username)!r} is "
                                 f"taken") from exc
    except ValueError as exc:
        field = "password" if "password" in str(exc) else "username"
        raise field_error(field, str(exc)) from exc
    return UserOut(id=u.id, username=u.username, role=u.role,  # type: ignore[arg-type]
                   player_id=u.player_id)
