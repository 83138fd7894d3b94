"""Stereo calibration from chessboards rendered through the reference rig."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from spinscope.calibrate import CalibrationError, calibrate_images, parse_board
from spinscope.cli import main
from spinscope.rig import load_rig, rotation_angle_deg
from spinscope.sim.chessboard import random_poses, render_board

BOARD = (9, 6)
SQUARE_M = 0.05


@pytest.fixture(scope="module")
def board_folders(tmp_path_factory, rig):
    root = tmp_path_factory.mktemp("boards")
    (root / "left").mkdir()
    (root / "right").mkdir()
    for i, pose in enumerate(random_poses(rig, BOARD, SQUARE_M, 12, seed=5)):
        cv2.imwrite(str(root / "left" / f"{i:02d}.png"), render_board(rig, "left", pose, BOARD,
                                                                       SQUARE_M))
        cv2.imwrite(str(root / "right" / f"{i:02d}.png"), render_board(rig, "right", pose,
                                                                        BOARD, SQUARE_M))
    # One pair where the board is not in view: it must be rejected, not break the fit.
    blank = np.full((1080, 1440, 3), 90, np.uint8)
    cv2.imwrite(str(root / "left" / "99.png"), blank)
    cv2.imwrite(str(root / "right" / "99.png"), blank)
    return root


def test_calibrate_command_recovers_the_reference_rig(board_folders, rig, tmp_path, capsys):
    out = tmp_path / "rig.json"
    code = main(["calibrate", "--left", str(board_folders / "left"), "--right",
                 str(board_folders / "right"), "--board", "9x6", "--square-mm", "50",
                 "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "12 used, 1 rejected" in text and "stereo RMS" in text
    got = load_rig(out)
    for view in ("left", "right"):
        f_true, f_got = rig.camera(view).focal_px, got.camera(view).focal_px
        assert abs(f_got[0] / f_true[0] - 1) < 0.01 and abs(f_got[1] / f_true[1] - 1) < 0.01
    assert abs(got.baseline_m / rig.baseline_m - 1) < 0.01
    assert rotation_angle_deg(got.R @ rig.R.T) < 0.1
    assert got.extra["calibration"]["rms_stereo_px"] < 0.5


def test_too_few_pairs_is_a_clear_error(rig):
    blank = [np.full((1080, 1440, 3), 90, np.uint8)] * 6
    with pytest.raises(CalibrationError, match="only 0 usable image pairs"):
        calibrate_images(blank, blank, BOARD, SQUARE_M)


@pytest.mark.parametrize("text, expect", [("9x6", (9, 6)), ("7×5", (7, 5))])
def test_parse_board(text, expect):
    assert parse_board(text) == expect


@pytest.mark.parametrize("text", ["9", "axb", "2x2"])
def test_parse_board_rejects(text):
    with pytest.raises(CalibrationError):
        parse_board(text)
