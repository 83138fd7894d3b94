"""A two-wheel serve machine (the thesis's OK-787) for the simulator.

Wheel levels 0.0–9.9 are relative settings, not speeds. Each wheel's surface
speed is a monotone, piecewise-linear function of its level (a motor response
table); the ball leaves the wheels with a spin proportional to the difference of
the surface speeds and a speed that grows with their sum. The two response
tables are fitted (non-negative least squares on monotone increments) to the
thesis's measured pre-bounce spin of 30 settings (``data/thesis_serves.csv``),
which is how a real machine's unknown response is characterised. The spin axis is
horizontal and perpendicular to the launch direction for a 0° head and rolled
about the launch direction by the head angle for side-spin serves.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import brentq, nnls
from scipy.spatial.transform import Rotation

from spinscope.machine import (  # the real machine's limits and data
    SettingsError,
    thesis_rows,
    validate_settings,
)
from spinscope.rig import TABLE_LENGTH_M, TABLE_WIDTH_M

from .physics import Flight, FlightParams, simulate_flight

FloatArray = NDArray[np.float64]
KNOTS = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 9.9])
MACHINE_HEAD_WORLD = np.array([TABLE_LENGTH_M + 0.10, TABLE_WIDTH_M / 2, 0.40])


def _ramp_basis(level: float | FloatArray) -> FloatArray:
    """Clipped ramps over KNOTS: monotone piecewise-linear functions, (…, len-1)."""
    lv = np.asarray(level, dtype=float)[..., None]
    return np.clip(lv - KNOTS[:-1], 0.0, np.diff(KNOTS))


@dataclass(frozen=True)
class WheelModel:
    """Surface-speed tables of both wheels, in the units of spin (rps)."""

    top_slopes: FloatArray
    bottom_slopes: FloatArray
    top_offset: float

    def wheel_top(self, level: float) -> float:
        return float(self.top_offset + _ramp_basis(level) @ self.top_slopes)

    def wheel_bottom(self, level: float) -> float:
        return float(_ramp_basis(level) @ self.bottom_slopes)

    def spin_rps(self, top: float, bottom: float) -> float:
        """Signed spin: + topspin, − backspin."""
        return self.wheel_top(top) - self.wheel_bottom(bottom)

    def speed_mps(self, top: float, bottom: float) -> float:
        """Launch speed: 4.5 m/s plus a share of the mean wheel speed, at most 14 m/s."""
        mean = 0.5 * (self.wheel_top(top) + 1.0 * self.wheel_bottom(bottom))
        return float(min(4.5 + 0.11 * mean, 14.0))


@cache
def wheel_model() -> WheelModel:
    """Fit the two wheel response tables to the thesis's pre-bounce spin."""
    rows = thesis_rows()
    A, b, w = [], [], []
    for r in rows:
        top, bottom, rps = float(r["top"]), float(r["bottom"]), float(r["pre_rps"])  # type: ignore[arg-type]
        sign = 1.0 if top >= bottom else -1.0
        A.append(np.concatenate([[1.0], _ramp_basis(top), -_ramp_basis(bottom)]))
        b.append(sign * rps)
        w.append(1.0 / max(rps, 4.0))  # relative error
    Am = np.asarray(A) * np.asarray(w)[:, None]
    bm = np.asarray(b) * np.asarray(w)
    # A little smoothing between neighbouring slopes keeps the tables plausible.
    n = len(KNOTS) - 1
    reg = []
    for off in (1, 1 + n):
        for i in range(n - 1):
            row = np.zeros(1 + 2 * n)
            row[off + i], row[off + i + 1] = 0.004, -0.004
            reg.append(row)
    coef, _ = nnls(np.vstack([Am, reg]), np.concatenate([bm, np.zeros(len(reg))]))
    return WheelModel(top_slopes=coef[1:1 + n], bottom_slopes=coef[1 + n:], top_offset=coef[0])


def spin_axis_world(direction_world: FloatArray, angle_deg: float) -> FloatArray:
    """Unit topspin axis for a launch direction and head angle (right-hand rule).

    Topspin about ẑ × d (the top of the ball moves forward), rolled about d by the
    head angle; a positive angle tilts a topspin axis upwards.
    """
    d = direction_world / np.linalg.norm(direction_world)
    horiz = np.array([d[0], d[1], 0.0])
    a0 = np.cross([0.0, 0.0, 1.0], horiz)
    a0 /= np.linalg.norm(a0)
    roll = Rotation.from_rotvec(d * math.radians(angle_deg))
    return np.asarray(roll.apply(a0), dtype=float)


@dataclass(frozen=True)
class Launch:
    """Launch state: position (3,), velocity (3,) m/s, spin ω (3,) rad/s, world frame."""

    position: FloatArray
    velocity: FloatArray
    omega_rad_s: FloatArray
    elevation_deg: float
    target_bounce_x: float | None


