"""Stereo calibration from chessboard image pairs (Zhang's method, via OpenCV).

``calibrate_stereo`` finds the inner corners in every left/right pair, calibrates
each camera, then the pair (intrinsics fixed), and returns a :class:`Rig`
whose world frame is the left camera until the table corners are set
(``spinscope corners``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from .capture import IMAGE_SUFFIXES
from .rig import Camera, Pose, Rig

FloatArray = NDArray[np.float64]
MIN_PAIRS = 5


class CalibrationError(ValueError):
    """Calibration could not be done; the message says why and what to change."""


@dataclass(frozen=True)
class CalibrationReport:
    """A calibrated rig and how good it is.

    RMS errors in pixels; ``used`` the image pairs that went in; ``rejected``
    (file name, reason) for the others.
    """

    rig: Rig
    rms_left_px: float
    rms_right_px: float
    rms_stereo_px: float
    used: list[str]
    rejected: list[tuple[str, str]]

    def summary(self) -> str:
        fl, fr = self.rig.left.focal_px, self.rig.right.focal_px
        lines = [
            f"image pairs: {len(self.used)} used, {len(self.rejected)} rejected",
            f"left  RMS {self.rms_left_px:.3f} px  f = ({fl[0]:.1f}, {fl[1]:.1f}) px",
            f"right RMS {self.rms_right_px:.3f} px  f = ({fr[0]:.1f}, {fr[1]:.1f}) px",
            f"stereo RMS {self.rms_stereo_px:.3f} px  baseline {self.rig.baseline_m * 1000:.1f} mm",
        ]
        lines += [f"  rejected {name}: {why}" for name, why in self.rejected]
        return "\n".join(lines)


def board_points(board: tuple[int, int], square_m: float) -> NDArray[np.float32]:
    """Inner-corner positions (cols·rows, 3) of a chessboard in its own plane, metres."""
    cols, rows = board
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return grid


def find_board(image: NDArray[np.uint8], board: tuple[int, int]) -> NDArray[np.float32] | None:
    """Sub-pixel inner corners (N,1,2) of the chessboard in a BGR/grey image, or None."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    ok, corners = cv2.findChessboardCornersSB(grey, board, flags=flags)
    if not ok:
        ok, corners = cv2.findChessboardCorners(grey, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH)
        if not ok:
            return None
        corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4))
    return np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)


def _images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise CalibrationError(f"calibrate: {folder} is not a folder of images")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"calibrate: no images in {folder}")
    return files


def calibrate_images(
    left: Sequence[NDArray[np.uint8]],
    right: Sequence[NDArray[np.uint8]],
    board: tuple[int, int],
    square_m: float,
    names: Sequence[str] | None = None,
    ball_radius_m: float = 0.020,
) -> CalibrationReport:
    """Calibrate a stereo pair from matched chessboard images held in memory."""
    if len(left) != len(right):
        raise CalibrationError(f"calibrate: {len(left)} left images but {len(right)} right; "
                               "pairs must match one to one (sorted by name)")
    names = list(names) if names is not None else [f"pair {i}" for i in range(len(left))]
    size = (left[0].shape[1], left[0].shape[0])
    obj = board_points(board, square_m)
    pts_l, pts_r, used, rejected = [], [], [], []
    for name, il, ir in zip(names, left, right, strict=True):
        if (il.shape[1], il.shape[0]) != size or (ir.shape[1], ir.shape[0]) != size:
            rejected.append((name, f"image size differs from {size[0]}×{size[1]}"))
            continue
        cl, cr = find_board(il, board), find_board(ir, board)
        if cl is None or cr is None:
            side = ("both views" if cl is None and cr is None
                    else "left" if cl is None else "right")
            rejected.append((name, f"no {board[0]}×{board[1]} chessboard found in {side}"))
            continue
        pts_l.append(cl)
        pts_r.append(cr)
        used.append(name)
    if len(used) < MIN_PAIRS:
        raise CalibrationError(
            f"calibrate: only {len(used)} usable image pairs (need ≥ {MIN_PAIRS}); check "
            f"--board (inner corners, e.g. 9x6 for a 10×7-square board) and that the whole "
            f"board is visible in both views"
        )
    objs = [obj] * len(used)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-10)
    rms_l, K1, d1, _, _ = cv2.calibrateCamera(objs, pts_l, size, None, None, criteria=crit)
    rms_r, K2, d2, _, _ = cv2.calibrateCamera(objs, pts_r, size, None, None, criteria=crit)
    rms_s, K1, d1, K2, d2, R, T, _, _ = cv2.stereoCalibrate(
        objs, pts_l, pts_r, K1, d1, K2, d2, size, criteria=crit, flags=cv2.CALIB_FIX_INTRINSIC)
    rig = Rig(image_size=(int(size[0]), int(size[1])),
              left=Camera(np.asarray(K1, float), np.asarray(d1, float).ravel()[:5]),
              right=Camera(np.asarray(K2, float), np.asarray(d2, float).ravel()[:5]),
              R=np.asarray(R, float), T=np.asarray(T, float).ravel(),
              world_from_left=Pose(np.eye(3), np.zeros(3)),
              ball_radius_m=ball_radius_m, world_from_left_given=True,
              extra={"calibration": {"rms_left_px": float(rms_l), "rms_right_px": float(rms_r),
                                     "rms_stereo_px": float(rms_s), "pairs_used": len(used),
                                     "board": list(board), "square_m": square_m,
                                     "world_frame": "left camera (corners not set)"}})
    return CalibrationReport(rig, float(rms_l), float(rms_r), float(rms_s), used, rejected)


def calibrate_folders(
    left_dir: str | Path,
    right_dir: str | Path,
    board: tuple[int, int],
    square_m: float,
    progress: Callable[[str], None] | None = None,
) -> CalibrationReport:
    """Calibrate from two folders of images paired by sorted file name."""
    lf, rf = _images(Path(left_dir)), _images(Path(right_dir))
    if len(lf) != len(rf):
        raise CalibrationError(f"calibrate: {len(lf)} images in {left_dir} but {len(rf)} in "
                               f"{right_dir}; pairs are matched by sorted file name")
    left, right, names = [], [], []
    for a, b in zip(lf, rf, strict=True):
        ia, ib = cv2.imread(str(a)), cv2.imread(str(b))
        if ia is None or ib is None:
            raise CalibrationError(f"calibrate: cannot read {a if ia is None else b}")
        left.append(np.asarray(ia, np.uint8))
        right.append(np.asarray(ib, np.uint8))
        names.append(a.name)
        if progress:
            progress(f"read {a.name}")
    return calibrate_images(left, right, board, square_m, names)


def parse_board(text: str) -> tuple[int, int]:
    """'9x6' -> (9, 6) inner corners."""
    try:
        cols, rows = (int(v) for v in text.lower().replace("×", "x").split("x"))
    except ValueError as exc:
        raise CalibrationError(f"--board must look like 9x6 (inner corners), got {text!r}") from exc
    if cols < 3 or rows < 3:
        raise CalibrationError(f"--board needs at least 3x3 inner corners, got {text!r}")
    return cols, rows
