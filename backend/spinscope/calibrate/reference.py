"""OpenCV's own calibration recipe, as a reference to compare spinscope's against.

It is what OpenCV's calibration tutorial does: the classic chessboard detector
in every image with an 11×11 sub-pixel window, ``calibrateCamera`` per camera
and ``stereoCalibrate`` with the intrinsics fixed. The tests and
``bench/calibration.py`` measure spinscope's rig against it on real
photographs; nothing in the pipeline uses it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..rig import Camera, Pose, Rig


def opencv_reference_rig(lefts: Sequence[Path], rights: Sequence[Path],
                         board: tuple[int, int] = (9, 6), square_m: float = 0.025
                         ) -> tuple[Rig, float]:
    """(rig, stereo RMS px) by OpenCV's tutorial recipe; every image must show the board."""
    cols, rows = board
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    pl: list[np.ndarray] = []
    pr: list[np.ndarray] = []
    size: tuple[int, int] = (0, 0)
    for a, b in zip(lefts, rights, strict=True):
        for path, out in ((a, pl), (b, pr)):
            g = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if g is None:
                raise ValueError(f"cannot read {path}")
            size = (g.shape[1], g.shape[0])
            ok, c = cv2.findChessboardCorners(
                g, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not ok:
                raise ValueError(f"OpenCV's classic detector finds no {cols}x{rows} board in "
                                 f"{path}")
            out.append(cv2.cornerSubPix(g, c, (11, 11), (-1, -1), (3, 30, 0.01)))
    objs = [obj] * len(pl)
    _, K1, d1, _, _ = cv2.calibrateCamera(objs, pl, size, None, None)
    _, K2, d2, _, _ = cv2.calibrateCamera(objs, pr, size, None, None)
    rms, K1, d1, K2, d2, R, T, _, _ = cv2.stereoCalibrate(objs, pl, pr, K1, d1, K2, d2, size,
                                                          flags=cv2.CALIB_FIX_INTRINSIC)
    f64 = np.float64
    rig = Rig(image_size=size,
              left=Camera(np.asarray(K1, f64), np.asarray(d1, f64).ravel()[:5]),
              right=Camera(np.asarray(K2, f64), np.asarray(d2, f64).ravel()[:5]),
              R=np.asarray(R, f64), T=np.asarray(T, f64).ravel(),
              world_from_left=Pose(np.eye(3), np.zeros(3)), ball_radius_m=0.02,
              world_from_left_given=True)
    return rig, float(rms)
