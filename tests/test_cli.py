"""The command line: simulate, corners, help texts and errors."""

from __future__ import annotations

import json

import pytest

from spinscope.cli import build_parser, main
from spinscope.rig import load_rig, save_rig


def test_help_lists_the_subcommands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for cmd in ("simulate", "calibrate", "corners", "demo"):
        assert cmd in out


def test_simulate_writes_capture_and_truth(tmp_path, capsys):
    out = tmp_path / "serve"
    code = main(["simulate", "--top", "3", "--bottom", "9", "--out", str(out), "--frames", "36",
                 "--seed", "4", "--workers", "1"])
    assert code == 0
    assert (out / "capture.json").is_file() and (tmp_path / "serve.truth.json").is_file()
    meta = json.loads((out / "capture.json").read_text())
    assert meta["format"] == "spinscope-capture/1" and meta["frame_count"] == 36
    assert meta["serve"]["bottom"] == 9.0 and meta["exposure_s"] == 1e-3
    assert len(list((out / "left").glob("*.png"))) == 36
    truth = json.loads((tmp_path / "serve.truth.json").read_text())
    # Backspin towards −x spins about +y.
    assert truth["segments"][0]["axis"][1] > 0.99
    assert "pre_bounce" in capsys.readouterr().out


def test_simulate_refuses_settings_the_machine_cannot_do(tmp_path, capsys):
    code = main(["simulate", "--top", "9", "--bottom", "9", "--out", str(tmp_path / "x")])
    assert code == 2
    assert "does not allow" in capsys.readouterr().err


def test_knobs_reach_the_config():
    from spinscope.cli import sim_config_from_args

    a = build_parser().parse_args(
        ["simulate", "--out", "x", "--exposure-ms", "3", "--skew-ms", "0.3", "--bayer",
         "--jpeg", "80", "--calib-error", "0.5,0.1", "--far", "--marker-mm", "7",
         "--ball-colour", "white", "--magnus-scale", "1.2"])
    c = sim_config_from_args(a)
    assert c.appearance.exposure_s == pytest.approx(3e-3) and c.appearance.bayer
    assert c.trigger_skew_s == pytest.approx(3e-4) and c.appearance.jpeg_quality == 80
    assert c.calibration_error.focal_rel == pytest.approx(0.005)
    assert c.placement.behind_m > 4 and c.appearance.dot_diameter_m == pytest.approx(0.007)


def test_corners_command_places_the_rig(tmp_path, rig, capsys):
    import numpy as np

    from spinscope.rig import Pose, with_world_from_left

    unplaced = with_world_from_left(rig, Pose(np.eye(3), np.zeros(3)))
    path = tmp_path / "rig.json"
    save_rig(unplaced, path)
    cl = ",".join(f"{v:.4f}" for v in rig.table_corners_px["left"].ravel())
    cr = ",".join(f"{v:.4f}" for v in rig.table_corners_px["right"].ravel())
    assert main(["corners", str(path), "--left", cl, "--right", cr]) == 0
    assert "rms residual" in capsys.readouterr().out
    placed = load_rig(path)
    assert np.linalg.norm(placed.world_from_left.t - rig.world_from_left.t) < 1e-3
    # Swapped views are refused and the file is left as it was.
    before = path.read_text()
    assert main(["corners", str(path), "--left", cr, "--right", cl]) == 2
    assert path.read_text() == before
    assert "residual" in capsys.readouterr().err


def test_demo_simulates_into_the_data_directory(tmp_path, capsys):
    assert main(["demo", "--data", str(tmp_path), "--frames", "40", "--no-analyze"]) == 0
    out = capsys.readouterr().out
    caps = list((tmp_path / "sessions").glob("demo-*"))
    assert len([c for c in caps if c.is_dir()]) == 1 and "capture" in out and "true" in out


def test_analyze_can_leave_smeared_images_alone():
    from spinscope.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["analyze", "c"]).smear_fit is True
    assert parser.parse_args(["analyze", "c", "--no-smear-fit"]).smear_fit is False


def test_analyze_can_leave_the_bounce_check_out():
    from spinscope.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["analyze", "c"]).bounce_check is True
    assert parser.parse_args(["analyze", "c", "--no-bounce-check"]).bounce_check is False
