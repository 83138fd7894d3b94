"""One place that turns errors into answers: a missing record → 404, a bad
field → 422 naming it, a busy database → 503 with Retry-After, a full disk →
507, bad input that overflows or nests too deeply → 422 / 400; anything else
→ 500 with an id that the server's log holds beside the traceback."""

from __future__ import annotations

import errno
import logging
import math
import secrets
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from . import store
from .db import OperationalError, passing_trouble

log = logging.getLogger("spinscope.service")


def logged_500(exc: BaseException) -> JSONResponse:
    """An unexpected error: logged with an id the answer gives, so a report can find it."""
    ref = secrets.token_hex(4)
    log.error("internal error %s: %r", ref, exc, exc_info=exc)
    return JSONResponse({"detail": f"internal error {ref}: logged on the server"},
                        status_code=500)


def _printable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, dict):
        return {k: _printable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_printable(x) for x in v]
    return v


def install(app: FastAPI) -> None:
    """Register the handlers on ``app``."""

    @app.exception_handler(store.NotFound)
    async def not_found(_request: Request, exc: store.NotFound) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(RequestValidationError)
    async def invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        """FastAPI's 422, with the offending input made printable (a NaN or an
        infinity in it would make the answer itself fail)."""
        errors = [{k: _printable(v) for k, v in e.items() if k != "ctx"} | (
            {"ctx": {k: str(v) for k, v in e["ctx"].items()}} if "ctx" in e else {})
            for e in exc.errors()]
        return JSONResponse({"detail": jsonable_encoder(errors)}, status_code=422)

    @app.exception_handler(OverflowError)
    async def too_large(_request: Request, exc: OverflowError) -> JSONResponse:
        return JSONResponse({"detail": f"a number in the request is too large ({exc}); ids "
                                       f"and counts are below 2^62"}, status_code=422)

    @app.exception_handler(RecursionError)
    async def too_deep(_request: Request, _exc: RecursionError) -> JSONResponse:
        return JSONResponse({"detail": "the JSON is nested too deeply to be a spinscope "
                                       "document"}, status_code=400)

    async def db_trouble(_request: Request, exc: Exception) -> JSONResponse:
        trouble = passing_trouble(exc)
        if trouble == "busy":
            return JSONResponse({"detail": "the database is busy; try again shortly"},
                                status_code=503, headers={"Retry-After": "2"})
        if trouble == "disk":
            return JSONResponse({"detail": f"the database cannot write: {exc}; free disk "
                                           f"space on the data volume"}, status_code=507)
        return logged_500(exc)

    for kind in OperationalError:  # either database's passing trouble
        app.add_exception_handler(kind, db_trouble)

    @app.exception_handler(OSError)
    async def os_trouble(_request: Request, exc: OSError) -> JSONResponse:
        if exc.errno == errno.ENOSPC:
            return JSONResponse({"detail": "the data volume is full: free disk space (delete "
                                           "old recordings) and try again"}, status_code=507)
        return logged_500(exc)
