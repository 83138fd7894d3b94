"""The outcome of one segment: its spin, support, flags and the evidence."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .direction import Candidate
from .rate import RotationFit
from .sphere import FloatArray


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
    rate_uncertainty_rad_s: float | None = None  # the rate's standard uncertainty
    # The summed weights (detector score × place on the ball) of the sightings
    # that agree with the reading: how much the detector believed in them.
    marker_weight: float | None = None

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
    # "markers", "images" (dot/X labels), "flight" (bounded lift), "bounce"
    # (the other segment's reading across the contact, rebound.py) or "lift"
    # (the size of the lift alone: not evidence enough).
    runner_up: Candidate | None = None
    alias_decided_by: str | None = None

    @property
    def measured(self) -> bool:
        """A spin was read (a segment whose markers did not move has none)."""
        return self.omega_rad_s is not None and "no_rotation" not in self.flags
