"""How much of each image the calibration boards covered, and where they did not.

Lens distortion is a polynomial fitted to the corners: it is known where the
boards have been and extrapolated elsewhere, and the ball flies through the
whole image. The report names the regions (of a 3 × 3 split) that no board
reached.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: a region counts as covered when boards reached this share of it
REGION_COVERED = 0.25
#: the whole image counts as well covered at this share
GOOD_SHARE = 0.6

_ROWS = ("top", "middle", "bottom")
_COLS = ("left", "centre", "right")


def _region_name(r: int, c: int) -> str:
    if r == 1 and c == 1:
        return "centre"
    if r == 1:
        return f"{_COLS[c]} edge"
    if c == 1:
        return f"{_ROWS[r]} edge"
    return f"{_ROWS[r]}-{_COLS[c]} corner"


@dataclass(frozen=True)
class Coverage:
    """Share of the image inside some board's outline, and the regions none reached."""

    share: float
    regions: list[list[float]]  # 3×3 shares, rows top to bottom
    missing: list[str]

    def to_dict(self) -> dict[str, Any]:
        return {"share": round(self.share, 4),
                "regions": [[round(v, 3) for v in row] for row in self.regions],
                "missing": list(self.missing)}


def coverage(boards_px: Sequence[FloatArray], size: tuple[int, int],
             scale: int = 4) -> Coverage:
    """Coverage of an image (``size`` = (width, height)) by the boards' convex hulls."""
    W, H = size
    w, h = max(1, W // scale), max(1, H // scale)
    mask = np.zeros((h, w), np.uint8)
    for px in boards_px:
        pts = np.asarray(px, float).reshape(-1, 2) / scale
        if len(pts) >= 3:
            hull = cv2.convexHull(pts.astype(np.float32)).astype(np.int32)
            cv2.fillConvexPoly(mask, hull, 1)
    share = float(mask.mean())
    regions: list[list[float]] = []
    missing: list[str] = []
    for r in range(3):
        row = []
        for c in range(3):
            cell = mask[r * h // 3:(r + 1) * h // 3, c * w // 3:(c + 1) * w // 3]
            v = float(cell.mean()) if cell.size else 0.0
            row.append(v)
            if v < REGION_COVERED:
                missing.append(_region_name(r, c))
        regions.append(row)
    return Coverage(share, regions, missing)
