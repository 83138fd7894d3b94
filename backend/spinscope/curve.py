"""Machine-setting calibration: measured spin against the wheel levels.

As in the thesis, a machine's spin is fitted per phase (pre / post bounce) and
launch angle as a quadratic of the level difference d = top − bottom,
``rps = a·d² + b·d + c``. A second model fits (top, bottom) jointly with a
full quadratic, which also captures that the same difference spins more at
higher levels. Both report R², RMSE and the number of serves behind them, and
predict with a standard error (parameter covariance plus residual scatter).

The inverse planner searches the machine's allowed settings (0.1 steps) for a
wanted spin type and rate and ranks them by how far the prediction is from the
wish in units of its uncertainty, preferring settings near measured data.

Spin here is the measured rate |ω| in rps; the type follows the settings:
top > bottom is topspin, bottom > top backspin (thesis convention).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .machine import LEVEL_MAX, LEVEL_MIN, allowed, thesis_rows

FloatArray = NDArray[np.float64]
ArrayLikeF = float | Sequence[float] | FloatArray
PHASES = ("pre", "post")
SPIN_TYPES = ("topspin", "backspin", "no-spin")


class CurveError(ValueError):
    """Too few or unusable serves for a fit."""


@dataclass(frozen=True)
class Sample:
    top: float
    bottom: float
    angle_deg: float
    phase: str
    rps: float

    @property
    def diff(self) -> float:
        return self.top - self.bottom


def samples_from_rows(rows: Iterable[dict[str, float | None]]) -> list[Sample]:
    """Rows with columns top, bottom, angle_deg, pre_rps, post_rps (thesis_serves.csv)."""
    out = []
    for r in rows:
        for phase in PHASES:
            v = r.get(f"{phase}_rps")
            top, bottom, ang = r.get("top"), r.get("bottom"), r.get("angle_deg")
            if v is None or top is None or bottom is None:
                continue
            out.append(Sample(float(top), float(bottom), float(ang or 0.0), phase, float(v)))
    return out


def read_csv(path: str | Path) -> list[Sample]:
    """Read a CSV with the columns of ``thesis_serves.csv``; errors name the line."""
    p = Path(path)
    if not p.is_file():
        raise CurveError(f"{p}: no such file")
    rows = []
    with p.open(newline="") as fh:
        reader = csv.DictReader(fh)
        need = {"top", "bottom", "pre_rps", "post_rps"}
        missing = need - set(reader.fieldnames or [])
        if missing:
            raise CurveError(f"{p}: missing column(s) {', '.join(sorted(missing))} "
                             f"(expected the columns of thesis_serves.csv: top, bottom, "
                             f"angle_deg, pre_rps, post_rps)")
        for n, r in enumerate(reader, 2):
            try:
                rows.append({k: (float(v) if v not in ("", None) else None)
                             for k, v in r.items() if k is not None})
            except ValueError as exc:
                raise CurveError(f"{p}:{n}: not a number ({exc})") from exc
    return samples_from_rows(rows)


def reference_samples() -> list[Sample]:
    """The thesis's OK-787 machine (30 settings, both phases)."""
    return samples_from_rows(thesis_rows())


def select(samples: Sequence[Sample], phase: str | None = None,
           angle_deg: float | None = None, tol_deg: float = 2.5) -> list[Sample]:
    return [s for s in samples if (phase is None or s.phase == phase)
            and (angle_deg is None or abs(s.angle_deg - angle_deg) <= tol_deg)]


@dataclass(frozen=True)
class Fit:
    """A least-squares fit with what is needed to predict with uncertainty."""

    kind: str  # "quadratic-diff" or "quadratic-top-bottom"
    coefficients: tuple[float, ...]
    cov: FloatArray
    sigma: float  # residual standard deviation (rps)
    r2: float
    n: int
    data: FloatArray  # (n, 2) top, bottom of the serves behind it

    @property
    def rmse(self) -> float:
        return self.sigma * math.sqrt(max(self.n - len(self.coefficients), 1) / max(self.n, 1))

    def design(self, top: FloatArray, bottom: FloatArray) -> FloatArray:
        return _design(self.kind, np.asarray(top, float), np.asarray(bottom, float))

    def predict(self, top: ArrayLikeF, bottom: ArrayLikeF) -> tuple[FloatArray, FloatArray]:
        """Predicted rps and its standard error at the given settings."""
        X = self.design(np.atleast_1d(np.asarray(top, float)),
                        np.atleast_1d(np.asarray(bottom, float)))
        mean = X @ np.asarray(self.coefficients)
        var = np.einsum("ij,jk,ik->i", X, self.cov, X) + self.sigma**2
        return mean, np.sqrt(var)

    def predict_diff(self, diffs: Sequence[float]) -> FloatArray:
        if self.kind != "quadratic-diff":
            raise CurveError("predict_diff needs the quadratic-in-difference fit")
        a, b, c = self.coefficients
        d = np.asarray(diffs, float)
        return np.asarray(a * d**2 + b * d + c)

    def to_dict(self) -> dict[str, object]:
        return {"kind": self.kind, "coefficients": [round(c, 6) for c in self.coefficients],
                "r2": round(self.r2, 4), "rmse": round(self.rmse, 3), "n": self.n}



def _design(kind: str, top: FloatArray, bottom: FloatArray) -> FloatArray:
    if kind == "quadratic-diff":
        d = top - bottom
        return np.stack([d**2, d, np.ones_like(d)], axis=-1)
    return np.stack([np.ones_like(top), top, bottom, top**2, bottom**2, top * bottom], axis=-1)


