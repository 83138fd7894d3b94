"""What a dot and an X swept through the exposure darken in each view, and
the markers' darkness solved linearly (the model the images are fitted to)."""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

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

# tanh(u) is -1 to the last bit for u below -19.1 (and the compiled edge,
# 1 / (1 + e^(-2u)), below 5e-18). Most of the sphere lies there, away from
# the markers, and is not computed.
_TANH_SATURATED = 20.0


def _marker_directions(views: BallViews, omega_rad_s: float, axis: FloatArray,
                       dot_ref: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Times (K, J) from ``views.t_ref`` of every frame-view's exposure instants,
    and the dot's direction (K, J, 3) then."""
    times = views.t_s[:, None] + views.tau_s[None, :] - views.t_ref
    dots = rotate_about(dot_ref, axis, omega_rad_s * times.ravel())
    return times, dots.reshape(*times.shape, 3)


def _coverage_stacked(views: BallViews, omega_rad_s: float, axis: FloatArray,
                      dot_ref: FloatArray, rho_rad: float) -> tuple[FloatArray, FloatArray]:
    """:func:`coverage`, unfiltered, every sample in ``views.stacked``'s order."""
    _, dots = _marker_directions(views, omega_rad_s, axis, dot_ref)
    normals, owner = views.stacked
    return _cover_sums(normals, owner, np.ascontiguousarray(dots), math.cos(rho_rad),
                       _EDGE * math.sin(rho_rad))


def _coverage_per_view(views: BallViews, omega_rad_s: float, axis: FloatArray,
                       dot_ref: FloatArray, rho_rad: float
                       ) -> tuple[list[FloatArray], list[FloatArray]]:
    """:func:`coverage`, unfiltered, one array per frame-view."""
    cd, cx = _coverage_stacked(views, omega_rad_s, axis, dot_ref, rho_rad)
    return views.split(cd), views.split(cx)


@numba.njit(cache=True, nogil=True)
def _cover_sums(normals: FloatArray, owner: NDArray[np.int64], dots: FloatArray,
                cos_rho: float, width: float
                ) -> tuple[FloatArray, FloatArray]:  # pragma: no cover (compiled)
    """:func:`_marker_cover` of every sample (normals (J, S, 3), its frame-view
    ``owner`` (S,)) with that frame-view's dot (K, J, 3), averaged over the J
    instants: the dot's and the X's. The edge 0.5 · (1 + tanh u) is computed as
    the logistic 1 / (1 + e^(−2u)), the same function to 2e-16 and three times
    cheaper than tanh."""
    n_j, n_s = normals.shape[0], normals.shape[1]
    cd = np.zeros(n_s)
    cx = np.zeros(n_s)
    for j in range(n_j):
        for s in range(n_s):
            k = owner[s]
            z = (normals[j, s, 0] * dots[k, j, 0] + normals[j, s, 1] * dots[k, j, 1]
                 + normals[j, s, 2] * dots[k, j, 2])
            u = (z - cos_rho) / width
            if u > -_TANH_SATURATED:  # else the cover is below 5e-18: nothing added
                cd[s] += 1.0 / (1.0 + math.exp(-2.0 * u))
            u = (-z - cos_rho) / width
            if u > -_TANH_SATURATED:
                cx[s] += 1.0 / (1.0 + math.exp(-2.0 * u))
    return cd / n_j, cx / n_j


@numba.njit(cache=True, nogil=True)
def _cover_jacobian_sums(normals: FloatArray, owner: NDArray[np.int64], dots: FloatArray,
                         moves: FloatArray, cos_rho: float, sin_rho: float, width: float
                         ) -> tuple[FloatArray, FloatArray, FloatArray,
                                    FloatArray]:  # pragma: no cover (compiled)
    """:func:`_cover_sums` and its derivatives (S, 6) for the dot and the X:
    along each of the five ways the dot's direction moves (``moves``, (K, J, 5,
    3) per frame-view and instant), then the marker radius."""
    n_j, n_s = normals.shape[0], normals.shape[1]
    cov = np.zeros((2, n_s))
    jac = np.zeros((2, n_s, 6))
    # Sample by sample, its instants in order (the sums' order, so the same
    # bits as instant by instant over all samples): a sample's sums stay in
    # cache, not the whole (2, S, 6) array swept once per instant.
    for s in range(n_s):
        k = owner[s]
        for j in range(n_j):
            n0, n1, n2 = normals[j, s, 0], normals[j, s, 1], normals[j, s, 2]
            z = n0 * dots[k, j, 0] + n1 * dots[k, j, 1] + n2 * dots[k, j, 2]
            for m in range(2):
                u = ((z if m == 0 else -z) - cos_rho) / width
                if u <= -_TANH_SATURATED:  # cover and slope below 1e-17: nothing to add
                    continue
                sigma = 1.0 / (1.0 + math.exp(-2.0 * u))
                slope = 2.0 * sigma * (1.0 - sigma)  # dσ/du
                cov[m, s] += sigma
                for q in range(5):
                    jac[m, s, q] += slope * (n0 * moves[k, j, q, 0] + n1 * moves[k, j, q, 1]
                                             + n2 * moves[k, j, q, 2])
                jac[m, s, 5] += slope * (sin_rho - u * _EDGE * cos_rho)
    for m in range(2):
        sign = 1.0 if m == 0 else -1.0
        scale = sign / width / n_j
        for s in range(n_s):
            for q in range(5):
                jac[m, s, q] *= scale
            jac[m, s, 5] = jac[m, s, 5] / n_j / width
    return cov[0] / n_j, cov[1] / n_j, jac[0], jac[1]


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


def _coverage_jacobian_stacked(views: BallViews, omega_rad_s: float, axis: FloatArray,
                               dot_ref: FloatArray, rho_rad: float,
                               axis_dirs: FloatArray, dot_dirs: FloatArray
                               ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`_coverage_stacked` and its derivatives, (S, 6) for the dot and
    (S, 6) for the X: with respect to the axis moved along each of
    ``axis_dirs`` (2, 3), the rate (rad/s), the dot moved along each of
    ``dot_dirs`` (2, 3), and the marker radius (rad)."""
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
    normals, owner = views.stacked
    return _cover_jacobian_sums(
        normals, owner, np.ascontiguousarray(dots), np.ascontiguousarray(moves),
        math.cos(rho_rad), math.sin(rho_rad), _EDGE * math.sin(rho_rad))


def _coverage_jacobian_per_view(views: BallViews, omega_rad_s: float, axis: FloatArray,
                                dot_ref: FloatArray, rho_rad: float,
                                axis_dirs: FloatArray, dot_dirs: FloatArray
                                ) -> tuple[list[FloatArray], ...]:
    """:func:`_coverage_jacobian_stacked`, one array per frame-view."""
    return tuple(views.split(a) for a in _coverage_jacobian_stacked(
        views, omega_rad_s, axis, dot_ref, rho_rad, axis_dirs, dot_dirs))


def coverage(views: BallViews, omega_rad_s: float, axis: FloatArray, dot_ref: FloatArray,
             rho_rad: float, filtered: bool = True) -> tuple[FloatArray, FloatArray]:
    """Fraction of each exposure (all samples concatenated) for which the dot,
    and the X opposite it, covered each grid point, for a spin ``omega_rad_s``
    (signed, right-hand about ``axis``) with the dot at ``dot_ref`` at
    ``views.t_ref``, markers of angular radius ``rho_rad``; ``filtered``: put
    through what :func:`darkening` did to the images (``views.filtered``)."""
    cd, cx = _coverage_stacked(views, omega_rad_s, axis, dot_ref, rho_rad)
    if filtered:
        both = views.filter_stacked(np.stack([cd, cx], 1))
        cd, cx = both[:, 0], both[:, 1]
    return cd, cx


def _solve_darkness(y: FloatArray, cd: FloatArray, cx: FloatArray
                    ) -> tuple[FloatArray, FloatArray]:
    """Darkness of dot and X (≥ 0: ink only darkens) and an offset, by linear
    least squares; the coefficients and the residuals."""
    coef, resid, _, _ = _solve_darkness_columns(y, cd, cx)
    return coef, resid


def _solve_darkness_columns(y: FloatArray, cd: FloatArray, cx: FloatArray
                            ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """:func:`_solve_darkness`, and the columns (N, m) it used (those of the
    markers whose darkness came out above zero, and the offset) with their
    Gram matrix (m, m)."""
    gram, rhs = _darkness_normal(cd, cx, y)
    for keep in ([0, 1, 2], [0, 2], [1, 2], [2]):
        coef = np.zeros(3)
        solved = _solve_normal(gram[np.ix_(keep, keep)], rhs[keep])
        if solved is None:  # (nearly) dependent columns: the minimum-norm solution
            cols = np.stack([-cd, -cx, np.ones_like(cd)], 1)[:, keep]
            solved = np.asarray(np.linalg.lstsq(cols, y, rcond=None)[0], np.float64)
        coef[keep] = solved
        if np.all(coef[:2] >= 0):
            break
    resid = y + coef[0] * cd + coef[1] * cx - coef[2]
    used = np.stack([-cd, -cx, np.ones_like(cd)], 1)[:, keep]
    return coef, np.asarray(resid, np.float64), used, gram[np.ix_(keep, keep)]


@numba.njit(cache=True, nogil=True)
def _darkness_normal(cd: FloatArray, cx: FloatArray, y: FloatArray
                     ) -> tuple[FloatArray, FloatArray]:  # pragma: no cover (compiled)
    """The normal equations of y ≈ −a·cd − b·cx + c: the Gram matrix of the
    columns (−cd, −cx, 1) and their products with y, in one pass."""
    gram = np.zeros((3, 3))
    rhs = np.zeros(3)
    for i in range(len(y)):
        d, x, v = -cd[i], -cx[i], y[i]
        gram[0, 0] += d * d
        gram[0, 1] += d * x
        gram[0, 2] += d
        gram[1, 1] += x * x
        gram[1, 2] += x
        rhs[0] += d * v
        rhs[1] += x * v
        rhs[2] += v
    gram[1, 0], gram[2, 0], gram[2, 1] = gram[0, 1], gram[0, 2], gram[1, 2]
    gram[2, 2] = len(y)
    return gram, rhs


# Normal equations are solved where the columns' condition number is below
# ~1e5 (their Gram matrix's below 1e10): the solution is then good to ~1e-6
# relative, far inside the fit's own tolerance, at a fifth of an SVD's cost.
_MAX_GRAM_CONDITION = 1e10


def _solve_normal(gram: FloatArray, rhs: FloatArray) -> FloatArray | None:
    """``gram⁻¹ rhs`` for a well-conditioned Gram matrix; None otherwise."""
    w = np.linalg.eigvalsh(gram)
    if w[0] <= w[-1] / _MAX_GRAM_CONDITION:
        return None
    return np.asarray(np.linalg.solve(gram, rhs))


def project_off(used: FloatArray, g: FloatArray, gram: FloatArray | None = None
                ) -> FloatArray:
    """``g`` (N, m) minus its projection on the columns of ``used`` (N, c),
    whose Gram matrix ``gram`` may be given."""
    solved = _solve_normal(used.T @ used if gram is None else gram, used.T @ g)
    if solved is None:
        q, _ = np.linalg.qr(used)
        return np.asarray(g - q @ (q.T @ g))
    return np.asarray(g - used @ solved)
