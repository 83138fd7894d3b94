"""Setting up a rig: the rig check, the table-corner proposal, and their API."""

from __future__ import annotations

import io
import json
import zipfile

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.spatial.transform import Rotation

from spinscope.calibrate.check import (
    alias_rates,
    ball_diameter_px,
    capture_warnings,
    check_rig,
    max_rate_at_exposure,
)
from spinscope.calibrate.table import CornerProposalError, propose_corners
from spinscope.cli import main
from spinscope.rig import Camera, Pose, Rig, rig_to_dict, save_rig
from spinscope.sim.chessboard import random_poses, render_board
from spinscope.sim.halls import hall_frames, random_hall
from spinscope.sim.scene import RigPlacement, place_rig

FAR = RigPlacement(behind_m=4.7, height_m=1.0, aim_x_m=1.0)  # `simulate --far`


# ---------------------------------------------------------------------------
# The rig check


def test_rig_check_of_the_reference_rig_is_all_clear(rig):
    chk = check_rig(rig, fps=226, exposure_s=1e-3)
    assert chk.ok, chk.summary()
    ball = chk.item("ball_px").value
    # 40 mm ball, f ≈ 1568 px: ~36 px at the near end (1.75 m), ~14 px at the far end
    assert 30 < ball["left"]["near"] < 42 and 12 < ball["left"]["far"] < 16
    depth = chk.item("depth_mm_per_px").value
    # Z²/(f·B) at 4.4 m with a 0.74 m baseline: ~17 mm per pixel
    assert 1 < depth["near"] < 5 and 12 < depth["far"] < 22
    assert chk.item("table_seen").value["share"] == 1.0
    assert chk.item("max_rate_rps").value["max_rate_rps"] == pytest.approx(250.0)
    assert "226 rps" in chk.item("aliases").text and "113 rps" in chk.item("aliases").text
    assert "100.00 %" in chk.item("table_size").text
    assert capture_warnings(rig) == []


def test_rig_check_of_a_far_rig_says_what_to_change():
    far = place_rig(FAR)
    chk = check_rig(far, fps=226, exposure_s=2e-3)
    assert not chk.ok
    ball = chk.item("ball_px")
    assert not ball.ok and "closer" in ball.advice and "px across at the far end" in ball.advice
    assert ball.value["left"]["far"] < 10
    depth = chk.item("depth_mm_per_px")
    assert not depth.ok and "widen the baseline" in depth.advice
    rate = chk.item("max_rate_rps")
    assert not rate.ok and rate.value["max_rate_rps"] == pytest.approx(125.0)
    assert "1.09 ms" in rate.advice  # a quarter turn at 230 rps: 0.25 / 230 s
    # a capture repeats the geometric warnings (the analysis flags fast spins itself)
    warns = capture_warnings(far)
    assert len(warns) == 2 and all(w.startswith("rig check: ") for w in warns)


def test_a_table_half_out_of_view_is_named(rig):
    turned = Rotation.from_euler("y", 25, degrees=True).as_matrix()
    wfl = rig.world_from_left
    skew = Rig(image_size=rig.image_size, left=rig.left, right=rig.right, R=rig.R, T=rig.T,
               world_from_left=Pose(wfl.R @ turned.T, wfl.t), ball_radius_m=0.02)
    item = check_rig(skew).item("table_seen")
    assert not item.ok and item.value["share"] < 0.9 and "turn or move the cameras" in item.advice


def test_an_unplaced_rig_asks_for_its_corners(rig):
    bare = Rig(image_size=rig.image_size, left=rig.left, right=rig.right, R=rig.R, T=rig.T,
               world_from_left=Pose(np.eye(3), np.zeros(3)), ball_radius_m=0.02,
               extra={"calibration": {"rms_stereo_px": 0.3, "world_frame":
                                      "left camera (corners not set)"}})
    chk = check_rig(bare)
    assert not chk.item("placed").ok and "table corners" in chk.item("placed").advice
    assert chk.item("calibration").ok


@pytest.mark.parametrize("rate, fps, full, half", [
    (40, 226, [186.0], [73.0, 153.0]),
    (100, 226, [126.0], [13.0, 213.0]),
    (113, 226, [], [0.0, 226.0]),
])
def test_alias_rates(rate, fps, full, half):
    got = alias_rates(rate, fps, 230)
    assert got["full_turn"] == full and got["half_turn"] == half


