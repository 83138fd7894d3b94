"""The service itself: health for a monitor, and disk use."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from spinscope import __version__
from spinscope.coaching.confidence import LEVEL_WORDS, flag_table

from .. import storage, store
from ..deps import COACH, COMMON, LOGIN, Coach, Conf, Db, User, answers
from ..schemas import DiskOut, HealthOut, SessionUse, StorageOut

router = APIRouter(tags=["service"])


@router.get("/api/health", response_model=HealthOut, responses=answers(*COMMON))
def health(conn: Db, settings: Conf) -> HealthOut:
    """Liveness for a monitor (no login): job counts and disk space, from the
    database and one statvfs, never a walk over the recordings."""
    counts, recorded, version = store.health_figures(conn)
    return HealthOut(status="ok", version=__version__, schema=version, jobs=counts,
                     disk=DiskOut(**storage.disk_status(settings, sessions_bytes=recorded)))


@router.get("/api/storage", response_model=StorageOut, responses=answers(*COACH))
def storage_use(conn: Db, settings: Conf, _c: Coach) -> StorageOut:
    """Free space, what the recordings take, and each session's share."""
    return StorageOut(**storage.disk_status(settings),
                      sessions=[SessionUse(**r) for r in store.disk_use_by_session(conn)])


@router.get("/api/flags", response_model=dict[str, Any], responses=answers(*LOGIN))
def flags(_u: User) -> dict[str, Any]:
    """What each confidence flag means and what to do about it, and the words
    for each kind of reading: one source for the dashboard and the CSV."""
    return {"flags": flag_table(), "levels": LEVEL_WORDS}
