"""Serve machines, and what a machine accepts."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException

from .. import store
from ..db import IntegrityError, now
from ..deps import BODY, COACH, LOGIN, Coach, Db, User, answers
from ..schemas import LimitsOut, MachineIn, MachineOut

router = APIRouter(tags=["machines"])


@router.get("/api/machines", response_model=list[MachineOut], responses=answers(*LOGIN))
def machines(conn: Db, _u: User) -> list[dict[str, Any]]:
    return store.list_machines(conn)


@router.post("/api/machines", status_code=201, response_model=MachineOut,
             responses=answers(*COACH, *BODY, 409))
def add_machine(body: MachineIn, conn: Db, _c: Coach) -> dict[str, Any]:
    try:
        mid = store.insert(conn, "machines", {**body.model_dump(), "created_at": now()})
    except IntegrityError as exc:
        raise HTTPException(409, f"machine {body.name!r} exists") from exc
    return store.get(conn, "machines", mid, "machine")


@router.get("/api/machine/limits", response_model=LimitsOut, responses=answers(*LOGIN))
def machine_limits(_u: User) -> LimitsOut:
    """What the serve machine accepts (the dashboard checks as the user types)."""
    from spinscope.machine import ANGLE_MAX_DEG, LEVEL_LIMITS, LEVEL_MAX, LEVEL_MIN

    return LimitsOut(level_min=LEVEL_MIN, level_max=LEVEL_MAX, angle_max_deg=ANGLE_MAX_DEG,
                     limits={k: {"top_max": t, "bottom_max": b}
                             for k, (t, b) in LEVEL_LIMITS.items()})
