"""Stereo calibration that checks itself (Zhang's method, via OpenCV).

The steps, each one able to refuse:

1. Find the board in both views of every pair, by the same detector
   (:func:`boards.find_pair`).
2. Calibrate each camera alone.
3. Agree on one corner numbering across the two views (:func:`agree_on_order`):
   each pair's board poses give a left→right motion; the numbering of the
   right view is chosen, among the grid's symmetries, to match the motion most
   pairs agree on. A pair that matches under no numbering is dropped.
4. Calibrate the pair (intrinsics fixed), then measure every pair's
   reprojection and epipolar error; a pair far off the rest is dropped and
   everything refitted, until none is.
5. A rig whose stereo RMS or epipolar RMS exceeds :data:`MAX_RMS_PX` is not
   returned (``force=True`` returns it with the warning stored in it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from ..capture import IMAGE_SUFFIXES
from ..rig import Camera, Pose, Rig, rotation_angle_deg
from .boards import (
    MIN_CHARUCO_CORNERS,
    Board,
    CalibrationError,
    Charuco,
    Chessboard,
    Sighting,
    find_pair,
    grid_symmetries,
)
from .coverage import Coverage, coverage

FloatArray = NDArray[np.float64]

MIN_PAIRS = 5
#: stereo RMS and epipolar RMS above this refuse the rig
MAX_RMS_PX = 1.0
#: a pair is dropped when its error exceeds this many times the median …
OUTLIER_FACTOR = 3.0
#: … and this floor (pixels): good pairs are never dropped for noise
OUTLIER_FLOOR_PX = 0.5
#: two pairs agree on the left→right motion within these
AGREE_DEG = 3.0
AGREE_BASELINE = 0.10


@dataclass(frozen=True)
class PairError:
    """How well one pair fits the final rig (pixels)."""

    name: str
    rms_left_px: float
    rms_right_px: float
    epipolar_px: float
    corners: int
    detector: str

    @property
    def worst_px(self) -> float:
        return max(self.rms_left_px, self.rms_right_px, self.epipolar_px)


@dataclass(frozen=True)
class CalibrationReport:
    """A calibrated rig and how good it is.

    RMS errors in pixels; ``used`` the pairs that went in, ``rejected``
    (name, reason) the others, ``renumbered`` (name, what) the pairs whose
    right-view numbering was turned to match; ``warnings`` the reasons this rig
    should not be trusted (empty for a good one, stored in rig.json when
    written with ``force``).
    """

    rig: Rig
    rms_left_px: float
    rms_right_px: float
    rms_stereo_px: float
    epipolar_rms_px: float
    used: list[str]
    rejected: list[tuple[str, str]]
    renumbered: list[tuple[str, str]] = field(default_factory=list)
    pairs: list[PairError] = field(default_factory=list)
    coverage: dict[str, Coverage] = field(default_factory=dict)
    board: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.warnings

    def summary(self) -> str:
        fl, fr = self.rig.left.focal_px, self.rig.right.focal_px
        lines = [
            f"board: {self.board}",
            f"image pairs: {len(self.used)} used, {len(self.rejected)} rejected",
            f"left  RMS {self.rms_left_px:.3f} px  f = ({fl[0]:.1f}, {fl[1]:.1f}) px",
            f"right RMS {self.rms_right_px:.3f} px  f = ({fr[0]:.1f}, {fr[1]:.1f}) px",
            f"stereo RMS {self.rms_stereo_px:.3f} px  epipolar RMS "
            f"{self.epipolar_rms_px:.3f} px  baseline {self.rig.baseline_m * 1000:.1f} mm  "
            f"rotation {rotation_angle_deg(self.rig.R):.2f}°",
        ]
        lines += [f"  renumbered {name}: {what}" for name, what in self.renumbered]
        lines += [f"  rejected {name}: {why}" for name, why in self.rejected]
        if self.pairs:
            lines.append("  pair            left px  right px  epipolar px  corners  detector")
            lines += [f"  {p.name:<15} {p.rms_left_px:7.3f}  {p.rms_right_px:8.3f}  "
                      f"{p.epipolar_px:11.3f}  {p.corners:7d}  {p.detector}" for p in self.pairs]
        for view, cov in self.coverage.items():
            lines.append(f"{view} image covered by boards: {100 * cov.share:.0f} %"
                         + (f"; none in the {', '.join(cov.missing)}" if cov.missing else ""))
        if any(c.missing for c in self.coverage.values()):
            lines.append("  lens distortion is only known where boards have been: add pairs "
                         "with the board in the regions named")
        lines += [f"WARNING: {w}" for w in self.warnings]
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON (the service's answer and rig.json's ``calibration``)."""
        return {
            "board": self.board,
            "rms_left_px": round(self.rms_left_px, 4),
            "rms_right_px": round(self.rms_right_px, 4),
            "rms_stereo_px": round(self.rms_stereo_px, 4),
            "epipolar_rms_px": round(self.epipolar_rms_px, 4),
            "baseline_mm": round(self.rig.baseline_m * 1000, 2),
            "rotation_deg": round(rotation_angle_deg(self.rig.R), 3),
            "focal_px": {"left": [round(v, 2) for v in self.rig.left.focal_px],
                         "right": [round(v, 2) for v in self.rig.right.focal_px]},
            "pairs_used": len(self.used),
            "used": list(self.used),
            "rejected": [{"name": n, "why": w} for n, w in self.rejected],
            "renumbered": [{"name": n, "what": w} for n, w in self.renumbered],
            "pairs": [{"name": p.name, "rms_left_px": round(p.rms_left_px, 4),
                       "rms_right_px": round(p.rms_right_px, 4),
                       "epipolar_px": round(p.epipolar_px, 4), "corners": p.corners,
                       "detector": p.detector} for p in self.pairs],
            "coverage": {v: c.to_dict() for v, c in self.coverage.items()},
            "warnings": list(self.warnings),
        }


