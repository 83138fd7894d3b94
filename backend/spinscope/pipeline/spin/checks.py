"""Checks of a reading: smeared markers, the marker-scatter limit, the ball's
flight, and the choice between the markers' and the smeared images' reading."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np

from ..flight import FlightFit, FlightModel, fit_flight, fit_free_spin
from .reading import SpinResult
from .sphere import TWO_PI, FloatArray

# Above this RMS scatter of the markers' phase about the axis the rate fit
# cannot be trusted (well-placed markers scatter by 2–10°).
MAX_PHASE_RESIDUAL_DEG = 35.0

# Markers closer than this to the spin axis turn on a circle too small to show
# the rate (on the far rig's 5–11 px ball, ≤ 1 px): never a measurement.
NEAR_AXIS_DEG = 10.0

# A reading whose agreeing sightings' weights (detector score × the place on
# the ball's image, 1 for a sure marker well inside the silhouette) sum to
# less than this rests on spots the detector doubted. On the physically based
# renderer's Bayer/JPEG serve the markers sat on the ball's shadowed limb and
# the detector marked the terminator instead: 16 of its faint spots (summing
# to 1.44) agreed with a confident 192 rps for 56. Wrong readings there summed
# to 1.1–3.4, right ones to 6.1 and more: docs/benchmarks.md, "The
# physically based renderer".
MIN_MARKER_WEIGHT = 5.0

# A reading whose markers turn less than this between frames, short of a
# whole turn (rates within ~5 rps of the frame rate at 226 fps), is what a
# thing fixed on the ball's image — a highlight, a shadow's edge, a marker
# on the axis — reads as: it is never confident. (A true spin there is above
# what serve machines give.)
STANDSTILL_DEG = 8.0


def near_standstill(spin_rps: float, fps: float) -> bool:
    """Whether ``spin_rps`` turns the ball within :data:`STANDSTILL_DEG` of a
    whole number (≥ 1) of turns per frame: stroboscopic standstill."""
    turns = spin_rps / fps
    k = round(turns)
    return k >= 1 and abs(turns - k) * 360.0 < STANDSTILL_DEG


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


# A marker's detection error does not change from frame to frame while the
# marker sits at the same place on the ball's image: it changes as the marker
# turns by about its own width (a 10 mm marker on a 40 mm ball: ~30°). So a
# segment has about one independent phase error per this much turn, however
# many frames saw it.
PHASE_DECORRELATION_DEG = 30.0

# What no scatter shows: a detection bias that drifts with the marker's place
# on the image (foreshortening, the light) tilts a fitted phase line by about
# this much over the segment (deg, one standard uncertainty). On the clean
# tier's near-still serve (2.5 rps, 0.9 turn before the bounce) the phase
# errors drifted by 3.3° and 0.3° over the arc on the draws whose markers
# scattered 1.3° (draws 0 and 8), by 10.5° on the one that scattered 5.3°
# (draw 16, which the scatter term covers).
PHASE_BIAS_DEG = 4.0

# A reading whose rate's standard uncertainty exceeds this share of the rate
# cannot promise the 3 % a confident reading must hold (2 σ), and is flagged.
MAX_RATE_UNCERTAINTY_REL = 0.015


def rate_uncertainty_rad_s(t: FloatArray, rate_rad_s: float, phase_residual_deg: float,
                           sightings: int) -> float:
    """Standard uncertainty (rad/s) of a rate fitted to marker phases.

    ``t`` (M,) the sightings' times, ``phase_residual_deg`` their RMS scatter of
    phase about the axis. A least-squares slope over a span T from n
    independent phases of scatter σ is uncertain by σ·√(12/n)/T; the phases of
    one marker are independent only once it has turned by
    :data:`PHASE_DECORRELATION_DEG`, so n is the turn over that (at least 2),
    and never more than the sightings or the distinct frames. A bias that
    drifts across the segment, which the scatter cannot show, adds
    :data:`PHASE_BIAS_DEG` over T in quadrature.
    """
    t = np.asarray(t, float)
    if len(t) < 2 or rate_rad_s <= 0.0:
        return math.inf
    span = float(t.max() - t.min())
    if span <= 0.0:
        return math.inf
    sweep_deg = math.degrees(rate_rad_s * span)
    n = min(max(sweep_deg / PHASE_DECORRELATION_DEG, 2.0), float(sightings),
            float(len(np.unique(np.round(t, 9)))))
    scatter = math.radians(phase_residual_deg) * math.sqrt(12.0 / max(n, 2.0)) / span
    return math.hypot(scatter, math.radians(PHASE_BIAS_DEG) / span)


def flag_rate_uncertain(res: SpinResult, t: FloatArray, phase: str) -> None:
    """Set ``res.rate_uncertainty_rad_s`` from its marker fit, flagging
    ``rate_uncertain`` where it is over :data:`MAX_RATE_UNCERTAINTY_REL` of the
    rate (a slow spin seen for under a turn or two: too few independent
    phases to pin its rate to 3 %)."""
    if res.omega_rad_s is None or res.phase_residual_deg is None:
        return
    rate = float(np.linalg.norm(res.omega_rad_s))
    sigma = rate_uncertainty_rad_s(t, rate, res.phase_residual_deg, res.markers_used)
    res.rate_uncertainty_rad_s = sigma
    if rate > 0.0 and sigma > MAX_RATE_UNCERTAINTY_REL * rate:
        span = float(np.ptp(t))
        turns = rate * span / TWO_PI
        res.flags.append("rate_uncertain")
        res.warnings.append(
            f"{phase}: {rate / TWO_PI:.2f} ± {sigma / TWO_PI:.2f} rps — the markers were "
            f"followed for {turns:.1f} turn{'s' if turns >= 1.05 else ''} ({span:.2f} s) "
            f"with {res.phase_residual_deg:.0f}° of phase scatter, too little to hold the "
            f"rate to 3 %; a longer view of the flight (cameras that see more of it) or a "
            f"faster spin would pin it")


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