def test_max_rate_and_ball_size_by_hand(rig):
    assert max_rate_at_exposure(0.5e-3) == pytest.approx(500.0)
    cam = rig.camera_center_world("left")
    ahead = rig.cam_from_world("left").inverse().R[:, 2]
    d = ball_diameter_px(rig, "left", cam + 2.0 * ahead)
    assert d == pytest.approx(2 * rig.left.K[0, 0] * 0.02 / 2.0, rel=0.02)


def test_rig_check_command(tmp_path, capsys, rig):
    save_rig(rig, tmp_path / "near.json")
    save_rig(place_rig(FAR), tmp_path / "far.json")
    assert main(["rig", "check", str(tmp_path / "near.json")]) == 0
    out = capsys.readouterr().out
    assert "[ok] ball size" in out and "[!!]" not in out
    assert main(["rig", "check", str(tmp_path / "far.json"), "--exposure-ms", "2"]) == 1
    out = capsys.readouterr().out
    assert "[!!] ball size" in out and "move the cameras" in out
    assert main(["rig", "check", str(tmp_path / "far.json"), "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["ok"] is False
    assert main(["rig", "check", str(tmp_path / "near.json"), "--exposure-ms", "9"]) == 2
    assert "longer than one frame" in capsys.readouterr().err


# ---------------------------------------------------------------------------
# Table corners found for you


@pytest.fixture(scope="module")
def halls():
    """Two simulated halls: a blue table in a dim hall, a black one (posts in both)."""
    out = []
    for seed in (0, 2):
        h = random_hall(seed)
        out.append((h, hall_frames(h)))
    return out


def test_corner_proposal_lands_on_the_true_corners(halls):
    for hall, frames in halls:
        prop = propose_corners(hall.rig, frames["left"], frames["right"])
        for view in ("left", "right"):
            err = np.linalg.norm(getattr(prop, view) - hall.rig.table_corners_px[view], axis=1)
            assert err.max() < 2.0, (hall.describe(), view, err)
        assert prop.rms_mm < 15 and prop.score > 0.3, prop.to_dict()


def test_corner_proposal_refuses_a_far_end_hidden_at_the_net():
    """A rig 0.54 m high, 3.1 m behind: the far corners sit at the net's tape. The
    rig check says raise the cameras; the proposal refuses instead of guessing."""
    hall = random_hall(27, clear_of_net=False)
    net = check_rig(hall.rig).item("net")
    assert not net.ok and "raise the cameras" in net.advice
    frames = hall_frames(hall)
    with pytest.raises(CornerProposalError, match="far end of the table is hidden"):
        propose_corners(hall.rig, frames["left"], frames["right"])


def test_corner_proposal_without_a_table_is_refused(rig):
    dark = np.full((1080, 1440, 3), 30, np.uint8)
    with pytest.raises(CornerProposalError, match="left frame: no white table lines"):
        propose_corners(rig, dark, dark)
    with pytest.raises(CornerProposalError, match="1440×1080"):
        propose_corners(rig, dark[:100], dark)


def test_rig_corners_command_writes_a_world_frame(tmp_path, capsys, halls):
    hall, frames = halls[0]
    bare = Rig(image_size=hall.rig.image_size, left=hall.rig.left, right=hall.rig.right,
               R=hall.rig.R, T=hall.rig.T, world_from_left=Pose(np.eye(3), np.zeros(3)),
               ball_radius_m=0.02)
    save_rig(bare, tmp_path / "rig.json")
    for v, img in frames.items():
        cv2.imwrite(str(tmp_path / f"{v}.png"), img)
    args = ["rig", "corners", str(tmp_path / "rig.json"), "--left-image",
            str(tmp_path / "left.png"), "--right-image", str(tmp_path / "right.png")]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "proposed table corners (score" in out and "spinscope corners" in out
    assert main([*args, "--write"]) == 0
    assert "world frame fitted" in capsys.readouterr().out
    from spinscope.rig import load_rig, rotation_angle_deg

    placed = load_rig(tmp_path / "rig.json")
    assert rotation_angle_deg(placed.world_from_left.R @ hall.rig.world_from_left.R.T) < 0.3
    assert np.linalg.norm(placed.world_from_left.t - hall.rig.world_from_left.t) < 0.01


@pytest.mark.slow
def test_corner_proposal_on_twenty_halls():
    """The issue's bar: ≥ 95 % of corners within 2 px on ≥ 20 simulated halls."""
    errors = []
    for seed in range(20):
        hall = random_hall(seed)
        frames = hall_frames(hall)
        try:
            prop = propose_corners(hall.rig, frames["left"], frames["right"])
        except CornerProposalError:
            errors += [np.inf] * 8
            continue
        for view in ("left", "right"):
            errors += list(np.linalg.norm(getattr(prop, view)
                                          - hall.rig.table_corners_px[view], axis=1))
    assert np.mean(np.array(errors) <= 2.0) >= 0.95


# ---------------------------------------------------------------------------
# The API


@pytest.fixture
def api(tmp_path):
    from spinscope.service.app import create_app
    from spinscope.service.server import prepare_data
    from spinscope.service.settings import load_settings

    s = load_settings({"data": tmp_path / "data", "admin_password": "coach-pass-1"}, env={})
    prepare_data(s)
    client = TestClient(create_app(s))
    r = client.post("/api/auth/login", json={"username": "admin", "password": "coach-pass-1"})
    return client, {"Authorization": f"Bearer {r.json()['token']}"}


def _small_rig() -> Rig:
    K = np.array([[540.0, 0, 322.0], [0, 540.0, 238.0], [0, 0, 1]])
    lens = Camera(K, np.array([-0.30, 0.10, 0.0005, -0.0003, 0.0]))
    R = Rotation.from_euler("xyz", [0.2, -0.25, 0.1], degrees=True).as_matrix()
    return Rig(image_size=(640, 480), left=lens, right=lens, R=R,
               T=np.array([-0.084, 0.0006, 0.001]),
               world_from_left=Pose(np.eye(3), np.zeros(3)), ball_radius_m=0.02,
               world_from_left_given=True)


def board_zip(pairs: int = 10, shuffle: bool = False) -> bytes:
    rig = _small_rig()
    buf = io.BytesIO()
    imgs = []
    for pose in random_poses(rig, (9, 6), 0.025, pairs, seed=3, margin_px=8):
        pose = type(pose)(pose.R, pose.t * 0.45)
        imgs.append((render_board(rig, "left", pose, (9, 6), 0.025),
                     render_board(rig, "right", pose, (9, 6), 0.025)))
    with zipfile.ZipFile(buf, "w") as zf:
        for i, (a, _) in enumerate(imgs):
            zf.writestr(f"boards/left/{i:02d}.png", cv2.imencode(".png", a)[1].tobytes())
        for i in range(len(imgs)):
            b = imgs[(i + 3) % len(imgs) if shuffle else i][1]
            zf.writestr(f"boards/right/{i:02d}.png", cv2.imencode(".png", b)[1].tobytes())
    return buf.getvalue()


def test_calibrate_endpoint_returns_the_report_and_refuses_a_bad_set(api):
    client, h = api
    r = client.post("/api/rigs/calibrate?name=bench&board=9x6&square_mm=25",
                    content=board_zip(), headers={**h, "Content-Type": "application/zip"})
    assert r.status_code == 201, r.text
    rep = r.json()
    assert rep["rms_stereo_px"] < 0.5 and rep["epipolar_rms_px"] < 0.5
    assert abs(rep["baseline_mm"] - 84.0) < 1.7
    assert len(rep["pairs"]) >= 8 and len(rep["pairs"]) + len(rep["rejected"]) == 10
    assert set(rep["coverage"]) == {"left", "right"} and rep["warnings"] == []
    # pairs out of step: refused with the reason, nothing stored
    n_rigs = len(client.get("/api/rigs", headers=h).json())
    r = client.post("/api/rigs/calibrate?name=bad&board=9x6&square_mm=25",
                    content=board_zip(shuffle=True),
                    headers={**h, "Content-Type": "application/zip"})
    assert r.status_code == 400 and "usable image pairs" in r.json()["detail"]
    assert len(client.get("/api/rigs", headers=h).json()) == n_rigs
    r = client.post("/api/rigs/calibrate?name=bad&board=charuco:7x5:40:30:NOPE",
                    content=b"x", headers={**h, "Content-Type": "application/zip"})
    assert r.status_code == 422 and "ArUco" in r.text


def test_rig_check_endpoint(api, rig):
    client, h = api
    r = client.post("/api/rigs", json={"name": "far", "rig": rig_to_dict(place_rig(FAR))},
                    headers=h)
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    chk = client.get(f"/api/rigs/{rid}/check?fps=226&exposure_ms=1", headers=h).json()
    assert chk["ok"] is False and any("closer" in w for w in chk["warnings"])
    assert client.get(f"/api/rigs/{rid}/check?exposure_ms=9", headers=h).status_code == 422
    assert client.get(f"/api/rigs/{rid}/check?fps=-1", headers=h).status_code == 422
    assert client.get("/api/rigs/999/check", headers=h).status_code == 404
    assert client.get(f"/api/rigs/{rid}/check").status_code == 401
