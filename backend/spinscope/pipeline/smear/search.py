"""The coarse search over rate and phase for an axis, and the least-squares
refinement of axis, rate, dot direction and marker size (stages 3-4)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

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
    project_off,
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
    """Every sample's cell (S, J) in the (frame-view, latitude) rows of the
    search maps, and its longitude (rad) about ``axis``, at each of the J
    instants: sample-major, as :func:`_frame_map_sums` reads them."""
    normals, owner = views.stacked
    e1, e2 = _basis(axis)
    normals = normals.transpose(1, 0, 2)
    lat = np.arcsin(np.clip(normals @ axis, -1, 1))
    lat_cell = np.clip(((lat + math.pi / 2) / math.pi * _N_LAT).astype(np.int64), 0, _N_LAT - 1)
    return (owner[:, None] * _N_LAT + lat_cell) * _N_LON, np.arctan2(normals @ e2, normals @ e1)


def _frame_map_stack(views: BallViews, row_cell: NDArray[np.int64], lon: FloatArray,
                     omega_rad_s: float) -> FloatArray:
    """Ink (−y), then sample counts, (2K, lat, lon) in the frame turning with the ball."""
    both = _frame_map_sums(row_cell, lon, np.concatenate(views.y), views.tau_s,
                           omega_rad_s, len(views) * _N_LAT * _N_LON)
    return both.reshape(2 * len(views), _N_LAT, _N_LON)


@numba.njit(cache=True, nogil=True)
def _frame_map_sums(row_cell: NDArray[np.int64], lon: FloatArray, y: FloatArray,
                    tau: FloatArray, omega_rad_s: float, size: int
                    ) -> FloatArray:  # pragma: no cover (compiled)
    """Every sample's −y, and a count, added into its (frame-view, latitude,
    longitude) cell at each exposure instant (``row_cell``, ``lon``: (S, J)),
    turned back by ``omega_rad_s`` over the instants ``tau``; divided by the
    number of instants. Ink in ``[:size]``, counts in ``[size:]``. A sample's
    instants fall in neighbouring cells: summed sample by sample, the arrays
    stay in cache."""
    out = np.zeros(2 * size)
    n_lon = _N_LON
    n_j = lon.shape[1]
    cells = np.empty(n_j, np.int64)
    for s in range(lon.shape[0]):
        # The cells first, then the sums: adding into the same cell instant
        # after instant would wait on the last store.
        for j in range(n_j):
            turned = lon[s, j] - omega_rad_s * tau[j]
            c = int(math.floor(turned / TWO_PI * n_lon))
            while c < 0:  # c % n_lon, without an integer division
                c += n_lon
            while c >= n_lon:
                c -= n_lon
            cells[j] = row_cell[s, j] + c
        ink_s = -y[s]
        for j in range(n_j):
            out[cells[j]] += ink_s
            out[size + cells[j]] += 1.0
    return out / len(tau)


# The first _HARMONICS + 1 terms of the DFT over longitude, as a real matrix
# whose output pairs (re, im) read as complex64: cheaper than an FFT that
# computes all 37 (and pocketfft's single precision is slower than its double).
_LON_DFT = np.empty((_N_LON, 2 * (_HARMONICS + 1)), np.float32)
_LON_DFT[:, 0::2] = np.cos(np.outer(_LON, np.arange(_HARMONICS + 1)))
_LON_DFT[:, 1::2] = -np.sin(np.outer(_LON, np.arange(_HARMONICS + 1)))


def _correlation_harmonics(maps: FloatArray, templates_f: NDArray[np.complex64]
                           ) -> NDArray[np.complex64]:
    """Harmonics m = 0.._HARMONICS (over φ) of out[k, b, φ] = Σ_{l,λ} maps[k, l, λ] ·
    template_b[l, λ − φ], as (m, k, b): by DFT over λ, and never back. In
    single precision (see :func:`coarse_search`)."""
    k, n_lat, n_lon = maps.shape
    mf = (maps.reshape(-1, n_lon).astype(np.float32) @ _LON_DFT).view(np.complex64)
    mf = mf.reshape(k, n_lat, _HARMONICS + 1)
    return np.asarray(np.matmul(np.ascontiguousarray(mf.transpose(2, 0, 1)), templates_f))


def _median(a: NDArray[np.float32]) -> float:
    """np.median of a 1-D array, by one partition (numpy's two-point partition
    for an even count costs 7× more)."""
    n = len(a)
    part = np.partition(a, n // 2)
    upper = float(part[n // 2])
    return upper if n % 2 else 0.5 * (upper + float(part[:n // 2].max()))


def _harmonic_phasors(rates: FloatArray, t: FloatArray) -> NDArray[np.complex64]:
    """exp(i m ω t) (m, ω, t) for m = 0.._HARMONICS, in single precision: the
    first in double, the others its powers (each within ~1e-6 of exp)."""
    base = np.exp(1j * np.outer(rates, t))
    out = np.empty((_HARMONICS + 1, *base.shape), np.complex64)
    out[0] = 1.0
    out[1] = base
    # Powers in double every 6th step, so that single-precision rounding does
    # not build up over 24 products.
    for m in range(2, _HARMONICS + 1):
        if m % 6 == 0:
            out[m] = base ** m
        else:
            np.multiply(out[m - 1], out[1], out=out[m])
    return out


@numba.njit(cache=True, nogil=True)
def _covered(summed: NDArray[np.float32], frac: NDArray[np.float32]
             ) -> tuple[NDArray[np.float32], NDArray[np.float32]]:  # pragma: no cover
    """The dot's squared norm n[p, w, b] = count · ``frac[b]`` from the count
    half of ``summed`` (phase, rate, [correlation b | count b]), and its
    positive values (for their median)."""
    n_p, n_w, n_c = summed.shape
    n_b = n_c // 2
    norm = np.empty((n_p, n_w, n_b), np.float32)
    positive = np.empty(n_p * n_w * n_b, np.float32)
    n = 0
    for p in range(n_p):
        for w in range(n_w):
            for b in range(n_b):
                v = summed[p, w, n_b + b] * frac[b]
                norm[p, w, b] = v
                if v > 0:
                    positive[n] = v
                    n += 1
    return norm, positive[:n]


@numba.njit(cache=True, nogil=True)
def _best_cells(summed: NDArray[np.float32], norm: NDArray[np.float32], floor: np.float32,
                keep: int) -> list[tuple[float, int, int, int]]:  # pragma: no cover
    """The ``keep`` best (score, phase, rate, latitude) cells, the score being
    c_dot² / max(n_dot, floor) + c_X² / max(n_X, floor) with correlations c
    clipped at 0. The X sits at the antipode: latitude −β, longitude φ + π."""
    n_p, n_w, n_c = summed.shape
    n_b = n_c // 2
    zero = np.float32(0.0)
    best = np.full(keep, -np.inf, np.float32)
    where = np.zeros((keep, 3), np.int64)
    low = 0  # the slot of the lowest kept score
    for p in range(n_p):
        q = (p + n_p // 2) % n_p
        for w in range(n_w):
            for b in range(n_b):
                c_dot = max(summed[p, w, b], zero)
                c_x = max(summed[q, w, n_b - 1 - b], zero)
                score = (c_dot * c_dot / max(norm[p, w, b], floor)
                         + c_x * c_x / max(norm[q, w, n_b - 1 - b], floor))
                if score > best[low]:
                    best[low] = score
                    where[low, 0], where[low, 1], where[low, 2] = p, w, b
                    for i in range(keep):
                        if best[i] < best[low]:
                            low = i
    return [(float(best[i]), where[i, 0], where[i, 1], where[i, 2]) for i in range(keep)
            if best[i] > -np.inf]


def coarse_search(views: BallViews, axis: FloatArray, max_rate_rps: float,
                  min_rate_rps: float = 20.0, rho_rad: float = SEARCH_RHO_RAD,
                  bucket_rps: float = 10.0, step_rps: float = 0.1, keep: int = 6
                  ) -> list[SmearCandidate]:
    """The best (rate, phase, latitude) readings for one spin axis, best first.

    Rates from ``min_rate_rps`` to ``max_rate_rps`` of both senses, in
    ``step_rps`` steps; the smear (the map turned back over the exposure) is
    taken at the middle of each ``bucket_rps`` band. The score approximates the
    drop in squared residual a dot and an X there would give.

    Maps are summed in double, the rest in single precision (twice as fast):
    scores come out within ~1e-6 of double precision's, and on the 3 ms serve
    of `bench/speed.py` every axis kept the same cells.
    """
    axis = axis / np.linalg.norm(axis)
    e1, e2 = _basis(axis)
    templates = _templates(rho_rad)
    templates_f = np.ascontiguousarray(np.conj(np.fft.rfft(templates, axis=2)[
        :, :, :_HARMONICS + 1]).transpose(2, 1, 0).astype(np.complex64))
    t = views.t_s - views.t_ref
    row_cell, lon = _sphere_coords(views, axis)
    k = len(views)
    spectrum = np.zeros((_N_LON // 2 + 1, 0, 2 * _N_LAT), np.complex64)
    found: list[tuple[float, float, int, int]] = []
    for sense in (1.0, -1.0):
        for lo in np.arange(min_rate_rps, max_rate_rps, bucket_rps):
            smear = sense * TWO_PI * (lo + bucket_rps / 2)
            # Ink and counts in one: (m, [ink k | count k], b).
            harm = _correlation_harmonics(_frame_map_stack(views, row_cell, lon, smear),
                                          templates_f)
            stack = np.concatenate([harm[:, :k], harm[:, k:]], axis=2)
            rates = sense * TWO_PI * np.arange(lo, min(lo + bucket_rps, max_rate_rps), step_rps)
            # Σ_k f_k(φ0 + ω t_k) = Σ_m e^{imφ0} Σ_k f̂_k[m] e^{imωt_k}
            if spectrum.shape[1] != len(rates):
                spectrum = np.zeros((_N_LON // 2 + 1, len(rates), 2 * _N_LAT), np.complex64)
            np.matmul(_harmonic_phasors(rates, t), stack, out=spectrum[:_HARMONICS + 1])
            # (phase, rate, [dot's correlation b | its count b])
            summed = np.asarray(np.fft.irfft(spectrum, n=_N_LON, axis=0), np.float32)
            # A point crossed by the smear is covered for only part of the
            # exposure: the model's squared norm is that fraction of its count.
            frac = np.minimum(1.0, (math.pi * rho_rad / 2) /
                              (np.cos(_LAT) * abs(smear) * views.exposure_s + 1e-9)
                              ).astype(np.float32)
            norm, positive = _covered(summed, frac)
            floor = np.float32(0.25 * _median(positive) if positive.size else 1e-9)
            for value, p, w, b in _best_cells(summed, norm, floor, keep):
                found.append((float(value), float(rates[w]), int(b), int(p)))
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

    # least_squares asks for the Jacobian where it last asked for the
    # residual (an accepted step): both come from one pass of the model, the
    # derivatives kept for that ask.
    last: dict[str, Any] = {}

    def resid(p: FloatArray) -> FloatArray:
        axis, om, dot, rho = unpack(p)
        cd, cx, jd, jx = _coverage_jacobian_stacked(
            views, om, axis, dot, rho, _tangent_derivatives(cand.axis, p[0:2]),
            _tangent_derivatives(cand.dot_ref, p[3:5]))
        both = views.filter_stacked(np.stack([cd, cx], 1))
        coef, r, used, gram = _solve_darkness_columns(y, both[:, 0], both[:, 1])
        last.update(p=p.copy(), coef=coef, used=used, gram=gram, jd=jd, jx=jx)
        return r

    def jac(p: FloatArray) -> FloatArray:
        # The markers' darkness held at its least-squares value and the
        # derivative projected off the columns it was solved on (Kaufman's
        # variable projection): the gradient is exact, the step Gauss-Newton's.
        if "p" not in last or not np.array_equal(last["p"], p):
            resid(p)
        coef = last["coef"]
        # The filter is linear: filter the one combination the residual takes.
        g = views.filter_stacked(coef[0] * last["jd"] + coef[1] * last["jx"])
        g[:, 2] *= rate_scale
        return project_off(last["used"], g, last["gram"])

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
