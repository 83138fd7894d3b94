"""Spin axis, rate and direction of one segment (METHOD.md steps 10–12).

1. Axis: with a constant axis every dot direction lies on one plane; a weighted
   SVD plane fit gives its normal. Refused when the sightings cover too short
   an arc of the circle (ill-conditioned).
2. Rate: angles of the sightings in the spin plane; every pair of sightings
   within a few frames gives candidate rates (θ and θ − 2π, more for wider gaps),
   RANSAC finds the rate most pairs agree with, then the phase is unwrapped and
   fitted against time over the whole segment. The samples cannot tell ω from
   ω + k·2π·fps, so every alias up to the maximum rate stays a candidate.
3. Joint refinement of axis, rate, phase and latitude on all sightings
   (robust loss), re-deciding each sighting's kind (dot or X) from which pole
   it agrees with, then refitting.
4. Direction: each candidate signed ω goes through the aerodynamic model
   fitted to the measured arc; the one that explains the flight wins.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from .flight import FlightFit, FlightModel, fit_flight, fit_free_spin

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi
# Above this RMS scatter of the markers' phase about the axis the rate fit
# cannot be trusted (well-placed markers scatter by 2–10°).
MAX_PHASE_RESIDUAL_DEG = 35.0
# A spin's rate changes in flight by at most this share per second (air
# friction: 0.1–0.9 /s measured for table-tennis balls).
MAX_RATE_DRIFT_PER_S = 1.5
# Markers closer than this to the spin axis turn on a circle too small to show
# the rate (on the far rig's 5–11 px ball, ≤ 1 px): never a measurement.
NEAR_AXIS_DEG = 10.0
# RMS scatter (deg) of sharp markers about a right rotation is under this;
# a marker smeared over an arc during the exposure adds a share of its sweep
# (the centre of a blurred arc sits off the arc, and the detector finds it less
# exactly).
MARKER_RESIDUAL_DEG = 10.0
MARKER_RESIDUAL_PER_SWEEP = 0.1


def marker_residual_limit_deg(spin_rps: float, exposure_s: float | None) -> float:
    """The marker scatter (deg) above which a reading at ``spin_rps`` is doubtful:
    :data:`MARKER_RESIDUAL_DEG`, plus a share of the sweep during the exposure."""
    sweep = 360.0 * spin_rps * (exposure_s or 0.0)
    return MARKER_RESIDUAL_DEG + MARKER_RESIDUAL_PER_SWEEP * sweep


@dataclass(frozen=True)
class PlaneFit:
    """Spin plane: unit normal (3,), offset (n·u), arc coverage (deg), conditioning."""

    normal: FloatArray
    offset: float
    coverage_deg: float
    conditioning: float  # middle / largest eigenvalue of the scatter

    @property
    def well_conditioned(self) -> bool:
        return self.coverage_deg >= 100.0 and self.conditioning >= 0.02


def _basis(n: FloatArray) -> tuple[FloatArray, FloatArray]:
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def plane_angles(u: FloatArray, n: FloatArray) -> FloatArray:
    """Angle (rad) of each direction (N,3) around normal n in the plane's basis."""
    e1, e2 = _basis(n)
    return np.asarray(np.arctan2(u @ e2, u @ e1))


def arc_coverage_deg(angles: FloatArray) -> float:
    """360° minus the largest gap between sorted angles."""
    if len(angles) < 2:
        return 0.0
    a = np.sort(np.mod(angles, TWO_PI))
    gaps = np.diff(np.r_[a, a[0] + TWO_PI])
    return float(math.degrees(TWO_PI - gaps.max()))


def fit_plane(u: FloatArray, w: FloatArray | None = None) -> PlaneFit:
    """Weighted SVD plane fit of unit vectors u (N,3) (thesis §3.6.1)."""
    w = np.ones(len(u)) if w is None else np.asarray(w, float)
    if len(u) < 3 or w.sum() <= 0:
        return PlaneFit(np.array([0.0, 0.0, 1.0]), 0.0, 0.0, 0.0)
    c = (w[:, None] * u).sum(axis=0) / w.sum()
    d = (u - c) * np.sqrt(w)[:, None]
    _, s, vt = np.linalg.svd(d, full_matrices=False)
    n = vt[-1] / np.linalg.norm(vt[-1])
    lam = s**2
    cond = float(lam[1] / lam[0]) if lam[0] > 0 else 0.0
    return PlaneFit(n, float(n @ c), arc_coverage_deg(plane_angles(u, n)), cond)


def _fibonacci_hemisphere(n: int) -> FloatArray:
    i = np.arange(n) + 0.5
    z = i / n  # upper hemisphere: an axis and its opposite are the same plane
    phi = math.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


_GRID = _fibonacci_hemisphere(4000)


def _axis_cost(u: FloatArray, ww: FloatArray, normals: FloatArray) -> FloatArray:
    """Weighted variance of |n·u| for each normal (K,3): the same for both kinds."""
    a = np.abs(u @ normals.T)  # (N, K)
    m = ww @ a
    return np.asarray(ww @ (a - m) ** 2)


def _refine_axis(u: FloatArray, ww: FloatArray, n: FloatArray) -> tuple[FloatArray, float]:
    def resid(p: FloatArray) -> FloatArray:
        e1, e2 = _basis(n)
        nn = n + p[0] * e1 + p[1] * e2
        nn = nn / np.linalg.norm(nn)
        a = np.abs(u @ nn)
        return np.asarray(np.sqrt(ww) * (a - ww @ a))

    sol = least_squares(resid, np.zeros(2), x_scale=0.01)
    e1, e2 = _basis(n)
    nn = n + sol.x[0] * e1 + sol.x[1] * e2
    nn /= np.linalg.norm(nn)
    return nn, float(ww @ np.abs(u @ nn))


