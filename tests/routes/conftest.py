"""Fixtures of the route tests: a fresh data directory, a client, a coach's login."""

from __future__ import annotations

from pathlib import Path

import pytest
from api_helpers import PASSWORD, login
from fastapi.testclient import TestClient

from spinscope.service.app import create_app
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings


@pytest.fixture
def settings(tmp_path: Path):
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD, "lease_s": 3},
                      env={})
    prepare_data(s)
    return s


@pytest.fixture
def client(settings) -> TestClient:
    return TestClient(create_app(settings))


@pytest.fixture
def coach(client: TestClient) -> dict[str, str]:
    return login(client)
