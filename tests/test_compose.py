"""docker-compose.yml read the way compose reads it (there is no Docker engine here):
every spinscope command in it is one the CLI accepts, every SPINSCOPE_ variable a
setting, every service with a health check, the club's workers on its database."""

from __future__ import annotations

import re
from dataclasses import fields
from pathlib import Path

import pytest
import yaml

from spinscope.cli import build_parser
from spinscope.service.settings import Settings

COMPOSE = yaml.safe_load((Path(__file__).parents[1] / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]
# Read by `spinscope station` itself, and by the simulator (its kept halls).
NOT_SETTINGS = {"SPINSCOPE_STATION_KEY", "SPINSCOPE_HALL_CACHE"}


def _interpolate(text: str) -> str:
    """${NAME:-default} as compose fills it in when NAME is unset."""
    return re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", text)


@pytest.mark.parametrize("name", sorted(n for n, s in SERVICES.items()
                                        if s.get("image", "").startswith("spinscope")))
def test_each_spinscope_command_is_one_the_cli_takes(name) -> None:
    svc = SERVICES[name]
    cmd = [_interpolate(str(a)) for a in svc["command"]]
    assert cmd[0] == "spinscope"
    args = build_parser().parse_args(cmd[1:])
    assert callable(args.func)
    env = svc.get("environment", {})
    known = {f"SPINSCOPE_{f.name.upper()}" for f in fields(Settings)}
    assert set(env) - known - NOT_SETTINGS == set(), name
    assert svc.get("healthcheck"), f"{name} has no health check"
    health = [str(a) for a in svc["healthcheck"]["test"]]
    if health[1] == "spinscope":
        assert callable(build_parser().parse_args(health[2:]).func)


def test_the_club_profile_runs_on_postgres_and_the_task_engine() -> None:
    club = {n for n, s in SERVICES.items() if "club" in s.get("profiles", [])}
    assert {"postgres", "redis", "club-api", "club-worker"} <= club
    for name in ("club-api", "club-worker"):
        env = SERVICES[name]["environment"]
        assert env["SPINSCOPE_DATABASE_URL"].startswith("postgresql://")
        assert env["SPINSCOPE_TASK_ENGINE"] == "dramatiq"
        assert env["SPINSCOPE_BROKER_URL"].startswith("redis://redis:")
        assert "club-data:/data" in SERVICES[name]["volumes"]  # the shared recordings
    for dep in ("postgres", "redis"):
        assert SERVICES["club-api"]["depends_on"][dep]["condition"] == "service_healthy"
    assert all(s.get("profiles") for s in SERVICES.values())  # none starts uninvited
