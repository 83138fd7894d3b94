"""The coarse search over rate and phase for an axis, and the least-squares
refinement of axis, rate, dot direction and marker size (stages 3-4)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from ..spin import (
    TWO_PI,
    _basis,
    rotate_about,
)
from .model import (
    _EDGE,
    MAX_RHO_RAD,
    SEARCH_RHO_RAD,
    _coverage_jacobian_stacked,
    _coverage_per_view,
    _marker_cover,
    _solve_darkness,
    _solve_darkness_columns,
    coverage,
)
from .views import BallViews, FloatArray

# Latitude × longitude cells of the search maps (5°).
_N_LAT, _N_LON = 36, 72
_LAT = (np.arange(_N_LAT) + 0.5) / _N_LAT * math.pi - math.pi / 2
_LON = np.arange(_N_LON) / _N_LON * TWO_PI

# Phase harmonics kept in the coherent sum (a ~20° marker has little above 24).
_HARMONICS = 24


@dataclass(frozen=True)
class SmearCandidate:
    """A rate and phase the coarse search found for one axis, with its score."""

    score: float
    axis: FloatArray
    omega_rad_s: float
    dot_ref: FloatArray  # dot direction (world) at the views' t_ref


def _templates(rho_rad: float) -> FloatArray:
    """Marker discs on the latitude × longitude cells: (lat of marker, lat, lon)."""
    sb, cb = np.sin(_LAT)[:, None, None], np.cos(_LAT)[:, None, None]
    sl, cl = np.sin(_LAT)[None, :, None], np.cos(_LAT)[None, :, None]
    lon = np.where(_LON > math.pi, _LON - TWO_PI, _LON)[None, None, :]
    return np.asarray((sb * sl + cb * cl * np.cos(lon) > math.cos(rho_rad)).astype(float))


def _sphere_coords(views: BallViews, axis: FloatArray) -> tuple[NDArray[np.int64], FloatArray]:
    """Every sample's cell (J, S) in the (frame-view, latitude) rows of the
    search maps, and its longitude (rad) about ``axis``."""
    normals, owner = views.stacked
    e1, e2 = _basis(axis)
    lat = np.arcsin(np.clip(normals @ axis, -1, 1))
    lat_cell = np.clip(((lat + math.pi / 2) / math.pi * _N_LAT).astype(np.int64), 0, _N_LAT - 1)
    return (owner * _N_LAT + lat_cell) * _N_LON, np.arctan2(normals @ e2, normals @ e1)


def _frame_maps(views: BallViews, row_cell: NDArray[np.int64], lon: FloatArray,
                omega_rad_s: float) -> tuple[FloatArray, FloatArray]:
    """Ink (−y) and sample counts (K, lat, lon) in the frame turning with the ball."""
    ink, count = _frame_map_sums(row_cell, lon, np.concatenate(views.y), views.tau_s,
                                 omega_rad_s, len(views) * _N_LAT * _N_LON)
    shape = (len(views), _N_LAT, _N_LON)
    return ink.reshape(shape), count.reshape(shape)


@numba.njit(cache=True, nogil=True)
def _frame_map_sums(row_cell: NDArray[np.int64], lon: FloatArray, y: FloatArray,
                    tau: FloatArray, omega_rad_s: float, size: int
                    ) -> tuple[FloatArray, FloatArray]:  # pragma: no cover (compiled)
    """Every sample's −y, and a count, added into its (frame-view, latitude,
    longitude) cell at each exposure instant (``row_cell``, ``lon``: (J, S)),
    turned back by ``omega_rad_s`` over the instants ``tau``; divided by the
    number of instants. A sample's instants fall in neighbouring cells: summed
    sample by sample, the arrays stay in cache."""
    ink = np.zeros(size)
    count = np.zeros(size)
    n_lon = _N_LON
    cells = np.empty(lon.shape[0], np.int64)
    for s in range(lon.shape[1]):
        # The cells first, then the sums: adding into the same cell instant
        # after instant would wait on the last store.
        for j in range(lon.shape[0]):
            turned = lon[j, s] - omega_rad_s * tau[j]
            cells[j] = row_cell[j, s] + int(math.floor(turned / TWO_PI * n_lon)) % n_lon
        ink_s = -y[s]
        for j in range(lon.shape[0]):
            ink[cells[j]] += ink_s
            count[cells[j]] += 1.0
    return ink / len(tau), count / len(tau)


def _correlation_harmonics(maps: FloatArray, templates_f: FloatArray) -> FloatArray:
    """Harmonics m = 0.._HARMONICS (over φ) of out[k, b, φ] = Σ_{l,λ} maps[k, l, λ] ·
    template_b[l, λ − φ], as (m, k, b): by FFT over λ, and never back."""
    mf = np.fft.rfft(maps, axis=2)[:, :, :_HARMONICS + 1]
    return np.asarray(np.matmul(np.ascontiguousarray(mf.transpose(2, 0, 1)), templates_f))


def _harmonic_phasors(rates: FloatArray, t: FloatArray) -> FloatArray:
    """exp(i m ω t) (m, ω, t) for m = 0.._HARMONICS, by powers of the first."""
    base = np.exp(1j * np.outer(rates, t))
    out = np.empty((_HARMONICS + 1, *base.shape), complex)
    out[0] = 1.0
    for m in range(1, _HARMONICS + 1):
        np.multiply(out[m - 1], base, out=out[m])
    return out


def coarse_search(views: BallViews, axis: FloatArray, max_rate_rps: float,
                  min_rate_rps: float = 20.0, rho_rad: float = SEARCH_RHO_RAD,
                  bucket_rps: float = 10.0, step_rps: float = 0.1, keep: int = 6
                  ) -> list[SmearCandidate]:
    """The best (rate, phase, latitude) readings for one spin axis, best first.

    Rates from ``min_rate_rps`` to ``max_rate_rps`` of both senses, in
    ``step_rps`` steps; the smear (the map turned back over the exposure) is
    taken at the middle of each ``bucket_rps`` band. The score approximates the
    drop in squared residual a dot and an X there would give.
    """
    axis = axis / np.linalg.norm(axis)
    e1, e2 = _basis(axis)
    templates = _templates(rho_rad)
    templates_f = np.ascontiguousarray(
        np.conj(np.fft.rfft(templates, axis=2)[:, :, :_HARMONICS + 1]).transpose(2, 1, 0))
    t = views.t_s - views.t_ref
    row_cell, lon = _sphere_coords(views, axis)
    found: list[tuple[float, float, int, int]] = []
    for sense in (1.0, -1.0):
        for lo in np.arange(min_rate_rps, max_rate_rps, bucket_rps):
            smear = sense * TWO_PI * (lo + bucket_rps / 2)
            ink, count = _frame_maps(views, row_cell, lon, smear)
            stack = np.concatenate([_correlation_harmonics(ink, templates_f),
                                    _correlation_harmonics(count, templates_f)], axis=2)
            rates = sense * TWO_PI * np.arange(lo, min(lo + bucket_rps, max_rate_rps), step_rps)
            # Σ_k f_k(φ0 + ω t_k) = Σ_m e^{imφ0} Σ_k f̂_k[m] e^{imωt_k}
            summed = np.matmul(_harmonic_phasors(rates, t), stack)
            spectrum = np.zeros((_N_LON // 2 + 1, *summed.shape[1:]), complex)
            spectrum[:_HARMONICS + 1] = summed
            sd, nd = np.split(np.fft.irfft(spectrum, n=_N_LON, axis=0), 2, axis=2)
            # The X sits at the antipode: latitude −β, longitude φ + π.
            sx = np.roll(sd[:, :, ::-1], _N_LON // 2, axis=0)
            nx = np.roll(nd[:, :, ::-1], _N_LON // 2, axis=0)
            # A point crossed by the smear is covered for only part of the
            # exposure: the model's squared norm is that fraction of its count.
            frac = np.minimum(1.0, (math.pi * rho_rad / 2) /
                              (np.cos(_LAT) * abs(smear) * views.exposure_s + 1e-9))
            nd, nx = nd * frac[None, None, :], nx * frac[None, None, ::-1]
            positive = nd[nd > 0]
            floor = 0.25 * float(np.median(positive)) if positive.size else 1e-9
            score = (np.clip(sd, 0, None) ** 2 / np.maximum(nd, floor)
                     + np.clip(sx, 0, None) ** 2 / np.maximum(nx, floor))
            flat = np.argpartition(score, -keep, axis=None)[-keep:]
            for p, w, b in zip(*np.unravel_index(flat, score.shape), strict=True):
                found.append((float(score[p, w, b]), float(rates[w]), int(b), int(p)))
    found.sort(reverse=True)
    out: list[SmearCandidate] = []
    for value, rate, b, p in found:
        if any(abs(rate - c.omega_rad_s) < TWO_PI * 2.0 for c in out):
            continue
        lat, lon0 = _LAT[b], _LON[p]
        dot = math.cos(lat) * (math.cos(lon0) * e1 + math.sin(lon0) * e2) + math.sin(lat) * axis
        out.append(SmearCandidate(value, axis, rate, dot))
        if len(out) == keep:
            break
    return out


@dataclass(frozen=True)
class SmearFit:
    """A spin fitted to the images: signed ω about ``axis``, the dot at t_ref."""

    axis: FloatArray
    omega_rad_s: float
    dot_ref: FloatArray
    t_ref: float
    rho_rad: float
    darkness: FloatArray  # dot, X (relative), offset
    explained: float  # fraction of the images' variance the markers explain

    @property
    def omega_vec(self) -> FloatArray:
        return np.asarray(self.omega_rad_s * self.axis)

    @property
    def spin_rps(self) -> float:
        return abs(self.omega_rad_s) / TWO_PI


def _tangent(v: FloatArray, p: FloatArray) -> FloatArray:
    e1, e2 = _basis(v)
    out = v + p[0] * e1 + p[1] * e2
    return np.asarray(out / np.linalg.norm(out))


def _tangent_derivatives(v: FloatArray, p: FloatArray) -> FloatArray:
    """How :func:`_tangent` (v, p) moves with p[0] and p[1]: (2, 3)."""
    e = np.stack(_basis(v))
    out = v + p[0] * e[0] + p[1] * e[1]
    norm = float(np.linalg.norm(out))
    u = out / norm
    return np.asarray((e - np.outer(e @ u, u)) / norm)


def refine(views: BallViews, cand: SmearCandidate, rho_rad: float = SEARCH_RHO_RAD,
           max_evals: int = 60, axis_tol_deg: float | None = None,
           rate_window: float | None = None) -> SmearFit:
    """Least squares on axis (2), rate, dot direction (2) and marker radius.

    ``axis_tol_deg`` and ``rate_window`` (a fraction) keep the axis and rate
    that close to the candidate's; free where None."""
    y = np.concatenate(views.y)
    total = float(np.sum((y - y.mean()) ** 2))
    rate_scale = TWO_PI

    def unpack(p: FloatArray) -> tuple[FloatArray, float, FloatArray, float]:
        return _tangent(cand.axis, p[0:2]), p[2] * rate_scale, _tangent(cand.dot_ref, p[3:5]), \
            float(p[5])

    def resid(p: FloatArray) -> FloatArray:
        axis, om, dot, rho = unpack(p)
        return _solve_darkness(y, *coverage(views, om, axis, dot, rho))[1]

    def jac(p: FloatArray) -> FloatArray:
        # The markers' darkness held at its least-squares value and the
        # derivative projected off the columns it was solved on (Kaufman's
        # variable projection): the gradient is exact, the step Gauss-Newton's.
        axis, om, dot, rho = unpack(p)
        cd, cx, jd, jx = _coverage_jacobian_stacked(
            views, om, axis, dot, rho, _tangent_derivatives(cand.axis, p[0:2]),
            _tangent_derivatives(cand.dot_ref, p[3:5]))
        both = views.filter_stacked(np.stack([cd, cx], 1))
        coef, _, used = _solve_darkness_columns(y, both[:, 0], both[:, 1])
        # The filter is linear: filter the one combination the residual takes.
        g = views.filter_stacked(coef[0] * jd + coef[1] * jx)
        g[:, 2] *= rate_scale
        q, _ = np.linalg.qr(used)
        return np.asarray(g - q @ (q.T @ g))

    p0 = np.array([0.0, 0.0, cand.omega_rad_s / rate_scale, 0.0, 0.0, rho_rad])
    tilt = 1.0 if axis_tol_deg is None else math.tan(math.radians(axis_tol_deg)) / math.sqrt(2)
    rates = (-np.inf, np.inf) if rate_window is None else \
        tuple(sorted(p0[2] * (1 + s * rate_window) for s in (-1, 1)))
    sol = least_squares(resid, p0, jac=jac,
                        x_scale=np.array([0.02, 0.02, 0.3, 0.05, 0.05, 0.03]),
                        bounds=([-tilt, -tilt, rates[0], -1, -1, 0.05],
                                [tilt, tilt, rates[1], 1, 1, MAX_RHO_RAD]),
                        max_nfev=max_evals)
    axis, om, dot, rho = unpack(sol.x)
    coef, r = _solve_darkness(y, *coverage(views, om, axis, dot, rho))
    return SmearFit(axis, om, dot, views.t_ref, rho, coef, 1.0 - float(r @ r) / max(total, 1e-12))


