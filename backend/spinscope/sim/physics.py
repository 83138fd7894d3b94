"""Ball flight for the simulator: gravity, drag, Magnus, table rebound, net, floor.

The equation of motion is METHOD.md step 12 (thesis eq. 2-1) solved for the
acceleration, with the spin decaying exponentially in flight::

    P'' = k_M ω × P' − k_D |P'| P' − (0, 0, g),      ω' = −k_ω ω

The table rebound is the rigid-ball Coulomb friction model of Nakashima, Ogawa,
Kobayashi, Kobayashi, Ishii & Shimizu, "Modeling of rebound phenomenon of a rigid
ball with friction and elastic effects", Proc. American Control Conference 2010
(eqs. 6–14, without the elastic contact-point term): the normal velocity is
reversed with restitution e; the tangential impulse slides with friction μ
unless that would overshoot rolling, the switch being at
μ(1+e)|v_z| = (2/5)|v_contact| for a thin spherical shell (I = 2/3 m r²).

This module is simulator-only: the analysis pipeline has its own flight model
and never imports it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from spinscope.rig import NET_HEIGHT_M, TABLE_LENGTH_M, TABLE_WIDTH_M

FloatArray = NDArray[np.float64]

BALL_MASS_KG = 0.0027
BALL_RADIUS_M = 0.020
AIR_DENSITY = 1.20  # kg/m³, 20 °C at sea level
G = 9.81
TABLE_HEIGHT_M = 0.76  # playing surface above the floor
NET_OVERHANG_M = 0.1525  # the net posts stand 15.25 cm outside the side lines


def drag_constant(c_d: float = 0.50, radius_m: float = BALL_RADIUS_M,
                  mass_kg: float = BALL_MASS_KG, rho: float = AIR_DENSITY) -> float:
    """k_D = ½ ρ C_D A / m in 1/m (C_D ≈ 0.5 for a 40 mm ball at 3–15 m/s)."""
    return 0.5 * rho * c_d * math.pi * radius_m**2 / mass_kg


def magnus_constant(c_m: float = 1.0, radius_m: float = BALL_RADIUS_M,
                    mass_kg: float = BALL_MASS_KG, rho: float = AIR_DENSITY) -> float:
    """k_M = ½ ρ C_M A r / m (dimensionless per rad; C_M ≈ 1, Nakashima 2010)."""
    return 0.5 * rho * c_m * math.pi * radius_m**3 / mass_kg


@dataclass(frozen=True)
class FlightParams:
    """Constants of the simulated hall. Defaults: a 40 mm, 2.7 g ball in still air."""

    k_drag: float = field(default_factory=drag_constant)  # ≈ 0.140 1/m
    k_magnus: float = field(default_factory=magnus_constant)  # ≈ 0.00559
    gravity: float = G
    restitution: float = 0.90  # table, normal direction
    friction: float = 0.22  # ball on table, Coulomb
    spin_decay_per_s: float = 0.0  # k_ω; ~0.2–1 /s measured for table-tennis balls
    radius_m: float = BALL_RADIUS_M
    # The lift of a spinning ball saturates: with spin parameter S = rω/v the
    # linear model gives C_L = C_M·S, measured lift coefficients level off near
    # 0.4–0.6. C_L = C_M·S / (1 + C_M·S / lift_max); None keeps it linear.
    lift_max: float | None = 0.6
    # The lift crisis ("Lift crisis of a spinning table tennis ball", flight
    # experiments with an official ball from a three-wheel machine): C_L is not
    # monotonic in S = rω/v, with a deep valley near S ≈ 0.5 (Re ≈ 9·10⁴) where
    # the lift nearly vanishes. C_L is multiplied by
    # 1 − depth·exp(−((S − centre)/width)²); depth 0 has no valley.
    lift_crisis_depth: float = 0.0
    lift_crisis_centre: float = 0.5
    lift_crisis_width: float = 0.15


# The lift constants a real ball may show (SpinDOE's measured arcs: median
# 0.0015, inter-quartile −0.0001 to 0.0031; the linear literature model's
# 0.0056 is the top): what :func:`draw_lift` draws from.
LIFT_RANGE = (0.0001, 0.006)


def draw_lift(rng: np.random.Generator, base: FlightParams | None = None,
              lift_range: tuple[float, float] = LIFT_RANGE) -> FlightParams:
    """``base`` with a lift drawn as a real hall's ball might have it: the
    Magnus constant uniform over ``lift_range``, and a lift-crisis valley of
    random depth (0–0.95) and centre (S = 0.4–0.6) half the time."""
    base = base or FlightParams()
    deep = rng.random() < 0.5
    return replace(base, k_magnus=float(rng.uniform(*lift_range)),
                   lift_crisis_depth=float(rng.uniform(0.0, 0.95)) if deep else 0.0,
                   lift_crisis_centre=float(rng.uniform(0.4, 0.6)))


@dataclass(frozen=True)
class Segment:
    """One free-flight arc between events.

    ``t0``/``t1`` seconds; ``omega0_rad_s`` (3,) world ω at ``t0``; ``rot0`` the
    ball's orientation at ``t0`` (body → world); ``solution`` the dense ODE output
    for state [x, y, z, vx, vy, vz].
    """

    t0: float
    t1: float
    omega0_rad_s: FloatArray
    rot0: Rotation
    solution: object
    ended_by: str  # "bounce", "net", "floor", "time"


@dataclass(frozen=True)
class Flight:
    """A simulated flight: arcs in time order and the events between them."""

    segments: list[Segment]
    params: FlightParams

    @property
    def t_end(self) -> float:
        return self.segments[-1].t1

    @property
    def bounces(self) -> list[tuple[float, FloatArray]]:
        """(time, centre position) of each table bounce."""
        out = []
        for s in self.segments:
            if s.ended_by == "bounce":
                out.append((s.t1, self._eval(s, s.t1)[:3]))
        return out

    def _segment_index(self, t: float) -> int:
        for i, s in enumerate(self.segments):
            if t <= s.t1:
                return i
        return len(self.segments) - 1

    @staticmethod
    def _eval(s: Segment, t: float) -> FloatArray:
        return np.asarray(s.solution(t), dtype=np.float64)  # type: ignore[operator]

    def _at(self, t: float) -> tuple[Segment, float]:
        """The segment of time t and t clamped into it."""
        s = self.segments[self._segment_index(t)]
        return s, min(max(t, s.t0), s.t1)

    def _turn(self, s: Segment, dt: float) -> FloatArray | None:
        """The rotation vector the ball has turned through ``dt`` into segment
        ``s`` (spin decaying), or None without spin (the orientation is then
        ``s.rot0`` itself)."""
        k = self.params.spin_decay_per_s
        w0 = s.omega0_rad_s
        rate = float(np.linalg.norm(w0))
        if rate == 0:
            return None
        angle = rate * dt if k == 0 else rate * (1 - math.exp(-k * dt)) / k
        return np.asarray(w0 / rate * angle)

    def state(self, t: float) -> tuple[FloatArray, FloatArray, FloatArray, Rotation]:
        """(position (3,), velocity (3,), ω (3,), orientation) at time t ≥ 0."""
        s, tt = self._at(t)
        y = self._eval(s, tt)
        return y[:3], y[3:], self._omega(s, tt), self._orientation(s, tt)

    def position(self, t: float) -> FloatArray:
        """The centre (3,) at time t ≥ 0: :meth:`state`'s, without the spin."""
        s, tt = self._at(t)
        return self._eval(s, tt)[:3]

    def spin(self, t: float) -> FloatArray:
        """World ω (3,) at time t ≥ 0: :meth:`state`'s, without the ODE."""
        return self._omega(*self._at(t))

    def _omega(self, s: Segment, tt: float) -> FloatArray:
        return s.omega0_rad_s * math.exp(-self.params.spin_decay_per_s * (tt - s.t0))

    def _orientation(self, s: Segment, tt: float) -> Rotation:
        turn = self._turn(s, tt - s.t0)
        return s.rot0 if turn is None else Rotation.from_rotvec(turn) * s.rot0

    def poses(self, ts: FloatArray) -> tuple[FloatArray, Rotation]:
        """Centres (n,3) and orientations (n rotations) at times ``ts`` ≥ 0, as
        :meth:`state` gives them one by one, the rotations made in one call
        (each of ``state``'s took 0.2 ms, three quarters of it)."""
        at = [self._at(float(t)) for t in np.asarray(ts, dtype=float).reshape(-1)]
        pos = np.array([self._eval(s, tt)[:3] for s, tt in at]).reshape(-1, 3)
        turns = [self._turn(s, tt - s.t0) for s, tt in at]
        if not at:
            return pos, Rotation.identity(0)
        if any(v is None for v in turns):  # no spin: rot0 itself there, one by one
            return pos, Rotation.concatenate([self._orientation(s, tt) for s, tt in at])
        return pos, Rotation.from_rotvec(np.array(turns)) * Rotation.concatenate(
            [s.rot0 for s, _tt in at])

    def segment_at(self, t: float) -> int:
        return self._segment_index(t)


