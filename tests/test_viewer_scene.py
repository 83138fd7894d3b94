"""The 3D view's scene and camera, without a browser (the pixels a browser
shows: tests/test_dashboard.py)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
import pytest

from spinscope.rig import TABLE_LENGTH_M, TABLE_WIDTH_M
from spinscope.service.cameras import _count_frames
from spinscope.service.viewer import (
    VIEW_FOV_DEG,
    add_table,
    camera_pose,
    overlay_colour,
    view_url,
)


class Scene:
    """Records what is added, by name."""

    def __init__(self) -> None:
        self.nodes: dict[str, dict] = {}

    def __getattr__(self, kind: str):
        def add(name: str, **kw):
            self.nodes[name] = {"kind": kind, **kw}
        return add


def test_the_table_lines_and_net_are_not_children_of_the_surface() -> None:
    # A child inherits its parent's transform: under the box (at the table's
    # centre) the lines and net were drawn half a table away.
    s = Scene()
    add_table(s)
    surface = s.nodes["/spinscope/table"]
    assert surface["position"] == (TABLE_LENGTH_M / 2, TABLE_WIDTH_M / 2, -0.01)
    for name in s.nodes:
        assert not name.startswith("/spinscope/table/"), name
    lines = np.asarray(s.nodes["/spinscope/table-lines"]["points"])
    assert lines[..., 0].min() == 0 and lines[..., 0].max() == np.float32(TABLE_LENGTH_M)
    assert lines[..., 1].min() == 0 and lines[..., 1].max() == np.float32(TABLE_WIDTH_M)
    assert s.nodes["/spinscope/net"]["position"][0] == TABLE_LENGTH_M / 2


def _flight(x0: float, x1: float) -> dict:
    return {"trajectory": [{"frame": k, "xyz": [x0 + (x1 - x0) * k / 50, 0.7, 0.3]}
                           for k in range(51)]}


def test_the_camera_frames_the_table_from_behind_the_server() -> None:
    for x0, x1, behind in ((2.9, -0.4, 1), (-0.2, 3.0, -1)):
        pos, look = camera_pose([_flight(x0, x1)])
        # behind the end the flight comes from, above the table, off to a side
        assert behind * (pos[0] - TABLE_LENGTH_M / 2) > TABLE_LENGTH_M / 2, (pos, x0)
        assert pos[2] > 1.0 and abs(pos[1] - TABLE_WIDTH_M / 2) > 0.5
        assert 0 < look[0] < TABLE_LENGTH_M and 0 < look[1] < TABLE_WIDTH_M
        # every table corner is inside the view: a 50° vertical field on a
        # frame at least 4:3 wide (32° either side)
        sight = np.subtract(look, pos) / np.linalg.norm(np.subtract(look, pos))
        right = np.cross(sight, (0, 0, 1))
        right /= np.linalg.norm(right)
        up = np.cross(right, sight)
        for corner in ((0, 0, 0), (TABLE_LENGTH_M, 0, 0), (0, TABLE_WIDTH_M, 0),
                       (TABLE_LENGTH_M, TABLE_WIDTH_M, 0)):
            d = np.subtract(corner, pos)
            assert abs(np.degrees(np.arctan2(d @ up, d @ sight))) < VIEW_FOV_DEG / 2, corner
            assert abs(np.degrees(np.arctan2(d @ right, d @ sight))) < 32, corner
    assert camera_pose(None)[0][0] < 0  # no serve yet: from behind x = 0


def test_the_view_page_carries_its_initial_camera() -> None:
    url = view_url("tok", [_flight(2.9, -0.4)])
    parts = urlsplit(url)
    assert parts.path == "/viser/v/tok/"
    q = {k: [float(x) for x in v[0].split(",")] for k, v in parse_qs(parts.query).items()}
    pos, look = camera_pose([_flight(2.9, -0.4)])
    assert np.allclose(q["initialCameraPosition"], pos, atol=1e-3)
    assert np.allclose(q["initialCameraLookAt"], look, atol=1e-3)
    assert q["initialCameraUp"] == [0, 0, 1]
    assert np.degrees(q["initialCameraFov"][0]) == pytest.approx(VIEW_FOV_DEG, abs=0.01)
    assert overlay_colour(0, 1) is None and overlay_colour(1, 3) != overlay_colour(0, 3)


def test_the_simulated_recording_counts_the_frames_both_views_wrote(tmp_path: Path) -> None:
    seen: list[tuple[str, int, int]] = []
    stop = threading.Event()
    t = threading.Thread(target=_count_frames, args=(tmp_path, 10, lambda *a: seen.append(a),
                                                     stop, 0.02))
    t.start()
    for v in ("left", "right"):
        (tmp_path / v).mkdir()
    for k in range(6):
        (tmp_path / "left" / f"{k:06d}.png").write_bytes(b"")
        if k < 4:
            (tmp_path / "right" / f"{k:06d}.png").write_bytes(b"")
        time.sleep(0.05)
    time.sleep(0.1)
    stop.set()
    t.join()
    counts = [d for _, d, _ in seen]
    assert counts == sorted(counts) and counts[-1] == 4  # the slower view's count
    assert all(stage == "capture" and total == 10 for stage, _, total in seen)
