"""The simulated hall: where the stereo rig stands and what the cameras see.

World frame = table frame (FORMATS.md). The serve machine stands behind the far
end (x = 2.74 m) and serves towards −x; the rig stands behind the near end,
looking down the table's length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq

from spinscope.rig import (
    REFERENCE_IMAGE_SIZE,
    REFERENCE_LEFT,
    REFERENCE_R,
    REFERENCE_RIGHT,
    REFERENCE_T,
    TABLE_CORNERS_WORLD,
    TABLE_LENGTH_M,
    TABLE_WIDTH_M,
    Camera,
    Pose,
    Rig,
    project,
)

FloatArray = NDArray[np.float64]


def _look_rotation(yaw: float, pitch_down: float) -> FloatArray:
    """world_from_cam rotation of an OpenCV camera looking along yaw, pitched down."""
    f = np.array([math.cos(pitch_down) * math.cos(yaw),
                  math.cos(pitch_down) * math.sin(yaw), -math.sin(pitch_down)])
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return np.stack([right, down, f], axis=1)


@dataclass(frozen=True)
class RigPlacement:
    """Where the rig stands: ``behind_m`` behind the near end, ``height_m`` above
    the playing surface, its optical-axis bisector aimed at ``aim_x_m`` on the
    table's centre line."""

    behind_m: float = 1.6
    height_m: float = 0.65
    aim_x_m: float = 1.15
    lateral_m: float = 0.0


def place_rig(
    placement: RigPlacement = RigPlacement(),
    left: Camera = REFERENCE_LEFT,
    right: Camera = REFERENCE_RIGHT,
    R: FloatArray = REFERENCE_R,
    T: FloatArray = REFERENCE_T,
    image_size: tuple[int, int] = REFERENCE_IMAGE_SIZE,
    ball_radius_m: float = 0.020,
) -> Rig:
    """A stereo rig placed symmetrically behind the near end of the table.

    The left camera's yaw is solved so the bisector of the two optical axes runs
    along +x; ``table_corners_px`` are the exact projections of c0..c3.
    """
    c_right_in_left = -R.T @ T
    mid_y = TABLE_WIDTH_M / 2 + placement.lateral_m
    mid = np.array([-placement.behind_m, mid_y, placement.height_m])
    pitch = math.atan2(placement.height_m, placement.behind_m + placement.aim_x_m)

    def bisector_y(yaw: float) -> float:
        Rw = _look_rotation(yaw, pitch)
        f = Rw[:, 2] + (Rw @ R.T)[:, 2]
        return float(f[1])

    yaw = brentq(bisector_y, -0.6, 0.6)
    Rw = _look_rotation(yaw, pitch)
    c_left = mid - 0.5 * (Rw @ c_right_in_left)
    base = Rig(image_size=image_size, left=left, right=right, R=R, T=T,
               world_from_left=Pose(Rw, c_left), ball_radius_m=ball_radius_m)
    corners = {v: project(base, TABLE_CORNERS_WORLD, v) for v in ("left", "right")}
    return Rig(image_size=image_size, left=left, right=right, R=R, T=T,
               world_from_left=Pose(Rw, c_left), ball_radius_m=ball_radius_m,
               table_corners_px=corners)


def reference_rig() -> Rig:
    """The reference rig of FORMATS.md in its default place in the hall."""
    return place_rig()


# Hall geometry used by the renderer (metres, world frame).
FLOOR_Z = -0.76
FAR_WALL_X = TABLE_LENGTH_M + 5.0
SIDE_WALL_Y = (-3.5, TABLE_WIDTH_M + 3.5)
MACHINE_BOX = (np.array([TABLE_LENGTH_M + 0.02, TABLE_WIDTH_M / 2 - 0.14, 0.0]),
               np.array([TABLE_LENGTH_M + 0.30, TABLE_WIDTH_M / 2 + 0.14, 0.36]))
# An orange storage box beside the far end: orange but not round.
ORANGE_BOX = (np.array([TABLE_LENGTH_M + 0.6, TABLE_WIDTH_M + 0.35, FLOOR_Z]),
              np.array([TABLE_LENGTH_M + 1.0, TABLE_WIDTH_M + 0.75, FLOOR_Z + 0.45]))
