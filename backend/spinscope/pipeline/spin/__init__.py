"""Spin axis, rate and direction of one segment (METHOD.md steps 10–12).

The package's modules, one concept each:

- ``sphere``: directions on the ball (plane bases, angles, the spin-plane fit,
  rotations).
- ``axis``: the spin plane's normal, blind to dot/X labels (weighted variance
  of |n·u| over the hemisphere, refined without the sightings off its circle).
- ``rate``: the sightings' phase about an axis — RANSAC over pairs of
  sightings, the phase unwrapped and fitted over the segment (with the rate's
  drift where the spin decays in flight), the joint refinement of axis, rate,
  phase and latitude; the kinds decided by side of the plane or by phase.
- ``direction``: which alias — the other sense (ω − 2π·fps) and the half-turn
  family (ω ± k·π·fps, kinds swapped every other frame) up to the rate
  limit, ruled out by the markers, the detector's dot/X labels and the flight
  with a real ball's bounded lift; a choice only the lift's size makes is
  ``alias_ambiguous``.
- ``checks``: smeared markers, the marker-scatter limit, the ball's flight
  against a reading, the markers' reading against the smeared images'.
- ``reading`` and ``measure``: a segment's outcome, and the whole measurement.
"""

from __future__ import annotations

from .axis import _GRID as _GRID
from .axis import _axis_cost as _axis_cost
from .axis import _refine_axis as _refine_axis
from .axis import _robust_axis as _robust_axis
from .axis import axis_candidates
from .checks import (
    FLIGHT_MISS_M,
    FLIGHT_MISS_RATIO,
    MARKER_RESIDUAL_DEG,
    MARKER_RESIDUAL_PER_SWEEP,
    MAX_PHASE_RESIDUAL_DEG,
    MAX_SMEAR_DEG,
    MIN_MARKER_WEIGHT,
    NEAR_AXIS_DEG,
    FreeFlight,
    check_against_flight,
    flag_marker_smear,
    free_flight,
    marker_residual_limit_deg,
    prefer_reading,
)
from .direction import (
    ALIAS_FLIGHT_M,
    ALIAS_FLIGHT_RATIO,
    ALIAS_MARKER_SHARE,
    ALIAS_RESIDUAL_DEG,
    ALIAS_RESIDUAL_RATIO,
    IMAGE_LLR_DECIDES,
    LABEL_CORRELATION,
    LIFT_MAX_REL,
    SAME_AXIS_DEG,
    SAME_RATE_REL,
    AliasChoice,
    Candidate,
    Sighted,
    SmearJudge,
    alias_rates,
    bounded_lift_rms,
    choose_direction,
    distinct_readings,
    flight_rules_out,
    label_log_likelihood,
    magnus_implausibility,
)
from .direction import _alias_pool as _alias_pool
from .direction import _choose_alias as _choose_alias
from .measure import (
    measure_spin,
)
from .rate import (
    DRIFT_MIN_SIGHTINGS,
    DRIFT_MIN_SPAN_S,
    MAX_RATE_DRIFT_PER_S,
    RateFit,
    RotationFit,
    pole_signs,
    predicted_dots,
    ransac_rate,
    refine_rotation,
)
from .rate import _hypotheses_by_phase as _hypotheses_by_phase
from .rate import _hypotheses_by_side as _hypotheses_by_side
from .rate import _Hypothesis as _Hypothesis
from .rate import _local_rates as _local_rates
from .rate import _params_to_model as _params_to_model
from .rate import _score as _score
from .rate import _vote as _vote
from .reading import (
    SpinResult,
)
from .sphere import (
    TWO_PI,
    FloatArray,
    PlaneFit,
    arc_coverage_deg,
    fit_plane,
    plane_angles,
    rotate_about,
    wrap,
)
from .sphere import _basis as _basis
from .sphere import _fibonacci_hemisphere as _fibonacci_hemisphere

__all__ = [
    "ALIAS_FLIGHT_M",
    "ALIAS_FLIGHT_RATIO",
    "ALIAS_MARKER_SHARE",
    "ALIAS_RESIDUAL_DEG",
    "ALIAS_RESIDUAL_RATIO",
    "DRIFT_MIN_SIGHTINGS",
    "DRIFT_MIN_SPAN_S",
    "FLIGHT_MISS_M",
    "FLIGHT_MISS_RATIO",
    "IMAGE_LLR_DECIDES",
    "LABEL_CORRELATION",
    "LIFT_MAX_REL",
    "MARKER_RESIDUAL_DEG",
    "MARKER_RESIDUAL_PER_SWEEP",
    "MAX_PHASE_RESIDUAL_DEG",
    "MAX_RATE_DRIFT_PER_S",
    "MAX_SMEAR_DEG",
    "MIN_MARKER_WEIGHT",
    "NEAR_AXIS_DEG",
    "SAME_AXIS_DEG",
    "SAME_RATE_REL",
    "TWO_PI",
    "AliasChoice",
    "Candidate",
    "FloatArray",
    "FreeFlight",
    "PlaneFit",
    "RateFit",
    "RotationFit",
    "Sighted",
    "SmearJudge",
    "SpinResult",
    "alias_rates",
    "arc_coverage_deg",
    "axis_candidates",
    "bounded_lift_rms",
    "check_against_flight",
    "choose_direction",
    "distinct_readings",
    "fit_plane",
    "flag_marker_smear",
    "flight_rules_out",
    "free_flight",
    "label_log_likelihood",
    "magnus_implausibility",
    "marker_residual_limit_deg",
    "measure_spin",
    "plane_angles",
    "pole_signs",
    "predicted_dots",
    "prefer_reading",
    "ransac_rate",
    "refine_rotation",
    "rotate_about",
    "wrap",
]