def acceleration(v: FloatArray, omega: FloatArray, p: FlightParams) -> FloatArray:
    """P'' of METHOD.md step 12 for velocity v (3,) and spin ω (3,), with the
    lift saturating at high spin parameter (see ``FlightParams.lift_max``)."""
    speed = float(np.linalg.norm(v))
    k_m = p.k_magnus
    if p.lift_max is not None and speed > 0:
        c_m = 2.0 * k_m * BALL_MASS_KG / (AIR_DENSITY * math.pi * p.radius_m**3)
        s_lift = c_m * p.radius_m * float(np.linalg.norm(omega)) / speed
        k_m = k_m / (1.0 + s_lift / p.lift_max)
    if p.lift_crisis_depth > 0 and speed > 0:
        sp = p.radius_m * float(np.linalg.norm(omega)) / speed
        k_m *= 1.0 - p.lift_crisis_depth * math.exp(
            -(((sp - p.lift_crisis_centre) / p.lift_crisis_width) ** 2))
    # ω × v written out: the same products and differences as np.cross, whose
    # general-purpose set-up cost most of a flight's integration (the machine's
    # elevation search integrates ~50 flights per serve).
    w0, w1, w2 = float(omega[0]), float(omega[1]), float(omega[2])
    v0, v1, v2 = float(v[0]), float(v[1]), float(v[2])
    cross = np.array([w1 * v2 - w2 * v1, w2 * v0 - w0 * v2, w0 * v1 - w1 * v0])
    return k_m * cross - p.k_drag * speed * v - np.array([0.0, 0.0, p.gravity])


