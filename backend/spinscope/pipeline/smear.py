"""Spin from the smeared marker images themselves (analysis by synthesis).

At a long exposure a marker is not a mark: at 3 ms and 150 rps it turns 160°
while the shutter is open, and what the camera records is a faint arc (a
7 mm dot covers ~20° of the ball, so any one pixel of the arc is dark for
about an eighth of the exposure). The detector's mid-exposure marker centres
then scatter by 10–20° and the dot's arc and the X's arc, on opposite poles,
together look much the same in every frame: the marker fit reads a half or a
whole turn per frame. This module instead predicts what each frame's ball
should look like for a given spin — the dot and, opposite it, the X, each
swept across the exposure while the ball also flies — and fits the spin to
the pixels. The length of each arc gives |ω|·exposure, which no alias shares
(ω ± fps/2 changes it by 120° at 3 ms), and the arcs' advance from frame to
frame gives the rate and its sign to a fraction of a percent.

Stages, each a pure function of arrays:

1. :func:`darkening` — each frame's ball on a grid in ball-radius units,
   divided by the mean of its neighbours (the ball without the markers,
   which move on) and with what stays put across the segment removed. The
   model is put through the same linear filter (:func:`reference_filter`):
   at a long exposure a marker's arc covers a point in half the frames, so
   the neighbours are not free of ink, and a model that ignored this fitted
   markers too large and axes tilted (4° on a ball 10 px across).
2. :func:`surface_normals` — the ball surface under each grid point at
   several instants through the exposure (the ball's own flight included).
3. :func:`coarse_search` — for one axis, every rate (0.1 rps steps) and
   phase at once: per frame, the darkening mapped to the ball's latitude and
   longitude (turned back by the smear) and correlated with a marker over
   longitude by FFT; across frames, a coherent sum over ω as a matrix product
   on the phase harmonics.
4. :func:`refine` — least squares on axis, rate, dot direction and marker
   size, the markers' darkness solved linearly at every step (variable
   projection, the model's Jacobian analytic).
5. :func:`measure_smear` — the candidates of every axis refined; the best,
   with how much better it explains the images than the best other rate.

Nothing here assumes the marker size, the ball's colour or the lighting: the
marker's angular radius is fitted, its darkness solved, the background taken
from the footage.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cached_property

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from spinscope.rig import Rig, View, project, rays_world

from .detection import Image
from .flight import FlightModel
from .spin import (
    TWO_PI,
    RotationFit,
    SpinResult,
    _basis,
    _fibonacci_hemisphere,
    axis_candidates,
    bounded_lift_rms,
    choose_direction,
    flight_rules_out,
    rotate_about,
)
from .stereo import ray_sphere_front

FloatArray = NDArray[np.float64]

# Latitude × longitude cells of the search maps (5°).
_N_LAT, _N_LON = 36, 72
_LAT = (np.arange(_N_LAT) + 0.5) / _N_LAT * math.pi - math.pi / 2
_LON = np.arange(_N_LON) / _N_LON * TWO_PI
# Phase harmonics kept in the coherent sum (a ~20° marker has little above 24).
_HARMONICS = 24
# Marker angular radius assumed by the coarse search (refined afterwards).
SEARCH_RHO_RAD = 0.2
# Largest marker the fit may assume: 18 mm across on a 40 mm ball.
MAX_RHO_RAD = 0.45
# Softness of the modelled marker's edge, in units of its radius.
_EDGE = 0.06
# Frames either side whose mean is a frame's marker-free reference.
HALF_WINDOW = 6


@dataclass(frozen=True)
class BallViews:
    """What the cameras saw of the ball over one segment, one entry per frame-view.

    ``t_s`` (K,) mid-exposure time of each frame-view; ``y[k]`` (P_k,) its
    relative brightness minus one at the usable grid points (negative where
    ink darkens the ball); ``normals[k]`` (J, P_k, 3) the unit surface normal
    (world) seen through each of those points at the J instants
    ``tau_s`` (J,) from mid-exposure; ``exposure_s`` the shutter time.
    """

    t_s: FloatArray
    y: list[FloatArray]
    normals: list[FloatArray]
    tau_s: FloatArray
    exposure_s: float
    frames: NDArray[np.int64]
    views: list[str]
    # Where ``y[k]`` lies on the sampling grid, so that the model can be
    # filtered as :func:`darkening` filtered the images (None: the model is
    # compared unfiltered).
    grid_idx: list[NDArray[np.int64]] | None = None
    half_window: int = HALF_WINDOW
    radius_px: FloatArray | None = None  # the ball's radius in each frame-view's image

    def __post_init__(self) -> None:
        k = len(self.t_s)
        assert len(self.y) == len(self.normals) == len(self.frames) == len(self.views) == k, \
            "BallViews: one entry per frame-view"
        for y, n in zip(self.y, self.normals, strict=True):
            assert n.shape == (len(self.tau_s), len(y), 3), \
                f"BallViews: normals must be (J, P, 3), got {n.shape}"
        if self.grid_idx is not None:
            assert len(self.grid_idx) == k and all(
                len(i) == len(y) for i, y in zip(self.grid_idx, self.y, strict=True)), \
                "BallViews: one grid index per sample"

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def t_ref(self) -> float:
        return float(np.median(self.t_s))

    @property
    def samples(self) -> int:
        return int(sum(len(y) for y in self.y))

    def thinned(self, frame_step: int = 2, instant_step: int = 2) -> BallViews:
        """Every ``frame_step``-th frame-view at every ``instant_step``-th instant
        (a cheaper, coarser picture for ranking axes)."""
        keep = range(0, len(self), frame_step)
        return BallViews(self.t_s[::frame_step], [self.y[k] for k in keep],
                         [self.normals[k][::instant_step] for k in keep],
                         self.tau_s[::instant_step], self.exposure_s,
                         self.frames[::frame_step], [self.views[k] for k in keep],
                         None if self.grid_idx is None else [self.grid_idx[k] for k in keep],
                         self.half_window,
                         None if self.radius_px is None else self.radius_px[::frame_step])

    @cached_property
    def stacked(self) -> tuple[FloatArray, NDArray[np.int64]]:
        """Every frame-view's normals side by side (J, S, 3), and the frame-view
        each of the S samples belongs to."""
        return (np.concatenate(self.normals, axis=1),
                np.repeat(np.arange(len(self)), [len(y) for y in self.y]))

    @cached_property
    def _filter_layout(self) -> list[tuple[list[int], NDArray[np.int64], NDArray[np.int64]]]:
        """Per view: its frame-views in frame order, and where their samples go
        in a (frames × grid points sampled) array (rows, columns)."""
        assert self.grid_idx is not None
        layout = []
        for view in sorted(set(self.views)):
            ks = sorted((k for k in range(len(self)) if self.views[k] == view),
                        key=lambda k: int(self.frames[k]))
            rows = np.concatenate([np.full(len(self.grid_idx[k]), i) for i, k in enumerate(ks)])
            # Only the grid points this view ever samples get a column.
            _, cols = np.unique(np.concatenate([self.grid_idx[k] for k in ks]),
                                return_inverse=True)
            layout.append((ks, rows, cols.ravel()))
        return layout

    def filtered(self, *models: list[FloatArray]) -> tuple[list[FloatArray], ...]:
        """Models of every frame-view's samples (one list each), put through
        what :func:`darkening` did to the images (per view, along its frames)."""
        if self.grid_idx is None:
            return models
        outs: list[list[FloatArray]] = [[np.zeros(0)] * len(self) for _ in models]
        for ks, rows, cols in self._filter_layout:
            p = int(cols.max()) + 1
            # Every model side by side: one filter along the frames for all.
            dense = np.full((len(ks), p * len(models)), np.nan)
            for j, values in enumerate(models):
                dense[rows, cols + j * p] = np.concatenate([values[k] for k in ks])
            filt = reference_filter(dense, self.frames[ks], self.half_window)
            ends = np.cumsum([len(self.grid_idx[k]) for k in ks]).tolist()
            for j, out in enumerate(outs):
                flat = filt[rows, cols + j * p]
                # Sliced, not np.split: that costs ~1 ms per hundred pieces.
                for k, a, b in zip(ks, [0, *ends[:-1]], ends, strict=True):
                    out[k] = flat[a:b]
        return tuple(outs)


def exposure_instants(exposure_s: float, n: int = 10) -> FloatArray:
    """``n`` instants (s) spread evenly over an exposure, relative to its middle."""
    return np.asarray(exposure_s * ((np.arange(n) + 0.5) / n - 0.5))


def _window_mean(x: FloatArray, frames: NDArray[np.int64], half_window: int) -> FloatArray:
    """Mean (K, P) of the rows of ``x`` whose frames lie within ``half_window``
    of each row's, NaN entries left out (NaN where none is left)."""
    order = np.argsort(frames, kind="stable")
    f = np.asarray(frames)[order]
    lo = np.searchsorted(f, f - half_window, "left")
    hi = np.searchsorted(f, f + half_window, "right")
    xs = x[order]
    ok = np.isfinite(xs)
    total = np.zeros((len(xs) + 1, xs.shape[1]))
    count = np.zeros_like(total)
    np.cumsum(np.where(ok, xs, 0.0), axis=0, out=total[1:])
    np.cumsum(ok, axis=0, out=count[1:])
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_sorted = (total[hi] - total[lo]) / (count[hi] - count[lo])
    out = np.empty_like(mean_sorted)
    out[order] = mean_sorted
    return out


