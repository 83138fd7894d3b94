"""Finding 8: bad settings were accepted at start-up (token_hours = -1 made every
login a 500; a short admin password gave a traceback)."""

from __future__ import annotations

from pathlib import Path

import pytest

from spinscope.service.settings import SettingsError, load_settings


@pytest.mark.parametrize("cli, named", [
    ({"token_hours": -1}, "token_hours"), ({"token_hours": "nan"}, "token_hours"),
    ({"token_hours": 1e9}, "token_hours"), ({"admin_password": "short"}, "admin_password"),
    ({"admin_password": " " * 12}, "admin_password"), ({"disk_warn_gb": -1}, "disk_warn_gb"),
    ({"crop_margin": 0.5}, "crop_margin"), ({"max_upload_mb": 0}, "max_upload_mb"),
    ({"sim_frames": 0}, "sim_frames"), ({"sim_seed": -1}, "sim_seed"),
    ({"viewer_port": 70000}, "viewer_port"), ({"keep_full_frames": -2}, "keep_full_frames"),
    ({"cors_origins": "club.example"}, "cors_origins"), ({"lease_s": "inf"}, "lease_s"),
    ({"camera_trigger": "sometimes"}, "camera_trigger"),
    ({"camera_trigger": "line"}, "camera_trigger=line needs real cameras"),
])
def test_a_bad_setting_is_refused_at_start_naming_it(tmp_path: Path, cli, named):
    with pytest.raises(SettingsError, match=named):
        load_settings({"data": tmp_path, **cli}, env={})


def test_the_serve_command_says_which_setting(tmp_path: Path, capsys):
    from spinscope.cli import main

    code = main(["serve", "--data", str(tmp_path), "--admin-password", "short"])
    assert code != 0
    assert "admin_password" in capsys.readouterr().err
