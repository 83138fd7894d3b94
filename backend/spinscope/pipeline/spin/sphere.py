"""Directions on the ball: plane bases and angles, the spin-plane fit, rotations."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


TWO_PI = 2.0 * math.pi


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


def wrap(a: FloatArray | float) -> FloatArray:
    return np.asarray(np.mod(np.asarray(a) + math.pi, TWO_PI) - math.pi)


def rotate_about(u0: FloatArray, axis: FloatArray, angle: FloatArray) -> FloatArray:
    """Rodrigues: rotate u0 (3,) about unit axis (3,) by angles (N,) -> (N,3)."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    return np.asarray(u0 * c + np.cross(axis, u0) * s + axis * (axis @ u0) * (1 - c))