def launch(
    top: float,
    bottom: float,
    angle_deg: float,
    params: FlightParams,
    direction_deg: float = 0.0,
    bounce_x: float = 0.6,
    rng: np.random.Generator | None = None,
    spin_scale: float = 1.0,
) -> Launch:
    """Launch state for wheel levels, aimed so the ball bounces at ``bounce_x``.

    The head elevation is solved (a coach sets it by hand until the ball lands
    on the far side). ``bounce_x`` beyond the near end (< 0) gives a serve that
    misses the table. ``rng`` adds the machine's shot-to-shot scatter (±1 %
    speed, ±2 % spin, ±0.3° direction). ``spin_scale`` multiplies the spin rate
    (for benchmark serves beyond the thesis's range).
    """
    validate_settings(top, bottom, angle_deg)
    wm = wheel_model()
    spin = wm.spin_rps(top, bottom) * spin_scale
    speed = wm.speed_mps(top, bottom)
    yaw = math.radians(180.0 + direction_deg)
    if rng is not None:
        spin *= 1 + 0.02 * rng.standard_normal()
        speed *= 1 + 0.01 * rng.standard_normal()
        yaw += math.radians(0.3) * rng.standard_normal()
    pos = MACHINE_HEAD_WORLD.copy()
    elev = None
    # Heavy backspin floats: if no elevation lands the ball, serve slower
    # (as a coach turns the speed down), down to 55 %.
    for slow in (1.0, 0.85, 0.7, 0.55):
        elev, bounce_at = _solve_elevation(pos, speed * slow, yaw, spin, angle_deg, params,
                                           bounce_x)
        if elev is not None:
            speed *= slow
            bounce_x = bounce_at
            break
    if elev is None:
        raise SettingsError(
            f"top={top}, bottom={bottom}: no head elevation lands the ball at x={bounce_x} m"
        )
    e = math.radians(elev)
    d = np.array([math.cos(e) * math.cos(yaw), math.cos(e) * math.sin(yaw), math.sin(e)])
    omega = 2 * math.pi * spin * spin_axis_world(d, angle_deg)
    return Launch(pos, speed * d, omega, float(elev), bounce_x)


def _solve_elevation(pos: FloatArray, speed: float, yaw: float, spin: float, angle_deg: float,
                     params: FlightParams, bounce_x: float) -> tuple[float | None, float]:
    """Head elevation (deg) that lands the ball at ``bounce_x`` (or nearby), or None."""

    def flight_for(elev_deg: float) -> Flight:
        e = math.radians(elev_deg)
        d = np.array([math.cos(e) * math.cos(yaw), math.cos(e) * math.sin(yaw), math.sin(e)])
        omega = 2 * math.pi * spin * spin_axis_world(d, angle_deg)
        return simulate_flight(pos, speed * d, omega, params, t_max=1.6, max_bounces=0)

    def first_contact_x(elev_deg: float) -> float:
        fl = flight_for(elev_deg)
        b = fl.bounces
        if b:
            return float(b[0][1][0])
        if fl.segments[0].ended_by == "net":
            return TABLE_LENGTH_M / 2  # into the net: just short of the receiver's half
        return -1.0  # long: past the near end

    grid = np.linspace(-25.0, 45.0, 47)
    xs: dict[int, float] = {}

    def pairs() -> Iterator[tuple[float, float, float, float]]:
        # Neighbouring grid elevations and where they land, flown only as the
        # scan reaches them: the first crossing is usually below the grid's
        # middle, and each flight costs ~0.1 s.
        for i in range(len(grid) - 1):
            for j in (i, i + 1):
                if j not in xs:
                    xs[j] = first_contact_x(float(grid[j]))
            yield float(grid[i]), float(grid[i + 1]), xs[i], xs[i + 1]

    if bounce_x < 0:
        # A long serve: the lowest elevation that clears the whole table, plus 1°.
        for g0, g1, x0, x1 in pairs():
            if 0 <= x0 < TABLE_LENGTH_M and x1 < 0:
                g_edge = brentq(lambda g: first_contact_x(g) + 0.5, g0, g1, xtol=1e-3)
                return g_edge + 1.0, bounce_x
        return None, bounce_x
    # The wanted landing spot first, then the nearest ones a coach would accept.
    for target in sorted(np.arange(0.25, 1.30, 0.05), key=lambda x: abs(x - bounce_x)):
        for g0, g1, x0, x1 in pairs():
            if (x0 - target) * (x1 - target) <= 0 and x0 != x1:
                g = brentq(lambda g, tx=target: first_contact_x(g) - tx, g0, g1, xtol=1e-4)
                if abs(first_contact_x(g) - target) < 0.01:  # not a jump (net, long)
                    return float(g), float(target)
    return None, bounce_x
