"""The API's routers, one per resource; ``ROUTERS`` is the order ``create_app``
includes them in (``serves`` before any route that could shadow its paths)."""

from __future__ import annotations

from fastapi import APIRouter

from . import (
    auth,
    curves,
    jobs,
    machines,
    players,
    rigs,
    serves,
    service,
    sessions,
    stations,
    views,
)

ROUTERS: list[APIRouter] = [service.router, auth.router, players.router, machines.router,
                            rigs.router, sessions.router, serves.router, jobs.router,
                            curves.router, stations.router, views.router]
