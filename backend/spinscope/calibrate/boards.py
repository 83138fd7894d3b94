"""Calibration boards: what they look like, how to find them, one corner numbering.

Two kinds of board:

- :class:`Chessboard`: ``cols × rows`` inner corners. A chessboard's corners
  carry no identity, and OpenCV's two detectors (``findChessboardCornersSB``
  and the classic ``findChessboardCorners``) number them from different board
  corners on the same image. So both views of a pair always go through the
  same detector, and every sighting is renumbered to one convention
  (:func:`canonical_order`): corner 0 where the board's first axis points
  right-ish and its second down-ish in the image, with the image's handedness.
  Two views whose rolls differ by more than 90° (a camera mounted upside down)
  still disagree after that; the stereo step resolves it from the board poses
  (``stereo.agree_on_order``).
- :class:`Charuco`: a chessboard with ArUco markers in its white squares;
  every corner has an id, so a partly seen board still counts and the order
  cannot be mixed up.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: a ChArUco pair needs at least this many corners seen in both views
MIN_CHARUCO_CORNERS = 8


class CalibrationError(ValueError):
    """Calibration could not be done; the message says why and what to change."""


@dataclass(frozen=True)
class Chessboard:
    """A plain chessboard: ``cols × rows`` inner corners, squares ``square_m`` wide."""

    cols: int
    rows: int
    square_m: float

    def __post_init__(self) -> None:
        if self.cols < 3 or self.rows < 3:
            raise CalibrationError(f"a chessboard needs at least 3x3 inner corners, got "
                                   f"{self.cols}x{self.rows}")
        if not self.square_m > 0:
            raise CalibrationError(f"the square size must be positive, got {self.square_m} m")

    @property
    def count(self) -> int:
        return self.cols * self.rows

    def object_points(self) -> NDArray[np.float32]:
        """Corner positions (count, 3) on the board plane, metres; id i = row·cols + col."""
        grid = np.zeros((self.count, 3), np.float32)
        grid[:, :2] = np.mgrid[0:self.cols, 0:self.rows].T.reshape(-1, 2) * self.square_m
        return grid

    def describe(self) -> str:
        return f"{self.cols}x{self.rows} chessboard, {self.square_m * 1000:g} mm squares"


@dataclass(frozen=True)
class Charuco:
    """A ChArUco board of ``cols × rows`` squares (so (cols−1)·(rows−1) inner corners)."""

    cols: int
    rows: int
    square_m: float
    marker_m: float
    dictionary: str  # an OpenCV name such as "DICT_4X4_50"

    def __post_init__(self) -> None:
        if self.cols < 3 or self.rows < 3:
            raise CalibrationError(f"a ChArUco board needs at least 3x3 squares, got "
                                   f"{self.cols}x{self.rows}")
        if not 0 < self.marker_m < self.square_m:
            raise CalibrationError(
                f"a ChArUco marker ({self.marker_m * 1000:g} mm) must be smaller than its "
                f"square ({self.square_m * 1000:g} mm)")
        if not hasattr(cv2.aruco, self.dictionary):
            known = ", ".join(sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_")
                                     and n.upper() == n)[:8])
            raise CalibrationError(f"unknown ArUco dictionary {self.dictionary!r}; use one of "
                                   f"OpenCV's names, e.g. {known}, …")
        n_markers = (self.cols * self.rows) // 2
        size = int(re.sub(r".*_", "", self.dictionary)) if re.search(r"_\d+$",
                                                                     self.dictionary) else None
        if size is not None and size < n_markers:
            raise CalibrationError(f"a {self.cols}x{self.rows} ChArUco board has {n_markers} "
                                   f"markers but {self.dictionary} only {size}")

    @property
    def count(self) -> int:
        return (self.cols - 1) * (self.rows - 1)

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_m, self.marker_m, dic)

    def object_points(self) -> NDArray[np.float32]:
        return np.asarray(self.cv_board().getChessboardCorners(), np.float32).reshape(-1, 3)

    def describe(self) -> str:
        return (f"{self.cols}x{self.rows} ChArUco board ({self.dictionary}), "
                f"{self.square_m * 1000:g} mm squares, {self.marker_m * 1000:g} mm markers")


Board = Chessboard | Charuco


@dataclass(frozen=True)
class Sighting:
    """Board corners found in one image: their ids and raw pixel positions (n, 2)."""

    ids: IntArray
    px: FloatArray
    detector: str  # "sb", "classic" or "charuco"


def parse_board(text: str, square_mm: float | None = None) -> Board:
    """``9x6`` (inner corners; needs ``square_mm``) or
    ``charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT`` (squares, e.g.
    ``charuco:7x5:40:30:DICT_4X4_50``)."""
    t = text.strip().replace("×", "x")
    if t.lower().startswith("charuco:"):
        parts = t.split(":")
        if len(parts) != 5:
            raise CalibrationError(f"--board {text!r}: a ChArUco board is "
                                   "charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT, e.g. "
                                   "charuco:7x5:40:30:DICT_4X4_50")
        cols, rows = _grid(parts[1], text)
        try:
            sq, mk = float(parts[2]), float(parts[3])
        except ValueError as exc:
            raise CalibrationError(f"--board {text!r}: the square and marker sizes must be "
                                   "numbers of millimetres") from exc
        name = parts[4].upper()
        name = name if name.startswith("DICT_") else "DICT_" + name
        return Charuco(cols, rows, sq / 1000.0, mk / 1000.0, name)
    cols, rows = _grid(t, text)
    if square_mm is None:
        raise CalibrationError("a chessboard needs its square size: --square-mm")
    if not square_mm > 0:
        raise CalibrationError(f"--square-mm must be positive, got {square_mm}")
    return Chessboard(cols, rows, square_mm / 1000.0)


def _grid(part: str, text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in part.lower().split("x"))
    except ValueError as exc:
        raise CalibrationError(f"--board must look like 9x6 (inner corners) or "
                               f"charuco:7x5:40:30:DICT_4X4_50, got {text!r}") from exc
    if cols < 3 or rows < 3:
        raise CalibrationError(f"--board needs at least 3x3, got {text!r}")
    return cols, rows


# ---------------------------------------------------------------------------
# Finding a board


def _grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    return image if image.ndim == 2 else np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY))


def find_chessboard(image: NDArray[np.uint8], board: Chessboard,
                    detector: str) -> Sighting | None:
    """The board's corners by one detector ("sb" or "classic"), canonically numbered."""
    grey = _grey(image)
    size = (board.cols, board.rows)
    if detector == "sb":
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        ok, corners = cv2.findChessboardCornersSB(grey, size, flags=flags)
    elif detector == "classic":
        ok, corners = cv2.findChessboardCorners(
            grey, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if ok:
            # The search window scales with the board's size in the image: a
            # fixed 11×11 reaches over a neighbouring corner on small boards.
            px = corners.reshape(-1, 2)
            pitch = float(np.median(np.linalg.norm(np.diff(
                px.reshape(board.rows, board.cols, 2), axis=1), axis=-1)))
            win = int(np.clip(pitch * 0.4, 2, 11))
            corners = cv2.cornerSubPix(grey, corners, (win, win), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER,
                                        50, 1e-4))
    else:
        raise ValueError(f"unknown chessboard detector {detector!r}")
    if not ok:
        return None
    px = np.asarray(corners, np.float64).reshape(-1, 2)
    return Sighting(np.arange(board.count), canonical_order(px, board), detector)


