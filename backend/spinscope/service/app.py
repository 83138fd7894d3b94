"""The spinscope HTTP API (FastAPI). Interactive docs at ``/api/docs``.

``create_app(settings)`` builds an app bound to one data directory (no global
state). Authentication: ``POST /api/auth/login`` gives a bearer token; send it
as ``Authorization: Bearer <token>`` (or ``?token=`` where a browser cannot
set headers, e.g. ``EventSource``). Coaches may do everything; players read
their own serves only. Missing or bad credentials → 401, a forbidden action →
403, an unknown id → 404, a bad field → 422 naming it, a busy database → 503
with Retry-After, a full disk → 507. Every route's answers are in the schema.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute

from spinscope import __version__

from . import auth, errors, store
from .db import connect, migrate
from .deps import ConnectionPool
from .limits import BodyLimit
from .routes import ROUTERS
from .settings import Settings

FRONTEND = Path(__file__).resolve().parents[3] / "frontend"
UPLOAD_PATHS = {"/api/serves/upload", "/api/rigs/calibrate"}


class ApiMethods:
    """405 with the right ``Allow`` for an API path asked with a method none of
    its routes takes (without this the dashboard's static mount at ``/`` would
    answer, offering GET and HEAD)."""

    def __init__(self, app: Any, routes: list[Any]) -> None:
        self.app, self.routes = app, routes

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] == "http" and scope["path"].startswith("/api/"):
            matching = [r for r in self.routes
                        if isinstance(r, APIRoute) and r.path_regex.match(scope["path"])]
            # /api/serves/upload is that path, not /api/serves/{serve_id}.
            exact = [r for r in matching if r.path == scope["path"]]
            allowed: set[str] = set()
            for r in exact or matching:
                allowed |= r.methods or set()
            if "GET" in allowed:
                allowed.add("HEAD")
            if allowed and scope["method"] not in allowed:
                resp = JSONResponse({"detail": f"{scope['method']} is not allowed here; "
                                               f"use {', '.join(sorted(allowed))}"},
                                    status_code=405,
                                    headers={"Allow": ", ".join(sorted(allowed))})
                await resp(scope, receive, send)
                return
        await self.app(scope, receive, send)


def create_app(settings: Settings, viewer: Any = None) -> FastAPI:
    """The app for one data directory. ``viewer`` (a :class:`~.viewer.Viewer`) is
    started on first use when not given; pass one to share it."""
    settings.data.mkdir(parents=True, exist_ok=True)
    settings.sessions_dir.mkdir(parents=True, exist_ok=True)
    boot = connect(settings.database)
    migrate(boot)
    store.ensure_reference_machine(boot)
    boot.close()

    app = FastAPI(title="spinscope", version=__version__, docs_url="/api/docs",
                  openapi_url="/api/openapi.json", redoc_url=None, description=__doc__)
    app.add_middleware(BodyLimit, upload_paths=UPLOAD_PATHS,
                       upload_bytes=settings.max_upload_mb << 20)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors_origins),
                           allow_methods=["*"], allow_headers=["*"])
    app.state.settings = settings
    app.state.viewer = viewer
    app.state.login_backoff = auth.Backoff()
    app.state.db_pool = ConnectionPool(settings.database)
    errors.install(app)
    for router in ROUTERS:
        app.include_router(router)
    app.add_middleware(ApiMethods, routes=[r for router in ROUTERS for r in router.routes])
    mount_frontend(app)
    return app


def mount_frontend(app: FastAPI) -> None:
    """The dashboard (static files) at ``/`` and its charting library at ``/vendor``."""
    from fastapi.staticfiles import StaticFiles

    vendor = FRONTEND / "node_modules" / "chart.js" / "dist"
    if vendor.is_dir():
        app.mount("/vendor/chart.js", StaticFiles(directory=vendor), name="vendor-chartjs")
    if (FRONTEND / "src" / "index.html").is_file():
        app.mount("/", StaticFiles(directory=FRONTEND / "src", html=True), name="dashboard")