# ---------------------------------------------------------------------------
# Geometry helpers (pure)


def _common(sl: Sighting, sr: Sighting) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
    ids, il, ir = np.intersect1d(sl.ids, sr.ids, return_indices=True)
    return ids, sl.px[il], sr.px[ir]


def _pose(obj: NDArray[np.float32], px: FloatArray, K: FloatArray, d: FloatArray
          ) -> tuple[FloatArray, FloatArray]:
    ok, rvec, tvec = cv2.solvePnP(obj.astype(np.float64), px.reshape(-1, 1, 2), K, d,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return np.full((3, 3), np.nan), np.full(3, np.nan)
    return np.asarray(cv2.Rodrigues(rvec)[0], float), np.asarray(tvec, float).ravel()


def _motion(Rl: FloatArray, tl: FloatArray, Rr: FloatArray, tr: FloatArray
            ) -> tuple[FloatArray, FloatArray]:
    """Left→right camera motion from the board's pose in each: X_r = R X_l + T."""
    R = Rr @ Rl.T
    return R, tr - R @ tl


def _motion_gap(a: tuple[FloatArray, FloatArray], b: tuple[FloatArray, FloatArray]
                ) -> tuple[float, float]:
    """(rotation difference in degrees, baseline difference as a share of a's)."""
    if not (np.all(np.isfinite(a[0])) and np.all(np.isfinite(b[0]))):
        return np.inf, np.inf
    rot = rotation_angle_deg(a[0] @ b[0].T)
    base = float(np.linalg.norm(a[1] - b[1])) / max(float(np.linalg.norm(a[1])), 1e-9)
    return rot, base


def epipolar_errors_px(K1: FloatArray, d1: FloatArray, K2: FloatArray, d2: FloatArray,
                       R: FloatArray, T: FloatArray, pl: FloatArray, pr: FloatArray
                       ) -> FloatArray:
    """Symmetric distance (pixels) of each correspondence to its epipolar lines."""
    xl = cv2.undistortPoints(pl.reshape(-1, 1, 2), K1, d1).reshape(-1, 2)
    xr = cv2.undistortPoints(pr.reshape(-1, 1, 2), K2, d2).reshape(-1, 2)
    t = np.asarray(T, float).ravel()
    E = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]]) @ R
    hl = np.c_[xl, np.ones(len(xl))]
    hr = np.c_[xr, np.ones(len(xr))]
    lr = hl @ E.T  # lines in the right image (normalised)
    ll = hr @ E  # lines in the left image
    num = np.abs(np.sum(hr * lr, axis=1))
    fr = 0.5 * (K2[0, 0] + K2[1, 1])
    fl = 0.5 * (K1[0, 0] + K1[1, 1])
    dr = num / np.maximum(np.hypot(lr[:, 0], lr[:, 1]), 1e-12) * fr
    dl = num / np.maximum(np.hypot(ll[:, 0], ll[:, 1]), 1e-12) * fl
    return np.asarray(0.5 * (dr + dl))


