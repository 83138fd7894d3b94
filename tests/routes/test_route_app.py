"""The app as a whole: its schema and its settings."""

from __future__ import annotations

from pathlib import Path

import pytest

from spinscope.service.settings import SettingsError, load_settings


def test_openapi_lists_the_resources(client) -> None:
    paths = client.get("/api/openapi.json").json()["paths"]
    for p in ("/api/serves", "/api/serves/capture", "/api/serves/upload", "/api/jobs/{job_id}",
              "/api/jobs/{job_id}/events", "/api/curves", "/api/curves/plan", "/api/rigs",
              "/api/players", "/api/sessions", "/api/serves/export.csv"):
        assert p in paths


def test_settings_sources_and_errors(tmp_path: Path) -> None:
    cfg = tmp_path / "spinscope.toml"
    cfg.write_text('port = 9000\nworkers = 3\nkeep_frames = "all"\n')
    s = load_settings({}, env={"SPINSCOPE_CONFIG": str(cfg), "SPINSCOPE_WORKERS": "2"})
    assert (s.port, s.workers, s.keep_frames) == (9000, 2, "all")
    s = load_settings({"workers": 5}, env={"SPINSCOPE_WORKERS": "2"})
    assert s.workers == 5
    with pytest.raises(SettingsError, match="keep_frames"):
        load_settings({}, env={"SPINSCOPE_KEEP_FRAMES": "some"})
    with pytest.raises(SettingsError, match="port"):
        load_settings({}, env={"SPINSCOPE_PORT": "eighty"})
    cfg.write_text("colour = 'red'\n")
    with pytest.raises(SettingsError, match="unknown setting"):
        load_settings({}, env={}, config_file=cfg)