def find_charuco(image: NDArray[np.uint8], board: Charuco) -> Sighting | None:
    """The ChArUco corners seen (any number ≥ 4), with their ids."""
    det = cv2.aruco.CharucoDetector(board.cv_board())
    corners, ids, _mc, _mi = det.detectBoard(_grey(image))
    if ids is None or len(ids) < 4:
        return None
    order = np.argsort(ids.ravel())
    return Sighting(ids.ravel()[order].astype(np.int64),
                    np.asarray(corners, np.float64).reshape(-1, 2)[order], "charuco")


def grid_symmetries(board: Chessboard) -> list[tuple[str, IntArray]]:
    """The renumberings that map the corner grid onto itself without mirroring it.

    Each is (name, perm) with ``new_px = px[perm]``: the identity, the half
    turn and, for a square grid, the two quarter turns.
    """
    c, r = board.cols, board.rows
    idx = np.arange(board.count).reshape(r, c)
    out: list[tuple[str, IntArray]] = [("as found", idx.ravel()),
                                       ("turned 180°", idx[::-1, ::-1].ravel())]
    if c == r:
        out += [("turned 90°", np.rot90(idx, 1).ravel()),
                ("turned 270°", np.rot90(idx, -1).ravel())]
    return out


def canonical_order(px: FloatArray, board: Chessboard) -> FloatArray:
    """Renumber a chessboard's corners (row by row, (count, 2)) to one convention.

    Of the grid's renumberings (all eight for a square grid, four otherwise),
    keep those whose (column, row) axes have the image's handedness, and of
    those the one whose column axis points closest to image-right.
    """
    c, r = board.cols, board.rows
    g = px.reshape(r, c, 2)
    candidates = [g, g[::-1, ::-1], g[:, ::-1], g[::-1, :]]
    if c == r:
        candidates += [np.transpose(x, (1, 0, 2)) for x in candidates]
    best, best_score = g, -np.inf
    for cand in candidates:
        du = np.mean(cand[:, 1:] - cand[:, :-1], axis=(0, 1))  # along a row: next column
        dv = np.mean(cand[1:, :] - cand[:-1, :], axis=(0, 1))  # next row
        if du[0] * dv[1] - du[1] * dv[0] <= 0:  # mirrored against the image (v points down)
            continue
        score = du[0] / (np.linalg.norm(du) + 1e-12)
        if score > best_score + 1e-9:
            best, best_score = cand, score
    return np.ascontiguousarray(best.reshape(-1, 2))


def find_pair(left: NDArray[np.uint8], right: NDArray[np.uint8], board: Board
              ) -> tuple[Sighting | None, Sighting | None]:
    """The board in both views of a pair, both by the same detector.

    A chessboard is tried with the sector-based detector first, then (both
    views again) with the classic one; never one of each.
    """
    if isinstance(board, Charuco):
        return find_charuco(left, board), find_charuco(right, board)
    sl = find_chessboard(left, board, "sb")
    sr = find_chessboard(right, board, "sb")
    if sl is not None and sr is not None:
        return sl, sr
    cl = find_chessboard(left, board, "classic")
    cr = find_chessboard(right, board, "classic")
    if cl is not None and cr is not None:
        return cl, cr
    return sl or cl, sr or cr