def _reprojection_rms(obj: NDArray[np.float32], px: FloatArray, K: FloatArray,
                      d: FloatArray, R: FloatArray, t: FloatArray) -> float:
    proj, _ = cv2.projectPoints(obj.astype(np.float64), cv2.Rodrigues(R)[0], t, K, d)
    return float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - px) ** 2, axis=1))))


# ---------------------------------------------------------------------------
# The steps


@dataclass
class _Pair:
    name: str
    left: Sighting
    right: Sighting

    def points(self, obj_all: NDArray[np.float32]
               ) -> tuple[NDArray[np.float32], FloatArray, FloatArray]:
        ids, pl, pr = _common(self.left, self.right)
        return obj_all[ids], pl, pr


def _mono(objs: Sequence[NDArray[np.float32]], pts: Sequence[FloatArray],
          size: tuple[int, int]) -> tuple[float, FloatArray, FloatArray]:
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-10)
    rms, K, d, _, _ = cv2.calibrateCamera(
        [o.astype(np.float32) for o in objs], [p.reshape(-1, 1, 2).astype(np.float32)
                                               for p in pts], size, None, None, criteria=crit)
    return float(rms), np.asarray(K, float), np.asarray(d, float).ravel()[:5]


def agree_on_order(pairs: list[_Pair], board: Board, obj_all: NDArray[np.float32],
                   K1: FloatArray, d1: FloatArray, K2: FloatArray, d2: FloatArray
                   ) -> tuple[list[_Pair], list[tuple[str, str]], list[tuple[str, str]]]:
    """Give every pair's right view the numbering that matches the left's.

    Returns (kept pairs, renumbered (name, what), rejected (name, why)).
    """
    syms = grid_symmetries(board) if isinstance(board, Chessboard) else \
        [("as found", np.arange(len(obj_all)))]
    # Each pair's motion under each renumbering of its right view.
    options: list[list[tuple[str, Sighting, tuple[FloatArray, FloatArray]]]] = []
    for p in pairs:
        ids, pl, _ = _common(p.left, p.right)
        Rl, tl = _pose(obj_all[ids], pl, K1, d1)
        opts = []
        for name, perm in syms:
            right = Sighting(p.right.ids, p.right.px[perm] if isinstance(board, Chessboard)
                             else p.right.px, p.right.detector)
            _, _, pr = _common(p.left, right)
            Rr, tr = _pose(obj_all[ids], pr, K2, d2)
            opts.append((name, right, _motion(Rl, tl, Rr, tr)))
        options.append(opts)
    # The motion most pairs agree on.
    best, best_support, best_spread = None, -1, np.inf
    for opts in options:
        for _name, _r, m in opts:
            support, spread = 0, 0.0
            for other in options:
                gaps = [_motion_gap(m, o[2]) for o in other]
                close = [g for g in gaps if g[0] < AGREE_DEG and g[1] < AGREE_BASELINE]
                if close:
                    support += 1
                    spread += min(g[0] for g in close)
            if support > best_support or (support == best_support and spread < best_spread):
                best, best_support, best_spread = m, support, spread
    kept: list[_Pair] = []
    renumbered: list[tuple[str, str]] = []
    rejected: list[tuple[str, str]] = []
    assert best is not None
    for p, opts in zip(pairs, options, strict=True):
        gaps = [_motion_gap(best, o[2]) for o in opts]
        k = int(np.argmin([g[0] + 100 * g[1] for g in gaps]))
        rot, base = gaps[k]
        if rot < AGREE_DEG and base < AGREE_BASELINE:
            if k != 0:
                renumbered.append((p.name, f"right view's corners {opts[k][0]} to match the "
                                           f"left view's numbering"))
            kept.append(_Pair(p.name, p.left, opts[k][1]))
        else:
            rejected.append((p.name, f"the two views disagree with the other pairs on where "
                                     f"the right camera is ({rot:.1f}° and "
                                     f"{100 * base:.0f} % of the baseline off under any "
                                     f"numbering of the corners): not a synchronous pair, "
                                     f"or a different board"))
    return kept, renumbered, rejected