def reference_filter(x: FloatArray, frames: NDArray[np.int64],
                     half_window: int = HALF_WINDOW) -> FloatArray:
    """What :func:`darkening` does to a small relative darkening ``x`` (K, P)
    of one view's frames, to first order: minus the mean of the neighbours
    within ``half_window`` frames, then minus what stays put across the
    segment. NaN (not sampled) entries stay NaN and are left out of the means."""
    x = np.asarray(x, float)
    z = x - _window_mean(x, frames, half_window)
    ok = np.isfinite(z)
    column = np.where(ok, z, 0.0).sum(axis=0) / np.maximum(ok.sum(axis=0), 1)
    return np.asarray(z - column)


def darkening(crops: FloatArray, inner: NDArray[np.bool_],
              frames: NDArray[np.int64] | None = None,
              half_window: int = HALF_WINDOW) -> FloatArray:
    """Relative brightness minus one of each crop (K, P) of one view's ball.

    ``crops`` are the ball's grey levels on the same grid in ball-radius units,
    frame after frame (``frames``, consecutive if not given); ``inner`` (P,)
    marks grid points well inside the ball. Each crop is scaled to its inner
    median (flicker, auto gain), divided by the mean of its neighbours within
    ``half_window`` frames — the ball without its markers, which move on
    between frames — and what then still stays put across the segment
    (shading the neighbours do not share) is removed. A darkening ``m`` of
    the ball comes out as ``reference_filter(-m)``, to first order.
    """
    crops = np.asarray(crops, float)
    frames = np.arange(len(crops)) if frames is None else np.asarray(frames)
    gain = np.median(crops[:, inner], axis=1)
    norm = crops / np.maximum(gain, 1e-6)[:, None]
    y = norm / np.maximum(_window_mean(norm, frames, half_window), 1e-6) - 1.0
    return np.asarray(y - y.mean(axis=0))