def _lstsq(kind: str, samples: Sequence[Sample]) -> Fit:
    k = 3 if kind == "quadratic-diff" else 6
    if len(samples) < k:
        raise CurveError(f"{kind} fit needs at least {k} serves, got {len(samples)}")
    top = np.array([s.top for s in samples])
    bottom = np.array([s.bottom for s in samples])
    y = np.array([s.rps for s in samples])
    X = _design(kind, top, bottom)
    if np.linalg.matrix_rank(X) < k:
        raise CurveError(f"{kind} fit: the serves' settings do not span the model "
                         f"(measure at least {k} different settings)")
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ beta
    dof = max(len(y) - k, 1)
    sigma = float(math.sqrt(float(resid @ resid) / dof))
    cov = np.asarray(sigma**2 * np.linalg.pinv(X.T @ X), dtype=np.float64)
    ss_tot = float(((y - y.mean()) ** 2).sum())
    r2 = 1.0 - float(resid @ resid) / ss_tot if ss_tot > 0 else 1.0
    return Fit(kind, tuple(float(b) for b in beta), cov, sigma, r2, len(y),
               np.asarray(np.stack([top, bottom], axis=1), dtype=np.float64))


def fit_quadratic(samples: Sequence[Sample]) -> Fit:
    """rps = a·d² + b·d + c over the level difference d = top − bottom."""
    return _lstsq("quadratic-diff", samples)


def fit_joint(samples: Sequence[Sample]) -> Fit:
    """rps as a full quadratic of (top, bottom)."""
    return _lstsq("quadratic-top-bottom", samples)


def curve_report(samples: Sequence[Sample], phase: str = "pre", angle_deg: float | None = None,
                 at: Sequence[float] = (-10, -6, 0, 6, 10)) -> dict[str, object]:
    """What ``spinscope curve`` prints: the quadratic and its predictions."""
    sel = select(samples, phase, angle_deg)
    fit = fit_quadratic(sel)
    out: dict[str, object] = {
        "coefficients": [round(c, 6) for c in fit.coefficients], "r2": round(fit.r2, 4),
        "n": fit.n, "rmse": round(fit.rmse, 3), "phase": phase, "angle_deg": angle_deg,
        "predictions": [{"diff": d, "rps": round(float(r), 3)}
                        for d, r in zip(at, fit.predict_diff(at), strict=True)],
    }
    try:
        out["joint"] = fit_joint(sel).to_dict()
    except CurveError as exc:
        out["joint"] = {"error": str(exc)}
    return out


@dataclass(frozen=True)
class Plan:
    top: float
    bottom: float
    rps: float
    rps_std: float
    spin_type: str
    extrapolated: bool

    def to_dict(self) -> dict[str, object]:
        return {"top": self.top, "bottom": self.bottom, "rps": round(self.rps, 2),
                "rps_std": round(self.rps_std, 2), "spin_type": self.spin_type,
                "extrapolated": self.extrapolated}


def settings_type(top: float, bottom: float, tol: float = 0.5) -> str:
    d = top - bottom
    return "no-spin" if abs(d) <= tol else ("topspin" if d > 0 else "backspin")


#: a setting this many levels or more from every measured one is extrapolated
EXTRAPOLATED_LEVELS = 1.5


def _settings_of_type(fit: Fit, spin_type: str, step: float
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Every allowed (top, bottom) on a ``step`` grid that gives ``spin_type``,
    and each one's distance in levels to the nearest setting behind the fit."""
    if spin_type not in SPIN_TYPES:
        raise CurveError(f"spin_type must be one of {', '.join(SPIN_TYPES)}, got {spin_type!r}")
    levels = np.round(np.arange(LEVEL_MIN, LEVEL_MAX + 1e-9, step), 1)
    grid_t, grid_b = np.meshgrid(levels, levels, indexing="ij")
    T, B = grid_t.ravel(), grid_b.ravel()
    ok = np.array([allowed(float(t), float(b)) and settings_type(float(t), float(b)) == spin_type
                   for t, b in zip(T, B, strict=True)], dtype=bool)
    T, B = T[ok], B[ok]
    dist = np.min(np.hypot(T[:, None] - fit.data[None, :, 0],
                           B[:, None] - fit.data[None, :, 1]), axis=1) if len(T) else T
    return T, B, dist


def plan(fit: Fit, spin_type: str, rps: float, k: int = 5, step: float = 0.1) -> list[Plan]:
    """The ``k`` best allowed settings for a wanted spin type and rate."""
    T, B, dist = _settings_of_type(fit, spin_type, step)
    if not (math.isfinite(rps) and rps >= 0):
        raise CurveError(f"rps must be a non-negative number, got {rps}")
    if not len(T):
        return []
    mean, std = fit.predict(T, B)
    # Far from every measured setting = extrapolated.
    score = np.abs(mean - rps) / std + 0.3 * np.maximum(dist - 1.0, 0.0)
    order = np.argsort(score, kind="stable")[:k]
    return [Plan(float(T[i]), float(B[i]), float(mean[i]), float(std[i]), spin_type,
                 bool(dist[i] > EXTRAPOLATED_LEVELS)) for i in order]


def reach(fit: Fit, spin_type: str, step: float = 0.1) -> Plan | None:
    """The most spin of ``spin_type`` the machine is known to give: the allowed
    setting of that type, within the measured settings (≤ 1.5 levels from
    one), whose predicted rate is highest. None where no such setting is near
    the serves behind the fit."""
    T, B, dist = _settings_of_type(fit, spin_type, step)
    near = dist <= EXTRAPOLATED_LEVELS
    if not near.any():
        return None
    T, B = T[near], B[near]
    mean, std = fit.predict(T, B)
    i = int(np.argmax(mean))
    return Plan(float(T[i]), float(B[i]), float(mean[i]), float(std[i]), spin_type, False)
