"""The serve machine's contract: wheel-level limits and the thesis's measurements.

The thesis's OK-787 two-wheel machine takes a top and a bottom wheel level
0.0–9.9 and a head angle within ±45°; not every pair is allowed (thesis table
3-5). The service validates every capture request against these, the
simulator serves with them, and the calibration curves are seeded from the 30
settings the thesis measured (``data/thesis_serves.csv``).
"""

from __future__ import annotations

import csv
import math
from importlib import resources

LEVEL_MIN, LEVEL_MAX = 0.0, 9.9
ANGLE_MAX_DEG = 45.0
# Thesis table 3-5: (top max, bottom max) per kind of serve.
LEVEL_LIMITS = {"topspin": (9.9, 4.0), "no-spin": (5.0, 3.5), "backspin": (4.0, 9.9)}


class SettingsError(ValueError):
    """Wheel levels or angle outside what the machine can do; ``field`` names it."""

    def __init__(self, message: str, field: str = "top"):
        super().__init__(message)
        self.field = field


def validate_settings(top: float, bottom: float, angle_deg: float) -> None:
    """Raise :class:`SettingsError` unless the machine accepts these settings.

    Levels must be 0.0–9.9 and fit the limits of at least one kind of serve
    (thesis table 3-5); the head angle must be within ±45°.
    """
    for name, val in (("top", top), ("bottom", bottom)):
        if not (math.isfinite(val) and LEVEL_MIN <= val <= LEVEL_MAX):
            raise SettingsError(f"{name}: wheel level must be 0.0–9.9, got {val}", name)
    if not (math.isfinite(angle_deg) and -ANGLE_MAX_DEG <= angle_deg <= ANGLE_MAX_DEG):
        raise SettingsError(f"angle_deg: head angle must be within ±45°, got {angle_deg}",
                            "angle_deg")
    if not any(top <= tmax and bottom <= bmax for tmax, bmax in LEVEL_LIMITS.values()):
        limits = "; ".join(f"{k}: top ≤ {t}, bottom ≤ {b}" for k, (t, b) in LEVEL_LIMITS.items())
        raise SettingsError(
            f"top={top}, bottom={bottom}: the machine does not allow this combination "
            f"({limits})", "bottom")


def allowed(top: float, bottom: float) -> bool:
    return any(top <= tmax + 1e-9 and bottom <= bmax + 1e-9
               for tmax, bmax in LEVEL_LIMITS.values()) and \
        LEVEL_MIN <= top <= LEVEL_MAX and LEVEL_MIN <= bottom <= LEVEL_MAX


def thesis_rows() -> list[dict[str, float | None]]:
    """The thesis's 30 measured settings (data/thesis_serves.csv) as dicts."""
    text = resources.files("spinscope").joinpath("data/thesis_serves.csv").read_text()
    rows = []
    for r in csv.DictReader(text.splitlines()):
        rows.append({k: (float(v) if v not in ("", None) else None) for k, v in r.items()})
    return rows
