"""Trajectory clean-up: KNN outliers, bounce, UKF + RTS smoothing (METHOD.md 8–9).

The bounce is found before smoothing so each arc is smoothed on its own (the
velocity jumps at the contact). The filter's state is ballistic — position,
velocity and a slowly varying extra acceleration that absorbs the Magnus force
of the still unknown spin — propagated with the pipeline's drag model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from spinscope.rig import TABLE_LENGTH_M, TABLE_WIDTH_M

from .flight import FlightModel, rk4_advance

FloatArray = NDArray[np.float64]


def knn_outliers(xyz: FloatArray, k: int = 4, factor: float = 3.0,
                 floor_m: float = 0.08) -> NDArray[np.bool_]:
    """True for points whose mean distance to their k nearest neighbours exceeds
    ``factor`` × the median of that distance plus ``floor_m``."""
    n = len(xyz)
    if n <= k:
        return np.zeros(n, bool)
    d, _ = cKDTree(xyz).query(xyz, k=k + 1)
    mean_d = d[:, 1:].mean(axis=1)
    return np.asarray(mean_d > factor * np.median(mean_d) + floor_m)


def longest_continuous_run(t: FloatArray, xyz: FloatArray, max_speed_mps: float = 30.0,
                           slack_m: float = 0.05) -> NDArray[np.bool_]:
    """True for the longest run of samples a ball could fly through.

    A step between consecutive samples longer than ``max_speed_mps``·Δt +
    ``slack_m`` breaks the run: points of something else (a person's hands
    that happened to pair up after the ball left the view) form their own runs.
    """
    n = len(t)
    keep = np.zeros(n, bool)
    if n == 0:
        return keep
    step = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    breaks = step > max_speed_mps * np.diff(t) + slack_m
    run_id = np.concatenate([[0], np.cumsum(breaks)])
    best = int(np.argmax(np.bincount(run_id)))
    return np.asarray(run_id == best)


def local_outliers(t: FloatArray, xyz: FloatArray, half_window: int = 5,
                   sigma_floor_m: float = 0.004, factor: float = 6.0) -> NDArray[np.bool_]:
    """True for points far from a local quadratic through their neighbours.

    Worst first: the farthest point is dropped and the test repeated, so two
    neighbouring outliers cannot hide each other or spoil the good points
    around them.
    """
    n = len(t)
    bad = np.zeros(n, bool)
    if n < 7:
        return bad

    def residuals(alive: NDArray[np.int64]) -> FloatArray:
        res = np.zeros(len(alive))
        for k, i in enumerate(alive):
            lo, hi = max(0, k - half_window), min(len(alive), k + half_window + 1)
            idx = [alive[j] for j in range(lo, hi) if j != k]
            tt = t[idx] - t[i]
            A = np.stack([np.ones_like(tt), tt, tt * tt], axis=1)
            coef = np.linalg.lstsq(A, xyz[idx], rcond=None)[0]
            res[k] = np.linalg.norm(coef[0] - xyz[i])
        return res

    alive = np.arange(n)
    for _ in range(n // 4):
        if len(alive) < 7:
            break
        res = residuals(alive)
        scale = max(1.4826 * float(np.median(res)), sigma_floor_m)
        worst = int(np.argmax(res))
        if res[worst] <= factor * scale:
            break
        bad[alive[worst]] = True
        alive = np.delete(alive, worst)
    return bad


@dataclass(frozen=True)
class Bounce:
    """Table contact: time (s), centre position (3,) and the split time."""

    t: float
    xyz_world: FloatArray
    index_before: int  # last sample before the contact


def find_bounce(t: FloatArray, xyz: FloatArray, radius_m: float,
                min_points: int = 5) -> Bounce | None:
    """Find the table contact and intersect the fitted arcs before and after it.

    Candidate: the lowest sample over the table, within 6 cm of the table-top
    contact height, with samples falling before and rising after it. The two
    arcs (quadratic in time per axis, a few samples each side) are intersected
    in z for a sub-frame contact time.
    """
    over = (xyz[:, 0] > -0.05) & (xyz[:, 0] < TABLE_LENGTH_M + 0.05) & \
        (xyz[:, 1] > -0.05) & (xyz[:, 1] < TABLE_WIDTH_M + 0.05)
    if not over.any():
        return None
    z = np.where(over, xyz[:, 2], np.inf)
    i = int(np.argmin(z))
    if z[i] > radius_m + 0.06 or i < min_points - 1 or i > len(t) - min_points:
        return None
    win = 8
    best: tuple[float, float, int] | None = None
    # The contact lies between samples i-1..i+1: test both splits.
    for split in (i - 1, i):
        pre = slice(max(0, split - win + 1), split + 1)
        post = slice(split + 1, min(len(t), split + 1 + win))
        if pre.stop - pre.start < 3 or post.stop - post.start < 3:
            continue
        cpre = np.polyfit(t[pre], xyz[pre, 2], 2)
        cpost = np.polyfit(t[post], xyz[post, 2], 2)
        if np.polyval(np.polyder(cpre), t[split]) >= 0 or \
                np.polyval(np.polyder(cpost), t[split + 1]) <= 0:
            continue
        roots = np.roots(cpre - cpost)
        roots = roots[np.isreal(roots)].real
        lo, hi = t[split] - 0.5 * (t[split + 1] - t[split]), t[split + 1] + 0.5 * (
            t[split + 1] - t[split])
        roots = roots[(roots >= lo) & (roots <= hi)]
        if not len(roots):
            continue
        tc = float(roots[np.argmin(np.abs(roots - 0.5 * (t[split] + t[split + 1])))])
        err = float(abs(np.polyval(cpre, tc) - radius_m))
        if best is None or err < best[0]:
            best = (err, tc, split)
    if best is None:
        return None
    _, tc, split = best
    pre = slice(max(0, split - win + 1), split + 1)
    pos = np.array([np.polyval(np.polyfit(t[pre], xyz[pre, k], 2), tc) for k in range(3)])
    idx_before = int(np.searchsorted(t, tc) - 1)
    return Bounce(tc, pos, idx_before)


@dataclass(frozen=True)
class SmoothedArc:
    """RTS-smoothed states at the measured times: positions/velocities (T,3)."""

    t: FloatArray
    xyz_world: FloatArray
    vel_world: FloatArray
    accel_extra: FloatArray
    cov_xyz: FloatArray  # (T,3,3)
    model: FlightModel

    def at(self, times: FloatArray) -> FloatArray:
        """Positions (N,3) at arbitrary times in/near the arc: from the nearest
        smoothed state, integrated with the filter's own motion model."""
        out = np.empty((len(times), 3))
        for n, tq in enumerate(times):
            k = int(np.argmin(np.abs(self.t - tq)))
            x = np.concatenate([self.xyz_world[k], self.vel_world[k], self.accel_extra[k]])
            out[n] = _fx(x, float(tq - self.t[k]), self.model)[:3]
        return out