def surface_normals(origin: FloatArray, dirs: FloatArray, centres: FloatArray,
                    radius_m: float) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Unit normals (J, P, 3) where rays (P,3) from ``origin`` (3,) first meet
    the ball at each of J centres (J,3); ``hit`` (P,) where every ray meets
    the ball at every instant."""
    j, p = len(centres), len(dirs)
    c = np.repeat(centres, p, axis=0)
    pts, hit = ray_sphere_front(np.broadcast_to(origin, (j * p, 3)), np.tile(dirs, (j, 1)),
                                c, radius_m)
    n = (pts - c).reshape(j, p, 3)
    return n / np.linalg.norm(n, axis=2, keepdims=True), np.all(hit.reshape(j, p), axis=0)


def _grey_at(img: Image, px: FloatArray) -> FloatArray:
    """Grey level (channel mean) of ``img`` at pixels (P,2), bilinear; only the
    window around them is converted."""
    h, w = img.shape[:2]
    x0 = int(np.clip(np.floor(px[:, 0].min()) - 1, 0, w - 1))
    y0 = int(np.clip(np.floor(px[:, 1].min()) - 1, 0, h - 1))
    x1 = int(np.clip(np.ceil(px[:, 0].max()) + 2, x0 + 1, w))
    y1 = int(np.clip(np.ceil(px[:, 1].max()) + 2, y0 + 1, h))
    win = img[y0:y1, x0:x1].astype(np.float32)
    grey = win if win.ndim == 2 else win.mean(axis=2)
    map_x = (px[:, 0] - x0).astype(np.float32).reshape(1, -1)
    map_y = (px[:, 1] - y0).astype(np.float32).reshape(1, -1)
    return np.asarray(cv2.remap(grey, map_x, map_y, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE).ravel(), np.float64)


def sample_ball_views(read_pair: Callable[[int], tuple[Image, Image]], rig: Rig,
                      centre_at: Callable[[FloatArray], FloatArray],
                      frames: NDArray[np.int64], frame_times_s: FloatArray,
                      right_delay_s: float, exposure_s: float,
                      offsets_px: tuple[FloatArray, FloatArray] | None = None,
                      grid: int = 25, instants: int = 10) -> BallViews:
    """Read a segment's frames and sample its ball (the one function here that
    touches images; one frame pair in memory at a time).

    ``centre_at(t)`` gives the smoothed ball centre (N,3, world) at times
    (N,); ``frame_times_s`` are the left camera's mid-exposure times of every
    frame, the right camera exposing ``right_delay_s`` later. ``offsets_px``
    (left, right; K×2 each) are where the ball is seen in each frame relative to
    where its centre projects (:func:`~.stereo.image_offsets`): the grid is read
    there, and its surface normals are those of the projected ball.
    """
    r_m = rig.ball_radius_m
    g = np.linspace(-1.0, 1.0, grid)
    qx, qy = np.meshgrid(g, g)
    q = np.stack([qx.ravel(), qy.ravel()], 1)
    q_r = np.hypot(q[:, 0], q[:, 1])
    tau = exposure_instants(exposure_s, instants)
    sides: tuple[View, View] = ("left", "right")
    t_mid, pixels, shifts, radii = [], [], [], []
    for side, view in enumerate(sides):
        t = frame_times_s[frames] + (right_delay_s if view == "right" else 0.0)
        centres = centre_at(t)
        radius_px = rig.camera(view).K[0, 0] * r_m / np.linalg.norm(
            centres - rig.camera_center_world(view), axis=1)
        t_mid.append(t)
        radii.append(radius_px)
        pixels.append(project(rig, centres, view)[:, None, :] + q[None] * radius_px[:, None, None])
        shifts.append(np.zeros((len(frames), 2)) if offsets_px is None else offsets_px[side])
    crops: list[list[FloatArray]] = [[], []]
    for k, f in enumerate(frames):
        pair = read_pair(int(f))
        for side in (0, 1):
            crops[side].append(_grey_at(pair[side], pixels[side][k] + shifts[side][k]))
    t_all, ys, normals, frame_ids, grid_idx = [], [], [], [], []
    view_ids: list[str] = []
    for side, view in enumerate(sides):
        y_all = darkening(np.array(crops[side]), q_r < 0.8, frames)
        for k, f in enumerate(frames):
            origin, dirs = rays_world(rig, view, pixels[side][k])
            n, hit = surface_normals(origin, dirs, centre_at(t_mid[side][k] + tau), r_m)
            use = hit & (q_r < 0.92)
            t_all.append(float(t_mid[side][k]))
            ys.append(y_all[k][use])
            normals.append(n[:, use])
            frame_ids.append(int(f))
            view_ids.append(view)
            grid_idx.append(np.nonzero(use)[0])
    return BallViews(np.array(t_all), ys, normals, tau, exposure_s,
                     np.array(frame_ids, np.int64), view_ids, grid_idx,
                     radius_px=np.concatenate(radii))


# --- the forward model ----------------------------------------------------------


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


# --- coarse search --------------------------------------------------------------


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
    j = len(views.tau_s)
    turned = lon - omega_rad_s * views.tau_s[:, None]
    flat = (row_cell + np.floor(turned / TWO_PI * _N_LON).astype(np.int64) % _N_LON).ravel()
    size = len(views) * _N_LAT * _N_LON
    ink = np.bincount(flat, np.broadcast_to(-np.concatenate(views.y), turned.shape).ravel(),
                      size) / j
    count = np.bincount(flat, None, size) / j
    shape = (len(views), _N_LAT, _N_LON)
    return ink.reshape(shape), count.reshape(shape)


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


# --- refinement -----------------------------------------------------------------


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
        cd, cx, jd, jx = _coverage_jacobian_per_view(
            views, om, axis, dot, rho, _tangent_derivatives(cand.axis, p[0:2]),
            _tangent_derivatives(cand.dot_ref, p[3:5]))
        coef, _, used = _solve_darkness_columns(
            y, *(np.concatenate(m) for m in views.filtered(cd, cx)))
        # The filter is linear: filter the one combination the residual takes.
        moves = [coef[0] * a + coef[1] * b for a, b in zip(jd, jx, strict=True)]
        g = np.stack([np.concatenate(m) for m in views.filtered(
            *([m[:, i] for m in moves] for i in range(6)))], 1)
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


# --- the measurement -------------------------------------------------------------

# Below this ratio of explained variance another reading is as good as the best.
MIN_MARGIN = 1.2
# A frame-view agrees with a reading when its own smear sits within this phase
# of it; a reading needs at least this share of agreeing frame-views.
AGREE_DEG = 25.0
MIN_AGREEING_SHARE = 0.5
# The smears of a good reading sit within this RMS phase of the fit (the
# frame-by-frame phase of a faint arc scatters by 10–15°).
MAX_SMEAR_PHASE_RESIDUAL_DEG = 20.0
# Markers that turn on a circle smaller than this (px) about the axis hardly
# move in the images: the rate cannot be read from them.
MIN_MARKER_CIRCLE_PX = 1.5


@dataclass(frozen=True)
class SmearMeasurement:
    """The images' reading of one segment's spin."""

    fit: SmearFit
    runner_up: SmearFit | None  # the best reading at another rate
    phase_offsets_deg: FloatArray  # per frame-view (see frame_phase_offsets)
    frame_gain: FloatArray
    ball_radius_px: float = math.nan  # median over the frame-views

    @property
    def marker_colat_rad(self) -> float:
        """Angle between the fitted markers and the spin axis (either pole)."""
        return math.acos(min(1.0, abs(float(self.fit.dot_ref @ self.fit.axis))))

    @property
    def marker_circle_px(self) -> float:
        """Radius (px) of the circle the markers turn on about the axis, as the
        cameras see it (NaN where the ball's size is not known)."""
        return self.ball_radius_px * math.sin(self.marker_colat_rad)

    @property
    def margin(self) -> float:
        """How much more of the images' variance the best reading explains than
        the best one at another rate (∞ with no other)."""
        if self.runner_up is None or self.runner_up.explained <= 0:
            return math.inf
        return self.fit.explained / self.runner_up.explained

    @property
    def agreeing(self) -> NDArray[np.bool_]:
        """Frame-views whose own smear sits within :data:`AGREE_DEG` of the fit."""
        return np.asarray((self.frame_gain > 0) & (np.abs(self.phase_offsets_deg) <= AGREE_DEG))

    @property
    def phase_residual_deg(self) -> float:
        ok = self.agreeing
        return float(np.sqrt(np.mean(self.phase_offsets_deg[ok] ** 2))) if ok.any() else 180.0

    @property
    def convincing(self) -> bool:
        """Clearly better than any other rate, and most frames agree with it."""
        return self.margin >= MIN_MARGIN and \
            float(self.agreeing.mean()) >= MIN_AGREEING_SHARE and \
            self.phase_residual_deg <= MAX_SMEAR_PHASE_RESIDUAL_DEG


def distinct(a: FloatArray, b: FloatArray, rel: float = 0.03) -> bool:
    """Whether two spin vectors (rad/s) are different readings, not one."""
    return float(np.linalg.norm(a - b)) > rel * max(float(np.linalg.norm(a)),
                                                     float(np.linalg.norm(b)), 1.0)


def _refine_best(views: BallViews, cands: list[SmearCandidate], fits: list[SmearFit],
                 refine_top: int) -> list[SmearFit]:
    """Refine the best distinct candidates (and the best one at another rate)."""
    cands = sorted(cands, key=lambda c: -c.score)

    def same(f: SmearFit, c: SmearCandidate) -> bool:
        # Within ~10° (or 20 % in rate) of a refined reading: refining it finds that one.
        return float(np.linalg.norm(f.omega_vec - c.omega_rad_s * c.axis)) < \
            0.2 * abs(f.omega_rad_s)

    fits = list(fits)
    new = 0
    for c in cands:
        if new >= refine_top:
            break
        if not any(same(f, c) for f in fits):
            fits.append(refine(views, c))
            new += 1
    fits.sort(key=lambda f: -f.explained)
    # The best reading must meet the best one at another rate, refined too.
    if not any(distinct(f.omega_vec, fits[0].omega_vec) for f in fits[1:]):
        other = [c for c in cands if distinct(c.omega_rad_s * c.axis, fits[0].omega_vec)]
        if other:
            fits.append(refine(views, other[0]))
    return fits


def _with_mirror(views: BallViews, fits: list[SmearFit]) -> list[SmearFit]:
    """Add the best reading's mirror, refined: the same rate the other way
    round its axis. An arc's length cannot tell the two senses apart, and a
    search that starts from axes 20° off can settle in the wrong one's basin."""
    best = fits[0]
    if any(not distinct(f.omega_vec, -best.omega_vec, rel=0.1) for f in fits[1:]):
        return fits
    rate = abs(best.spin_rps)
    cands = coarse_search(views, best.axis, rate * 1.03, rate * 0.97, bucket_rps=0.06 * rate,
                          keep=4)
    mirror = [c for c in cands if c.omega_rad_s * best.omega_rad_s < 0]
    if not mirror:
        return fits
    return sorted([*fits, refine(views, mirror[0])], key=lambda f: -f.explained)


def _measurement(views: BallViews, fits: list[SmearFit]) -> SmearMeasurement:
    best = fits[0]
    others = sorted((f for f in fits[1:] if distinct(f.omega_vec, best.omega_vec)),
                    key=lambda f: -f.explained)
    offsets, gain = frame_phase_offsets(views, best)
    radius = math.nan if views.radius_px is None else float(np.median(views.radius_px))
    return SmearMeasurement(best, others[0] if others else None, offsets, gain, radius)


def measure_smear(views: BallViews, axes: Sequence[FloatArray], max_rate_rps: float,
                  min_rate_rps: float = 20.0, grid_axes: int = 40, per_axis: int = 4,
                  refine_top: int = 4) -> SmearMeasurement | None:
    """The images' best reading of the spin, with the best reading at another rate.

    The axes in ``axes`` (e.g. the marker fit's) are searched first; when their
    best reading is not convincing, a coarser search over ``grid_axes`` axes
    spread over the sphere adds the three best of those. The best reading's
    mirror (its rate the other way round its axis) is always refined too. None
    with no reading.
    """
    cands: list[SmearCandidate] = []
    for axis in axes:
        cands += coarse_search(views, np.asarray(axis, float), max_rate_rps, min_rate_rps,
                               keep=per_axis)
    fits = _with_mirror(views, _refine_best(views, cands, [], refine_top)) if cands else []
    m = _measurement(views, fits) if fits else None
    if grid_axes and (m is None or not m.convincing):
        coarse = []
        rough = views.thinned()
        for axis in _fibonacci_hemisphere(grid_axes):
            found = coarse_search(rough, axis, max_rate_rps, min_rate_rps, bucket_rps=20.0,
                                  step_rps=0.25, keep=1)
            if found:
                coarse.append((found[0].score, axis))
        coarse.sort(key=lambda sa: -sa[0])
        for _, axis in coarse[:3]:
            cands += coarse_search(views, axis, max_rate_rps, min_rate_rps, keep=per_axis)
        if cands:
            fits = _with_mirror(views, _refine_best(views, cands, fits, refine_top))
            m = _measurement(views, fits)
    return m


def fit_near(views: BallViews, omega: FloatArray, rate_window: float = 0.03,
             axis_tol_deg: float = 4.0, keep: int = 4) -> SmearFit | None:
    """The images' best reading close to a spin ω (rad/s, (3,)) given from
    elsewhere (e.g. the segment across the bounce): its axis within
    ``axis_tol_deg``, its rate within ``rate_window``, its sense. None where
    no phase there darkens the images."""
    rate = float(np.linalg.norm(omega))
    if rate <= 0:
        return None
    rps = rate / TWO_PI
    cands = [c for c in coarse_search(views, omega / rate, rps * (1 + rate_window),
                                      rps * (1 - rate_window), bucket_rps=rps * rate_window,
                                      keep=keep)
             if c.omega_rad_s > 0]
    return refine(views, cands[0], axis_tol_deg=axis_tol_deg, rate_window=rate_window) \
        if cands else None


def images_rule_out(views: BallViews, own: SmearFit, omega: FloatArray) -> bool | None:
    """Whether the images rule out the spin ω (rad/s, e.g. the other segment's
    reading carried across the bounce) against their own reading ``own``:
    True where the best reading near ω (:func:`fit_near`) explains them
    :data:`MIN_MARGIN` times less than ``own``, False where it explains them
    about as well or better, None where nothing near ω could be fitted.
    """
    near = fit_near(views, omega)
    if near is None:
        return None
    return own.explained >= MIN_MARGIN * near.explained


def smear_axes(u: FloatArray, w: FloatArray, marker_fit: SpinResult,
               flight_axis: FloatArray | None = None, min_sep_deg: float = 8.0
               ) -> list[FloatArray]:
    """Axes to search: the sightings' plane fits, the marker fit's readings,
    then ``flight_axis`` (the spin across the velocity that the arc's curve
    shows, :meth:`FlightFit.spin_axis_across`), which is there when markers
    seen on a small ball point nowhere near the true axis."""
    axes = [a for a, _ in axis_candidates(u, w, k=4)] if len(u) >= 3 else []
    for c in marker_fit.candidates:
        n = float(np.linalg.norm(c.omega_rad_s))
        if n > 0:
            axes.append(c.omega_rad_s / n)
    if flight_axis is not None:
        axes.append(flight_axis)
    out: list[FloatArray] = []
    for a in axes:
        if all(abs(float(a @ b)) < math.cos(math.radians(min_sep_deg)) for b in out):
            out.append(np.asarray(a, float))
    return out


def spin_from_smear(m: SmearMeasurement, t_traj: FloatArray, xyz_traj: FloatArray,
                    w_traj: FloatArray, model: FlightModel, phase: str,
                    min_markers: int = 8) -> SpinResult:
    """The images' reading as a segment result, with its own confidence flags.

    ``markers_used`` counts the frame-views whose smear agrees with the fit;
    ``residual_deg`` is their RMS phase offset about the axis. The sense of
    rotation comes from the images; the flight model is asked too, and a
    disagreement is flagged.
    """
    fit = m.fit
    omega = fit.omega_vec
    agree = m.agreeing
    res = SpinResult(omega, int(agree.sum()), m.phase_residual_deg)
    res.phase_residual_deg = m.phase_residual_deg
    res.method = "smear"
    res.rotation = RotationFit(omega, fit.dot_ref, fit.t_ref, np.zeros(0))
    readings = [omega, -omega] + ([m.runner_up.omega_vec] if m.runner_up is not None else [])
    cands = []
    for om in readings:
        rate = float(np.linalg.norm(om))
        cands += choose_direction(t_traj, xyz_traj, w_traj, om / rate, [rate], model)
    # The flight judges the sense with the lift bounded to a real ball's
    # (none to 1.2× the model's): the other sense is the yardstick.
    cands = [replace(c, rms_bounded_m=bounded_lift_rms(t_traj, xyz_traj, w_traj, c, model))
             for c in cands]
    res.candidates = cands
    rps = fit.spin_rps
    own_out, flipped_out = flight_rules_out([c.rms_bounded_m for c in cands[:2]])
    # Where the images cannot tell the sense (the runner-up is the same spin
    # reversed), the flight decides it, as for marker readings (METHOD step 12).
    reversed_second = m.runner_up is not None and \
        not distinct(m.runner_up.omega_vec, -omega, rel=0.05)
    if m.margin < MIN_MARGIN and m.runner_up is not None and \
            not (reversed_second and flipped_out):
        res.flags.append("smear_ambiguous")
        res.warnings.append(
            f"{phase}: the smeared markers read {rps:.1f} rps, but "
            f"{m.runner_up.spin_rps:.1f} rps explains the images almost as well "
            f"({fit.explained:.3f} vs {m.runner_up.explained:.3f} of their variance)")
    if own_out:
        res.flags.append("magnus_ambiguous")
        res.warnings.append(
            f"{phase}: the smeared markers turn one way ({rps:.1f} rps) but the flight "
            f"curves as if the ball spun the other way; the sense of rotation is uncertain")
    if m.phase_residual_deg > MAX_SMEAR_PHASE_RESIDUAL_DEG:
        res.flags.append("high_marker_residual")
    if m.marker_circle_px < MIN_MARKER_CIRCLE_PX:
        res.flags.append("markers_near_axis")
        res.warnings.append(
            f"{phase}: the markers sit {math.degrees(m.marker_colat_rad):.0f}° from the spin "
            f"axis and turn on a circle "
            f"of {m.marker_circle_px:.1f} px radius in the images (under "
            f"{MIN_MARKER_CIRCLE_PX:.1f} px): the rate is uncertain")
    if res.markers_used < 2 * min_markers or agree.mean() < MIN_AGREEING_SHARE:
        res.flags.append("low_marker_support")
    res.warnings.append(
        f"{phase}: measured from the smeared marker arcs ({fit.spin_rps:.1f} rps; "
        f"{res.markers_used} of {len(agree)} camera frames agree within {AGREE_DEG:.0f}°, RMS "
        f"{m.phase_residual_deg:.0f}°), the exposure being too long for marker centres")
    return res
