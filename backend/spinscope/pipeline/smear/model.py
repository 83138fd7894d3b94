"""What a dot and an X swept through the exposure darken in each view, and
the markers' darkness solved linearly (the model the images are fitted to)."""

from __future__ import annotations

import math

import numpy as np

from ..spin import (
    rotate_about,
)
from .views import BallViews, FloatArray

# Marker angular radius assumed by the coarse search (refined afterwards).
SEARCH_RHO_RAD = 0.2

# Largest marker the fit may assume: 18 mm across on a 40 mm ball.
MAX_RHO_RAD = 0.45

# Softness of the modelled marker's edge, in units of its radius.
_EDGE = 0.06


def _marker_directions(views: BallViews, omega_rad_s: float, axis: FloatArray,
                       dot_ref: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Times (K, J) from ``views.t_ref`` of every frame-view's exposure instants,
    and the dot's direction (K, J, 3) then."""
    times = views.t_s[:, None] + views.tau_s[None, :] - views.t_ref
    dots = rotate_about(dot_ref, axis, omega_rad_s * times.ravel())
    return times, dots.reshape(*times.shape, 3)


def _coverage_per_view(views: BallViews, omega_rad_s: float, axis: FloatArray,
                       dot_ref: FloatArray, rho_rad: float
                       ) -> tuple[list[FloatArray], list[FloatArray]]:
    """:func:`coverage`, unfiltered, one array per frame-view."""
    _, dots = _marker_directions(views, omega_rad_s, axis, dot_ref)
    cos_rho, width = math.cos(rho_rad), _EDGE * math.sin(rho_rad)
    cd, cx = [], []
    for n, d in zip(views.normals, dots, strict=True):
        on_dot, on_x = _marker_cover((n @ d[:, :, None])[..., 0], cos_rho, width)
        cd.append(_mean0(on_dot))
        cx.append(_mean0(on_x))
    return cd, cx


def _mean0(x: FloatArray) -> FloatArray:
    """``x.mean(0)``, the same sum and division, without ``np.mean``'s own
    overhead (about 15 µs, on the hundreds of thousands of small arrays of a
    long exposure's fit)."""
    return np.asarray(x.sum(0) / len(x))


# tanh(u) is -1 to the last bit for u below -19.1. Most of the sphere lies
# there, away from the markers, and is not computed: the same numbers, from
# about a ninth of the samples.
_TANH_SATURATED = 20.0


def _tanh_edge(u: FloatArray) -> FloatArray:
    """``np.tanh(u)`` to the last bit, computed only where it is not -1."""
    th = np.full_like(u, -1.0)
    near = u > -_TANH_SATURATED
    th[near] = np.tanh(u[near])
    return th


def _marker_cover(z: FloatArray, cos_rho: float, width: float) -> tuple[FloatArray, FloatArray]:
    """How much the dot, and the X opposite it, cover surface points whose
    normals make cosines ``z`` with the dot: 1 inside, 0 outside, a soft edge."""
    return (0.5 * (1 + _tanh_edge((z - cos_rho) / width)),
            0.5 * (1 + _tanh_edge((-z - cos_rho) / width)))


def _coverage_jacobian_per_view(views: BallViews, omega_rad_s: float, axis: FloatArray,
                                dot_ref: FloatArray, rho_rad: float,
                                axis_dirs: FloatArray, dot_dirs: FloatArray
                                ) -> tuple[list[FloatArray], ...]:
    """:func:`_coverage_per_view` and its derivatives, one (P, 6) array per
    frame-view for the dot and one for the X: with respect to the axis moved
    along each of ``axis_dirs`` (2, 3), the rate (rad/s), the dot moved along
    each of ``dot_dirs`` (2, 3), and the marker radius (rad)."""
    times, dots = _marker_directions(views, omega_rad_s, axis, dot_ref)
    angle = omega_rad_s * times.ravel()
    c, s = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    # How the dot's direction moves (K, J, 5, 3), by Rodrigues' formula: the
    # axis (its own term, the dot held), the rate, then the dot (turned with it).
    g = np.asarray(axis_dirs, float)[None]
    along_axis = np.cross(g, dot_ref) * s + (g * float(axis @ dot_ref) +
                                              axis * (g @ dot_ref)[..., None]) * (1 - c)
    along_rate = (times.ravel()[:, None] * np.cross(axis, dots.reshape(-1, 3)))[:, None]
    along_dot = np.stack([rotate_about(h, axis, angle) for h in dot_dirs], 1)
    moves = np.concatenate([along_axis, along_rate, along_dot], 1).reshape(
        *times.shape, 5, 3)
    cos_rho, sin_rho = math.cos(rho_rad), math.sin(rho_rad)
    width = _EDGE * sin_rho
    out: tuple[list[FloatArray], ...] = ([], [], [], [])
    for n, d, mv in zip(views.normals, dots, moves, strict=True):
        z = (n @ d[:, :, None])[..., 0]
        p = n.shape[1]
        mv_flat = mv.transpose(0, 2, 1).reshape(-1, 5)  # (J·3, 5)
        for sign, cov, jac in ((1.0, out[0], out[2]), (-1.0, out[1], out[3])):
            u = (sign * z - cos_rho) / width
            th = _tanh_edge(u)
            slope = 0.5 * (1 - th * th)  # dσ/du
            cov.append(_mean0(0.5 * (1 + th)))
            # Σ_j σ'(u_jp) n_jp · move_jq, as one matrix product.
            weighted = (slope[:, :, None] * n).transpose(1, 0, 2).reshape(p, -1)
            jac.append(np.concatenate([
                (weighted @ mv_flat) * (sign / width / len(z)),
                _mean0(slope * (sin_rho - u * _EDGE * cos_rho))[:, None] / width], 1))
    return out


def coverage(views: BallViews, omega_rad_s: float, axis: FloatArray, dot_ref: FloatArray,
             rho_rad: float, filtered: bool = True) -> tuple[FloatArray, FloatArray]:
    """Fraction of each exposure (all samples concatenated) for which the dot,
    and the X opposite it, covered each grid point, for a spin ``omega_rad_s``
    (signed, right-hand about ``axis``) with the dot at ``dot_ref`` at
    ``views.t_ref``, markers of angular radius ``rho_rad``; ``filtered``: put
    through what :func:`darkening` did to the images (``views.filtered``)."""
    cd, cx = _coverage_per_view(views, omega_rad_s, axis, dot_ref, rho_rad)
    if filtered:
        cd, cx = views.filtered(cd, cx)
    return np.asarray(np.concatenate(cd), float), np.asarray(np.concatenate(cx), float)


def _solve_darkness(y: FloatArray, cd: FloatArray, cx: FloatArray
                    ) -> tuple[FloatArray, FloatArray]:
    """Darkness of dot and X (≥ 0: ink only darkens) and an offset, by linear
    least squares; the coefficients and the residuals."""
    coef, resid, _ = _solve_darkness_columns(y, cd, cx)
    return coef, resid


def _solve_darkness_columns(y: FloatArray, cd: FloatArray, cx: FloatArray
                            ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:func:`_solve_darkness`, and the columns (N, m) it used (those of the
    markers whose darkness came out above zero, and the offset)."""
    cols = np.stack([-cd, -cx, np.ones_like(cd)], 1)
    for keep in ([0, 1, 2], [0, 2], [1, 2], [2]):
        coef = np.zeros(3)
        coef[keep], *_ = np.linalg.lstsq(cols[:, keep], y, rcond=None)
        if np.all(coef[:2] >= 0):
            break
    return coef, np.asarray(y - cols @ coef, np.float64), cols[:, keep]
