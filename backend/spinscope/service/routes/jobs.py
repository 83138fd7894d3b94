"""Jobs: the queue's record of each capture and analysis, and its live progress."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import StreamingResponse

from .. import store
from ..db import connect, now
from ..deps import COACH, LOGIN, Coach, Conf, Db, User, answers, job_for, queue
from ..schemas import JobOut, JobStatus

router = APIRouter(tags=["jobs"])


@router.get("/api/jobs", response_model=list[JobOut], responses=answers(*COACH))
def jobs(conn: Db, settings: Conf, _c: Coach,
         status_: Annotated[JobStatus | None, Query(alias="status")] = None,
         limit: Annotated[int, Query(ge=1, le=500)] = 50) -> list[dict[str, Any]]:
    """The newest jobs, of one status or all."""
    q = queue(conn, settings)
    return [q.get(i).to_dict() for i in store.job_ids(conn, status_, limit)  # type: ignore[union-attr]
            ]


@router.get("/api/jobs/{job_id}", response_model=JobOut, responses=answers(*LOGIN, 403, 404))
def get_job(job_id: int, conn: Db, settings: Conf, user: User) -> dict[str, Any]:
    return job_for(conn, settings, job_id, user)


@router.post("/api/jobs/{job_id}/retry", response_model=JobOut,
             responses=answers(*COACH, 404, 409))
def retry_job(job_id: int, conn: Db, settings: Conf, _c: Coach) -> dict[str, Any]:
    """Queue a failed job again (409 for one that has not failed)."""
    job = queue(conn, settings).get(job_id)
    if job is None:
        raise store.NotFound("job", job_id)
    if not queue(conn, settings).retry(job_id):
        raise HTTPException(409, f"job {job_id} is {job.status}; only failed jobs retry")
    store.update(conn, "serves", job.serve_id, {"status": "queued", "error": None,
                                                "updated_at": now()})
    return job_for(conn, settings, job_id, _c)


@router.get("/api/jobs/{job_id}/events", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "``progress`` on every change, then ``end``"},
                       **answers(*LOGIN, 403, 404)})
async def job_events(job_id: int, conn: Db, settings: Conf, user: User) -> StreamingResponse:
    """Server-sent events: ``progress`` on every change, then ``end``."""
    job_for(conn, settings, job_id, user)

    async def gen() -> AsyncIterator[str]:
        c = connect(settings.database)
        last = None
        try:
            while True:
                job = queue(c, settings).get(job_id)
                if job is None:
                    return
                d = job.to_dict()
                key = (d["status"], d["stage"], d["done"], d["total"], d["attempts"])
                if key != last:
                    last = key
                    yield f"event: progress\ndata: {json.dumps(d)}\n\n"
                if d["status"] in ("done", "failed"):
                    yield f"event: end\ndata: {json.dumps(d)}\n\n"
                    return
                await asyncio.sleep(0.3)
        finally:
            c.close()

    return StreamingResponse(gen(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache"})
