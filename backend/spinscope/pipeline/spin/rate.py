"""The rate from the sightings' phase about an axis (METHOD.md step 11):
RANSAC over pairs, a phase fitted over the segment (a spin decaying in flight
included), the joint refinement of axis, rate, phase and latitude, and the
hypotheses (kinds + rotation) of one axis."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from .sphere import TWO_PI, FloatArray, _basis, plane_angles, rotate_about, wrap

# A spin's rate changes in flight by at most this share per second (air
# friction: 0.1–0.9 /s measured for table-tennis balls).
MAX_RATE_DRIFT_PER_S = 1.5


@dataclass(frozen=True)
class RateFit:
    """Rate about the plane normal (rad/s, signed), its phase at t_ref and support."""

    omega_rad_s: float
    phase0: float
    t_ref: float
    inliers: NDArray[np.bool_]
    residual_rad: float
    alpha_rad_s2: float = 0.0  # the rate's change per second (a spin decaying in flight)


def _hypotheses(dpsi: FloatArray, dt: FloatArray, max_rate_rad_s: float,
                iterations: int) -> FloatArray:
    """The rates to vote on, in order: every alias within the limit of each of
    the closest pairs."""
    order = np.argsort(dt)
    seeds = order[: min(len(order), iterations)]
    out = []
    for s in seeds:
        kmax = int(np.ceil(max_rate_rad_s * dt[s] / TWO_PI)) + 1
        w = (dpsi[s] + TWO_PI * np.arange(-kmax, kmax + 1)) / dt[s]
        out.append(w[np.abs(w) <= max_rate_rad_s])
    return np.concatenate(out) if out else np.zeros(0)


def _vote(dpsi: FloatArray, dt: FloatArray, max_rate_rad_s: float, tol_rad: float,
          iterations: int) -> float:
    """The constant rate most pairs (angle steps ``dpsi`` over ``dt``) agree
    with: hypotheses from the closest pairs, every alias within the limit; the
    first of the best where several tie. Compiled (:func:`_vote_scores`):
    :func:`_vote_loop` is the numpy reference, the same scores to the last
    bit, ~10× slower — this was 60 % of a serve's spin stage."""
    hyps = _hypotheses(dpsi, dt, max_rate_rad_s, iterations)
    if not len(hyps):
        return 0.0
    scores = _vote_scores(np.ascontiguousarray(dpsi, np.float64),
                          np.ascontiguousarray(dt, np.float64), hyps, float(tol_rad))
    return float(hyps[int(np.argmax(scores))])


