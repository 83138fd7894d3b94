"""The pipeline's own aerodynamic model (METHOD.md step 12, thesis eq. 2-1).

    P'' = k_M ω × P' − k_D |P'| P' − (0, 0, g)

Independent of the simulator's physics: its own constants (literature values,
deliberately not the simulator's), its own fixed-step RK4 integrator batched
over parameter sets, and a small Levenberg–Marquardt fit of the launch state
(and optionally the drag and Magnus constants) to a measured arc.

The integrator is compiled with numba (:func:`_rk4_compiled`): a serve's spin
stage integrates ~10⁶ RK4 steps, and numpy's per-call overhead made that 80 %
of the stage (29 ms a propagation of 10 flights over 80 frames, 0.1 ms
compiled). :func:`propagate_numpy` is the same arithmetic in the same order,
kept as the reference the tests hold the compiled one to (bit for bit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FlightModel:
    """Constants: k_drag (1/m), k_magnus (per rad), gravity (m/s²).

    Defaults are mid-range literature values for a 40 mm ball (C_D ≈ 0.45,
    C_L/ω-model ≈ 0.9); the fit can free ``k_drag`` and scale ``k_magnus``
    because a hall's air and a ball's surface move them by tens of percent.
    """

    k_drag: float = 0.126
    k_magnus: float = 0.0050
    gravity: float = 9.81


def accel(v: FloatArray, omega: FloatArray, k_drag: FloatArray | float,
          k_magnus: FloatArray | float, gravity: float) -> FloatArray:
    """Batched acceleration: v (B,3), omega (B,3), constants scalar or (B,)."""
    kd = np.asarray(k_drag, dtype=float).reshape(-1, 1) if np.ndim(k_drag) else k_drag
    km = np.asarray(k_magnus, dtype=float).reshape(-1, 1) if np.ndim(k_magnus) else k_magnus
    speed = np.sqrt(v[:, 0:1] ** 2 + v[:, 1:2] ** 2 + v[:, 2:3] ** 2)
    # ω × v by components: np.cross costs ~60 µs a call here, and the RK4
    # integration of a flight fit calls this hundreds of thousands of times.
    cross = np.empty_like(v)
    cross[:, 0] = omega[:, 1] * v[:, 2] - omega[:, 2] * v[:, 1]
    cross[:, 1] = omega[:, 2] * v[:, 0] - omega[:, 0] * v[:, 2]
    cross[:, 2] = omega[:, 0] * v[:, 1] - omega[:, 1] * v[:, 0]
    a = km * cross - kd * speed * v
    a[:, 2] -= gravity
    return np.asarray(a)


def propagate(p0: FloatArray, v0: FloatArray, omega: FloatArray, times: FloatArray,
              k_drag: FloatArray | float, k_magnus: FloatArray | float, gravity: float,
              max_step: float = 1.0e-3) -> tuple[FloatArray, FloatArray]:
    """Integrate B flights from t=times[0]; positions and velocities (B,T,3).

    ``p0``, ``v0``, ``omega`` are (B,3) (or (3,)); RK4 with steps ≤ ``max_step``;
    the constants are scalars or (B,).
    """
    p = np.atleast_2d(np.asarray(p0, float))
    v = np.atleast_2d(np.asarray(v0, float))
    B = max(p.shape[0], v.shape[0])
    def arg(a: ArrayLike, shape: tuple[int, ...]) -> FloatArray:
        # one array type for the compiled code (C order, writeable float64):
        # each other kind (read-only, strided) would be compiled anew
        return np.require(np.broadcast_to(np.asarray(a, float), shape), np.float64,
                          ["C_CONTIGUOUS", "WRITEABLE"])

    p, v = arg(p, (B, 3)), arg(v, (B, 3))
    w = arg(np.atleast_2d(np.asarray(omega, float)), (B, 3))
    kd = arg(np.asarray(k_drag, float).reshape(-1), (B,))
    km = arg(np.asarray(k_magnus, float).reshape(-1), (B,))
    t = arg(np.asarray(times, float).reshape(-1), (len(np.atleast_1d(times)),))
    P, V = _rk4_compiled(p, v, w, t, kd, km, float(gravity), float(max_step))
    return np.asarray(P), np.asarray(V)


@numba.njit(cache=True, inline="always")
def rk4_advance(px: float, py: float, pz: float, vx: float, vy: float, vz: float,
                a1x: float, a1y: float, a1z: float, a2x: float, a2y: float, a2z: float,
                a3x: float, a3y: float, a3z: float, a4x: float, a4y: float, a4z: float,
                h: float) -> tuple[float, ...]:  # pragma: no cover (compiled)
    """One RK4 step's new position and velocity from its four accelerations
    (the numpy integrators' arithmetic, in their order)."""
    return (px + h * (vx + h / 6.0 * (a1x + a2x + a3x)),
            py + h * (vy + h / 6.0 * (a1y + a2y + a3y)),
            pz + h * (vz + h / 6.0 * (a1z + a2z + a3z)),
            vx + h / 6.0 * (a1x + 2 * a2x + 2 * a3x + a4x),
            vy + h / 6.0 * (a1y + 2 * a2y + 2 * a3y + a4y),
            vz + h / 6.0 * (a1z + 2 * a2z + 2 * a3z + a4z))


@numba.njit(cache=True)
def _rk4_compiled(p0: FloatArray, v0: FloatArray, w: FloatArray, times: FloatArray,
                  kd: FloatArray, km: FloatArray, g: float, max_step: float
                  ) -> tuple[FloatArray, FloatArray]:  # pragma: no cover (compiled)
    """:func:`propagate_numpy`'s RK4, one flight at a time, by components."""
    B = p0.shape[0]
    T = times.shape[0]
    P = np.empty((B, T, 3))
    V = np.empty((B, T, 3))
    for b in range(B):
        px, py, pz = p0[b, 0], p0[b, 1], p0[b, 2]
        vx, vy, vz = v0[b, 0], v0[b, 1], v0[b, 2]
        wx, wy, wz = w[b, 0], w[b, 1], w[b, 2]
        d, m = kd[b], km[b]
        P[b, 0, 0], P[b, 0, 1], P[b, 0, 2] = px, py, pz
        V[b, 0, 0], V[b, 0, 1], V[b, 0, 2] = vx, vy, vz
        for k in range(1, T):
            dt = times[k] - times[k - 1]
            n = max(1, int(math.ceil(abs(dt) / max_step)))
            h = dt / n
            for _ in range(n):
                s = math.sqrt(vx * vx + vy * vy + vz * vz)
                a1x = m * (wy * vz - wz * vy) - d * s * vx
                a1y = m * (wz * vx - wx * vz) - d * s * vy
                a1z = m * (wx * vy - wy * vx) - d * s * vz - g
                ux, uy, uz = vx + 0.5 * h * a1x, vy + 0.5 * h * a1y, vz + 0.5 * h * a1z
                s = math.sqrt(ux * ux + uy * uy + uz * uz)
                a2x = m * (wy * uz - wz * uy) - d * s * ux
                a2y = m * (wz * ux - wx * uz) - d * s * uy
                a2z = m * (wx * uy - wy * ux) - d * s * uz - g
                ux, uy, uz = vx + 0.5 * h * a2x, vy + 0.5 * h * a2y, vz + 0.5 * h * a2z
                s = math.sqrt(ux * ux + uy * uy + uz * uz)
                a3x = m * (wy * uz - wz * uy) - d * s * ux
                a3y = m * (wz * ux - wx * uz) - d * s * uy
                a3z = m * (wx * uy - wy * ux) - d * s * uz - g
                ux, uy, uz = vx + h * a3x, vy + h * a3y, vz + h * a3z
                s = math.sqrt(ux * ux + uy * uy + uz * uz)
                a4x = m * (wy * uz - wz * uy) - d * s * ux
                a4y = m * (wz * ux - wx * uz) - d * s * uy
                a4z = m * (wx * uy - wy * ux) - d * s * uz - g
                px, py, pz, vx, vy, vz = rk4_advance(
                    px, py, pz, vx, vy, vz, a1x, a1y, a1z, a2x, a2y, a2z, a3x, a3y, a3z,
                    a4x, a4y, a4z, h)
            P[b, k, 0], P[b, k, 1], P[b, k, 2] = px, py, pz
            V[b, k, 0], V[b, k, 1], V[b, k, 2] = vx, vy, vz
    return P, V


def compile_kernels() -> None:
    """Compile :func:`_rk4_compiled` for the arguments :func:`propagate` gives
    it (or load it from numba's cache): a worker does this as it starts."""
    a1, a2, f = numba.types.float64[::1], numba.types.float64[:, ::1], numba.types.float64
    _rk4_compiled.compile((a2, a2, a2, a1, a1, a1, f, f))


def propagate_numpy(p0: FloatArray, v0: FloatArray, omega: FloatArray, times: FloatArray,
                    k_drag: FloatArray | float, k_magnus: FloatArray | float, gravity: float,
                    max_step: float = 1.0e-3) -> tuple[FloatArray, FloatArray]:
    """:func:`propagate` in numpy, batched over B (the reference; ~300× slower)."""
    p = np.atleast_2d(np.asarray(p0, float)).copy()
    v = np.atleast_2d(np.asarray(v0, float)).copy()
    w = np.broadcast_to(np.atleast_2d(np.asarray(omega, float)), p.shape)
    T = len(times)
    P = np.empty((p.shape[0], T, 3))
    V = np.empty_like(P)
    P[:, 0], V[:, 0] = p, v
    for k in range(1, T):
        dt_total = float(times[k] - times[k - 1])
        n = max(1, int(np.ceil(abs(dt_total) / max_step)))
        h = dt_total / n
        for _ in range(n):
            a1 = accel(v, w, k_drag, k_magnus, gravity)
            v2 = v + 0.5 * h * a1
            a2 = accel(v2, w, k_drag, k_magnus, gravity)
            v3 = v + 0.5 * h * a2
            a3 = accel(v3, w, k_drag, k_magnus, gravity)
            v4 = v + h * a3
            a4 = accel(v4, w, k_drag, k_magnus, gravity)
            p = p + h * (v + h / 6.0 * (a1 + a2 + a3))
            v = v + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
        P[:, k], V[:, k] = p, v
    return P, V


@dataclass(frozen=True)
class FlightFit:
    """Result of :func:`fit_flight`: launch state at ``t[0]``, constants, residual."""

    p0: FloatArray
    v0: FloatArray
    k_drag: float
    k_magnus: float
    rms_m: float
    residual_m: FloatArray  # (T,) distance of each point from the fitted arc
    omega_rad_s: FloatArray | None = None  # the spin flown (fitted where asked)

    def spin_axis_across(self) -> FloatArray | None:
        """Unit direction of the flown spin across the launch velocity: the part
        of the axis the Magnus force shows, whatever the hall's constant (its
        rate is only as good as that constant). None where no spin was flown."""
        if self.omega_rad_s is None:
            return None
        v = self.v0 / max(float(np.linalg.norm(self.v0)), 1e-12)
        across = self.omega_rad_s - float(self.omega_rad_s @ v) * v
        n = float(np.linalg.norm(across))
        return across / n if n > 1e-9 else None


def fit_flight(t: FloatArray, xyz: FloatArray, omega: FloatArray, model: FlightModel,
               weights: FloatArray | None = None, fit_drag: bool = True,
               fit_magnus: bool = False, spin_dirs: FloatArray | None = None,
               iterations: int = 12, max_step: float = 2.5e-3) -> FlightFit:
    """Least-squares launch state (and constants) of one arc for a given spin ω (3,).

    ``spin_dirs`` (m, 3): directions along which the spin is fitted too,
    starting from ``omega``. Levenberg–Marquardt with a forward-difference
    Jacobian computed as one batched integration of all perturbed parameter sets.
    """
    t = np.asarray(t, float)
    xyz = np.asarray(xyz, float)
    omega = np.asarray(omega, float)
    free_dirs = np.zeros((0, 3)) if spin_dirs is None else np.asarray(spin_dirs, float)
    w = np.ones(len(t)) if weights is None else np.asarray(weights, float)
    sw = np.sqrt(w)[:, None]
    # Initial guess from a quadratic fit.
    tt = t - t[0]
    A = np.stack([np.ones_like(tt), tt, tt * tt], axis=1)
    coef = np.linalg.lstsq(A * sw, xyz * sw, rcond=None)[0]
    theta = np.concatenate([coef[0], coef[1], [model.k_drag], [model.k_magnus],
                            np.zeros(len(free_dirs))])
    free = np.array([True] * 6 + [fit_drag, fit_magnus] + [True] * len(free_dirs))
    scale = np.array([1e-3] * 3 + [1e-2] * 3 + [1e-3, 1e-4] + [1.0] * len(free_dirs))

    def spins(thetas: FloatArray) -> FloatArray:
        return np.asarray(omega[None] + thetas[:, 8:] @ free_dirs)

    def run(thetas: FloatArray) -> FloatArray:
        P, _ = propagate(thetas[:, 0:3], thetas[:, 3:6], spins(thetas),
                         t, thetas[:, 6], thetas[:, 7], model.gravity, max_step=max_step)
        return np.asarray(((P - xyz[None]) * sw[None]).reshape(len(thetas), -1))

    lam = 1e-3
    r0 = run(theta[None])[0]
    cost = float(r0 @ r0)
    idx = np.nonzero(free)[0]
    for _ in range(iterations):
        batch = np.repeat(theta[None], 1 + len(idx), axis=0)
        for j, k in enumerate(idx):
            batch[1 + j, k] += scale[k]
        R = run(batch)
        J = ((R[1:] - R[0]) / scale[idx][:, None]).T
        g = J.T @ R[0]
        H = J.T @ J
        improved = False
        for _ in range(6):
            step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -g)
            cand = theta.copy()
            cand[idx] += step
            cand[6] = max(cand[6], 0.0)
            # A long trial step can fly the ball off to infinity (a spin far
            # from the truth, a Magnus constant far from a ball's): it is
            # simply not taken.
            with np.errstate(over="ignore", invalid="ignore"):
                rc = run(cand[None])[0]
                c = float(rc @ rc)
            c = c if math.isfinite(c) else math.inf
            if c < cost:
                theta, cost, lam, improved = cand, c, max(lam / 5, 1e-9), True
                break
            lam *= 10
        if not improved or np.all(np.abs(step) < 1e-9 * (1 + np.abs(theta[idx]))):
            break
    flown = spins(theta[None])
    P, _ = propagate(theta[None, 0:3], theta[None, 3:6], flown, t, theta[6], theta[7],
                     model.gravity, max_step=max_step)
    resid = np.linalg.norm(P[0] - xyz, axis=1)
    return FlightFit(theta[0:3], theta[3:6], float(theta[6]), float(theta[7]),
                     float(np.sqrt(np.average(resid**2, weights=w))), resid, flown[0])


def fit_free_spin(t: FloatArray, xyz: FloatArray, model: FlightModel,
                  weights: FloatArray | None = None, iterations: int = 20) -> FlightFit:
    """The arc fitted with the spin free (drag free, the Magnus constant the
    model's): the best flight any spin gives. Only the spin across the
    velocity pushes the ball, so the part along the flight is barely
    determined (it acts only as far as the flight curves)."""
    return fit_flight(t, xyz, np.zeros(3), model, weights, fit_drag=True,
                      spin_dirs=np.eye(3), iterations=iterations)