def _stereo(pairs: list[_Pair], obj_all: NDArray[np.float32], size: tuple[int, int],
            K1: FloatArray, d1: FloatArray, K2: FloatArray, d2: FloatArray
            ) -> tuple[float, FloatArray, FloatArray, list[PairError]]:
    objs, pls, prs = zip(*(p.points(obj_all) for p in pairs), strict=True)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-10)
    rms, *_rest = cv2.stereoCalibrate(
        [o.astype(np.float32) for o in objs], [p.reshape(-1, 1, 2).astype(np.float32)
                                               for p in pls],
        [p.reshape(-1, 1, 2).astype(np.float32) for p in prs], K1, d1, K2, d2, size,
        criteria=crit, flags=cv2.CALIB_FIX_INTRINSIC)
    R, T = np.asarray(_rest[4], float), np.asarray(_rest[5], float).ravel()
    errors = []
    for p, o, pl, pr in zip(pairs, objs, pls, prs, strict=True):
        Rl, tl = _pose(o, pl, K1, d1)
        # The right view seen through the rig: the board's left pose moved by (R, T).
        el = _reprojection_rms(o, pl, K1, d1, Rl, tl)
        er = _reprojection_rms(o, pr, K2, d2, R @ Rl, R @ tl + T)
        epi = float(np.sqrt(np.mean(epipolar_errors_px(K1, d1, K2, d2, R, T, pl, pr) ** 2)))
        errors.append(PairError(p.name, el, er, epi, len(o), p.left.detector))
    return float(rms), R, T, errors