@numba.njit(cache=True)
def _block_sum(a: FloatArray, lo: int, n: int) -> float:  # pragma: no cover (compiled)
    """numpy's ``pairwise_sum`` on a block of at most 128 values."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=True)
def _pairwise_sum(a: FloatArray) -> float:  # pragma: no cover (compiled)
    """numpy's own summation (``pairwise_sum`` in its umath loops: halves, cut
    to multiples of 8, down to blocks of 128), so that a compiled score is the
    one ``np.sum`` gives, rounding included. Its recursion unrolled on a stack
    (numba's cache and recursion do not mix)."""
    n = a.shape[0]
    if n <= 128:
        return _block_sum(a, 0, n)
    # post-order walk: a node's value is the sum of its two halves' values
    stack_lo = np.empty(128, np.int64)
    stack_n = np.empty(128, np.int64)
    stack_state = np.empty(128, np.int64)
    values = np.empty(128)
    top = 0
    stack_lo[0], stack_n[0], stack_state[0] = 0, n, 0
    vtop = 0
    while top >= 0:
        lo, m, state = stack_lo[top], stack_n[top], stack_state[top]
        if m <= 128:
            values[vtop] = _block_sum(a, lo, m)
            vtop += 1
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if state == 0:  # first the left half
            stack_state[top] = 1
            top += 1
            stack_lo[top], stack_n[top], stack_state[top] = lo, n2, 0
        elif state == 1:  # then the right half
            stack_state[top] = 2
            top += 1
            stack_lo[top], stack_n[top], stack_state[top] = lo + n2, m - n2, 0
        else:  # both done: their sum
            right = values[vtop - 1]
            left = values[vtop - 2]
            vtop -= 2
            values[vtop] = left + right
            vtop += 1
            top -= 1
    return values[0]


@numba.njit(cache=True)
def _vote_scores(dpsi: FloatArray, dt: FloatArray, hyps: FloatArray, tol: float
                 ) -> FloatArray:  # pragma: no cover (compiled)
    """Each hypothesis's score: Σ max(0, 1 − |wrap(dpsi − w·dt)| / tol), the
    wrap being Python's float ``%`` (fmod, moved to the divisor's sign), which
    is numpy's ``mod``."""
    n = dpsi.shape[0]
    two_pi = 2.0 * math.pi
    vals = np.empty(n)
    out = np.empty(hyps.shape[0])
    for h in range(hyps.shape[0]):
        w = hyps[h]
        for i in range(n):
            m = ((dpsi[i] - w * dt[i]) + math.pi) % two_pi  # Python's mod, as numpy's
            r = abs(m - math.pi)
            v = 1.0 - r / tol
            vals[i] = v if v > 0.0 else 0.0
        out[h] = _pairwise_sum(vals)
    return out


def compile_kernels() -> None:
    """Compile :func:`_vote_scores` for the arguments :func:`_vote` gives it
    (or load it from numba's cache): a worker does this as it starts."""
    a1, f = numba.types.float64[::1], numba.types.float64
    _vote_scores.compile((a1, a1, a1, f))


def _vote_loop(dpsi: FloatArray, dt: FloatArray, max_rate_rad_s: float, tol_rad: float,
               iterations: int) -> float:
    """:func:`_vote`, one hypothesis at a time."""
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
# A constant rate whose phase residual is within this factor of the drifting
# one's (on as many sightings) explains the segment as well: no drift.
DRIFT_MIN_GAIN = 1.15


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
    if alpha != 0.0 and inl.sum() >= 3:
        # The drift is kept only where the sightings show it: a constant rate
        # refitted on the same inliers must keep fewer of them, or fit them
        # clearly worse (a spin that does not decay gains nothing from it).
        dt_in = t[inl] - t_ref
        unwrapped = pred[inl] + r[inl]
        ph_lin, w_lin = np.linalg.lstsq(np.stack([np.ones(len(dt_in)), dt_in], axis=1),
                                        unwrapped, rcond=None)[0]
        r_lin = wrap(angles - (ph_lin + w_lin * (t - t_ref)))
        inl_lin = np.abs(r_lin) < 2.5 * tol_rad
        rms = float(np.sqrt(np.mean(r[inl] ** 2)))
        rms_lin = float(np.sqrt(np.mean(r_lin[inl_lin] ** 2))) if inl_lin.any() else math.pi
        if inl_lin.sum() >= inl.sum() and rms_lin <= DRIFT_MIN_GAIN * rms:
            phase0, w_est, alpha, r, inl = float(ph_lin), float(w_lin), 0.0, r_lin, inl_lin
    return RateFit(float(w_est), float(phase0), t_ref, inl,
                   float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else math.pi, alpha)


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
class _Hypothesis:
    """One consistent reading of the sightings: kinds (signs), rotation, support."""

    signs: FloatArray  # +1 detector's kind kept, −1 swapped (dot ↔ X)
    fit: RotationFit
    markers_used: int
    residual_deg: float
    aliases: bool  # whether ω + k·2π·fps are still open


# A sighting this close (deg) to the fitted rotation's marker agrees with it.
AGREE_DEG = 25.0


def _errors_deg(t: FloatArray, u: FloatArray, signs: FloatArray, fit: RotationFit
                ) -> FloatArray:
    pred = predicted_dots(fit, t)
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", pred, u * signs[:, None]),
                                        -1, 1)))


def agreeing(fit: RotationFit, t: FloatArray, u: FloatArray, signs: FloatArray
             ) -> NDArray[np.bool_]:
    """Which sightings (kinds ``signs``) lie within :data:`AGREE_DEG` of ``fit``."""
    return _errors_deg(t, u, signs, fit) < AGREE_DEG


def _score(t: FloatArray, u: FloatArray, signs: FloatArray, fit: RotationFit
           ) -> tuple[int, float]:
    err = _errors_deg(t, u, signs, fit)
    inl = err < AGREE_DEG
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
