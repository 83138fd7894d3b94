"""The ball's images of a segment, sampled on a grid in ball radii and
filtered (stages 1-2 of the smeared-image fit)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import cv2
import numba
import numpy as np
from numpy.typing import NDArray

from spinscope.rig import Rig, View, project, rays_world

from ..detection import Image
from ..stereo import ray_sphere_front

FloatArray = NDArray[np.float64]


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
    def _sample_ends(self) -> list[int]:
        return np.cumsum([len(y) for y in self.y]).tolist()

    def split(self, x: FloatArray) -> list[FloatArray]:
        """An array over every sample in :attr:`stacked`'s order (S, ...) as one
        piece per frame-view (views into it, not copies)."""
        ends = self._sample_ends
        return [x[a:b] for a, b in zip([0, *ends[:-1]], ends, strict=True)]

    @cached_property
    def _filter_operator(self) -> tuple[NDArray[np.int64], NDArray[np.int64],
                                        NDArray[np.int64], NDArray[np.int64], FloatArray]:
        """:meth:`filter_stacked` as index arrays on the samples in
        :attr:`stacked`'s order: the samples sorted by (camera and grid point,
        frame) (``order``); for each sorted sample, the sorted positions
        ``lo``–``hi`` of its neighbours (itself, and the samples of the same
        camera's same grid point in the frames within ``half_window``); each
        sample's (camera, grid point) ``col``, and one over the number of
        samples each of those has."""
        assert self.grid_idx is not None
        cams = {v: i for i, v in enumerate(sorted(set(self.views)))}
        sizes = [len(y) for y in self.y]
        points = max(int(i.max(initial=0)) for i in self.grid_idx) + 1
        cell = np.concatenate([g + cams[v] * points
                               for g, v in zip(self.grid_idx, self.views, strict=True)])
        frame = np.repeat(np.asarray(self.frames, np.int64), sizes)
        # One number per sample that orders by (cell, frame), cells far apart.
        span = int(frame.max(initial=0) - frame.min(initial=0)) + 2 * self.half_window + 1
        key = cell * span + (frame - frame.min(initial=0))
        order = np.argsort(key, kind="stable")
        ks = key[order]
        lo = np.searchsorted(ks, ks - self.half_window, "left")
        hi = np.searchsorted(ks, ks + self.half_window, "right")
        _, col, count = np.unique(cell, return_inverse=True, return_counts=True)
        return order, lo, hi, col.ravel(), 1.0 / count

    def filter_stacked(self, x: FloatArray) -> FloatArray:
        """Models of every sample in :attr:`stacked`'s order ((S,) or (S, m)),
        put through what :func:`darkening` did to the images: per camera and
        grid point, minus the mean of its frames within ``half_window``, then
        minus what stays put across the segment (:func:`reference_filter`,
        without NaN padding)."""
        if self.grid_idx is None:
            return x
        flat = np.ascontiguousarray(x, np.float64).reshape(len(x), -1)
        return np.asarray(_apply_filter(*self._filter_operator, flat).reshape(x.shape))

    def filtered(self, *models: list[FloatArray]) -> tuple[list[FloatArray], ...]:
        """Models of every frame-view's samples (one list each), put through
        what :func:`darkening` did to the images (per view, along its frames)."""
        if self.grid_idx is None:
            return models
        out = self.filter_stacked(np.stack([np.concatenate(m) for m in models], 1))
        return tuple(self.split(out[:, i]) for i in range(len(models)))


@numba.njit(cache=True, nogil=True)
def _apply_filter(order: NDArray[np.int64], lo: NDArray[np.int64], hi: NDArray[np.int64],
                  col: NDArray[np.int64], inv_count: FloatArray, x: FloatArray
                  ) -> FloatArray:  # pragma: no cover (compiled)
    """:meth:`BallViews.filter_stacked` on ``x`` (S, m) with
    :attr:`BallViews._filter_operator`'s index arrays: each sample minus the
    mean of its neighbours (contiguous once sorted: running sums that start
    again at each (camera, grid point)), then minus the mean over its
    (camera, grid point) ``col``."""
    n_s, n_m = x.shape
    xs = np.empty((n_s, n_m))
    run = np.empty((n_s, n_m))  # running sums, from the start of each grid point's run
    start = np.empty(n_s, np.int64)
    for r in range(n_s):
        new = r == 0 or col[order[r]] != col[order[r - 1]]
        start[r] = r if new else start[r - 1]
        for i in range(n_m):
            v = x[order[r], i]
            xs[r, i] = v
            run[r, i] = v if new else run[r - 1, i] + v
    z = np.empty((n_s, n_m))
    kept = np.zeros((len(inv_count), n_m))
    for r in range(n_s):
        a, b = lo[r], hi[r] - 1
        w = 1.0 / (b - a + 1)
        s = order[r]
        for i in range(n_m):
            total = run[b, i] - (run[a - 1, i] if a > start[r] else 0.0)
            z[s, i] = xs[r, i] - w * total
            kept[col[s], i] += z[s, i]
    for c in range(len(inv_count)):
        for i in range(n_m):
            kept[c, i] *= inv_count[c]
    for s in range(n_s):
        for i in range(n_m):
            z[s, i] -= kept[col[s], i]
    return z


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