def calibrate_sightings(
    found: Sequence[tuple[str, Sighting | None, Sighting | None]],
    board: Board,
    size: tuple[int, int],
    ball_radius_m: float = 0.020,
    force: bool = False,
    rejected: Sequence[tuple[str, str]] = (),
) -> CalibrationReport:
    """Calibrate from boards already found: (name, left sighting, right sighting)."""
    rejected = list(rejected)
    obj_all = board.object_points()
    pairs: list[_Pair] = []
    for name, sl, sr in found:
        if sl is None or sr is None:
            side = ("either view" if sl is None and sr is None
                    else "the left view" if sl is None else "the right view")
            rejected.append((name, f"no {board.describe()} found in {side}"))
            continue
        ids, _, _ = _common(sl, sr)
        need = MIN_CHARUCO_CORNERS if isinstance(board, Charuco) else board.count
        if len(ids) < need:
            rejected.append((name, f"only {len(ids)} corners seen in both views "
                                   f"(need ≥ {need})"))
            continue
        pairs.append(_Pair(name, sl, sr))
    _enough(pairs, board)

    renumbered: list[tuple[str, str]] = []
    pair_errors: list[PairError] = []
    out_of_step = 0  # pairs whose views disagree with the others under any numbering
    dropped_any = True
    while dropped_any:
        objs_l = [p.points(obj_all) for p in pairs]
        rms_l, K1, d1 = _mono([o for o, _, _ in objs_l], [pl for _, pl, _ in objs_l], size)
        rms_r, K2, d2 = _mono([o for o, _, _ in objs_l], [pr for _, _, pr in objs_l], size)
        pairs, renum, rej = agree_on_order(pairs, board, obj_all, K1, d1, K2, d2)
        renumbered = sorted({*renumbered, *renum})
        rejected += rej
        out_of_step += len(rej)
        _enough(pairs, board, out_of_step, len(rejected))
        rms_s, R, T, pair_errors = _stereo(pairs, obj_all, size, K1, d1, K2, d2)
        # Drop the one pair farthest off the rest, then refit everything.
        worst = np.array([e.worst_px for e in pair_errors])
        limit = max(OUTLIER_FACTOR * float(np.median(worst)), OUTLIER_FLOOR_PX)
        k = int(np.argmax(worst))
        dropped_any = bool(worst[k] > limit and len(pairs) > MIN_PAIRS)
        if dropped_any:
            e = pair_errors[k]
            rejected.append((e.name, f"far off the other pairs: reprojection "
                                     f"{e.rms_left_px:.2f} / {e.rms_right_px:.2f} px, "
                                     f"epipolar {e.epipolar_px:.2f} px (the others' median "
                                     f"{np.median(worst):.2f} px); a blurred or moved board?"))
            pairs = [p for p in pairs if p.name != e.name]
    # (the loop ends on a fit that dropped nothing: pair_errors are the pairs kept)
    n = np.array([e.corners for e in pair_errors], float)
    epi_rms = float(np.sqrt(np.sum(n * np.array([e.epipolar_px for e in pair_errors]) ** 2)
                            / np.sum(n)))

    cov = {view: coverage([(p.left if view == "left" else p.right).px for p in pairs], size)
           for view in ("left", "right")}
    warnings = []
    if rms_s > MAX_RMS_PX or epi_rms > MAX_RMS_PX or max(rms_l, rms_r) > MAX_RMS_PX:
        warnings.append(
            f"stereo RMS {rms_s:.2f} px, epipolar RMS {epi_rms:.2f} px, camera RMS "
            f"{rms_l:.2f} / {rms_r:.2f} px (limit {MAX_RMS_PX:g} px): the pairs do not "
            f"describe one rig. Check that each left/right pair was taken at the same "
            f"moment, that the board is flat and --board matches it, and that the cameras "
            f"did not move between pairs")
    used = [p.name for p in pairs]
    renumbered = [(n, w) for n, w in renumbered if n in used]
    calib: dict[str, Any] = {
        "rms_left_px": rms_l, "rms_right_px": rms_r, "rms_stereo_px": rms_s,
        "epipolar_rms_px": epi_rms, "pairs_used": len(used),
        "world_frame": "left camera (corners not set)",
        # "board" keeps its first meaning: the inner corners (cols, rows)
        "board_description": board.describe(), "square_m": board.square_m,
    }
    if isinstance(board, Chessboard):
        calib["board"] = [board.cols, board.rows]
    else:
        calib["board"] = [board.cols - 1, board.rows - 1]
        calib["charuco"] = {"squares": [board.cols, board.rows], "square_m": board.square_m,
                            "marker_m": board.marker_m, "dictionary": board.dictionary}
    rig = Rig(image_size=(int(size[0]), int(size[1])),
              left=Camera(K1, d1), right=Camera(K2, d2), R=R, T=T,
              world_from_left=Pose(np.eye(3), np.zeros(3)),
              ball_radius_m=ball_radius_m, world_from_left_given=True,
              extra={"calibration": calib})
    rep = CalibrationReport(rig, rms_l, rms_r, rms_s, epi_rms, used, rejected, renumbered,
                            pair_errors, cov, board.describe(), warnings)
    calib.update({k: v for k, v in rep.to_dict().items()
                  if k in ("coverage", "rejected", "renumbered", "pairs")})
    if warnings:
        if not force:
            raise CalibrationError(
                "calibrate: rig not written. " + " ".join(warnings)
                + ". To write it anyway (the warning is stored in rig.json), pass --force."
                + "\n" + rep.summary())
        calib["warnings"] = warnings
    return rep


