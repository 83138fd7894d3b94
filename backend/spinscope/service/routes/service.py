"""The service itself: health for a monitor, and disk use."""

from __future__ import annotations

from fastapi import APIRouter

from spinscope import __version__

from .. import storage, store
from ..deps import COACH, COMMON, Coach, Conf, Db, answers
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
