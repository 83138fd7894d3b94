"""Stereo calibration: rendered boards, corners out of order, and real photographs.

Each case compares the rig written against a reference (the simulator's true
rig, or OpenCV's own calibration of the same real photographs): focal lengths
within 1.5 %, baseline within 2 %, stereo RMS ≤ 1 px — or a refusal that says
why.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from spinscope.calibrate import (
    CalibrationError,
    Charuco,
    Chessboard,
    Sighting,
    calibrate_images,
    calibrate_sightings,
    canonical_order,
    find_chessboard,
    parse_board,
)
from spinscope.calibrate import boards as boards_mod
from spinscope.calibrate.reference import opencv_reference_rig
from spinscope.cli import main
from spinscope.rig import Rig, load_rig, rig_warnings, rotation_angle_deg
from spinscope.sim.chessboard import (
    board_corners_px,
    charuco_texture,
    random_poses,
    render_board,
    render_texture,
    wide_lens_rig,
)

BOARD = (9, 6)
SQUARE_M = 0.05


def _close(got: Rig, ref: Rig, focal: float = 0.015, baseline: float = 0.02) -> None:
    for view in ("left", "right"):
        f_ref, f_got = ref.camera(view).focal_px, got.camera(view).focal_px
        for a, b in zip(f_got, f_ref, strict=True):
            assert abs(a / b - 1) < focal, (view, f_got, f_ref)
    assert abs(got.baseline_m / ref.baseline_m - 1) < baseline, (got.baseline_m, ref.baseline_m)


def _render_pairs(rig: Rig, n: int, seed: int, board=BOARD, square=SQUARE_M):
    left, right, poses = [], [], []
    for pose in random_poses(rig, board, square, n, seed=seed):
        left.append(render_board(rig, "left", pose, board, square))
        right.append(render_board(rig, "right", pose, board, square))
        poses.append(pose)
    return left, right, poses


@pytest.fixture(scope="module")
def board_folders(tmp_path_factory, rig):
    root = tmp_path_factory.mktemp("boards")
    (root / "left").mkdir()
    (root / "right").mkdir()
    left, right, _ = _render_pairs(rig, 8, seed=5)
    for i, (a, b) in enumerate(zip(left, right, strict=True)):
        cv2.imwrite(str(root / "left" / f"{i:02d}.png"), a)
        cv2.imwrite(str(root / "right" / f"{i:02d}.png"), b)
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
    assert "8 used, 1 rejected" in text and "stereo RMS" in text and "epipolar RMS" in text
    assert "rejected 99.png: no 9x6 chessboard" in text
    got = load_rig(out)
    _close(got, rig, focal=0.01, baseline=0.01)
    assert rotation_angle_deg(got.R @ rig.R.T) < 0.1
    cal = got.extra["calibration"]
    assert cal["rms_stereo_px"] < 0.5 and cal["epipolar_rms_px"] < 0.5
    assert len(cal["pairs"]) == 8 and "coverage" in cal and "warnings" not in cal
    assert rig_warnings(got) == []


# ---------------------------------------------------------------------------
# Corner numbering


def test_canonical_order_undoes_every_renumbering_of_the_grid():
    board = Chessboard(9, 6, 0.025)
    g = np.mgrid[0:9, 0:6].T.reshape(-1, 2).astype(float) * 30 + [100, 80]
    rot = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    px = g @ rot.T
    grid = px.reshape(6, 9, 2)
    for variant in (grid, grid[::-1, ::-1], grid[:, ::-1], grid[::-1, :]):
        np.testing.assert_allclose(canonical_order(variant.reshape(-1, 2), board), px)


def _wide_pairs(rig: Rig, n: int, seed: int):
    board, square = (9, 6), 0.025
    left, right = [], []
    for pose in random_poses(rig, board, square, n, seed=seed, margin_px=8):
        # nearer than the default poses: this lens sees a board small at 1 m
        pose = type(pose)(pose.R, pose.t * 0.45)
        left.append(render_board(rig, "left", pose, board, square))
        right.append(render_board(rig, "right", pose, board, square))
    return left, right


@pytest.fixture(scope="module")
def wide():
    rig = wide_lens_rig()
    return (rig, *_wide_pairs(rig, 14, seed=3))


def test_the_two_detectors_number_a_board_differently_and_a_pair_never_mixes_them(
        wide, monkeypatch):
    """A pair where one view needs the fallback detector: both views go through it."""
    rig, left, right = wide
    left, right = list(left), list(right)
    # The raw detectors' numberings differ on the same image (the trap): checked
    # here so the test below means something.
    grey = cv2.cvtColor(right[3], cv2.COLOR_BGR2GRAY)
    _, sb = cv2.findChessboardCornersSB(grey, (9, 6), flags=cv2.CALIB_CB_EXHAUSTIVE)
    _, cl = cv2.findChessboardCorners(grey, (9, 6))
    assert np.linalg.norm(sb.reshape(-1, 2)[0] - cl.reshape(-1, 2)[0]) > 50
    # Make the sector-based detector fail on one right image (marked by its corner pixel).
    right[3] = right[3].copy()
    right[3][0, 0] = (7, 7, 7)
    real_sb = cv2.findChessboardCornersSB

    def flaky_sb(img, size, flags=0):
        if img[0, 0] == 7:
            return False, None
        return real_sb(img, size, flags=flags)

    monkeypatch.setattr(boards_mod.cv2, "findChessboardCornersSB", flaky_sb)
    rep = calibrate_images(left, right, Chessboard(9, 6, 0.025),
                           names=[f"p{i}" for i in range(len(left))])
    pair = next(p for p in rep.pairs if p.name == "p3")
    assert pair.detector == "classic" and pair.worst_px < 0.5
    assert rep.rms_stereo_px < 0.5
    _close(rep.rig, rig)


def test_a_camera_mounted_upside_down_sees_the_board_turned_and_is_still_calibrated():
    """The board is upside down in one view: the numberings are matched by the poses."""
    flipped = wide_lens_rig(right_turned=True)
    left, right = _wide_pairs(flipped, 10, seed=11)
    rep = calibrate_images(left, right, Chessboard(9, 6, 0.025))
    assert len(rep.renumbered) == len(rep.used) >= 8  # every pair turned to match
    assert rep.rms_stereo_px < 0.5
    _close(rep.rig, flipped)
    assert rotation_angle_deg(rep.rig.R @ flipped.R.T) < 1.0  # a 640×480 lens: ~0.5°


def test_heavy_barrel_distortion(wide):
    """A 640×480 wide lens with k1 = −0.3 (the real photographs' lenses)."""
    rig, left, right = wide
    rep = calibrate_images(left, right, Chessboard(9, 6, 0.025))
    assert rep.ok, rep.summary()
    assert rep.rms_stereo_px <= 1.0
    _close(rep.rig, rig)
    assert abs(rep.rig.left.dist[0] - (-0.30)) < 0.05  # the barrel itself, recovered


def test_charuco_board_partly_seen_still_counts(rig):
    """A ChArUco board rendered with OpenCV's aruco module, some views cut by the frame."""
    sq, mk = 0.06, 0.045
    tex, mpt, origin = charuco_texture(7, 5, sq, mk, "DICT_4X4_50")
    # the inner-corner grid of random_poses starts at ChArUco corner 0, one square in
    org = (origin[0] - sq, origin[1] - sq)
    left, right, partial = [], [], 0
    for i, pose in enumerate(random_poses(rig, (6, 4), sq, 10, seed=21)):
        if i % 3 == 0:  # push the board half out of the left camera's frame
            px = board_corners_px(rig, "left", pose, (6, 4), sq)
            shift = (1440 - px[:, 0].min() + 10) * np.linalg.norm(pose.t) / 1568 * 0.5
            pose = type(pose)(pose.R, pose.t + np.array([shift, 0.0, 0.0]))
            partial += 1
        left.append(render_texture(rig, "left", pose, tex, mpt, org))
        right.append(render_texture(rig, "right", pose, tex, mpt, org))
    board = parse_board("charuco:7x5:60:45:DICT_4X4_50")
    assert isinstance(board, Charuco)
    rep = calibrate_images(left, right, board)
    partly = [p for p in rep.pairs if p.corners < board.count]
    assert partly, "no partly seen board was used"
    assert rep.rms_stereo_px < 0.8
    _close(rep.rig, rig, focal=0.01, baseline=0.015)


# ---------------------------------------------------------------------------
# Refusals, on board corners projected through the true rig


def _sightings(rig: Rig, n: int, seed: int, noise_px: float = 0.05, board=BOARD,
               square=SQUARE_M):
    rng = np.random.default_rng(seed)
    ch = Chessboard(*board, square)
    out = []
    for i, pose in enumerate(random_poses(rig, board, square, n, seed=seed)):
        pair = []
        for view in ("left", "right"):
            px = board_corners_px(rig, view, pose, board, square)
            px = px + rng.normal(scale=noise_px, size=px.shape)
            pair.append(Sighting(np.arange(ch.count), canonical_order(px, ch), "sb"))
        out.append((f"p{i}", pair[0], pair[1]))
    return out, ch


def test_one_pair_out_of_step_is_dropped_with_its_reason(rig):
    found, board = _sightings(rig, 10, seed=2)
    name, sl, _ = found[4]
    found[4] = (name, sl, found[5][2])  # p4's right image is p5's: not synchronous
    rep = calibrate_sightings(found, board, rig.image_size)
    why = dict(rep.rejected)
    assert "p4" in why and "disagree" in why["p4"]
    assert rep.ok and rep.rms_stereo_px < 0.2
    _close(rep.rig, rig, focal=0.005, baseline=0.005)


def test_pairs_all_out_of_step_are_refused(rig):
    found, board = _sightings(rig, 10, seed=2)
    shuffled = [(found[i][0], found[i][1], found[(i + 3) % 10][2]) for i in range(10)]
    with pytest.raises(CalibrationError, match="usable image pairs.*not pairs taken at the "
                                               "same moment"):
        calibrate_sightings(shuffled, board, rig.image_size)


def test_a_blurred_pair_far_off_the_rest_is_dropped(rig):
    found, board = _sightings(rig, 10, seed=4)
    rng = np.random.default_rng(0)
    name, sl, sr = found[6]
    found[6] = (name, sl, Sighting(sr.ids, sr.px + rng.normal(scale=2.0, size=sr.px.shape),
                                   "sb"))
    rep = calibrate_sightings(found, board, rig.image_size)
    assert "far off the other pairs" in dict(rep.rejected)["p6"]
    assert rep.ok


def test_a_rig_over_one_pixel_is_not_written_without_force(rig, tmp_path):
    found, board = _sightings(rig, 10, seed=8, noise_px=1.6)
    with pytest.raises(CalibrationError, match="not written.*--force"):
        calibrate_sightings(found, board, rig.image_size)
    rep = calibrate_sightings(found, board, rig.image_size, force=True)
    assert rep.warnings and rep.rms_stereo_px > 1.0
    from spinscope.rig import rig_to_dict, save_rig
    save_rig(rep.rig, tmp_path / "rig.json")
    loaded = load_rig(tmp_path / "rig.json")
    assert loaded.extra["calibration"]["warnings"] == rep.warnings
    assert any("--force" in w for w in rig_warnings(loaded))
    assert "warnings" in rig_to_dict(loaded)["calibration"]


def test_coverage_names_the_regions_no_board_reached(rig):
    found, board = _sightings(rig, 8, seed=1)
    rep = calibrate_sightings(found, board, rig.image_size)
    cov = rep.coverage["left"]
    assert 0 < cov.share < 1
    assert cov.missing, "random poses at 0.9–2.2 m leave the image corners bare"
    assert "top-left corner" in cov.missing or "bottom-right corner" in cov.missing
    assert "add pairs with the board in the regions named" in rep.summary()


# ---------------------------------------------------------------------------
# Real photographs: OpenCV's own stereo sample (Debian's opencv-doc package)

SAMPLES = Path(os.environ.get("SPINSCOPE_OPENCV_SAMPLES", ".cache/opencv-samples"))


def _opencv_samples() -> tuple[list[Path], list[Path]]:
    lefts = sorted(SAMPLES.glob("left[0-9][0-9].jpg"))
    rights = sorted(SAMPLES.glob("right[0-9][0-9].jpg"))
    if len(lefts) != 13 or len(rights) != 13:
        msg = (f"OpenCV's stereo sample photographs not in {SAMPLES} (run "
               f"`make opencv-samples`, which unpacks Debian's opencv-doc)")
        if os.environ.get("SPINSCOPE_REQUIRE_SAMPLES"):
            pytest.fail(msg)
        pytest.skip(msg)
    return lefts, rights


def _opencv_reference(lefts, rights):
    """OpenCV's own recipe (see spinscope.calibrate.reference), as in its tutorial."""
    return opencv_reference_rig(lefts, rights)


def test_real_stereo_photographs_match_opencvs_reference_calibration(tmp_path, capsys):
    lefts, rights = _opencv_samples()
    ref, ref_rms = _opencv_reference(lefts, rights)
    assert ref_rms < 1.0 and abs(ref.baseline_m - 0.0836) < 0.001  # the reference itself
    (tmp_path / "l").mkdir()
    (tmp_path / "r").mkdir()
    for p in lefts:
        (tmp_path / "l" / p.name).write_bytes(p.read_bytes())
    for p in rights:
        (tmp_path / "r" / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "rig.json"
    code = main(["calibrate", "--left", str(tmp_path / "l"), "--right", str(tmp_path / "r"),
                 "--board", "9x6", "--square-mm", "25", "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0, text
    got = load_rig(out)
    _close(got, ref)
    assert rotation_angle_deg(got.R @ ref.R.T) < 0.5
    cal = got.extra["calibration"]
    assert cal["rms_stereo_px"] <= 1.0 and cal["epipolar_rms_px"] <= 1.0
    # right09 defeats the sector-based detector: its pair went through the classic one
    assert {p["name"]: p["detector"] for p in cal["pairs"]}["left09.jpg"] == "classic"
    # the boards never reached the left image's left third (nor the right's right third)
    assert "left edge" in cal["coverage"]["left"]["missing"]
    assert "right edge" in cal["coverage"]["right"]["missing"]


def test_real_photographs_paired_wrongly_are_refused(tmp_path, capsys):
    lefts, rights = _opencv_samples()
    left = [cv2.imread(str(p)) for p in lefts]
    right = [cv2.imread(str(p)) for p in rights[1:] + rights[:1]]
    with pytest.raises(CalibrationError, match="usable image pairs|not written"):
        calibrate_images(left, right, Chessboard(9, 6, 0.025))


# ---------------------------------------------------------------------------
# --board


@pytest.mark.parametrize("text, expect", [
    ("9x6", Chessboard(9, 6, 0.025)), ("7×5", Chessboard(7, 5, 0.025)),
    ("charuco:7x5:40:30:DICT_4X4_50", Charuco(7, 5, 0.04, 0.03, "DICT_4X4_50")),
    ("charuco:11x8:15:11:5x5_100", Charuco(11, 8, 0.015, 0.011, "DICT_5X5_100")),
])
def test_parse_board(text, expect):
    assert parse_board(text, 25) == expect


@pytest.mark.parametrize("text, why", [
    ("9", "must look like"), ("axb", "must look like"), ("2x2", "at least 3x3"),
    ("charuco:7x5:40", "charuco:COLSxROWS"), ("charuco:7x5:40:50:DICT_4X4_50", "smaller"),
    ("charuco:7x5:40:30:DICT_9X9_50", "unknown ArUco dictionary"),
    ("charuco:20x20:40:30:DICT_4X4_50", "only 50"),
])
def test_parse_board_rejects(text, why):
    with pytest.raises(CalibrationError, match=why):
        parse_board(text, 25)


def test_calibrate_command_explains_a_bad_board(tmp_path, capsys):
    code = main(["calibrate", "--left", str(tmp_path), "--right", str(tmp_path),
                 "--board", "charuco:7x5:40:30:DICT_4X4_50x", "--out", str(tmp_path / "r")])
    assert code != 0
    assert "unknown ArUco dictionary" in capsys.readouterr().err


def test_find_chessboard_needs_a_board(rig):
    assert find_chessboard(np.full((480, 640, 3), 90, np.uint8), Chessboard(9, 6, 0.025),
                           "sb") is None
