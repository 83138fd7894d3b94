"""Stereo calibration against references: rendered boards and real photographs.

    python bench/calibration.py [--samples .cache/opencv-samples] [--json out.json]

Each case calibrates with `spinscope.calibrate` and compares the rig with a
reference: the true rig for rendered boards, OpenCV's own tutorial recipe
(the classic detector in every image, calibrateCamera per camera,
stereoCalibrate) for the real photographs (OpenCV's stereo sample set, from
Debian's opencv-doc: `make opencv-samples`). Prints per case the focal-length
error of each camera (%), the baseline error (%), the rotation error (°), the
stereo and epipolar RMS (px) and the pairs used / rejected / renumbered.
Targets: focal ≤ 1.5 %, baseline ≤ 2 %, stereo RMS ≤ 1 px — or a refusal.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "backend"))

from spinscope.calibrate import (
    CalibrationError,
    Chessboard,
    calibrate_images,
    parse_board,
)
from spinscope.calibrate.reference import opencv_reference_rig
from spinscope.rig import Pose, Rig, rotation_angle_deg
from spinscope.sim.chessboard import (
    board_corners_px,
    charuco_texture,
    random_poses,
    render_board,
    render_texture,
    wide_lens_rig,
)
from spinscope.sim.scene import reference_rig


def _bare(rig: Rig, R: Any = None, T: Any = None) -> Rig:
    return Rig(image_size=rig.image_size, left=rig.left, right=rig.right,
               R=rig.R if R is None else R, T=rig.T if T is None else T,
               world_from_left=Pose(np.eye(3), np.zeros(3)), ball_radius_m=0.02)


def chess_pairs(rig: Rig, n: int, seed: int, board=(9, 6), square=0.05, near=1.0,
                margin=40.0):
    L, R = [], []
    for pose in random_poses(rig, board, square, n, seed=seed, margin_px=margin):
        pose = type(pose)(pose.R, pose.t * near)
        L.append(render_board(rig, "left", pose, board, square))
        R.append(render_board(rig, "right", pose, board, square))
    return L, R


def compare(name: str, run, ref: Rig) -> dict[str, Any]:
    try:
        rep = run()
    except CalibrationError as exc:
        print(f"{name:<46} refused: {str(exc).splitlines()[0][:90]}")
        return {"case": name, "refused": str(exc).splitlines()[0]}
    got = rep.rig
    f = {v: max(abs(a / b - 1) for a, b in zip(got.camera(v).focal_px, ref.camera(v).focal_px,
                                                strict=True)) * 100 for v in ("left", "right")}
    base = abs(got.baseline_m / ref.baseline_m - 1) * 100
    rot = rotation_angle_deg(got.R @ ref.R.T)
    row = {"case": name, "focal_err_pct": f, "baseline_err_pct": base, "rotation_err_deg": rot,
           "rms_stereo_px": rep.rms_stereo_px, "epipolar_rms_px": rep.epipolar_rms_px,
           "used": len(rep.used), "rejected": len(rep.rejected),
           "renumbered": len(rep.renumbered)}
    ok = max(f.values()) <= 1.5 and base <= 2 and rep.rms_stereo_px <= 1
    print(f"{name:<46} {f['left']:6.2f} {f['right']:6.2f} {base:8.2f} {rot:7.3f} "
          f"{rep.rms_stereo_px:7.3f} {rep.epipolar_rms_px:7.3f}   {len(rep.used):>2} / "
          f"{len(rep.rejected)} / {len(rep.renumbered)}  {'ok' if ok else 'MISSED'}")
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=Path, default=Path(".cache/opencv-samples"))
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    rig = reference_rig()
    rows = []
    print(f"{'case':<46} {'f L %':>6} {'f R %':>6} {'base %':>8} {'rot °':>7} "
          f"{'stereo':>7} {'epipol':>7}   used/rej/renum")
    L, R = chess_pairs(rig, 12, 5)
    rows.append(compare("reference rig, 12 chessboard pairs",
                        lambda: calibrate_images(L, R, Chessboard(9, 6, 0.05)), rig))

    real = cv2.findChessboardCornersSB

    def flaky(img, size, flags=0):
        return (False, None) if img[0, 0] == 7 else real(img, size, flags=flags)

    R2 = [r.copy() for r in R]
    R2[3][0, 0] = (7, 7, 7)

    def fallback():
        cv2.findChessboardCornersSB = flaky
        try:
            return calibrate_images(L, R2, Chessboard(9, 6, 0.05))
        finally:
            cv2.findChessboardCornersSB = real

    rows.append(compare("one view needs the classic detector", fallback, rig))
    turn = Rotation.from_euler("z", 180, degrees=True).as_matrix()
    flipped = _bare(rig, turn @ rig.R, turn @ rig.T)
    L3, R3 = chess_pairs(flipped, 9, 11)
    rows.append(compare("right camera upside down",
                        lambda: calibrate_images(L3, R3, Chessboard(9, 6, 0.05)), flipped))
    wide = wide_lens_rig()
    L4, R4 = chess_pairs(wide, 14, 3, square=0.025, near=0.45, margin=8)
    rows.append(compare("640x480, k1 = -0.30 barrel",
                        lambda: calibrate_images(L4, R4, Chessboard(9, 6, 0.025)), wide))
    sq, mk = 0.06, 0.045
    tex, mpt, origin = charuco_texture(7, 5, sq, mk, "DICT_4X4_50")
    org = (origin[0] - sq, origin[1] - sq)
    L5, R5 = [], []
    for i, pose in enumerate(random_poses(rig, (6, 4), sq, 10, seed=21)):
        if i % 3 == 0:
            px = board_corners_px(rig, "left", pose, (6, 4), sq)
            shift = (1440 - px[:, 0].min() + 10) * np.linalg.norm(pose.t) / 1568 * 0.5
            pose = type(pose)(pose.R, pose.t + np.array([shift, 0.0, 0.0]))
        L5.append(render_texture(rig, "left", pose, tex, mpt, org))
        R5.append(render_texture(rig, "right", pose, tex, mpt, org))
    rows.append(compare("ChArUco 7x5, a third half out of view",
                        lambda: calibrate_images(L5, R5, parse_board(
                            "charuco:7x5:60:45:DICT_4X4_50")), rig))
    lefts = sorted(a.samples.glob("left[0-9][0-9].jpg"))
    rights = sorted(a.samples.glob("right[0-9][0-9].jpg"))
    if len(lefts) == 13 and len(rights) == 13:
        ref, _ = opencv_reference_rig(lefts, rights)
        il = [cv2.imread(str(p)) for p in lefts]
        ir = [cv2.imread(str(p)) for p in rights]
        rows.append(compare("OpenCV's real photographs vs its recipe",
                            lambda: calibrate_images(il, ir, Chessboard(9, 6, 0.025),
                                                     names=[p.name for p in lefts]), ref))
        shifted = ir[1:] + ir[:1]
        rows.append(compare("the same, paired wrongly (must refuse)",
                            lambda: calibrate_images(il, shifted, Chessboard(9, 6, 0.025)),
                            ref))
    else:
        print(f"(OpenCV's sample photographs not in {a.samples}: make opencv-samples)")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
