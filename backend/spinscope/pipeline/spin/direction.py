"""Which alias of a reading (METHOD.md step 12, and beyond): every candidate
of the other-sense and half-turn families, ruled out by the markers, the
detector's dot/X labels and the flight with a real ball's bounded lift."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..flight import FlightFit, FlightModel, fit_flight
from .rate import RotationFit, _Hypothesis, _score
from .sphere import TWO_PI, FloatArray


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


# The smeared images judge candidates (their rotations) by the share of the
# images' variance each explains (None where they cannot say): a marker's arc
# during the exposure is |ω|·exposure long, which no alias shares.
SmearJudge = Callable[[list[RotationFit]], list[float] | None]
# The images rule a candidate out where the best explains them this many
# times better (the smeared-image fit's own margin).
SMEAR_MARGIN = 1.2
# ... and are asked only where two candidates' arcs differ by this much (deg).
SMEAR_MIN_SWEEP_DIFF_DEG = 20.0


def _choose_alias(pool: list[Sighted], t_traj: FloatArray, xyz_traj: FloatArray,
                  w_traj: FloatArray, model: FlightModel, judge: SmearJudge | None = None,
                  exposure_s: float | None = None) -> AliasChoice:
    """Rule candidates out by the markers, then the images (dot/X labels), then
    the flight with the lift bounded, then (where ``judge`` can say) the
    smeared images; prefer by the lift's size only among what is left (and
    say so)."""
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
        if out_flight[i]:
            return "flight"
        return "smear" if i in by_smear else None

    def rank(i: int) -> float:
        c = flown[i]
        return magnus_implausibility(c, model) + 0.03 * c.residual_deg

    left.sort(key=rank)
    by_smear: set[int] = set()
    rivals = [i for i in left[1:]
              if distinct_readings(flown[i].omega_rad_s, flown[left[0]].omega_rad_s)]
    if rivals and judge is not None and exposure_s:
        sweeps = [360.0 * flown[i].spin_rps * exposure_s for i in left]
        if max(sweeps) - min(sweeps) >= SMEAR_MIN_SWEEP_DIFF_DEG:
            explained = judge([pool[i][1] for i in left])
            if explained is not None and max(explained) > 0:
                top = max(explained)
                by_smear = {i for i, e in zip(left, explained, strict=True)
                            if e * SMEAR_MARGIN < top}
                left = [i for i in left if i not in by_smear]
    chosen = left[0]
    rivals = [i for i in left[1:]
              if distinct_readings(flown[i].omega_rad_s, flown[chosen].omega_rad_s)]
    if rivals:
        decided = "lift"
    elif by_smear:
        decided = "smear"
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