def _fx(x: FloatArray, dt: float, model: FlightModel) -> FloatArray:
    """Ballistic motion with drag and a constant extra acceleration (RK4 substeps)."""
    return np.asarray(_fx_compiled(np.ascontiguousarray(x, dtype=np.float64), float(dt),
                                   float(model.k_drag), float(model.gravity)))


@numba.njit(cache=True)
def _fx_compiled(x: FloatArray, dt: float, kd: float, g: float
                 ) -> FloatArray:  # pragma: no cover (compiled)
    """:func:`_fx_numpy` by components (the UKF calls it for every sigma
    point: ~50 000 times a serve)."""
    px, py, pz, vx, vy, vz, ax, ay, az = x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8]
    n = max(1, int(math.ceil(abs(dt) / 1.5e-3)))
    h = dt / n
    for _ in range(n):
        s = math.sqrt(vx * vx + vy * vy + vz * vz)
        a1x, a1y, a1z = -kd * s * vx + ax, -kd * s * vy + ay, -kd * s * vz - g + az
        ux, uy, uz = vx + 0.5 * h * a1x, vy + 0.5 * h * a1y, vz + 0.5 * h * a1z
        s = math.sqrt(ux * ux + uy * uy + uz * uz)
        a2x, a2y, a2z = -kd * s * ux + ax, -kd * s * uy + ay, -kd * s * uz - g + az
        ux, uy, uz = vx + 0.5 * h * a2x, vy + 0.5 * h * a2y, vz + 0.5 * h * a2z
        s = math.sqrt(ux * ux + uy * uy + uz * uz)
        a3x, a3y, a3z = -kd * s * ux + ax, -kd * s * uy + ay, -kd * s * uz - g + az
        ux, uy, uz = vx + h * a3x, vy + h * a3y, vz + h * a3z
        s = math.sqrt(ux * ux + uy * uy + uz * uz)
        a4x, a4y, a4z = -kd * s * ux + ax, -kd * s * uy + ay, -kd * s * uz - g + az
        px, py, pz, vx, vy, vz = rk4_advance(
            px, py, pz, vx, vy, vz, a1x, a1y, a1z, a2x, a2y, a2z, a3x, a3y, a3z,
            a4x, a4y, a4z, h)
    out = np.empty(9)
    out[0], out[1], out[2], out[3], out[4], out[5] = px, py, pz, vx, vy, vz
    out[6], out[7], out[8] = ax, ay, az
    return out


