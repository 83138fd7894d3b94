"""Players: the people whose serves are recorded."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException

from .. import store
from ..db import now
from ..deps import BODY, COACH, LOGIN, Coach, Db, User, answers
from ..schemas import PlayerIn, PlayerOut, PlayerPatch

router = APIRouter(tags=["players"])


@router.get("/api/players", response_model=list[PlayerOut], responses=answers(*LOGIN))
def players(conn: Db, user: User) -> list[dict[str, Any]]:
    """Every player (a coach), or one's own record (a player)."""
    return store.list_players(conn, user.player_id, everyone=user.is_coach)


@router.post("/api/players", status_code=201, response_model=PlayerOut,
             responses=answers(*COACH, *BODY, 409))
def add_player(body: PlayerIn, conn: Db, _c: Coach) -> dict[str, Any]:
    """A new player; a name already taken (ignoring case) is refused with 409
    unless ``allow_duplicate`` says a second one is meant."""
    _name_free(conn, body.name, body.allow_duplicate)
    pid = store.insert(conn, "players", {**body.model_dump(exclude={"allow_duplicate"}),
                                         "created_at": now()})
    return store.get(conn, "players", pid, "player")


def _name_free(conn: Db, name: str, allow_duplicate: bool, own_id: int | None = None) -> None:
    taken = store.player_named(conn, name)
    if taken is not None and taken["id"] != own_id and not allow_duplicate:
        raise HTTPException(409, f"a player named {taken['name']!r} exists already "
                                 f"(#{taken['id']}); choose that player, or add a second "
                                 f"one on purpose (allow_duplicate)")


@router.get("/api/players/{player_id}", response_model=PlayerOut,
            responses=answers(*LOGIN, 403, 404))
def get_player(player_id: int, conn: Db, user: User) -> dict[str, Any]:
    if not user.is_coach and user.player_id != player_id:
        raise HTTPException(403, "players see their own record only")
    return store.get(conn, "players", player_id, "player")


@router.patch("/api/players/{player_id}", response_model=PlayerOut,
              responses=answers(*COACH, *BODY, 404, 409))
def patch_player(player_id: int, body: PlayerPatch, conn: Db, _c: Coach) -> dict[str, Any]:
    """Change the fields sent; the others stay."""
    store.get(conn, "players", player_id, "player")
    if body.name is not None:
        _name_free(conn, body.name, body.allow_duplicate, own_id=player_id)
    store.update(conn, "players", player_id,
                 body.model_dump(exclude_unset=True, exclude={"allow_duplicate"}))
    return store.get(conn, "players", player_id, "player")
