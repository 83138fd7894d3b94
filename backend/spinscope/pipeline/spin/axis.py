"""The spin plane's normal from unit dot directions, blind to dot/X labels
(METHOD.md step 10)."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from .sphere import FloatArray, _basis, _fibonacci_hemisphere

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