def compile_kernels() -> None:
    """Compile :func:`_fx_compiled` for the arguments :func:`_fx` gives it
    (or load it from numba's cache): a worker does this as it starts."""
    a1, f = numba.types.float64[::1], numba.types.float64
    _fx_compiled.compile((a1, f, f, f))


def _fx_numpy(x: FloatArray, dt: float, model: FlightModel) -> FloatArray:
    """:func:`_fx` in numpy (the reference the tests hold the compiled one to)."""
    p, v, a_x = x[0:3], x[3:6], x[6:9]
    n = max(1, int(np.ceil(abs(dt) / 1.5e-3)))
    h = dt / n
    g = np.array([0.0, 0.0, model.gravity])

    def acc(vv: FloatArray) -> FloatArray:
        return -model.k_drag * np.linalg.norm(vv) * vv - g + a_x

    for _ in range(n):
        a1 = acc(v)
        a2 = acc(v + 0.5 * h * a1)
        a3 = acc(v + 0.5 * h * a2)
        a4 = acc(v + h * a3)
        p = p + h * (v + h / 6.0 * (a1 + a2 + a3))
        v = v + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
    return np.concatenate([p, v, a_x])


def smooth_arc(t: FloatArray, xyz: FloatArray, cov: FloatArray, model: FlightModel,
               jerk_sigma: float = 40.0, accel_sigma: float = 2.0) -> SmoothedArc:
    """UKF forward pass + RTS backward pass over one arc (filterpy).

    ``cov`` (T,3,3) measurement covariances (m²). Process noise: white jerk on
    the extra acceleration (``jerk_sigma`` m/s³) plus white acceleration
    (``accel_sigma`` m/s²) for what the model leaves out.
    """
    n = len(t)
    if n < 4:
        raise ValueError("smooth_arc: need at least 4 points")
    points = MerweScaledSigmaPoints(9, alpha=0.5, beta=2.0, kappa=0.0)
    dt0 = float(np.median(np.diff(t)))

    def fx(x: FloatArray, dt: float) -> FloatArray:
        return _fx(x, dt, model)

    def hx(x: FloatArray) -> FloatArray:
        return x[:3]

    ukf = UnscentedKalmanFilter(dim_x=9, dim_z=3, dt=dt0, hx=hx, fx=fx, points=points)
    # Initial state from a quadratic through the first points.
    m = min(n, 8)
    tt = t[:m] - t[0]
    A = np.stack([np.ones_like(tt), tt, tt * tt], axis=1)
    coef = np.linalg.lstsq(A, xyz[:m], rcond=None)[0]
    g = np.array([0, 0, model.gravity])
    ukf.x = np.concatenate([coef[0], coef[1], 2 * coef[2] + g])
    ukf.P = np.diag([1e-4] * 3 + [0.25] * 3 + [400.0] * 3)

    def Q(dt: float) -> FloatArray:
        dt = max(abs(dt), 1e-6)
        q = np.zeros((9, 9))
        j2 = jerk_sigma**2
        a2 = accel_sigma**2
        # Integrated white jerk on (p, v, a) plus white acceleration on (p, v).
        blk = np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                        [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                        [dt**3 / 6, dt**2 / 2, dt]]) * j2
        blk[:2, :2] += np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]) * a2
        for i in range(3):
            idx = [i, 3 + i, 6 + i]
            q[np.ix_(idx, idx)] = blk
        return q

    dts = np.r_[dt0, np.diff(t)]
    xs, Ps, Qs = [], [], []
    for k in range(n):
        ukf.Q = Q(dts[k])
        ukf.predict(dt=dts[k])
        ukf.update(xyz[k], R=cov[k] + np.eye(3) * 1e-8)
        ukf.P = 0.5 * (ukf.P + ukf.P.T) + np.eye(9) * 1e-12
        xs.append(ukf.x.copy())
        Ps.append(ukf.P.copy())
    dts_s = np.r_[np.diff(t), dt0]
    Qs = [Q(d) for d in dts_s]
    xs_s, Ps_s, _ = ukf.rts_smoother(np.array(xs), np.array(Ps), Qs=Qs, dts=dts_s)
    return SmoothedArc(t.copy(), xs_s[:, 0:3], xs_s[:, 3:6], xs_s[:, 6:9],
                       np.asarray(Ps_s)[:, 0:3, 0:3], model)
