"""Setting up a rig: stereo calibration from boards, and what it is worth.

``calibrate_folders`` / ``calibrate_images`` find the board in every
left/right pair, calibrate each camera, then the pair, check the result
against itself and return a :class:`CalibrationReport` whose rig's world frame
is the left camera until the table corners are set (``spinscope corners``).
"""

from .boards import (
    Board,
    CalibrationError,
    Charuco,
    Chessboard,
    Sighting,
    canonical_order,
    find_charuco,
    find_chessboard,
    find_pair,
    parse_board,
)
from .coverage import Coverage, coverage
from .stereo import (
    MAX_RMS_PX,
    MIN_PAIRS,
    CalibrationReport,
    PairError,
    calibrate_folders,
    calibrate_images,
    calibrate_sightings,
    epipolar_errors_px,
)

__all__ = [
    "MAX_RMS_PX", "MIN_PAIRS", "Board", "CalibrationError", "CalibrationReport", "Charuco",
    "Chessboard", "Coverage", "PairError", "Sighting", "calibrate_folders", "calibrate_images",
    "calibrate_sightings", "canonical_order", "coverage", "epipolar_errors_px", "find_charuco",
    "find_chessboard", "find_pair", "parse_board",
]