def rebound(v: FloatArray, omega: FloatArray, p: FlightParams) -> tuple[FloatArray, FloatArray]:
    """Velocity and spin just after a table contact (Nakashima et al. 2010).

    ``v`` (3,) with v_z < 0 and ``omega`` (3,) just before contact; the table
    normal is +z, the contact point is at −r ẑ from the centre.
    """
    r = p.radius_m
    e, mu = p.restitution, p.friction
    n = np.array([0.0, 0.0, 1.0])
    r_c = -r * n
    u = v + np.cross(omega, r_c)  # contact-point velocity
    u[2] = 0.0
    speed_t = float(np.linalg.norm(u))
    vz = float(v[2])
    # Tangential impulse per unit mass that would stop the contact point: −(2/5) u.
    j_roll = -0.4 * u
    j_slide = -mu * (1 + e) * abs(vz) * (u / speed_t) if speed_t > 1e-12 else np.zeros(3)
    j = j_slide if np.linalg.norm(j_slide) < np.linalg.norm(j_roll) else j_roll
    v_new = v + j
    v_new[2] = -e * vz
    # I Δω = r_c × J, I = 2/3 m r²
    omega_new = omega + np.cross(r_c, j) / (2.0 / 3.0 * r * r)
    return v_new, omega_new


def _over_table(x: float, y: float) -> bool:
    return 0.0 <= x <= TABLE_LENGTH_M and 0.0 <= y <= TABLE_WIDTH_M