def frame_phase_offsets(views: BallViews, fit: SmearFit, span_deg: float = 90.0,
                        step_deg: float = 5.0) -> tuple[FloatArray, FloatArray]:
    """Per frame-view: the phase shift (deg) about the axis that best explains
    that image alone, and how much of its variance the markers then explain
    (0 where they explain nothing): how far each smear sits from the fit.

    An image's own markers are shifted; what the reference filter adds to it
    from its neighbours is taken from the fit and left as it is.
    """
    shifts = np.radians(np.arange(-span_deg, span_deg + step_deg / 2, step_deg))
    best = np.zeros(len(views))
    gain = np.zeros(len(views))
    a_dot, a_x, offset = fit.darkness
    raw = _coverage_per_view(views, fit.omega_rad_s, fit.axis, fit.dot_ref, fit.rho_rad)
    filt = views.filtered(*raw)
    neighbours = [-a_dot * (fd - rd) - a_x * (fx - rx)
                  for rd, rx, fd, fx in zip(*raw, *filt, strict=True)]
    cos_rho, width = math.cos(fit.rho_rad), _EDGE * math.sin(fit.rho_rad)
    for k in range(len(views)):
        y = views.y[k] - offset - neighbours[k]
        # The fitted dot at each of this image's instants, turned by each shift.
        turn = fit.omega_rad_s * (views.t_s[k] + views.tau_s - fit.t_ref)
        dots = rotate_about(fit.dot_ref, fit.axis, (shifts[:, None] + turn[None]).ravel())
        z = (views.normals[k][None] @ dots.reshape(len(shifts), -1, 3, 1))[..., 0]
        cd, cx = (c.mean(1) for c in _marker_cover(z, cos_rho, width))
        r = y + a_dot * cd + a_x * cx
        sse = np.einsum("sp,sp->s", r, r)
        i = int(np.argmin(sse))
        best[k] = math.degrees(shifts[i])
        gain[k] = max(0.0, 1.0 - float(sse[i]) / max(float(y @ y), 1e-12))
    return best, gain
