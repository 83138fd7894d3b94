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
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from .flight import FlightFit, FlightModel, fit_flight, fit_free_spin

FloatArray = NDArray[np.float64]
TWO_PI = 2.0 * math.pi
# Above this RMS scatter of the markers' phase about the axis the rate fit
# cannot be trusted (well-placed markers scatter by 2–10°).
MAX_PHASE_RESIDUAL_DEG = 35.0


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
    # Hypotheses from the closest pairs: every alias within the rate limit.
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
    # Unwrap the phase against time and fit it over the whole segment.
    # A sample's own time: aliases one half-frame apart must keep whole-frame
    # phase steps, which a median between two samples would break.
    t_ref = float(t[len(t) // 2])
    w_est = best_w
    phase0 = float(np.angle(np.sum(np.exp(1j * (angles - w_est * (t - t_ref))))))
    inl = np.ones(n, bool)
    for _ in range(4):
        pred = phase0 + w_est * (t - t_ref)
        r = wrap(angles - pred)
        inl = np.abs(r) < 2.5 * tol_rad
        if inl.sum() < 3:
            return None
        unwrapped = pred + r
        A = np.stack([np.ones(int(inl.sum())), t[inl] - t_ref], axis=1)
        phase0, w_est = np.linalg.lstsq(A, unwrapped[inl], rcond=None)[0]
    r = wrap(angles - (phase0 + w_est * (t - t_ref)))
    inl = np.abs(r) < 2.5 * tol_rad
    return RateFit(float(w_est), float(phase0), t_ref, inl,
                   float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else math.pi)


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


def predicted_dots(fit: RotationFit, t: FloatArray) -> FloatArray:
    """The fitted rotation's dot direction (N,3) at times ``t``."""
    rate = float(np.linalg.norm(fit.omega_rad_s))
    axis = fit.omega_rad_s / max(rate, 1e-12)
    return rotate_about(fit.u_ref, axis, rate * (np.asarray(t, float) - fit.t_ref))


def pole_signs(fit: RotationFit, t: FloatArray, u: FloatArray) -> FloatArray:
    """+1 where a dot direction (N,3) seen at ``t`` agrees with the fitted
    rotation's dot, −1 where it is the other pole (the sighting was the other
    marker): each sighting's kind decided again, as METHOD.md suggests."""
    return np.where(np.einsum("ij,ij->i", predicted_dots(fit, t), u) >= 0, 1.0, -1.0)


def _params_to_model(p: FloatArray, n0: FloatArray) -> tuple[FloatArray, float, float, float]:
    e1, e2 = _basis(n0)
    n = n0 + p[0] * e1 + p[1] * e2
    n /= np.linalg.norm(n)
    return n, float(p[2]), float(p[3]), float(p[4])


def refine_rotation(t: FloatArray, u: FloatArray, w: FloatArray, normal: FloatArray,
                    rate: RateFit, latitude: float) -> RotationFit:
    """Least squares on all sightings: axis (2 dof), rate, phase, latitude."""
    n0 = normal / np.linalg.norm(normal)

    def model(p: FloatArray) -> FloatArray:
        n, om, ph, lat = _params_to_model(p, n0)
        e1, e2 = _basis(n)
        ang = ph + om * (t - rate.t_ref)
        return np.asarray(math.sin(lat) * n + math.cos(lat) * (
            np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2))

    # Phase in the refined basis equals the plane basis phase at p=0.
    p0 = np.array([0.0, 0.0, rate.omega_rad_s, rate.phase0, latitude])
    sw = np.sqrt(w)[:, None]

    def resid(p: FloatArray) -> FloatArray:
        return np.asarray(((model(p) - u) * sw).ravel())

    sol = least_squares(resid, p0, loss="soft_l1", f_scale=0.08, x_scale=[0.01, 0.01, 10, 0.1,
                                                                           0.01])
    n, om, ph, lat = _params_to_model(sol.x, n0)
    pred = model(sol.x)
    ang_err = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", pred, u), -1, 1)))
    e1, e2 = _basis(n)
    u_ref = math.sin(lat) * n + math.cos(lat) * (math.cos(ph) * e1 + math.sin(ph) * e2)
    return RotationFit(om * n, u_ref, rate.t_ref, ang_err)


@dataclass(frozen=True)
class Candidate:
    """A signed spin vector and how well the flight model explains the arc with it."""

    omega_rad_s: FloatArray
    rms_m: float
    k_magnus_fit: float

    @property
    def spin_rps(self) -> float:
        return float(np.linalg.norm(self.omega_rad_s) / TWO_PI)


def alias_rates(omega: float, fps: float, max_rate_rad_s: float) -> list[float]:
    """All ω + k·2π·fps with |·| ≤ max: indistinguishable from the markers alone."""
    step = TWO_PI * fps
    k0 = -int(np.ceil((max_rate_rad_s + abs(omega)) / step)) - 1
    out = [omega + k * step for k in range(k0, -k0 + 1)]
    return sorted((w for w in out if abs(w) <= max_rate_rad_s), key=abs)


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
    off. Halls differ by tens of percent, so the fixed-constant residual
    decides only between equally plausible candidates.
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
    rotation: RotationFit | None = None  # the fit to the sightings (any alias of omega)
    method: str = "markers"  # "markers": marker centres; "smear": the smeared images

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
        pred = phase0 + om * (t - rate2.t_ref)
        signs = np.where(np.abs(wrap(ang - pred)) < math.pi / 2, 1.0, -1.0)
        if float(np.sum(w * signs)) < 0:
            signs, phase0 = -signs, phase0 + math.pi
        uu = u * signs[:, None]
        r = wrap(plane_angles(uu, normal) - (phase0 + om * (t - rate2.t_ref)))
        inl = np.abs(r) < math.radians(40)
        if inl.sum() < 3:
            continue
        rf = RateFit(om, phase0, rate2.t_ref, inl, float(np.sqrt(np.mean(r[inl] ** 2))))
        lat = math.asin(float(np.clip(np.average(uu @ normal, weights=w), -1, 1)))
        fit = refine_rotation(t[inl], uu[inl], w[inl], normal, rf, lat)
        used, resid = _score(t, u, signs, fit)
        out.append(_Hypothesis(signs, fit, used, resid, aliases=False))
    return out


def measure_spin(
    t_sight: FloatArray, u_sight: FloatArray, w_sight: FloatArray,
    t_traj: FloatArray, xyz_traj: FloatArray, w_traj: FloatArray,
    fps: float, model: FlightModel, phase: str,
    max_rate_rps: float = 240.0, min_markers: int = 8,
) -> SpinResult:
    """Measure one segment's signed spin from its sightings and its trajectory.

    ``t_sight`` (M,), ``u_sight`` (M,3) unit dot directions (world),
    ``w_sight`` (M,) weights; ``t_traj``/``xyz_traj``/``w_traj`` the segment's
    measured ball centres for the direction choice.
    """
    res = SpinResult(None, len(t_sight), None)
    if len(t_sight) < min_markers:
        res.flags.append("few_markers")
        res.warnings.append(f"{phase}: only {len(t_sight)} marker sightings (need "
                            f"{min_markers}); spin not measured")
        return res
    order = np.argsort(t_sight, kind="stable")
    t, u, w = t_sight[order], u_sight[order], w_sight[order]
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
    # Every hypothesis and alias goes to the flight model; the plausible one wins.
    pool: list[tuple[Candidate, _Hypothesis]] = []
    for h in hyps:
        if h.markers_used < min_markers:
            continue
        rate_mag = float(np.linalg.norm(h.fit.omega_rad_s))
        axis = h.fit.omega_rad_s / rate_mag
        rates = alias_rates(rate_mag, fps, max_rate) if h.aliases else [rate_mag]
        for c in choose_direction(t_traj, xyz_traj, w_traj, axis, rates, model):
            pool.append((c, h))
    if not pool:
        best_h = max(hyps, key=lambda h: h.markers_used)
        res.markers_used = best_h.markers_used
        res.flags.append("few_markers")
        res.warnings.append(f"{phase}: only {best_h.markers_used} sightings agree with one "
                            f"rotation; spin not measured")
        return res
    # Magnus plausibility first; the markers' own fit breaks near ties (a wrong
    # half-frame alias fits them a few degrees worse).
    pool.sort(key=lambda ch: magnus_implausibility(ch[0], model) + 0.03 * ch[1].residual_deg)
    best, h = pool[0]
    cands = [c for c, _ in pool]
    res.candidates = cands
    res.omega_rad_s = best.omega_rad_s
    res.markers_used = h.markers_used
    res.residual_deg = h.residual_deg
    res.kinds_flipped = int(np.sum(h.signs < 0))
    res.rotation = h.fit
    km_ratio = best.k_magnus_fit / model.k_magnus
    # Real balls: lift saturates at high spin, so the linear constant a flight
    # needs falls to ~0.2× at 150+ rps; anything in 0.12–4× is a ball.
    if len(cands) > 1 and magnus_implausibility(cands[1], model) < math.log(4.0) and \
            abs(magnus_implausibility(cands[1], model) - magnus_implausibility(best, model)) \
            < math.log(2.0):
        res.flags.append("magnus_ambiguous")
        res.warnings.append(
            f"{phase}: the flight is explained by {best.spin_rps:.1f} rps and by "
            f"{cands[1].spin_rps:.1f} rps (Magnus constants {best.k_magnus_fit:.4f} and "
            f"{cands[1].k_magnus_fit:.4f}); the sense of rotation is uncertain")
    elif not 0.12 < km_ratio < 4.0:
        res.flags.append("magnus_ambiguous")
        res.warnings.append(
            f"{phase}: the flight needs a Magnus constant {km_ratio:.2f}× a normal ball's "
            f"for {best.spin_rps:.1f} rps; the sense of rotation is uncertain")
    if res.residual_deg is not None and res.residual_deg > 10.0:
        res.flags.append("high_marker_residual")
    # Markers close to the axis turn on a small circle: the same direction
    # error is a larger error of phase, and the rate comes from the phase.
    rate_axis = best.omega_rad_s / max(float(np.linalg.norm(best.omega_rad_s)), 1e-12)
    colat = math.acos(min(abs(float(h.fit.u_ref @ rate_axis)), 1.0))
    res.phase_residual_deg = (res.residual_deg or 0.0) / max(math.sin(colat), 1e-3)
    if res.phase_residual_deg > MAX_PHASE_RESIDUAL_DEG:
        res.flags.append("markers_near_axis")
        res.warnings.append(
            f"{phase}: the markers sit {math.degrees(colat):.0f}° from the spin axis, so "
            f"their phase scatters by {res.phase_residual_deg:.0f}° (over "
            f"{MAX_PHASE_RESIDUAL_DEG:.0f}°); the rate is uncertain")
    if res.markers_used < 2 * min_markers:
        res.flags.append("low_marker_support")
    return res
