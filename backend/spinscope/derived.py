"""What a coach reads off a spin vector, computed in one place.

Given the signed spin vector ω (world frame, rad/s or rps) and the flight
direction v̂ of the segment, the spin splits into three components along
orthogonal unit axes:

* topspin axis  t̂ = normalise(ẑ × v̂): horizontal, across the flight. ω·t̂ > 0
  is topspin (the top of the ball turns forward), < 0 backspin.
* side axis     ŝ = v̂ × t̂: "up" for a level flight. ω·ŝ > 0 is sidespin that
  curves the ball to the left as seen from behind the server (its Magnus
  force ω × v points along +t̂, the server's left), < 0 curves it right.
* gyro axis     v̂: spin about the flight direction (a "drill"; no Magnus).

The clock-face tilt is the direction of the spin axis projected onto the
plane across the flight, as seen from behind the server, measured clockwise
from 12 o'clock: pure topspin reads 9:00, pure backspin 3:00, pure left-curving
sidespin 12:00. The spin type is the component holding at least 70 % of
|ω|² (topspin / backspin / sidespin), "mixed" otherwise and "none" below
1 rps. ω·r/v is the spin ratio (surface speed over ball speed).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

DOMINANT_SHARE = 0.7
NO_SPIN_RPS = 1.0


@dataclass(frozen=True)
class SpinBreakdown:
    spin_type: str  # topspin | backspin | sidespin | mixed | none
    rps: float
    rpm: float
    topspin_rps: float  # + topspin, − backspin
    sidespin_rps: float  # + curves left (seen from behind the server), − right
    gyro_rps: float  # + right-handed about the flight direction
    clock: str  # "9:00"
    clock_deg: float  # 0–360, clockwise from 12 o'clock
    spin_ratio: float | None  # ω·r / v

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def flight_axes(direction: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t̂, ŝ, v̂) for a flight direction; raises ValueError for a vertical one."""
    v = np.asarray(direction, float)
    n = float(np.linalg.norm(v))
    if not math.isfinite(n) or n == 0:
        raise ValueError("flight direction must be a non-zero vector")
    v = v / n
    t = np.cross([0.0, 0.0, 1.0], v)
    if np.linalg.norm(t) < 1e-6:
        raise ValueError("flight direction is vertical: topspin and sidespin are undefined")
    t /= np.linalg.norm(t)
    s = np.cross(v, t)
    return t, s, v


def clock_face(deg: float) -> str:
    minutes = round((deg % 360.0) / 360.0 * 12 * 60) % (12 * 60)
    h, m = divmod(minutes, 60)
    return f"{h or 12}:{m:02d}"


def breakdown(omega_rps: ArrayLike, direction: ArrayLike, speed_mps: float | None = None,
              radius_m: float = 0.020) -> SpinBreakdown:
    """Split a spin vector (in rps, world frame) about a flight direction."""
    w = np.asarray(omega_rps, float)
    t, s, v = flight_axes(direction)
    top, side, gyro = float(w @ t), float(w @ s), float(w @ v)
    rps = float(np.linalg.norm(w))
    # Seen from behind the server: right = −t̂ (t̂ points left), up = ŝ.
    clock_deg = math.degrees(math.atan2(-top, side)) % 360.0 if rps > 0 else 0.0
    if rps < NO_SPIN_RPS:
        kind = "none"
    elif top**2 >= DOMINANT_SHARE * rps**2:
        kind = "topspin" if top > 0 else "backspin"
    elif side**2 >= DOMINANT_SHARE * rps**2:
        kind = "sidespin"
    else:
        kind = "mixed"
    ratio = None
    if speed_mps is not None and speed_mps > 0:
        ratio = 2 * math.pi * rps * radius_m / speed_mps
    return SpinBreakdown(kind, rps, 60.0 * rps, top, side, gyro, clock_face(clock_deg),
                         clock_deg, ratio)
