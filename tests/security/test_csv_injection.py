"""Finding 6: the CSV export wrote formulas (a label or a name starting with `=`)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from spinscope.service.app import create_app
from spinscope.service.export import csv_cell
from spinscope.service.server import prepare_data
from spinscope.service.settings import load_settings

PASSWORD = "coach-pass-1"


@pytest.fixture
def client(tmp_path: Path) -> tuple[TestClient, dict[str, str]]:
    s = load_settings({"data": tmp_path / "data", "admin_password": PASSWORD}, env={})
    prepare_data(s)
    c = TestClient(create_app(s))
    r = c.post("/api/auth/login", json={"username": "admin", "password": PASSWORD})
    return c, {"Authorization": f"Bearer {r.json()['token']}"}


@pytest.mark.parametrize("text", ["=HYPERLINK(\"http://evil.example\")", "+1+1", "-2+3",
                                  "@SUM(A1:A9)", "\tcmd", "\rcmd"])
def test_a_formula_in_a_text_cell_is_neutralised(text):
    assert csv_cell(text) == "'" + text


@pytest.mark.parametrize("value", [-0.5, 3, "Ann", "top 8", "", None])
def test_plain_values_and_negative_numbers_stay(value):
    assert csv_cell(value) == value


def test_exported_csv_read_back_holds_no_formula(client):
    c, h = client
    pid = c.post("/api/players", json={"name": "=cmd|' /C calc'!A0"}, headers=h).json()["id"]
    sid = c.post("/api/sessions", json={"machine_id": 1}, headers=h).json()["id"]
    r = c.post("/api/serves/capture", json={"session_id": sid, "player_id": pid, "top": 8,
                                            "bottom": 2, "label": "@SUM(1+1)*cmd"}, headers=h)
    assert r.status_code == 202, r.text
    text = c.get("/api/serves/export.csv", headers=h).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert rows, text
    for row in rows:
        for key, cell in row.items():
            assert not cell.startswith(("=", "+", "@", "\t", "\r")), (key, cell)
            if cell.startswith("-"):  # only numbers may start with a minus
                float(cell)
    assert rows[0]["player"] == "'=cmd|' /C calc'!A0"
    assert rows[0]["label"] == "'@SUM(1+1)*cmd"