def simulate_flight(
    p0: ArrayLike,
    v0: ArrayLike,
    omega0: ArrayLike,
    params: FlightParams,
    rot0: Rotation | None = None,
    t_max: float = 3.0,
    max_bounces: int = 3,
) -> Flight:
    """Integrate a flight from launch until it reaches the floor (or ``t_max``).

    Uses DOP853 (rtol 1e-10) with events for the table surface (only over the
    table), the net plane and the floor; at a table event the state is updated by
    :func:`rebound`, at the net the ball loses its forward speed and drops.
    """
    state = np.concatenate([np.asarray(p0, float), np.asarray(v0, float)])
    omega = np.asarray(omega0, float).copy()
    rot = rot0 if rot0 is not None else Rotation.identity()
    r = params.radius_m
    t = 0.0
    segments: list[Segment] = []
    bounces = 0
    net_done = False  # after a net ball, the ball drops and the net no longer counts

    while t < t_max:
        t_start = t
        w_start = omega.copy()
        k = params.spin_decay_per_s

        def rhs(tt: float, y: FloatArray, t_start: float = t_start,
                w_start: FloatArray = w_start, k: float = k) -> FloatArray:
            w = w_start * math.exp(-k * (tt - t_start))
            return np.concatenate([y[3:], acceleration(y[3:], w, params)])

        def ev_table(tt: float, y: FloatArray) -> float:
            # Only a falling ball over the table, near its surface, can touch it
            # (not one passing under the table's edge).
            if not _over_table(y[0], y[1]) or y[5] > 0 or y[2] < -0.03:
                return 1.0
            return float(y[2] - r)

        def ev_net(tt: float, y: FloatArray, net_done: bool = net_done) -> float:
            return 1.0 if net_done else float(y[0] - TABLE_LENGTH_M / 2)

        def ev_floor(tt: float, y: FloatArray) -> float:
            return float(y[2] - r + TABLE_HEIGHT_M)

        ev_table.terminal = True  # type: ignore[attr-defined]
        ev_table.direction = -1  # type: ignore[attr-defined]
        ev_net.terminal = False  # type: ignore[attr-defined]
        ev_floor.terminal = True  # type: ignore[attr-defined]
        ev_floor.direction = -1  # type: ignore[attr-defined]

        sol = solve_ivp(rhs, (t, t_max), state, method="DOP853", rtol=1e-10, atol=1e-12,
                        dense_output=True, events=[ev_table, ev_net, ev_floor],
                        max_step=0.005)  # short steps so no event is stepped over
        t_end = float(sol.t[-1])
        ended = "time"
        # Net crossing below the tape, between the posts: a net ball.
        net_hit = None
        for tn, yn in zip(sol.t_events[1], sol.y_events[1], strict=True):
            if tn <= t_start + 1e-9:
                continue
            in_span = -NET_OVERHANG_M <= yn[1] <= TABLE_WIDTH_M + NET_OVERHANG_M
            if in_span and yn[2] - r < NET_HEIGHT_M and yn[2] + r > 0:
                net_hit = (float(tn), yn)
                break
        if net_hit is not None and (not sol.t_events[0].size or net_hit[0] < sol.t_events[0][0]):
            t_end = net_hit[0]
            ended = "net"
            y_end = np.asarray(net_hit[1], float)
        elif sol.t_events[0].size:
            ended, y_end = "bounce", np.asarray(sol.y_events[0][0], float)
        elif sol.t_events[2].size:
            ended, y_end = "floor", np.asarray(sol.y_events[2][0], float)
        else:
            y_end = sol.y[:, -1]
        segments.append(Segment(t_start, t_end, w_start, rot, sol.sol, ended))
        # Orientation at the end of this arc.
        rate = float(np.linalg.norm(w_start))
        dt = t_end - t_start
        if rate > 0:
            ang = rate * dt if k == 0 else rate * (1 - math.exp(-k * dt)) / k
            rot = Rotation.from_rotvec(w_start / rate * ang) * rot
        omega = w_start * math.exp(-k * dt)
        t = t_end
        if ended == "bounce":
            bounces += 1
            v_new, omega = rebound(y_end[3:], omega, params)
            state = np.concatenate([y_end[:3], v_new])
            state[2] = r + 1e-9
            if bounces > max_bounces:
                break
        elif ended == "net":
            net_done = True
            v = y_end[3:]
            state = np.concatenate([y_end[:3], np.array([-0.1 * v[0], 0.3 * v[1], min(v[2], 0)])])
            state[0] += 1e-4 * np.sign(state[3] or -1.0)
        else:
            break
    return Flight(segments, params)
