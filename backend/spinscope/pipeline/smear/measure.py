"""The images' reading of a segment: the candidates refined, the best and its
margin, and the reading as a segment result with its own flags (stage 5)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..flight import FlightModel
from ..spin import (
    TWO_PI,
    RotationFit,
    SpinResult,
    _fibonacci_hemisphere,
    axis_candidates,
    bounded_lift_rms,
    choose_direction,
    flight_rules_out,
)
from .model import SEARCH_RHO_RAD, _solve_darkness, coverage
from .search import SmearCandidate, SmearFit, coarse_search, frame_phase_offsets, refine
from .views import BallViews, FloatArray

# Below this ratio of explained variance another reading is as good as the best.
MIN_MARGIN = 1.2

# A frame-view agrees with a reading when its own smear sits within this phase
# of it; a reading needs at least this share of agreeing frame-views.
AGREE_DEG = 25.0
MIN_AGREEING_SHARE = 0.5

# The smears of a good reading sit within this RMS phase of the fit (the
# frame-by-frame phase of a faint arc scatters by 10–15°).
MAX_SMEAR_PHASE_RESIDUAL_DEG = 20.0

# Markers that turn on a circle smaller than this (px) about the axis hardly
# move in the images: the rate cannot be read from them.
MIN_MARKER_CIRCLE_PX = 1.5


@dataclass(frozen=True)
class SmearMeasurement:
    """The images' reading of one segment's spin."""

    fit: SmearFit
    runner_up: SmearFit | None  # the best reading at another rate
    phase_offsets_deg: FloatArray  # per frame-view (see frame_phase_offsets)
    frame_gain: FloatArray
    ball_radius_px: float = math.nan  # median over the frame-views

    @property
    def marker_colat_rad(self) -> float:
        """Angle between the fitted markers and the spin axis (either pole)."""
        return math.acos(min(1.0, abs(float(self.fit.dot_ref @ self.fit.axis))))

    @property
    def marker_circle_px(self) -> float:
        """Radius (px) of the circle the markers turn on about the axis, as the
        cameras see it (NaN where the ball's size is not known)."""
        return self.ball_radius_px * math.sin(self.marker_colat_rad)

    @property
    def margin(self) -> float:
        """How much more of the images' variance the best reading explains than
        the best one at another rate (∞ with no other)."""
        if self.runner_up is None or self.runner_up.explained <= 0:
            return math.inf
        return self.fit.explained / self.runner_up.explained

    @property
    def agreeing(self) -> NDArray[np.bool_]:
        """Frame-views whose own smear sits within :data:`AGREE_DEG` of the fit."""
        return np.asarray((self.frame_gain > 0) & (np.abs(self.phase_offsets_deg) <= AGREE_DEG))

    @property
    def phase_residual_deg(self) -> float:
        ok = self.agreeing
        return float(np.sqrt(np.mean(self.phase_offsets_deg[ok] ** 2))) if ok.any() else 180.0

    @property
    def convincing(self) -> bool:
        """Clearly better than any other rate, and most frames agree with it."""
        return self.margin >= MIN_MARGIN and \
            float(self.agreeing.mean()) >= MIN_AGREEING_SHARE and \
            self.phase_residual_deg <= MAX_SMEAR_PHASE_RESIDUAL_DEG


def distinct(a: FloatArray, b: FloatArray, rel: float = 0.03) -> bool:
    """Whether two spin vectors (rad/s) are different readings, not one."""
    return float(np.linalg.norm(a - b)) > rel * max(float(np.linalg.norm(a)),
                                                     float(np.linalg.norm(b)), 1.0)


def _refine_best(views: BallViews, cands: list[SmearCandidate], fits: list[SmearFit],
                 refine_top: int, workers: int = 1) -> list[SmearFit]:
    """Refine the best distinct candidates (and the best one at another rate).

    With ``workers`` > 1, the next two candidates that no refined reading
    covers are refined side by side; the second's fit is kept only where the
    first's does not cover it either, which is what refining them one after
    the other gives."""
    cands = sorted(cands, key=lambda c: -c.score)

    def same(f: SmearFit, c: SmearCandidate) -> bool:
        # Within ~10° (or 20 % in rate) of a refined reading: refining it finds that one.
        return float(np.linalg.norm(f.omega_vec - c.omega_rad_s * c.axis)) < \
            0.2 * abs(f.omega_rad_s)

    fits = list(fits)
    new = 0
    todo = list(cands)
    pool = ThreadPoolExecutor(max_workers=2) if workers > 1 else None
    try:
        while new < refine_top:
            todo = [c for c in todo if not any(same(f, c) for f in fits)]
            if not todo:
                break
            pair = todo[:2] if pool is not None and new + 1 < refine_top else todo[:1]
            if len(pair) == 2:
                assert pool is not None
                first, second = pool.map(lambda c: refine(views, c), pair)
            else:
                first, second = refine(views, pair[0]), None
            fits.append(first)
            new += 1
            todo = todo[1:]
            if second is not None and not same(first, pair[1]):
                fits.append(second)
                new += 1
                todo = todo[1:]
    finally:
        if pool is not None:
            pool.shutdown()
    fits.sort(key=lambda f: -f.explained)
    # The best reading must meet the best one at another rate, refined too.
    if not any(distinct(f.omega_vec, fits[0].omega_vec) for f in fits[1:]):
        other = [c for c in cands if distinct(c.omega_rad_s * c.axis, fits[0].omega_vec)]
        if other:
            fits.append(refine(views, other[0]))
    return fits


def _with_mirror(views: BallViews, fits: list[SmearFit]) -> list[SmearFit]:
    """Add the best reading's mirror, refined: the same rate the other way
    round its axis. An arc's length cannot tell the two senses apart, and a
    search that starts from axes 20° off can settle in the wrong one's basin."""
    best = fits[0]
    if any(not distinct(f.omega_vec, -best.omega_vec, rel=0.1) for f in fits[1:]):
        return fits
    rate = abs(best.spin_rps)
    cands = coarse_search(views, best.axis, rate * 1.03, rate * 0.97, bucket_rps=0.06 * rate,
                          keep=4)
    mirror = [c for c in cands if c.omega_rad_s * best.omega_rad_s < 0]
    if not mirror:
        return fits
    return sorted([*fits, refine(views, mirror[0])], key=lambda f: -f.explained)


def _measurement(views: BallViews, fits: list[SmearFit]) -> SmearMeasurement:
    best = fits[0]
    others = sorted((f for f in fits[1:] if distinct(f.omega_vec, best.omega_vec)),
                    key=lambda f: -f.explained)
    offsets, gain = frame_phase_offsets(views, best)
    radius = math.nan if views.radius_px is None else float(np.median(views.radius_px))
    return SmearMeasurement(best, others[0] if others else None, offsets, gain, radius)


def measure_smear(views: BallViews, axes: Sequence[FloatArray], max_rate_rps: float,
                  min_rate_rps: float = 20.0, grid_axes: int = 40, per_axis: int = 4,
                  refine_top: int = 4, workers: int = 2) -> SmearMeasurement | None:
    """The images' best reading of the spin, with the best reading at another rate.

    The axes in ``axes`` (e.g. the marker fit's) are searched first; when their
    best reading is not convincing, a coarser search over ``grid_axes`` axes
    spread over the sphere adds the three best of those. The best reading's
    mirror (its rate the other way round its axis) is always refined too. None
    with no reading. The axes are searched ``workers`` at a time.
    """
    def search(v: BallViews, axes: Sequence[FloatArray], **kw: Any) -> list[list[SmearCandidate]]:
        # The axes side by side: the search is compiled code and BLAS, which
        # leave the interpreter free (7 axes of the 3 ms serve: 6.4 -> 3.4 s
        # on 2 cores). Where the two segments are read side by side too, the
        # one with more axes gets the larger share of the cores.
        def one(axis: FloatArray) -> list[SmearCandidate]:
            return coarse_search(v, np.asarray(axis, float), max_rate_rps, min_rate_rps, **kw)
        if workers <= 1 or len(axes) <= 1:
            return [one(a) for a in axes]
        with ThreadPoolExecutor(max_workers=min(workers, len(axes))) as pool:
            return list(pool.map(one, axes))

    cands: list[SmearCandidate] = [c for found in search(views, axes, keep=per_axis)
                                   for c in found]
    fits = _with_mirror(views, _refine_best(views, cands, [], refine_top, workers)) \
        if cands else []
    m = _measurement(views, fits) if fits else None
    if grid_axes and (m is None or not m.convincing):
        grid = list(_fibonacci_hemisphere(grid_axes))
        coarse = [(found[0].score, axis) for found, axis in zip(
            search(views.thinned(), grid, bucket_rps=20.0, step_rps=0.25, keep=1), grid,
            strict=True) if found]
        coarse.sort(key=lambda sa: -sa[0])
        cands += [c for found in search(views, [a for _, a in coarse[:3]], keep=per_axis)
                  for c in found]
        if cands:
            fits = _with_mirror(views, _refine_best(views, cands, fits, refine_top, workers))
            m = _measurement(views, fits)
    return m


def fit_near(views: BallViews, omega: FloatArray, rate_window: float = 0.03,
             axis_tol_deg: float = 4.0, keep: int = 4) -> SmearFit | None:
    """The images' best reading close to a spin ω (rad/s, (3,)) given from
    elsewhere (e.g. the segment across the bounce): its axis within
    ``axis_tol_deg``, its rate within ``rate_window``, its sense. None where
    no phase there darkens the images."""
    rate = float(np.linalg.norm(omega))
    if rate <= 0:
        return None
    rps = rate / TWO_PI
    cands = [c for c in coarse_search(views, omega / rate, rps * (1 + rate_window),
                                      rps * (1 - rate_window), bucket_rps=rps * rate_window,
                                      keep=keep)
             if c.omega_rad_s > 0]
    return refine(views, cands[0], axis_tol_deg=axis_tol_deg, rate_window=rate_window) \
        if cands else None


def images_rule_out(views: BallViews, own: SmearFit, omega: FloatArray) -> bool | None:
    """Whether the images rule out the spin ω (rad/s, e.g. the other segment's
    reading carried across the bounce) against their own reading ``own``:
    True where the best reading near ω (:func:`fit_near`) explains them
    :data:`MIN_MARGIN` times less than ``own``, False where it explains them
    about as well or better, None where nothing near ω could be fitted.
    """
    near = fit_near(views, omega)
    if near is None:
        return None
    return own.explained >= MIN_MARGIN * near.explained


def smear_axes(u: FloatArray, w: FloatArray, marker_fit: SpinResult,
               flight_axis: FloatArray | None = None, min_sep_deg: float = 8.0
               ) -> list[FloatArray]:
    """Axes to search: the sightings' plane fits, the marker fit's readings,
    then ``flight_axis`` (the spin across the velocity that the arc's curve
    shows, :meth:`FlightFit.spin_axis_across`), which is there when markers
    seen on a small ball point nowhere near the true axis."""
    axes = [a for a, _ in axis_candidates(u, w, k=4)] if len(u) >= 3 else []
    for c in marker_fit.candidates:
        n = float(np.linalg.norm(c.omega_rad_s))
        if n > 0:
            axes.append(c.omega_rad_s / n)
    if flight_axis is not None:
        axes.append(flight_axis)
    out: list[FloatArray] = []
    for a in axes:
        if all(abs(float(a @ b)) < math.cos(math.radians(min_sep_deg)) for b in out):
            out.append(np.asarray(a, float))
    return out


def spin_from_smear(m: SmearMeasurement, t_traj: FloatArray, xyz_traj: FloatArray,
                    w_traj: FloatArray, model: FlightModel, phase: str,
                    min_markers: int = 8) -> SpinResult:
    """The images' reading as a segment result, with its own confidence flags.

    ``markers_used`` counts the frame-views whose smear agrees with the fit;
    ``residual_deg`` is their RMS phase offset about the axis. The sense of
    rotation comes from the images; the flight model is asked too, and a
    disagreement is flagged.
    """
    fit = m.fit
    omega = fit.omega_vec
    agree = m.agreeing
    res = SpinResult(omega, int(agree.sum()), m.phase_residual_deg)
    res.phase_residual_deg = m.phase_residual_deg
    res.method = "smear"
    res.rotation = RotationFit(omega, fit.dot_ref, fit.t_ref, np.zeros(0))
    readings = [omega, -omega] + ([m.runner_up.omega_vec] if m.runner_up is not None else [])
    cands = []
    for om in readings:
        rate = float(np.linalg.norm(om))
        cands += choose_direction(t_traj, xyz_traj, w_traj, om / rate, [rate], model)
    # The flight judges the sense with the lift bounded to a real ball's
    # (none to 1.2× the model's): the other sense is the yardstick.
    cands = [replace(c, rms_bounded_m=bounded_lift_rms(t_traj, xyz_traj, w_traj, c, model))
             for c in cands]
    res.candidates = cands
    rps = fit.spin_rps
    own_out, flipped_out = flight_rules_out([c.rms_bounded_m for c in cands[:2]])
    # Where the images cannot tell the sense (the runner-up is the same spin
    # reversed), the flight decides it, as for marker readings (METHOD step 12).
    reversed_second = m.runner_up is not None and \
        not distinct(m.runner_up.omega_vec, -omega, rel=0.05)
    if m.margin < MIN_MARGIN and m.runner_up is not None and \
            not (reversed_second and flipped_out):
        res.flags.append("smear_ambiguous")
        res.runner_up = cands[2]  # the runner-up's flight (the other evidence may choose)
        res.warnings.append(
            f"{phase}: the smeared markers read {rps:.1f} rps, but "
            f"{m.runner_up.spin_rps:.1f} rps explains the images almost as well "
            f"({fit.explained:.3f} vs {m.runner_up.explained:.3f} of their variance)")
    if own_out:
        res.flags.append("magnus_ambiguous")
        res.warnings.append(
            f"{phase}: the smeared markers turn one way ({rps:.1f} rps) but the flight "
            f"curves as if the ball spun the other way; the sense of rotation is uncertain")
    if m.phase_residual_deg > MAX_SMEAR_PHASE_RESIDUAL_DEG:
        res.flags.append("high_marker_residual")
    if m.marker_circle_px < MIN_MARKER_CIRCLE_PX:
        res.flags.append("markers_near_axis")
        res.warnings.append(
            f"{phase}: the markers sit {math.degrees(m.marker_colat_rad):.0f}° from the spin "
            f"axis and turn on a circle "
            f"of {m.marker_circle_px:.1f} px radius in the images (under "
            f"{MIN_MARKER_CIRCLE_PX:.1f} px): the rate is uncertain")
    if res.markers_used < 2 * min_markers or agree.mean() < MIN_AGREEING_SHARE:
        res.flags.append("low_marker_support")
    res.warnings.append(
        f"{phase}: measured from the smeared marker arcs ({fit.spin_rps:.1f} rps; "
        f"{res.markers_used} of {len(agree)} camera frames agree within {AGREE_DEG:.0f}°, RMS "
        f"{m.phase_residual_deg:.0f}°), the exposure being too long for marker centres")
    return res


def explained_by(views: BallViews, omega: FloatArray, dot_ref: FloatArray,
                 rhos: Sequence[float] = (0.12, SEARCH_RHO_RAD, 0.3)) -> float:
    """The share of the images' variance that markers turning at ω (rad/s,
    (3,)) with the dot at ``dot_ref`` at ``views.t_ref`` explain, their
    darkness solved linearly, at the best of a few marker sizes: no search,
    for telling readings the marker centres give alike (the arcs' lengths
    differ) quickly apart."""
    rate = float(np.linalg.norm(omega))
    if rate <= 0:
        return 0.0
    y = np.concatenate(views.y)
    total = float(np.sum((y - y.mean()) ** 2))
    best = -math.inf
    for rho in rhos:
        _, r = _solve_darkness(y, *coverage(views, rate, omega / rate, dot_ref, rho))
        best = max(best, 1.0 - float(r @ r) / max(total, 1e-12))
    return best