def _robust_axis(u: FloatArray, ww: FloatArray, n: FloatArray, max_iter: int = 8
                 ) -> tuple[FloatArray, float]:
    """Refine a normal, leaving out sightings far off its circle, until the set
    that agrees with it stops changing. Near the spin axis the circle is small
    and two stray sightings in a hundred (a faint blob read as a marker) tilt a
    plain fit by 20°; 4 MADs of the latitude residual (at least 0.02, ≈ 1° of
    arc) keeps the scatter of real markers."""
    nn, lat = _refine_axis(u, ww, n)
    inl = np.ones(len(u), bool)
    for _ in range(max_iter):
        res = np.abs(u @ nn) - lat
        mad = 1.4826 * float(np.median(np.abs(res[inl] - np.median(res[inl]))))
        new = np.abs(res) < max(4.0 * mad, 0.02)
        if new.sum() < max(3, len(u) // 2) or np.array_equal(new, inl):
            break
        inl = new
        w_in = ww * inl
        nn, lat = _refine_axis(u, w_in / w_in.sum(), nn)
    return nn, lat


def axis_candidates(u: FloatArray, w: FloatArray, k: int = 3, min_sep_deg: float = 20.0
                    ) -> list[tuple[FloatArray, float]]:
    """Spin-plane normals when dot and X cannot be told apart: the best ``k``
    distinct minima, each as (normal, mean |n·u| — the sine of the circle's
    latitude).

    A sighting of the wrong kind is the antipode, on the mirror plane
    n·u = −d; so minimise the weighted variance of |n·u|, which is the same
    for both kinds (grid over the hemisphere, then a local refinement).

    Sightings can fit more than one circle: at a quarter turn per frame a
    marker near the equator shows only four phases 90° apart, ±a and ±b, which
    lie on the great circle about a×b *and* on the two 45° circles about
    (a + b)/√2 (a half turn per frame, kinds alternating). Every minimum that
    fits nearly as well as the best is kept; the flight model decides.
    """
    ww = w / w.sum()
    c = _axis_cost(u, ww, _GRID)
    order = np.argsort(c)
    best = float(c[order[0]])
    limit = max(3.0 * best, best + 0.03**2)
    cos_sep = math.cos(math.radians(min_sep_deg))
    picked: list[FloatArray] = []
    for i in order:
        if c[i] > limit or len(picked) >= k:
            break
        if all(abs(float(_GRID[i] @ p)) < cos_sep for p in picked):
            picked.append(_GRID[i])
    out: list[tuple[FloatArray, float]] = []
    for n in picked:
        nn, lat = _robust_axis(u, ww, n)
        if all(abs(float(nn @ o)) < cos_sep for o, _ in out):
            out.append((nn, lat))
    return out


def wrap(a: FloatArray | float) -> FloatArray:
    return np.asarray(np.mod(np.asarray(a) + math.pi, TWO_PI) - math.pi)


@dataclass(frozen=True)
class RateFit:
    """Rate about the plane normal (rad/s, signed), its phase at t_ref and support."""

    omega_rad_s: float
    phase0: float
    t_ref: float
    inliers: NDArray[np.bool_]
    residual_rad: float
    alpha_rad_s2: float = 0.0  # the rate's change per second (a spin decaying in flight)


def _vote(dpsi: FloatArray, dt: FloatArray, max_rate_rad_s: float, tol_rad: float,
          iterations: int) -> float:
    """The constant rate most pairs (angle steps ``dpsi`` over ``dt``) agree
    with: hypotheses from the closest pairs, every alias within the limit."""
    order = np.argsort(dt)
    seeds = order[: min(len(order), iterations)]
    best_score, best_w = -1.0, 0.0
    for s in seeds:
        kmax = int(np.ceil(max_rate_rad_s * dt[s] / TWO_PI)) + 1
        for k in range(-kmax, kmax + 1):
            w_h = (dpsi[s] + TWO_PI * k) / dt[s]
            if abs(w_h) > max_rate_rad_s:
                continue
            r = np.abs(wrap(dpsi - w_h * dt))
            score = float(np.sum(np.clip(1 - r / tol_rad, 0, None)))
            if score > best_score:
                best_score, best_w = score, w_h
    return best_w


# An arc this long (s) with this many sightings is voted on in thirds too,
# so that a spin decaying in flight is followed from the start.
DRIFT_MIN_SPAN_S = 0.1
DRIFT_MIN_SIGHTINGS = 18


def _local_rates(t: FloatArray, i_idx: NDArray[np.int64], j_idx: NDArray[np.int64],
                 dpsi: FloatArray, dt: FloatArray, best_w: float, t_ref: float,
                 max_rate_rad_s: float, tol_rad: float, iterations: int, max_gap_s: float
                 ) -> tuple[float, float]:
    """Rate at ``t_ref`` and its drift (rad/s²) from votes in each third of
    the arc: each third's rate (the alias nearest the whole arc's) against
    its mid time. (best_w, 0) on a short arc or where the thirds disagree
    beyond a ball's drift."""
    span = float(np.ptp(t))
    if span < DRIFT_MIN_SPAN_S or len(t) < DRIFT_MIN_SIGHTINGS:
        return best_w, 0.0
    # The alias step of a rate voted from pairs up to max_gap_s apart.
    step = TWO_PI / max(float(np.min(dt)), 1e-9)
    edges = np.quantile(t, [0.0, 1 / 3, 2 / 3, 1.0])
    mids, rates = [], []
    for a, b in itertools.pairwise(edges):
        sel = (t[i_idx] >= a) & (t[j_idx] <= b)
        if sel.sum() < 4:
            return best_w, 0.0
        w = _vote(dpsi[sel], dt[sel], max_rate_rad_s, tol_rad, iterations)
        w += step * round((best_w - w) / step)
        mids.append(0.5 * (a + b) - t_ref)
        rates.append(w)
    alpha, w_ref = np.polyfit(mids, rates, 1)
    if abs(alpha) > MAX_RATE_DRIFT_PER_S * max_rate_rad_s or \
            abs(w_ref - best_w) > 0.25 * step:
        return best_w, 0.0
    return float(w_ref), float(alpha)


def ransac_rate(t: FloatArray, angles: FloatArray, max_rate_rad_s: float,
                max_gap_s: float, tol_rad: float = math.radians(15.0),
                rng: np.random.Generator | None = None, iterations: int = 400) -> RateFit | None:
    """Constant rate from sighting angles (N,) at times (N,) (sorted by time).

    Pairs of sightings at most ``max_gap_s`` apart vote; a hypothesis is scored
    by how many pairs' wrapped angle differences it explains within ``tol_rad``.
    """
    n = len(t)
    if n < 3:
        return None
    rng = rng or np.random.default_rng(0)
    i_idx, j_idx = np.triu_indices(n, k=1)
    dt = t[j_idx] - t[i_idx]
    # Pairs from different frames only: two views of one frame (at most a
    # trigger skew apart) say nothing about the rate.
    keep = (dt > 0.2 * max_gap_s / 4.5) & (dt <= max_gap_s)
    i_idx, j_idx, dt = i_idx[keep], j_idx[keep], dt[keep]
    if len(dt) < 2:
        return None
    dpsi = wrap(angles[j_idx] - angles[i_idx])
    best_w = _vote(dpsi, dt, max_rate_rad_s, tol_rad, iterations)
    # Unwrap the phase against time and fit it over the whole segment.
    # A sample's own time: aliases one half-frame apart must keep whole-frame
    # phase steps, which a median between two samples would break.
    t_ref = float(t[len(t) // 2])
    w_est, alpha = _local_rates(t, i_idx, j_idx, dpsi, dt, best_w, t_ref, max_rate_rad_s,
                                tol_rad, iterations, max_gap_s)
    dt_ref = t - t_ref
    phase0 = float(np.angle(np.sum(np.exp(1j * (angles - w_est * dt_ref
                                                - 0.5 * alpha * dt_ref**2)))))
    inl = np.ones(n, bool)
    # A spin decays in flight (by up to ~20 % over an arc): the phase is fitted
    # as a quadratic in time once the inliers span enough of the segment to
    # tell its curvature, the inlier set growing outwards from the middle.
    span = float(np.ptp(t))
    for it in range(12):
        pred = phase0 + w_est * (t - t_ref) + 0.5 * alpha * (t - t_ref) ** 2
        r = wrap(angles - pred)
        new = np.abs(r) < 2.5 * tol_rad
        if new.sum() < 3:
            return None
        if it >= 4 and np.array_equal(new, inl):
            break
        inl = new
        unwrapped = pred + r
        dt_in = t[inl] - t_ref
        cols = [np.ones(int(inl.sum())), dt_in]
        curved = float(np.ptp(dt_in)) > 0.15 * span and inl.sum() >= 8
        if curved:
            cols.append(0.5 * dt_in**2)
        sol = np.linalg.lstsq(np.stack(cols, axis=1), unwrapped[inl], rcond=None)[0]
        phase0, w_est = float(sol[0]), float(sol[1])
        alpha = float(sol[2]) if curved else 0.0
        # A drift no ball has (over half the rate per second) is the fit
        # chasing noise: keep the constant rate then.
        if abs(alpha) > MAX_RATE_DRIFT_PER_S * max_rate_rad_s:
            phase0, w_est = np.linalg.lstsq(np.stack(cols[:2], axis=1), unwrapped[inl],
                                            rcond=None)[0]
            alpha = 0.0
    pred = phase0 + w_est * (t - t_ref) + 0.5 * alpha * (t - t_ref) ** 2
    r = wrap(angles - pred)
    inl = np.abs(r) < 2.5 * tol_rad
    return RateFit(float(w_est), float(phase0), t_ref, inl,
                   float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else math.pi, alpha)


def rotate_about(u0: FloatArray, axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rodrigues: rotate u0 (3,) about unit axis (3,) by angles (N,) -> (N,3)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return np.asarray(u0 * c + np.cross(axis, u0) * s + axis * (axis @ u0) * (1 - c))


@dataclass(frozen=True)
class RotationFit:
    """Constant rotation fitted to sightings: ω (3,) rad/s, u0 at t_ref, residuals."""

    omega_rad_s: FloatArray
    u_ref: FloatArray
    t_ref: float
    residual_deg: FloatArray  # per sighting
    # d|ω|/dt (rad/s²): the rate at t is |ω| + α·(t − t_ref), about the same axis.
    alpha_rad_s2: float = 0.0


def predicted_dots(fit: RotationFit, t: FloatArray) -> FloatArray:
    """The fitted rotation's dot direction (N,3) at times ``t``."""
    rate = float(np.linalg.norm(fit.omega_rad_s))
    axis = fit.omega_rad_s / max(rate, 1e-12)
    dt = np.asarray(t, float) - fit.t_ref
    return rotate_about(fit.u_ref, axis, rate * dt + 0.5 * fit.alpha_rad_s2 * dt * dt)


def pole_signs(fit: RotationFit, t: FloatArray, u: FloatArray) -> FloatArray:
    """+1 where a dot direction (N,3) seen at ``t`` agrees with the fitted
    rotation's dot, −1 where it is the other pole (the sighting was the other
    marker): each sighting's kind decided again, as METHOD.md suggests."""
    return np.where(np.einsum("ij,ij->i", predicted_dots(fit, t), u) >= 0, 1.0, -1.0)


def _params_to_model(p: FloatArray, n0: FloatArray
                     ) -> tuple[FloatArray, float, float, float, float]:
    e1, e2 = _basis(n0)
    n = n0 + p[0] * e1 + p[1] * e2
    n /= np.linalg.norm(n)
    return n, float(p[2]), float(p[3]), float(p[4]), float(p[5])


def refine_rotation(t: FloatArray, u: FloatArray, w: FloatArray, normal: FloatArray,
                    rate: RateFit, latitude: float) -> RotationFit:
    """Least squares on all sightings: axis (2 dof), rate, phase, latitude, and
    the rate's drift where the rate fit found one (a spin decaying in flight)."""
    n0 = normal / np.linalg.norm(normal)
    drift = rate.alpha_rad_s2 != 0.0

    def model(p: FloatArray) -> FloatArray:
        n, om, ph, lat, al = _params_to_model(p, n0)
        e1, e2 = _basis(n)
        dt = t - rate.t_ref
        ang = ph + om * dt + 0.5 * al * dt * dt
        return np.asarray(math.sin(lat) * n + math.cos(lat) * (
            np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2))

    # Phase in the refined basis equals the plane basis phase at p=0.
    p0 = np.array([0.0, 0.0, rate.omega_rad_s, rate.phase0, latitude, rate.alpha_rad_s2])
    sw = np.sqrt(w)[:, None]

    def full(q: FloatArray) -> FloatArray:
        return q if drift else np.r_[q, 0.0]

    def resid(q: FloatArray) -> FloatArray:
        return np.asarray(((model(full(q)) - u) * sw).ravel())

    scale = [0.01, 0.01, 10, 0.1, 0.01, 100.0]
    q0 = p0 if drift else p0[:5]
    sol = least_squares(resid, q0, loss="soft_l1", f_scale=0.08,
                        x_scale=scale if drift else scale[:5])
    p = full(sol.x)
    n, om, ph, lat, al = _params_to_model(p, n0)
    pred = model(p)
    ang_err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", pred, u), -1, 1)))
    e1, e2 = _basis(n)
    u_ref = math.sin(lat) * n + math.cos(lat) * (math.cos(ph) * e1 + math.sin(ph) * e2)
    # The drift is kept about the rate's own sense (|ω| + α·dt).
    return RotationFit(om * n, u_ref, rate.t_ref, ang_err, al * (1.0 if om >= 0 else -1.0))


@dataclass(frozen=True)
class Candidate:
    """A signed spin vector and how well the flight model explains the arc with it.

    ``rms_m`` is the best flight with the Magnus constant free (``k_magnus_fit``);
    ``rms_bounded_m`` the best with the lift held within what a real ball shows
    (0 to :data:`LIFT_MAX_REL` × the model's constant). ``markers_used`` and
    ``residual_deg`` say how well the reading explains the marker sightings,
    ``label_llr`` how well the detector's dot/X labels agree with the kinds it
    gives them (log-likelihood, nats), ``ruled_out_by`` what rejected it.
    """

    omega_rad_s: FloatArray
    rms_m: float
    k_magnus_fit: float
    rms_bounded_m: float = math.nan
    markers_used: int = 0
    residual_deg: float = math.nan
    label_llr: float = 0.0
    ruled_out_by: str | None = None

    @property
    def spin_rps(self) -> float:
        return float(np.linalg.norm(self.omega_rad_s) / TWO_PI)


# The lift a real ball may feel, as a multiple of the flight model's constant:
# from none (the lift crisis near SP = rω/v ≈ 0.5, where it nearly vanishes)
# to 1.2× (the literature's linear model is the top of what flights show;
# SpinDOE's 159 measured arcs need a median 0.3× with their own spin).
LIFT_MAX_REL = 1.2
# The flight rules a candidate out only where its best flight with the lift so
# bounded misses the arc by more than this multiple of the best candidate's
# bounded flight, plus this margin: the other candidate is the yardstick.
ALIAS_FLIGHT_RATIO = 1.5
ALIAS_FLIGHT_M = 0.001
# The markers rule a candidate out where it explains under this share of the
# sightings the best explains, or its residual exceeds the best's by this
# ratio plus this margin (degrees).
ALIAS_MARKER_SHARE = 0.75
ALIAS_RESIDUAL_RATIO = 1.5
ALIAS_RESIDUAL_DEG = 3.0
# The images rule a candidate out where the detector's dot/X labels are this
# much less likely under it (nats, 100:1) than under the best ...
IMAGE_LLR_DECIDES = math.log(100.0)
# ... counting the sightings of one frame (two views, a blob read both ways)
# as this many independent labels: they share their blur.
LABEL_CORRELATION = 2.0
# Two candidates this close (rate, axis) are one reading.
SAME_RATE_REL = 0.03
SAME_AXIS_DEG = 10.0


def label_log_likelihood(signs: FloatArray, kind_logits: FloatArray) -> float:
    """log P(detector's labels | a reading's kinds): each sighting's label is
    right with probability σ(logit); ``signs`` +1 where the reading keeps the
    detected kind, −1 where it swaps it."""
    z = np.asarray(signs, float) * np.asarray(kind_logits, float)
    # log σ(z) = −log(1 + e^{−z}), stably.
    return float(-np.sum(np.logaddexp(0.0, -z))) / LABEL_CORRELATION


def alias_rates(omega: float, fps: float, max_rate_rad_s: float,
                step_rad_s: float | None = None) -> list[float]:
    """All ω + k·step with |·| ≤ max, nearest first: indistinguishable from
    the marker positions alone. ``step`` is 2π·fps (the same kinds) by default;
    π·fps adds the half-turn family, in which every other frame's kinds swap."""
    step = TWO_PI * fps if step_rad_s is None else step_rad_s
    k0 = -int(np.ceil((max_rate_rad_s + abs(omega)) / step)) - 1
    out = [omega + k * step for k in range(k0, -k0 + 1)]
    return sorted((w for w in out if abs(w) <= max_rate_rad_s), key=abs)


def bounded_lift_rms(t: FloatArray, xyz: FloatArray, weights: FloatArray,
                     c: Candidate, model: FlightModel,
                     still_fit: Callable[[], FlightFit] | None = None) -> float:
    """RMS (m) of the best flight of ``c`` whose Magnus constant lies in
    [0, LIFT_MAX_REL × model's]: ``c.rms_m`` where its free fit is inside,
    else the flight refitted at the nearer bound (0: the flight of a ball
    without lift, the same for every candidate, ``still_fit``)."""
    k_max = LIFT_MAX_REL * model.k_magnus
    if 0.0 <= c.k_magnus_fit <= k_max:
        return c.rms_m
    if c.k_magnus_fit < 0.0:
        fit = still_fit() if still_fit is not None else fit_flight(
            t, xyz, np.zeros(3), model, weights=weights, fit_drag=True)
        return fit.rms_m
    capped = replace(model, k_magnus=k_max)
    return fit_flight(t, xyz, c.omega_rad_s, capped, weights=weights, fit_drag=True).rms_m


def flight_rules_out(rms_bounded: list[float]) -> list[bool]:
    """Per candidate, whether its bounded-lift flight misses the arc clearly
    worse than the best candidate's (the yardstick)."""
    best = min(rms_bounded)
    return [r > ALIAS_FLIGHT_RATIO * best + ALIAS_FLIGHT_M for r in rms_bounded]


def distinct_readings(a: FloatArray, b: FloatArray, rel: float = SAME_RATE_REL,
             axis_deg: float = SAME_AXIS_DEG) -> bool:
    """Whether two spin vectors are different readings (rate or signed axis)."""
    ra, rb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if abs(ra - rb) > rel * max(ra, rb, 1e-9):
        return True
    if min(ra, rb) < 1e-9:
        return False
    cos = float(a @ b) / (ra * rb)
    return math.degrees(math.acos(min(max(cos, -1.0), 1.0))) > axis_deg


def choose_direction(t: FloatArray, xyz: FloatArray, weights: FloatArray,
                     axis: FloatArray, rates: list[float], model: FlightModel
                     ) -> list[Candidate]:
    """Fit the flight model (launch state, drag and Magnus constants free) with each
    signed rate about ``axis``; the most plausible first."""
    out = []
    for w in rates:
        om = w * axis
        free = fit_flight(t, xyz, om, model, weights=weights, fit_drag=True, fit_magnus=True)
        out.append(Candidate(om, free.rms_m, free.k_magnus))
    return sorted(out, key=lambda c: magnus_implausibility(c, model))


def magnus_implausibility(c: Candidate, model: FlightModel) -> float:
    """How far the Magnus constant this candidate needs is from a real ball's.

    The wrong sense of rotation needs a negative constant (the ball would curve
    the other way); a wrong alias of the right sense a constant several times
    off. Only a tie-break: real balls' lift ranges from none to 1.2× the
    model's, so a choice that rests on this alone is ``alias_ambiguous``.
    """
    if c.k_magnus_fit <= 0:
        return 10.0 + c.rms_m
    return abs(math.log(c.k_magnus_fit / model.k_magnus)) + 0.01 * c.rms_m


@dataclass
class SpinResult:
    """Outcome for one segment; ``omega_rad_s`` None when it could not be measured."""

    omega_rad_s: FloatArray | None
    markers_used: int
    residual_deg: float | None
    flags: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    candidates: list[Candidate] = field(default_factory=list)
    kinds_flipped: int = 0
    coverage_deg: float = 0.0
    phase_residual_deg: float | None = None  # residual_deg as an angle about the axis
    marker_axis_deg: float | None = None  # the markers' angle from the spin axis
    rate_drift_rad_s2: float = 0.0  # d|ω|/dt fitted (a spin decaying in flight)
    rate_time_s: float | None = None  # when omega_rad_s holds, where it drifts

    def omega_at(self, t: float) -> FloatArray | None:
        """The reading at time ``t``: ``omega_rad_s`` carried along its fitted
        drift (unchanged where none was fitted)."""
        om = self.omega_rad_s
        if om is None or self.rate_time_s is None or self.rate_drift_rad_s2 == 0.0:
            return om
        rate = float(np.linalg.norm(om))
        if rate == 0.0:
            return om
        return np.asarray(om * max(rate + self.rate_drift_rad_s2 * (t - self.rate_time_s),
                                   0.0) / rate)
    rotation: RotationFit | None = None  # the fit to the sightings (any alias of omega)
    method: str = "markers"  # "markers": marker centres; "smear": the smeared images
    # The best candidate left beside the reading where the evidence could not
    # rule it out (``alias_ambiguous``), and what decided among the aliases:
    # "markers", "images" (dot/X labels), "flight" (bounded lift) or "lift"
    # (the size of the lift alone: not evidence enough).
    runner_up: Candidate | None = None
    alias_decided_by: str | None = None

    @property
    def measured(self) -> bool:
        """A spin was read (a segment whose markers did not move has none)."""
        return self.omega_rad_s is not None and "no_rotation" not in self.flags


# A marker that turns more than this during one exposure is a smeared arc, not
# a mark: its mid-exposure centre is not where the ink is (METHOD.md's 7 mm
# marker covers ~20° of the ball; at 3 ms and 150 rps it sweeps 162°).
MAX_SMEAR_DEG = 90.0


def flag_marker_smear(res: SpinResult, exposure_s: float | None, phase: str) -> None:
    """Flag a segment whose measured spin smears the markers over more than
    :data:`MAX_SMEAR_DEG` in one exposure, saying which exposure would not."""
    if exposure_s is None or res.omega_rad_s is None:
        return
    rps = float(np.linalg.norm(res.omega_rad_s)) / TWO_PI
    sweep = 360.0 * rps * exposure_s
    if sweep > MAX_SMEAR_DEG:
        res.flags.append("marker_smear")
        res.warnings.append(
            f"{phase}: at {rps:.0f} rps a marker turns {sweep:.0f}° during the "
            f"{exposure_s * 1000:.2g} ms exposure, a smeared arc rather than a mark; the "
            f"spin is not trustworthy — record with an exposure of at most "
            f"{MAX_SMEAR_DEG / (360.0 * rps) * 1000:.2g} ms (more light, or a higher gain)")


# A reading whose best flight (launch, drag and Magnus constant free) misses the
# measured arc by more than this multiple of the best flight with the spin
# free, plus this margin (m), does not explain the ball's curve. The true axis
# fits within 1.09× and 0.17 mm on all 43 benchmark segments; 8 of the hard
# tier's 15 wrong marker readings miss by 3–126×.
FLIGHT_MISS_RATIO = 2.0
FLIGHT_MISS_M = 0.002


FreeFlight = Callable[[], FlightFit]  # the arc's free-spin fit, made when first asked for


def free_flight(t: FloatArray, xyz: FloatArray, w: FloatArray, model: FlightModel
                ) -> FreeFlight:
    """:func:`fit_free_spin` of one arc, fitted once however often it is asked for."""
    return functools.cache(lambda: fit_free_spin(t, xyz, model, w))


def check_against_flight(res: SpinResult, t: FloatArray, xyz: FloatArray, w: FloatArray,
                         model: FlightModel, phase: str, min_points: int = 8,
                         free_fit: FreeFlight | None = None) -> None:
    """Flag a reading the ball's own flight contradicts (``flight_disagrees``).

    The flight shows the spin's component across the velocity through the
    Magnus force, whatever the hall's constant: a reading about the wrong axis,
    or "no rotation" of a ball that curves like a spinning one (markers that
    sit on the spin axis do not move either), cannot fit the arc as well as a
    spin left free. "No rotation" so contradicted becomes "not measured".
    ``free_fit`` (:func:`free_flight` of the same arc) shares that fit between
    the readings of one segment.
    """
    if res.omega_rad_s is None or len(t) < min_points or "flight_disagrees" in res.flags:
        return
    still = "no_rotation" in res.flags
    free = (free_fit or free_flight(t, xyz, w, model))()
    # The direction choice (choose_direction) has usually flown this very spin.
    own_rms = next((c.rms_m for c in res.candidates
                    if np.allclose(c.omega_rad_s, res.omega_rad_s, rtol=1e-9, atol=0.0)), None)
    if own_rms is None:
        own_rms = fit_flight(t, xyz, res.omega_rad_s, model, weights=w, fit_drag=True,
                             fit_magnus=not still).rms_m
    if own_rms <= FLIGHT_MISS_RATIO * free.rms_m + FLIGHT_MISS_M:
        return
    res.flags.append("flight_disagrees")
    fits = (f"the arc is {own_rms * 1000:.1f} mm RMS from its best flight with that spin, "
            f"{free.rms_m * 1000:.1f} mm with the spin free")
    if still:
        res.flags.remove("no_rotation")
        res.omega_rad_s = None
        res.warnings.append(
            f"{phase}: the markers did not move, yet the ball curves as a spinning ball does "
            f"({fits}): the markers must sit on the spin axis; spin not measured")
    else:
        rps = float(np.linalg.norm(res.omega_rad_s)) / TWO_PI
        res.warnings.append(
            f"{phase}: the ball's flight contradicts the reading of {rps:.1f} rps ({fits}, "
            f"whatever the Magnus constant); its axis is doubtful")


def prefer_reading(markers: SpinResult, images: SpinResult, t: FloatArray, xyz: FloatArray,
                   w: FloatArray, model: FlightModel, phase: str,
                   flight_check: bool = True, free_fit: FreeFlight | None = None
                   ) -> SpinResult:
    """The marker centres' reading or the smeared images', for one segment.

    The images' wins where it is confident, where the markers gave none, or
    where the markers are known to be smeared beyond use (``marker_smear``).
    Where both are doubtful the ball's flight is asked (it shows the spin's
    axis across the velocity, whatever the images say): the one it contradicts
    (``flight_disagrees``) gives way to the one it does not. Otherwise the
    markers' reading is kept.
    """
    if not images.flags or markers.omega_rad_s is None or "marker_smear" in markers.flags:
        return images
    if flight_check:
        free_fit = free_fit or free_flight(t, xyz, w, model)
        for res in (markers, images):
            check_against_flight(res, t, xyz, w, model, phase, free_fit=free_fit)
        contradicted = [r.omega_rad_s is None or "flight_disagrees" in r.flags
                        for r in (markers, images)]
        if contradicted == [True, False]:
            images.warnings.append(
                f"{phase}: the marker centres' reading is contradicted by the ball's flight "
                f"and the smeared images' is not; the images' reading is kept, though it is "
                f"doubtful too ({', '.join(images.flags)})")
            return images
    markers.warnings.append(
        f"{phase}: fitting the smeared marker images gave no reading to trust either "
        f"({', '.join(images.flags)}); the markers' reading is kept")
    return markers


@dataclass(frozen=True)
class _Hypothesis:
    """One consistent reading of the sightings: kinds (signs), rotation, support."""

    signs: FloatArray  # +1 detector's kind kept, −1 swapped (dot ↔ X)
    fit: RotationFit
    markers_used: int
    residual_deg: float
    aliases: bool  # whether ω + k·2π·fps are still open


def _score(t: FloatArray, u: FloatArray, signs: FloatArray, fit: RotationFit
           ) -> tuple[int, float]:
    pred = predicted_dots(fit, t)
    err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", pred, u * signs[:, None]), -1, 1)))
    inl = err < 25.0
    return int(inl.sum()), float(np.sqrt(np.mean(err[inl] ** 2))) if inl.any() else 180.0


def _hypotheses_by_side(t: FloatArray, u: FloatArray, w: FloatArray, fps: float,
                        max_rate: float, normal: FloatArray) -> list[_Hypothesis]:
    """Dot and X circles apart: each sighting's side of the plane gives its kind."""
    signs = np.sign(u @ normal)
    signs[signs == 0] = 1.0
    if float(np.sum(w * signs)) < 0:
        signs = -signs  # keep the polarity most detector labels agree with
    uu = u * signs[:, None]
    # The normal as found (robust to stray sightings), not an SVD refit of the
    # signed set: on a small circle near the axis two strays tilt that by 60°.
    rate = ransac_rate(t, plane_angles(uu, normal), max_rate, max_gap_s=4.5 / fps)
    if rate is None:
        return []
    lat = math.asin(float(np.clip(np.average(uu @ normal, weights=w), -1, 1)))
    keep = rate.inliers
    fit = refine_rotation(t[keep], uu[keep], w[keep], normal, rate, lat)
    used, resid = _score(t, u, signs, fit)
    return [_Hypothesis(signs, fit, used, resid, aliases=True)]


def _hypotheses_by_phase(t: FloatArray, u: FloatArray, w: FloatArray, fps: float,
                         max_rate: float, normal: FloatArray) -> list[_Hypothesis]:
    """Dot and X on (nearly) one great circle: kinds cannot be told by position.

    Swapping a kind adds π to its angle, so the doubled angle is blind to
    labels: RANSAC on it gives 2ω. Each ω + k·π·fps within the limit is then a
    hypothesis whose phase decides every sighting's kind; the flight model
    chooses among them.
    """
    ang = plane_angles(u, normal)
    rate2 = ransac_rate(t, wrap(2 * ang), 2 * max_rate, max_gap_s=4.5 / fps,
                        tol_rad=math.radians(30.0))
    if rate2 is None:
        return []
    base = rate2.omega_rad_s / 2
    step = math.pi * fps
    out = []
    for k in range(-int(2 * max_rate / step) - 1, int(2 * max_rate / step) + 2):
        om = base + k * step
        if abs(om) > max_rate:
            continue
        phase0 = rate2.phase0 / 2
        alpha = rate2.alpha_rad_s2 / 2
        dt = t - rate2.t_ref
        pred = phase0 + om * dt + 0.5 * alpha * dt * dt
        signs = np.where(np.abs(wrap(ang - pred)) < math.pi / 2, 1.0, -1.0)
        if float(np.sum(w * signs)) < 0:
            signs, phase0 = -signs, phase0 + math.pi
        uu = u * signs[:, None]
        r = wrap(plane_angles(uu, normal) - (phase0 + om * dt + 0.5 * alpha * dt * dt))
        inl = np.abs(r) < math.radians(40)
        if inl.sum() < 3:
            continue
        rf = RateFit(om, phase0, rate2.t_ref, inl, float(np.sqrt(np.mean(r[inl] ** 2))), alpha)
        lat = math.asin(float(np.clip(np.average(uu @ normal, weights=w), -1, 1)))
        fit = refine_rotation(t[inl], uu[inl], w[inl], normal, rf, lat)
        used, resid = _score(t, u, signs, fit)
        out.append(_Hypothesis(signs, fit, used, resid, aliases=False))
    return out


Sighted = tuple[Candidate, RotationFit, FloatArray]  # a reading, its rotation, its kinds


def _alias_pool(t: FloatArray, u: FloatArray, w: FloatArray, hyps: list[_Hypothesis],
                fps: float, max_rate: float, min_markers: int, logits: FloatArray
                ) -> list[Sighted]:
    """Every hypothesis's whole alias family as readings of the sightings.

    For each signed rate ω + k·π·fps about a hypothesis's axis, the kinds are
    decided again from the rotation (an odd k swaps them every other frame);
    the reading's marker support and residual, and the detector labels'
    likelihood under its kinds, go with it. Readings of one spin found from
    several hypotheses are kept once, the better supported."""
    out: list[Sighted] = []
    for h in hyps:
        if h.markers_used < min_markers:
            continue
        rate_mag = float(np.linalg.norm(h.fit.omega_rad_s))
        axis = h.fit.omega_rad_s / rate_mag
        for rate in alias_rates(rate_mag, fps, max_rate, step_rad_s=math.pi * fps):
            if abs(rate - rate_mag) < 1e-9:
                fit, signs = h.fit, h.signs
            else:
                # The drift turns with the rate's sense.
                alpha = h.fit.alpha_rad_s2 * (1.0 if rate >= 0 else -1.0)
                fit = RotationFit(rate * axis, h.fit.u_ref, h.fit.t_ref, np.zeros(0), alpha)
                # The alias turns the dot by k·π more at every sample: an odd k
                # swaps the kinds where that is an odd multiple of π (every
                # other frame), an even k (the other sense) swaps none.
                extra = (rate - rate_mag) * (t - h.fit.t_ref)
                signs = h.signs * np.where(np.cos(extra) >= 0.0, 1.0, -1.0)
            used, resid = _score(t, u, signs, fit)
            if used < min_markers:
                continue
            cand = Candidate(rate * axis, math.nan, math.nan, markers_used=used,
                             residual_deg=resid, label_llr=label_log_likelihood(signs, logits))
            twin = next((i for i, (c, _, _) in enumerate(out)
                         if not distinct_readings(c.omega_rad_s, cand.omega_rad_s, rel=0.002,
                                         axis_deg=2.0)), None)
            if twin is None:
                out.append((cand, fit, signs))
            elif (used, -resid) > (out[twin][0].markers_used, -out[twin][0].residual_deg):
                out[twin] = (cand, fit, signs)
    return out


@dataclass
class AliasChoice:
    """The reading chosen among a segment's candidates and why."""

    best: Sighted
    candidates: list[Candidate]  # every candidate, the chosen first
    decided_by: str
    runner_up: Candidate | None = None  # the other reading left standing
    conflict: bool = False  # the images' choice needs a lift no ball has


def _choose_alias(pool: list[Sighted], t_traj: FloatArray, xyz_traj: FloatArray,
                  w_traj: FloatArray, model: FlightModel) -> AliasChoice:
    """Rule candidates out by the markers, then the images (dot/X labels), then
    the flight with the lift bounded; prefer by the lift's size only among
    what is left (and say so)."""
    max_used = max(c.markers_used for c, _, _ in pool)
    min_resid = min(c.residual_deg for c, _, _ in pool
                    if c.markers_used >= ALIAS_MARKER_SHARE * max_used)
    resid_cap = ALIAS_RESIDUAL_RATIO * min_resid + ALIAS_RESIDUAL_DEG
    by_markers = [c.markers_used < ALIAS_MARKER_SHARE * max_used or c.residual_deg > resid_cap
                  for c, _, _ in pool]
    live = [i for i, out in enumerate(by_markers) if not out]
    best_llr = max(pool[i][0].label_llr for i in live)
    by_images = [pool[i][0].label_llr < best_llr - IMAGE_LLR_DECIDES if i in live else False
                 for i in range(len(pool))]
    # The flight of every candidate the markers leave (the images' choice is
    # checked against it too).
    still = functools.cache(lambda: fit_flight(t_traj, xyz_traj, np.zeros(3), model,
                                               weights=w_traj, fit_drag=True))
    flown: dict[int, Candidate] = {}
    for i in live:
        c = pool[i][0]
        free = fit_flight(t_traj, xyz_traj, c.omega_rad_s, model, weights=w_traj,
                          fit_drag=True, fit_magnus=True)
        c = replace(c, rms_m=free.rms_m, k_magnus_fit=free.k_magnus)
        flown[i] = replace(c, rms_bounded_m=bounded_lift_rms(t_traj, xyz_traj, w_traj, c,
                                                             model, still))
    out_flight = dict(zip(live, flight_rules_out([flown[i].rms_bounded_m for i in live]),
                          strict=True))
    left = [i for i in live if not by_images[i] and not out_flight[i]]
    conflict = not left
    if conflict:  # the images' choice, though the flight doubts it
        left = [i for i in live if not by_images[i]]

    def ruled(i: int) -> str | None:
        if by_markers[i]:
            return "markers"
        if by_images[i]:
            return "images"
        return "flight" if out_flight[i] else None

    def rank(i: int) -> float:
        c = flown[i]
        return magnus_implausibility(c, model) + 0.03 * c.residual_deg

    left.sort(key=rank)
    chosen = left[0]
    rivals = [i for i in left[1:]
              if distinct_readings(flown[i].omega_rad_s, flown[chosen].omega_rad_s)]
    if rivals:
        decided = "lift"
    elif any(by_images[i] for i in live):
        decided = "images"
    elif any(out_flight[i] for i in live):
        decided = "flight"
    else:
        decided = "markers"
    cands = [replace(flown.get(i, pool[i][0]), ruled_out_by=ruled(i))
             for i in [chosen, *[j for j in range(len(pool)) if j != chosen]]]
    _, fit, signs = pool[chosen]
    return AliasChoice((cands[0], fit, signs), cands, decided,
                       runner_up=flown[rivals[0]] if rivals else None, conflict=conflict)


def measure_spin(
    t_sight: FloatArray, u_sight: FloatArray, w_sight: FloatArray,
    t_traj: FloatArray, xyz_traj: FloatArray, w_traj: FloatArray,
    fps: float, model: FlightModel, phase: str,
    max_rate_rps: float = 230.0, min_markers: int = 8,
    kind_logits: FloatArray | None = None, exposure_s: float | None = None,
) -> SpinResult:
    """Measure one segment's signed spin from its sightings and its trajectory.

    ``t_sight`` (M,), ``u_sight`` (M,3) unit dot directions (world),
    ``w_sight`` (M,) weights; ``t_traj``/``xyz_traj``/``w_traj`` the segment's
    measured ball centres for the direction choice. ``kind_logits`` (M,) is the
    images' evidence that each sighting's detected kind is right (log-odds;
    None: no evidence), which decides between readings the markers' positions
    cannot tell apart. ``exposure_s`` loosens the marker-scatter limit for
    markers smeared over the exposure.

    Every alias of a reading — the other sense (ω − 2π·fps) and the half-turn
    family (ω ± k·π·fps, kinds swapped every other frame) up to
    ``max_rate_rps`` — is a candidate. The marker fit rules out those that
    explain the sightings clearly worse, the detector's dot/X labels those they
    make unlikely, and the flight those that miss the arc with any real ball's
    lift (0 to 1.2× the model's constant). A choice that only the size of the
    lift makes is flagged ``alias_ambiguous`` and keeps its ``runner_up``.
    """
    res = SpinResult(None, len(t_sight), None)
    if len(t_sight) < min_markers:
        res.flags.append("few_markers")
        res.warnings.append(f"{phase}: only {len(t_sight)} marker sightings (need "
                            f"{min_markers}); spin not measured")
        return res
    order = np.argsort(t_sight, kind="stable")
    t, u, w = t_sight[order], u_sight[order], w_sight[order]
    logits = np.zeros(len(t)) if kind_logits is None else np.asarray(kind_logits, float)[order]
    spread = float(np.degrees(np.max(np.arccos(np.clip(u @ (u.mean(0) / np.linalg.norm(
        u.mean(0))), -1, 1)))))
    if spread < 8.0:
        res.flags.append("no_rotation")
        res.warnings.append(f"{phase}: the markers did not move (spread {spread:.1f}°): "
                            f"spin below what can be measured; axis undefined")
        res.omega_rad_s = np.zeros(3)
        res.residual_deg = spread
        return res
    max_rate = TWO_PI * max_rate_rps
    hyps: list[_Hypothesis] = []
    for normal_u, lat_sin in axis_candidates(u, w):
        hyps += (_hypotheses_by_side(t, u, w, fps, max_rate, normal_u) if lat_sin > 0.3
                 else _hypotheses_by_phase(t, u, w, fps, max_rate, normal_u))
    if not hyps:
        res.flags.append("rate_not_found")
        res.warnings.append(f"{phase}: no constant spin rate agrees with the sightings")
        return res
    planes = [fit_plane(u * h.signs[:, None], w) for h in hyps]
    res.coverage_deg = max(p.coverage_deg for p in planes)
    if not any(p.well_conditioned for p in planes):
        res.flags.append("ill_conditioned_plane")
        res.warnings.append(
            f"{phase}: marker sightings cover only {res.coverage_deg:.0f}° of the spin "
            f"circle (need ≥ 100°); axis not trustworthy, spin not reported")
        return res
    hyps = [h for h, p in zip(hyps, planes, strict=True) if p.well_conditioned]
    # A reading that explains well under half the sightings another one explains
    # is not a reading of them (a slow spin fits any flight; it must not win on
    # Magnus plausibility alone).
    most = max(h.markers_used for h in hyps)
    hyps = [h for h in hyps if h.markers_used >= 0.5 * most]
    pool = _alias_pool(t, u, w, hyps, fps, max_rate, min_markers, logits)
    if not pool:
        best_h = max(hyps, key=lambda h: h.markers_used)
        res.markers_used = best_h.markers_used
        res.flags.append("few_markers")
        res.warnings.append(f"{phase}: only {best_h.markers_used} sightings agree with one "
                            f"rotation; spin not measured")
        return res
    choice = _choose_alias(pool, t_traj, xyz_traj, w_traj, model)
    best, fit, signs = choice.best
    res.candidates = choice.candidates
    res.omega_rad_s = best.omega_rad_s
    if fit.alpha_rad_s2 != 0.0 and len(t_traj):
        # A spin that changes in flight is reported at the segment's mean time
        # (its mean rate): the rotation's own reference is the middle sighting.
        rate = float(np.linalg.norm(best.omega_rad_s))
        t_mid = float(np.mean(t_traj))
        res.omega_rad_s = best.omega_rad_s * max(
            rate + fit.alpha_rad_s2 * (t_mid - fit.t_ref), 0.0) / rate
        res.rate_drift_rad_s2 = fit.alpha_rad_s2
        res.rate_time_s = t_mid
    res.markers_used = best.markers_used
    res.residual_deg = best.residual_deg
    res.kinds_flipped = int(np.sum(signs < 0))
    res.rotation = fit
    res.alias_decided_by = choice.decided_by
    res.runner_up = choice.runner_up
    if choice.runner_up is not None:
        ru = choice.runner_up
        same_sense = float(ru.omega_rad_s @ best.omega_rad_s) > 0
        res.flags.append("alias_ambiguous")
        res.warnings.append(
            f"{phase}: {best.spin_rps:.1f} rps and {ru.spin_rps:.1f} rps "
            f"({'the same' if same_sense else 'the opposite'} sense) explain the marker "
            f"sightings alike; the detector's dot/X labels cannot tell them apart "
            f"(log-likelihoods {best.label_llr:.1f} and {ru.label_llr:.1f}), nor can the flight "
            f"with any real ball's lift ({best.rms_bounded_m * 1000:.1f} and "
            f"{ru.rms_bounded_m * 1000:.1f} mm RMS); {best.spin_rps:.1f} rps is preferred only "
            f"for its lift (Magnus constants {best.k_magnus_fit:.4f} and "
            f"{ru.k_magnus_fit:.4f}). A shorter exposure, a ball whose two markers differ "
            f"more, or a spin axis across the flight would decide it")
    elif choice.conflict:
        res.flags.append("magnus_ambiguous")
        res.warnings.append(
            f"{phase}: the images pick {best.spin_rps:.1f} rps, but its flight needs lift "
            f"outside a real ball's (Magnus constant {best.k_magnus_fit:.4f}, "
            f"{best.rms_bounded_m * 1000:.1f} mm RMS with the lift bounded against "
            f"{min(c.rms_bounded_m for c in choice.candidates) * 1000:.1f} mm for another "
            f"reading); the sense or the alias is uncertain")
    limit = marker_residual_limit_deg(best.spin_rps, exposure_s)
    if res.residual_deg is not None and res.residual_deg > limit:
        res.flags.append("high_marker_residual")
        res.warnings.append(
            f"{phase}: the markers scatter {res.residual_deg:.1f}° (RMS) about the fitted "
            f"rotation, over the {limit:.0f}° that "
            + (f"{best.spin_rps:.0f} rps at a {exposure_s * 1000:.2g} ms exposure allows"
               if exposure_s else "sharp markers allow") + "; the reading is doubtful")
    # Markers close to the axis turn on a small circle: the same direction
    # error is a larger error of phase, and the rate comes from the phase.
    rate_axis = best.omega_rad_s / max(float(np.linalg.norm(best.omega_rad_s)), 1e-12)
    colat = math.acos(min(abs(float(fit.u_ref @ rate_axis)), 1.0))
    res.marker_axis_deg = math.degrees(colat)
    res.phase_residual_deg = (res.residual_deg or 0.0) / max(math.sin(colat), 1e-3)
    if res.marker_axis_deg < NEAR_AXIS_DEG:
        res.flags.append("markers_near_axis")
        res.warnings.append(
            f"{phase}: the markers sit {res.marker_axis_deg:.0f}° from the spin axis (under "
            f"{NEAR_AXIS_DEG:.0f}°): they only turn on the spot, and the images cannot show "
            f"the rate; it is not a measurement")
    elif res.phase_residual_deg > MAX_PHASE_RESIDUAL_DEG:
        res.flags.append("markers_near_axis")
        res.warnings.append(
            f"{phase}: the markers sit {math.degrees(colat):.0f}° from the spin axis, so "
            f"their phase scatters by {res.phase_residual_deg:.0f}° (over "
            f"{MAX_PHASE_RESIDUAL_DEG:.0f}°); the rate is uncertain")
    if res.markers_used < 2 * min_markers:
        res.flags.append("low_marker_support")
    return res
