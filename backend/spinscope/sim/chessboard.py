"""Chessboard image pairs rendered through a rig's true lenses, for calibration tests.

Each pixel's undistorted ray is intersected with the board plane; the checker
is anti-aliased with the pixel's footprint on the board, so corner positions
are exact to a small fraction of a pixel.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from spinscope.rig import Camera, Rig, View, project, undistort_px

FloatArray = NDArray[np.float64]


@cache
def _ray_map(K: bytes, dist: bytes, width: int, height: int) -> FloatArray:
    cam = Camera(np.frombuffer(K).reshape(3, 3), np.frombuffer(dist))
    uu, vv = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    xy = undistort_px(cam, np.stack([uu, vv], axis=-1).reshape(-1, 2))
    return xy.reshape(height, width, 2)


@dataclass(frozen=True)
class BoardPose:
    """Board pose in the left camera frame: ``X_left = R @ p_board + t``."""

    R: FloatArray
    t: FloatArray


def _board_in_camera(rig: Rig, view: View, pose: BoardPose) -> tuple[FloatArray, FloatArray]:
    """The board's pose in ``view``'s camera frame: ``X_cam = R @ p_board + t``."""
    if view == "left":
        return pose.R, pose.t
    return rig.R @ pose.R, rig.R @ pose.t + rig.T


def render_board(rig: Rig, view: View, pose: BoardPose, board: tuple[int, int],
                 square_m: float) -> NDArray[np.uint8]:
    """Grey-on-BGR image of a chessboard with ``board`` inner corners seen by ``view``."""
    W, H = rig.image_size
    cam = rig.camera(view)
    xy = _ray_map(cam.K.tobytes(), cam.dist.tobytes(), W, H)
    Rb, tb = _board_in_camera(rig, view, pose)
    n = Rb[:, 2]
    d = np.concatenate([xy, np.ones((H, W, 1))], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ tb) / (d @ n)
    p = (s[..., None] * d - tb) @ Rb  # board coordinates (metres)
    u = p[..., 0] / square_m + 1.0  # in squares, with one square of margin
    v = p[..., 1] / square_m + 1.0
    cols, rows = board
    # Pixel footprint on the board, in squares.
    wu = np.hypot(*np.gradient(u)) + 1e-6
    wv = np.hypot(*np.gradient(v)) + 1e-6

    def signed(q: FloatArray, w: FloatArray) -> FloatArray:
        f = q - np.floor(q)
        edge = np.minimum(f, 1 - f)
        sign = np.where(np.floor(q) % 2 == 0, 1.0, -1.0)
        return np.asarray(sign * np.clip(edge / w * 2.0, 0.0, 1.0))

    checker = signed(u, wu) * signed(v, wv)  # +1 black-ish, −1 white-ish
    inside_sq = (u > 1) & (u < cols + 2) & (v > 1) & (v < rows + 2)
    on_board = (u > 0) & (u < cols + 3) & (v > 0) & (v < rows + 3) & (s > 0)
    img = np.full((H, W), 90.0)
    img[on_board] = 225.0
    val = 127.5 - 100.0 * checker
    img[inside_sq & on_board] = val[inside_sq & on_board]
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 0.7)
    grey = np.clip(img, 0, 255).astype(np.uint8)
    return np.asarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), dtype=np.uint8)


def board_corners_px(rig: Rig, view: View, pose: BoardPose, board: tuple[int, int],
                     square_m: float) -> FloatArray:
    """True pixel positions of the inner corners, row by row (N,2)."""
    cols, rows = board
    g = np.zeros((rows * cols, 3))
    g[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    X_left = g @ pose.R.T + pose.t
    X_world = rig.world_from_left.apply(X_left)
    return project(rig, X_world, view)


def random_poses(rig: Rig, board: tuple[int, int], square_m: float, count: int,
                 seed: int = 0, margin_px: float = 40.0) -> Iterator[BoardPose]:
    """Board poses seen whole by both cameras, at 0.9–2.2 m, tilted up to ~35°."""
    rng = np.random.default_rng(seed)
    W, H = rig.image_size
    cols, rows = board
    centre = np.array([(cols - 1) * square_m / 2, (rows - 1) * square_m / 2, 0.0])
    # Aim at points in the overlap: along the bisector of the two optical axes.
    f_left = np.array([0.0, 0.0, 1.0])
    f_right = rig.R.T @ np.array([0.0, 0.0, 1.0])
    c_right = -rig.R.T @ rig.T
    bis = (f_left + f_right) / np.linalg.norm(f_left + f_right)
    made = 0
    tries = 0
    while made < count and tries < 5000:
        tries += 1
        dist = rng.uniform(0.9, 2.2)
        aim = 0.5 * c_right + bis * dist + rng.normal(scale=0.12 * dist, size=3) * [1, 0.7, 0.3]
        tilt = Rotation.from_euler("xyz", rng.uniform(-35, 35, size=3) * [1, 1, 0.5], degrees=True)
        # Board faces the cameras: its +z away from the rig.
        R = tilt.as_matrix()
        t = aim - R @ centre
        pose = BoardPose(R, t)
        ok = True
        for view in ("left", "right"):
            px = board_corners_px(rig, view, pose, board, square_m)
            outer = np.array([[-1, -1], [cols, -1], [cols, rows], [-1, rows]]) * square_m
            op = project(rig, rig.world_from_left.apply(
                np.c_[outer, np.zeros(4)] @ R.T + t), view)
            allp = np.vstack([px, op])
            if not np.all(np.isfinite(allp)) or allp[:, 0].min() < margin_px \
                    or allp[:, 1].min() < margin_px or allp[:, 0].max() > W - margin_px \
                    or allp[:, 1].max() > H - margin_px:
                ok = False
                break
        normal_cam = R[:, 2]
        if ok and abs(math.degrees(math.acos(abs(normal_cam[2])))) < 60:
            made += 1
            yield pose


def render_texture(rig: Rig, view: View, pose: BoardPose, texture: NDArray[np.uint8],
                   metres_per_texel: float, origin_m: tuple[float, float] = (0.0, 0.0),
                   background: float = 90.0, supersample: int = 2) -> NDArray[np.uint8]:
    """A printed board (a grey ``texture``) on the plane of ``pose``, seen by ``view``.

    Texel (col, row) covers board coordinates ``origin_m + (col, row)·metres_per_texel``
    (board x right, y down, as ``board_corners_px``). Rendered at ``supersample``×
    and averaged down, through the view's true lens.
    """
    W, H = rig.image_size
    cam = rig.camera(view)
    s = int(supersample)
    # Sub-pixel sample positions, undistorted through the true lens.
    offs = (np.arange(s) + 0.5) / s - 0.5
    xy_full = _ray_map(cam.K.tobytes(), cam.dist.tobytes(), W, H)
    Rb, tb = _board_in_camera(rig, view, pose)
    n = Rb[:, 2]
    acc = np.zeros((H, W), np.float64)
    gy, gx = np.gradient(xy_full[..., 0]), np.gradient(xy_full[..., 1])
    for dy in offs:
        for dx in offs:
            # first-order shift of the undistorted ray for a sub-pixel offset
            xy = xy_full.copy()
            xy[..., 0] += gy[1] * dx + gy[0] * dy
            xy[..., 1] += gx[1] * dx + gx[0] * dy
            d = np.concatenate([xy, np.ones((H, W, 1))], axis=-1)
            with np.errstate(divide="ignore", invalid="ignore"):
                depth = (n @ tb) / (d @ n)
            p = (depth[..., None] * d - tb) @ Rb
            mx = ((p[..., 0] - origin_m[0]) / metres_per_texel - 0.5).astype(np.float32)
            my = ((p[..., 1] - origin_m[1]) / metres_per_texel - 0.5).astype(np.float32)
            mx[~(depth > 0)] = -1e6
            val = cv2.remap(texture.astype(np.float32), mx, my, cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
            acc += np.where(val < 0, background, val)
    img = acc / (s * s)
    grey = np.clip(img, 0, 255).astype(np.uint8)
    return np.asarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR), dtype=np.uint8)


def charuco_texture(cols: int, rows: int, square_m: float, marker_m: float, dictionary: str,
                    px_per_square: int = 60
                    ) -> tuple[NDArray[np.uint8], float, tuple[float, float]]:
    """OpenCV's own image of a ChArUco board, with a white margin of one square.

    Returns (texture, metres per texel, origin) for :func:`render_texture`, in the
    board frame of OpenCV's ``getChessboardCorners`` (corner i at its position).
    """
    dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    board = cv2.aruco.CharucoBoard((cols, rows), square_m, marker_m, dic)
    img = board.generateImage((cols * px_per_square, rows * px_per_square), marginSize=0)
    pad = px_per_square
    tex = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    # Print contrast: not pure black and white.
    printed = np.asarray(35 + tex.astype(np.float32) * (200 / 255), np.uint8)
    mpt = square_m / px_per_square
    return printed, mpt, (-square_m, -square_m)


def wide_lens_rig(right_turned: bool = False) -> Rig:
    """A 640×480 stereo pair with wide lenses (k1 = −0.30, like OpenCV's sample
    photographs), 84 mm apart; ``right_turned``: the right camera mounted upside down."""
    K = np.array([[540.0, 0, 322.0], [0, 540.0, 238.0], [0, 0, 1]])
    lens = Camera(K, np.array([-0.30, 0.10, 0.0005, -0.0003, 0.0]))
    R = Rotation.from_euler("xyz", [0.2, -0.25, 0.1], degrees=True).as_matrix()
    T = np.array([-0.084, 0.0006, 0.001])
    if right_turned:
        turn = Rotation.from_euler("z", 180, degrees=True).as_matrix()
        R, T = turn @ R, turn @ T
    from spinscope.rig import Pose

    return Rig(image_size=(640, 480), left=lens,
               right=Camera(K * [[1.01], [1.01], [1]], lens.dist), R=R, T=T,
               world_from_left=Pose(np.eye(3), np.zeros(3)), ball_radius_m=0.02,
               world_from_left_given=True)