def _enough(pairs: list[_Pair], board: Board, out_of_step: int = 0, rejected: int = 0
            ) -> None:
    """Refuse with a hint when fewer than :data:`MIN_PAIRS` are left; ``out_of_step``
    of the ``rejected`` pairs disagreed with the others on the rig."""
    if len(pairs) >= MIN_PAIRS:
        return
    if out_of_step and out_of_step >= rejected / 2:
        hint = (f"{out_of_step} pairs disagree with each other on where the right camera is: "
                "the left and right images are not pairs taken at the same moment (check "
                "that they sort into the same order by file name), or the cameras moved "
                "between pairs")
    elif isinstance(board, Chessboard):
        hint = ("check --board (inner corners, e.g. 9x6 for a 10×7-square board) and that "
                "the whole board is visible in both views")
    else:
        hint = ("check --board's squares, sizes and dictionary, and that at least "
                f"{MIN_CHARUCO_CORNERS} corners are seen by both cameras")
    raise CalibrationError(f"calibrate: only {len(pairs)} usable image pairs (need ≥ "
                           f"{MIN_PAIRS}); {hint}")


def calibrate_images(
    left: Sequence[NDArray[np.uint8]],
    right: Sequence[NDArray[np.uint8]],
    board: Board | tuple[int, int],
    square_m: float | None = None,
    names: Sequence[str] | None = None,
    ball_radius_m: float = 0.020,
    force: bool = False,
) -> CalibrationReport:
    """Calibrate a stereo pair from matched board images held in memory.

    ``board`` is a :class:`Chessboard` / :class:`Charuco`, or (cols, rows)
    inner corners with ``square_m``.
    """
    if not isinstance(board, Chessboard | Charuco):
        if square_m is None:
            raise CalibrationError("a chessboard given as (cols, rows) needs square_m")
        board = Chessboard(int(board[0]), int(board[1]), float(square_m))
    if len(left) != len(right):
        raise CalibrationError(f"calibrate: {len(left)} left images but {len(right)} right; "
                               "pairs must match one to one (sorted by name)")
    if not left:
        raise CalibrationError("calibrate: no image pairs")
    names = list(names) if names is not None else [f"pair {i}" for i in range(len(left))]
    size = (left[0].shape[1], left[0].shape[0])
    found: list[tuple[str, Sighting | None, Sighting | None]] = []
    rejected: list[tuple[str, str]] = []
    for name, il, ir in zip(names, left, right, strict=True):
        if (il.shape[1], il.shape[0]) != size or (ir.shape[1], ir.shape[0]) != size:
            rejected.append((name, f"image size differs from {size[0]}×{size[1]}"))
            continue
        sl, sr = find_pair(il, ir, board)
        found.append((name, sl, sr))
    return calibrate_sightings(found, board, size, ball_radius_m, force, rejected)


def _images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise CalibrationError(f"calibrate: {folder} is not a folder of images")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"calibrate: no images in {folder}")
    return files


def calibrate_folders(
    left_dir: str | Path,
    right_dir: str | Path,
    board: Board | tuple[int, int],
    square_m: float | None = None,
    progress: Callable[[str], None] | None = None,
    force: bool = False,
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
    return calibrate_images(left, right, board, square_m, names, force=force)
