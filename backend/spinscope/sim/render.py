"""Stereo renderer: what each camera of a rig records while the ball flies.

Geometry is exact: every pixel's ray comes from the lens model (undistortion
of the raw pixel), so the table, the net and the ball are seen through the
rig's distortion as the real cameras see them. The static hall is ray-traced
once per camera; per frame only the ball (ray–sphere intersections over a
super-sampled window, several time samples across the exposure for motion blur
of both translation and rotation) and the moving distractor are drawn, then
mains flicker, sensor noise and the optional Bayer/JPEG stages are applied.

Images are BGR uint8 (OpenCV order).
"""

from __future__ import annotations

import math
import sys
import threading
from dataclasses import dataclass

import cv2
import numba
import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri

from spinscope.rig import (
    NET_HEIGHT_M,
    TABLE_LENGTH_M,
    TABLE_WIDTH_M,
    Rig,
    View,
    project,
    rays_world,
)

from . import scene
from .physics import Flight

FloatArray = NDArray[np.float64]
# A window of radiance over a frame's: its first row and column, and its pixels.
Patch = tuple[int, int, NDArray[np.float32]]

BALL_COLOURS_BGR = {"orange": (0.06, 0.38, 0.97), "white": (0.90, 0.90, 0.87)}
MARKER_BGR = (0.05, 0.05, 0.06)
LIGHT_DIR = np.array([0.25, 0.1, 1.0]) / np.linalg.norm([0.25, 0.1, 1.0])


@dataclass(frozen=True)
class Appearance:
    """Everything about the look of a capture that is not geometry.

    Sizes in metres, times in seconds. ``flicker`` is the peak relative
    brightness swing of the mains-powered lights (100 Hz for 50 Hz mains),
    ``noise_sigma`` the read noise in DN, ``shot_gain`` the photon-noise
    variance per DN of signal.
    """

    exposure_s: float = 1.0e-3
    ball_colour: str = "orange"
    dot_diameter_m: float = 0.010
    x_size_m: float = 0.011  # tip-to-tip length of each X arm
    x_line_m: float = 0.0025
    flicker: float = 0.12
    flicker_hz: float = 100.0
    noise_sigma: float = 1.5
    shot_gain: float = 0.04
    bayer: bool = False
    jpeg_quality: int | None = None
    distractor: bool = False
    orange_object: bool = False
    brightness: float = 1.0
    # The hall's look (defaults: the reference hall). ``table_bgr`` the playing
    # surface's colour (linear BGR), ``light_falloff`` the share of light lost
    # from the near end to the far end of the table, ``light_spot`` an extra
    # lamp's peak gain over the table (centred at ``light_spot_xy``), and
    # ``net_posts`` the two posts that hold the net beyond the table's sides.
    table_bgr: tuple[float, float, float] = (0.32, 0.14, 0.06)
    light_falloff: float = 0.0
    light_spot: float = 0.0
    light_spot_xy: tuple[float, float] = (1.37, 0.76)
    net_posts: bool = False


# ---------------------------------------------------------------------------
# Ray helpers


def pixel_rays(rig: Rig, view: View, px: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Camera centre (3,) and unit world ray directions (..., 3) for raw pixels (..., 2)."""
    centre, d = rays_world(rig, view, px.reshape(-1, 2))
    return centre, d.reshape(*px.shape[:-1], 3)


def _ray_box(o: FloatArray, d: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Distance along rays (N,3) to an axis-aligned box, inf where missed."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (lo - o) * inv
        t2 = (hi - o) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (tmax >= np.maximum(tmin, 0)) & (tmin > 0)
    return np.where(hit, tmin, np.inf)


# ---------------------------------------------------------------------------
# The static hall


@dataclass(frozen=True)
class Background:
    """Linear radiance (H,W,3) float32 BGR and ray depth (H,W) of the static hall."""

    radiance: NDArray[np.float32]
    depth_m: NDArray[np.float32]


def render_background(rig: Rig, view: View, appearance: Appearance) -> Background:
    """Ray-trace floor, walls, table with its lines, net, machine (and the orange box)."""
    W, H = rig.image_size
    uu, vv = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    o, d = pixel_rays(rig, view, np.stack([uu, vv], axis=-1))
    d = d.reshape(-1, 3)
    n = len(d)
    depth = np.full(n, np.inf)
    col = np.zeros((n, 3))

    def paint(t: FloatArray, colour: FloatArray | tuple[float, float, float]) -> None:
        closer = t < depth
        depth[closer] = t[closer]
        c = np.broadcast_to(np.asarray(colour, dtype=float), (n, 3)) if np.ndim(colour) == 1 \
            else np.asarray(colour)
        col[closer] = c[closer]

    with np.errstate(divide="ignore", invalid="ignore"):
        # Walls: far and sides, a dark curtain with a faint vertical gradient.
        for axis, plane in ((0, scene.FAR_WALL_X), (1, scene.SIDE_WALL_Y[0]),
                            (1, scene.SIDE_WALL_Y[1])):
            t = (plane - o[axis]) / d[:, axis]
            t = np.where(t > 0, t, np.inf)
            z = o[2] + t * d[:, 2]
            shade = np.clip(0.20 + 0.05 * (z + 0.76), 0.15, 0.35)[:, None]
            paint(t, np.array([0.30, 0.24, 0.20]) * shade / 0.25)
        # Floor: sports flooring with planks.
        t = (scene.FLOOR_Z - o[2]) / d[:, 2]
        t = np.where(t > 0, t, np.inf)
        x = o[0] + t * d[:, 0]
        y = o[1] + t * d[:, 1]
        plank = 0.9 + 0.1 * np.sin(np.floor(y / 0.12) * 12.9898) ** 2
        under = (x > -0.05) & (x < TABLE_LENGTH_M + 0.05) & (y > -0.05) & (y < TABLE_WIDTH_M + 0.05)
        floor = np.array([0.10, 0.16, 0.33]) * (plank * np.where(under, 0.45, 1.0))[:, None]
        paint(t, floor)
        # Table top with white 2 cm edge lines and the 3 mm centre line.
        t = -o[2] / d[:, 2]
        t = np.where(t > 0, t, np.inf)
        x = o[0] + t * d[:, 0]
        y = o[1] + t * d[:, 1]
        on = (x >= 0) & (x <= TABLE_LENGTH_M) & (y >= 0) & (y <= TABLE_WIDTH_M)
        line = ((x < 0.02) | (x > TABLE_LENGTH_M - 0.02) | (y < 0.02) | (y > TABLE_WIDTH_M - 0.02)
                | (np.abs(y - TABLE_WIDTH_M / 2) < 0.0015))
        table = np.where(line[:, None], [0.85, 0.85, 0.85], list(appearance.table_bgr))
        paint(np.where(on, t, np.inf), table)
        # Table edge (the 25 mm thick top, seen at the near end and the sides).
        t_edge = _ray_box(np.broadcast_to(o, (n, 3)), d, np.array([0.0, 0.0, -0.025]),
                          np.array([TABLE_LENGTH_M, TABLE_WIDTH_M, -1e-4]))
        paint(t_edge, (0.12, 0.06, 0.03))
        # Serve machine.
        lo, hi = scene.MACHINE_BOX
        paint(_ray_box(np.broadcast_to(o, (n, 3)), d, lo, hi), (0.09, 0.09, 0.10))
        if appearance.orange_object:
            lo, hi = scene.ORANGE_BOX
            tb = _ray_box(np.broadcast_to(o, (n, 3)), d, lo, hi)
            ob = np.broadcast_to(np.array(BALL_COLOURS_BGR["orange"]) * 0.9, (n, 3))
            paint(tb, ob)
        # Net: a dark mesh (half transparent) with a white 15 mm tape on top.
        t = (TABLE_LENGTH_M / 2 - o[0]) / d[:, 0]
        y = o[1] + t * d[:, 1]
        z = o[2] + t * d[:, 2]
        in_net = (t > 0) & (y > -0.1525) & (y < TABLE_WIDTH_M + 0.1525) & (z > 0) \
            & (z < NET_HEIGHT_M)
        front = in_net & (t < depth)
        tape = z > NET_HEIGHT_M - 0.015
        col[front & tape] = 0.9
        mesh = front & ~tape
        col[mesh] = 0.45 * col[mesh] + 0.55 * np.array([0.05, 0.05, 0.05])
        if appearance.net_posts:
            # Posts 15.25 cm outside the sides, 2.5 cm square, from the clamp under
            # the table top to the net's height, dark green.
            for yc in (-0.1525, TABLE_WIDTH_M + 0.1525):
                lo = np.array([TABLE_LENGTH_M / 2 - 0.0125, yc - 0.0125, -0.05])
                hi = np.array([TABLE_LENGTH_M / 2 + 0.0125, yc + 0.0125, NET_HEIGHT_M + 0.01])
                paint(_ray_box(np.broadcast_to(o, (n, 3)), d, lo, hi), (0.08, 0.20, 0.06))
            # and the clamps' arms reaching over the table's edge onto its sides
            for y0, y1 in ((-0.1525, 0.03), (TABLE_WIDTH_M - 0.03, TABLE_WIDTH_M + 0.1525)):
                lo = np.array([TABLE_LENGTH_M / 2 - 0.02, y0, 0.0])
                hi = np.array([TABLE_LENGTH_M / 2 + 0.02, y1, 0.025])
                paint(_ray_box(np.broadcast_to(o, (n, 3)), d, lo, hi), (0.08, 0.20, 0.06))
    if appearance.light_falloff or appearance.light_spot:
        with np.errstate(invalid="ignore"):
            hit = o + np.where(np.isfinite(depth), depth, 0.0)[:, None] * d
        gain = 1.0 - appearance.light_falloff * np.clip(hit[:, 0] / TABLE_LENGTH_M, 0, 1)
        sx, sy = appearance.light_spot_xy
        gain = gain + appearance.light_spot * np.exp(
            -((hit[:, 0] - sx) ** 2 + (hit[:, 1] - sy) ** 2) / (2 * 0.6 ** 2))
        col *= gain[:, None]
    shade = 0.85 + 0.15 * np.clip(-d[:, 2], 0, 1)[:, None]  # gentle vignetting-like falloff
    rad = (col * shade * appearance.brightness).reshape(H, W, 3).astype(np.float32)
    rad = np.asarray(cv2.GaussianBlur(rad, (0, 0), 0.6), np.float32)
    return Background(rad, depth.reshape(H, W).astype(np.float32))


# ---------------------------------------------------------------------------
# The ball


def exposure_samples(rate_rps: float, speed_px_per_s: float, exposure_s: float) -> int:
    """Time samples so that one step moves ≤ 0.5 px and turns ≤ 12°."""
    turn = rate_rps * 360.0 * exposure_s / 12.0
    move = speed_px_per_s * exposure_s / 0.5
    return int(np.clip(math.ceil(max(turn, move, 1.0)), 3, 48))


def ball_colour_bgr(normals_body: FloatArray, normals_world: FloatArray,
                    appearance: Appearance, radius_m: float) -> FloatArray:
    """Shaded colour (N,3) of ball surface points from their body and world normals.

    Body frame: the dot marker is centred on +z, the X on −z with its arms
    along the body's x = ±y diagonals.
    """
    ball, marker, cos_dot, half, half_size, light = _marker_params(appearance, radius_m)
    base = np.broadcast_to(ball, normals_body.shape).copy()
    qz = normals_body[:, 2]
    is_dot = qz > cos_dot
    a = normals_body[:, 0] * radius_m
    b = normals_body[:, 1] * radius_m
    arm = (np.abs(a - b) / math.sqrt(2) < half) | (np.abs(a + b) / math.sqrt(2) < half)
    is_x = (qz < 0) & arm & (np.hypot(a, b) < half_size)
    base[is_dot | is_x] = marker
    lambert = np.clip(normals_world @ light, 0.0, 1.0)
    shade = 0.30 + 0.80 * lambert
    return np.asarray(base * shade[:, None], dtype=float)


def _marker_params(appearance: Appearance, radius_m: float
                   ) -> tuple[FloatArray, FloatArray, float, float, float, FloatArray]:
    """:func:`ball_colour_bgr`'s constants for :func:`_shade_window`: the
    ball's and the markers' colours, the dot's cos, the X's half line width
    and half size (m), the light's direction."""
    cos_dot = math.cos(math.asin(min(appearance.dot_diameter_m / 2 / radius_m, 0.99)))
    return (np.array(BALL_COLOURS_BGR[appearance.ball_colour], float),
            np.array(MARKER_BGR, float), cos_dot, appearance.x_line_m / 2,
            appearance.x_size_m / 2, np.asarray(LIGHT_DIR, float))


@numba.njit(cache=True, nogil=True)
def _shade_window(o: FloatArray, d: FloatArray, bg: FloatArray, centres: FloatArray,
                  body: FloatArray, alive: NDArray[np.bool_], r: float, ball: FloatArray,
                  marker: FloatArray, cos_dot: float, half_line: float, half_size: float,
                  light: FloatArray) -> tuple[FloatArray, bool]:  # pragma: no cover (compiled)
    """The sum over the exposure's time samples of what each ray (centre
    ``o``, directions ``d`` (N,3)) sees: the ball of radius ``r`` at
    ``centres[k]``, shaded as :func:`ball_colour_bgr` shades it (``body[k]``
    turns world normals into the ball's frame), where it hits the ball, else
    the hall behind (``bg`` (N,3)). Returns (sums (N,3), any ray hit)."""
    n, n_t = d.shape[0], centres.shape[0]
    acc = np.zeros((n, 3))
    drawn = False
    rr = r * r
    root2 = math.sqrt(2.0)
    for k in range(n_t):
        if not alive[k]:
            for i in range(n):
                for c in range(3):
                    acc[i, c] += bg[i, c]
            continue
        p0, p1, p2 = centres[k, 0], centres[k, 1], centres[k, 2]
        oc0, oc1, oc2 = o[0] - p0, o[1] - p1, o[2] - p2
        cc = oc0 * oc0 + oc1 * oc1 + oc2 * oc2 - rr
        m = body[k]
        for i in range(n):
            d0, d1, d2 = d[i, 0], d[i, 1], d[i, 2]
            b = d0 * oc0 + d1 * oc1 + d2 * oc2
            disc = b * b - cc
            if disc <= 0:
                for c in range(3):
                    acc[i, c] += bg[i, c]
                continue
            drawn = True
            th = -b - math.sqrt(disc)
            w0 = (o[0] + th * d0 - p0) / r
            w1 = (o[1] + th * d1 - p1) / r
            w2 = (o[2] + th * d2 - p2) / r
            q0 = m[0, 0] * w0 + m[0, 1] * w1 + m[0, 2] * w2
            q1 = m[1, 0] * w0 + m[1, 1] * w1 + m[1, 2] * w2
            q2 = m[2, 0] * w0 + m[2, 1] * w1 + m[2, 2] * w2
            a_, b_ = q0 * r, q1 * r
            dark = q2 > cos_dot or (
                q2 < 0 and (abs(a_ - b_) / root2 < half_line or abs(a_ + b_) / root2 < half_line)
                and math.hypot(a_, b_) < half_size)
            lam = min(max(w0 * light[0] + w1 * light[1] + w2 * light[2], 0.0), 1.0)
            shade = 0.30 + 0.80 * lam
            for c in range(3):
                acc[i, c] += (marker[c] if dark else ball[c]) * shade
    return acc, drawn


class RayTiles:
    """One camera's rays through the ``supersample``² points of each pixel the
    ball is drawn over, computed a tile of ``tile``² pixels at a time when the
    ball first reaches it, and kept: the undistortion of a window's rays was a
    third of a ball frame's render, and a ball crosses each tile in several
    frames (and each serve's ball the same tiles as the last)."""

    def __init__(self, rig: Rig, view: View, supersample: int = 3, tile: int = 32,
                 max_tiles: int = 2000):
        self.rig, self.view, self.supersample, self.tile = rig, view, supersample, tile
        self.max_tiles = max_tiles  # 221 kB each at 3² samples: 0.44 GB at most
        self.centre = rays_world(rig, view, np.zeros((1, 2)))[0]  # as pixel_rays gives it
        self._tiles: dict[tuple[int, int], FloatArray] = {}
        self._lock = threading.Lock()

    def window(self, x0: int, y0: int, x1: int, y1: int) -> tuple[FloatArray, FloatArray]:
        """Camera centre (3,) and ray directions (N,3) of the pixels [x0, x1) ×
        [y0, y1), row by row of samples (a pixel's s² samples spread over s
        rows and s columns), as :func:`pixel_rays` of those points gives."""
        s, T = self.supersample, self.tile
        d = np.empty(((y1 - y0) * s, (x1 - x0) * s, 3))
        for ty in range(y0 // T, (y1 - 1) // T + 1):
            for tx in range(x0 // T, (x1 - 1) // T + 1):
                rays = self._get(ty, tx)
                ya, yb = max(y0, ty * T), min(y1, (ty + 1) * T)
                xa, xb = max(x0, tx * T), min(x1, (tx + 1) * T)
                d[(ya - y0) * s:(yb - y0) * s, (xa - x0) * s:(xb - x0) * s] = \
                    rays[(ya - ty * T) * s:(yb - ty * T) * s, (xa - tx * T) * s:(xb - tx * T) * s]
        return self.centre, d.reshape(-1, 3)

    def _get(self, ty: int, tx: int) -> FloatArray:
        with self._lock:
            rays = self._tiles.get((ty, tx))
        if rays is not None:
            return rays
        s, T = self.supersample, self.tile
        W, H = self.rig.image_size
        sub = (np.arange(s) + 0.5) / s - 0.5
        us = (np.arange(tx * T, min((tx + 1) * T, W))[:, None] + sub[None, :]).ravel()
        vs = (np.arange(ty * T, min((ty + 1) * T, H))[:, None] + sub[None, :]).ravel()
        uu, vv = np.meshgrid(us, vs)
        _o, d = pixel_rays(self.rig, self.view, np.stack([uu, vv], axis=-1).reshape(-1, 2))
        rays = d.reshape(len(vs), len(us), 3)
        rays.flags.writeable = False
        with self._lock:
            if len(self._tiles) >= self.max_tiles:
                self._tiles.clear()
            self._tiles[(ty, tx)] = rays
        return rays


def ball_patch(
    radiance: NDArray[np.float32],
    rig: Rig,
    view: View,
    flight: Flight,
    t_launch: float,
    t_mid: float,
    appearance: Appearance,
    supersample: int = 3,
    rays: RayTiles | None = None,
) -> Patch | None:
    """The ball (exposure centred at ``t_mid``) composited over ``radiance``:
    ``(row, column, radiance)`` of the window it covers, or None where no part
    of it is seen. ``radiance`` is left as it is. ``rays``: the camera's
    super-sampled pixel rays, kept from frame to frame (default: made anew).
    """
    r = rig.ball_radius_m
    e = appearance.exposure_s
    t0, t1 = t_mid - e / 2, t_mid + e / 2
    ft0, ft1 = t0 - t_launch, t1 - t_launch
    if ft1 <= 0 or ft0 >= flight.t_end:
        return None
    # Coarse look to size the time sampling and the window.
    probe = np.linspace(max(ft0, 0.0), min(ft1, flight.t_end), 3)
    pos = np.array([flight.position(t) for t in probe])
    px = project(rig, pos, view)
    if not np.all(np.isfinite(px)):
        return None
    cam = rig.cam_from_world(view)
    depth = cam.apply(pos)[:, 2]
    f = rig.camera(view).K[0, 0]
    rad_px = f * r / depth.min() * 1.15 + 2.0
    W, H = rig.image_size
    x0 = math.floor(px[:, 0].min() - rad_px)
    x1 = math.ceil(px[:, 0].max() + rad_px)
    y0 = math.floor(px[:, 1].min() - rad_px)
    y1 = math.ceil(px[:, 1].max() + rad_px)
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 <= x0 or y1 <= y0:
        return None
    s = supersample
    if rays is None or rays.supersample != s:
        rays = RayTiles(rig, view, s)
    o, d = rays.window(x0, y0, x1, y1)
    h, w = y1 - y0, x1 - x0
    bg = np.repeat(np.repeat(radiance[y0:y1, x0:x1].astype(float), s, axis=0), s, axis=1)
    bg = bg.reshape(-1, 3)
    speed_px = float(np.linalg.norm(px[-1] - px[0])) / max(e, 1e-9)
    rate = float(np.linalg.norm(flight.spin(max(min(t_mid - t_launch, flight.t_end), 0))))
    n_t = exposure_samples(rate / (2 * math.pi), speed_px, e)
    times = t0 + e * (np.arange(n_t) + 0.5) / n_t
    # The ball's centre and body-from-world matrix at each time sample; a
    # sample before launch or after the flight's end sees the hall.
    ft = times - t_launch
    alive = (ft >= 0) & (ft <= flight.t_end)
    centres = np.zeros((n_t, 3))
    body = np.zeros((n_t, 3, 3))
    if alive.any():
        centres[alive], rots = flight.poses(ft[alive])
        body[alive] = rots.inv().as_matrix()
    acc, drawn = _shade_window(np.ascontiguousarray(o, dtype=float), np.ascontiguousarray(d),
                               np.ascontiguousarray(bg), centres, body, alive, r,
                               *_marker_params(appearance, r))
    if not drawn:
        return None
    img = (acc / n_t).reshape(h, s, w, s, 3).mean(axis=(1, 3))
    return y0, x0, img.astype(np.float32)


# ---------------------------------------------------------------------------
# The moving distractor


def person_polygons(t: float, rig: Rig, view: View) -> list[NDArray[np.int32]]:
    """Pixel polygons of a person walking along the far wall at time t."""
    x = TABLE_LENGTH_M + 1.6
    y = -1.2 + 1.1 * t  # walks across at 1.1 m/s
    fz = scene.FLOOR_Z
    swing = 0.25 * math.sin(2 * math.pi * 0.9 * t)
    parts = []
    # torso (0.45 wide, 0.95..1.50 high), head, two legs, two arms; all in plane x.
    def rect(yc: float, z0: float, z1: float, half_w: float, lean: float = 0.0) -> FloatArray:
        return np.array([[x, yc - half_w, fz + z0], [x, yc + half_w, fz + z0],
                         [x, yc + half_w + lean, fz + z1], [x, yc - half_w + lean, fz + z1]])
    parts.append(rect(y, 0.85, 1.50, 0.22))
    ang = np.linspace(0, 2 * np.pi, 20, endpoint=False)
    parts.append(np.stack([np.full(20, x), y + 0.11 * np.cos(ang),
                           fz + 1.62 + 0.12 * np.sin(ang)], axis=1))
    parts.append(rect(y - 0.1, 0.0, 0.88, 0.07, lean=-swing * 0.5))
    parts.append(rect(y + 0.1, 0.0, 0.88, 0.07, lean=swing * 0.5))
    parts.append(rect(y - 0.27, 0.80, 1.45, 0.05, lean=swing))
    parts.append(rect(y + 0.27, 0.80, 1.45, 0.05, lean=-swing))
    out = []
    for poly in parts:
        px = project(rig, poly, view)
        if np.all(np.isfinite(px)):
            out.append(np.round(px * 16).astype(np.int32))
    return out


def draw_person(radiance: NDArray[np.float32], depth: NDArray[np.float32], rig: Rig,
                view: View, t: float) -> None:
    """Draw the walking person where the static hall behind them is farther away."""
    polys = person_polygons(t, rig, view)
    if not polys:
        return
    H, W = depth.shape
    mask = np.zeros((H, W), np.uint8)
    cv2.fillPoly(mask[:, :], polys[:1] + polys[2:], 255, lineType=cv2.LINE_AA, shift=4)
    head = np.zeros((H, W), np.uint8)
    cv2.fillPoly(head, polys[1:2], 255, lineType=cv2.LINE_AA, shift=4)
    person_depth = float(np.linalg.norm(rig.camera_center_world(view)
                                        - [TABLE_LENGTH_M + 1.6, 0.7, -0.2]))
    behind = depth > person_depth
    for m, colour in ((mask, (0.16, 0.10, 0.08)), (head, (0.35, 0.45, 0.62))):
        a = (m.astype(np.float32) / 255.0) * behind
        ys, xs = np.nonzero(a)
        if len(ys) == 0:
            continue
        sl = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
        aa = a[sl][..., None]
        radiance[sl] = radiance[sl] * (1 - aa) + np.array(colour, np.float32) * aa


# ---------------------------------------------------------------------------
# Sensor


def flicker_gain(t: float, appearance: Appearance, phase: float) -> FloatArray:
    """Per-channel (B,G,R) brightness gain at time t, averaged over the exposure.

    Lamps on different mains phases give the channels slightly different phases,
    so colour changes too. Integrating sin over the exposure scales the swing by
    sinc(f·e).
    """
    f = appearance.flicker_hz
    e = appearance.exposure_s
    damp = np.sinc(f * e)
    offsets = np.array([0.0, 0.35, 0.7])
    return np.asarray(1.0 + appearance.flicker * damp
                      * np.sin(2 * math.pi * f * t + phase + offsets), dtype=float)


def raw_format(appearance: Appearance) -> str:
    """The pixels a camera of this look sends (capture.json's
    ``pixel_format``): a Bayer camera's own mosaic, B at (0, 0) (GenICam's
    ``BayerBG8``), where no JPEG stage comes after it; BGR8 frames otherwise."""
    return "BayerBG8" if appearance.bayer and appearance.jpeg_quality is None else "BGR8"


class Sensor:
    """Turns radiance into recorded 8-bit BGR frames: gain, noise, Bayer, JPEG."""

    def __init__(self, appearance: Appearance, rng: np.random.Generator):
        self.a = appearance
        self.rng = rng
        # Noise by table lookup: value = clip(I + σ(I)·z_u), z_u 256 normal quantiles.
        z = ndtri((np.arange(256) + 0.5) / 256.0)
        levels = np.arange(256, dtype=float)[:, None]
        sigma = np.sqrt(appearance.noise_sigma**2 + appearance.shot_gain * levels)
        self.lut = np.clip(np.round(levels + sigma * z[None, :]), 0, 255).astype(np.uint8).ravel()
        # Auto gain: a longer exposure is brighter, the camera's gain makes up half.
        self.level = 255.0 * 0.62 * math.sqrt(appearance.exposure_s / 1.0e-3)

    def record(self, radiance: NDArray[np.float32], gain_bgr: FloatArray,
               patch: Patch | None = None, raw: bool = False) -> NDArray[np.uint8]:
        """The frame the camera records of ``radiance`` (H,W,3) seen with the
        lights' per-channel ``gain_bgr``; ``patch`` (row, column, radiance)
        stands in for the pixels it covers (the ball drawn over the hall,
        without copying the hall). ``raw``: the pixels as the camera sends
        them (:func:`raw_format`): a Bayer camera's (H,W) mosaic, which
        demosaicing (capture's ``to_bgr``) turns into the very BGR frame
        ``record`` gives."""
        g = (np.asarray(gain_bgr, float) * self.level).astype(np.float32)
        y0, x0, sub = patch if patch is not None else (0, 0, _NO_PATCH)
        if self.a.bayer:
            mosaic = self._noise(_expose_mosaic(radiance, g, sub, y0, x0))
            if raw and raw_format(self.a) != "BGR8":  # nothing comes after the mosaic
                return mosaic
            img = np.asarray(cv2.cvtColor(mosaic, cv2.COLOR_BayerRG2BGR), np.uint8)
        else:
            img = self._noise(_expose(radiance, g, sub, y0, x0))
        if self.a.jpeg_quality is not None:
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.a.jpeg_quality])
            assert ok
            img = np.asarray(cv2.imdecode(buf, cv2.IMREAD_COLOR), np.uint8)
        return np.asarray(img, dtype=np.uint8)

    def _pcg_state(self, n: int) -> tuple[np.uint64, np.uint64, np.uint64, np.uint64] | None:
        """The generator's PCG64 state and increment (high, low halves) where
        its next ``n`` bytes (``rng.bytes``') are its next n/8 64-bit words,
        little-endian: no half word held over, n a multiple of 8 (a 1440×1080
        BGR frame's is). None where they are not: ``rng.bytes`` then."""
        bits = self.rng.bit_generator
        if (n % 8 or sys.byteorder != "little" or not isinstance(bits, np.random.PCG64)
                or bits.state["has_uint32"]):
            return None
        st = bits.state["state"]
        s, inc = int(st["state"]), int(st["inc"])
        return (np.uint64(s >> 64), np.uint64(s & _U64), np.uint64(inc >> 64),
                np.uint64(inc & _U64))

    def _noise(self, img: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """``img`` with each pixel's noise drawn: lut[value · 256 + u], u the
        generator's next ``img.size`` bytes (``rng.bytes``'s), made in the
        lookup's compiled pass where they are the PCG64's words, the
        generator then advanced past them (6 ms a 1440×1080 frame, where its
        raw words, a copy and the lookup took 11–17)."""
        flat = np.ascontiguousarray(img).reshape(-1)
        pcg = self._pcg_state(flat.size)
        if pcg is not None:
            out = _pcg64_noise(flat, *pcg, self.lut)
            bits = self.rng.bit_generator
            assert isinstance(bits, np.random.PCG64)  # as _pcg_state found it
            bits.advance(flat.size // 8)
        else:
            u = np.frombuffer(self.rng.bytes(flat.size), dtype=np.uint8)
            out = _noise_lookup(flat, u, self.lut)
        return out.reshape(img.shape)


_U64 = (1 << 64) - 1
# PCG64's 128-bit multiplier (NumPy's, O'Neill's default), as two 64-bit halves.
_PCG_MULT_HI = np.uint64(0x2360ED051FC65DA4)
_PCG_MULT_LO = np.uint64(0x4385DF649FCCF645)


@numba.njit(cache=True, nogil=True, inline="always")
def _mul_hi64(a: np.uint64, b: np.uint64) -> np.uint64:  # pragma: no cover (compiled)
    """The upper 64 bits of the 128-bit product a·b, from 32-bit halves."""
    m32 = np.uint64(0xFFFFFFFF)
    s32 = np.uint64(32)
    a0, a1 = a & m32, a >> s32
    b0, b1 = b & m32, b >> s32
    t = a1 * b0 + ((a0 * b0) >> s32)
    w1 = (t & m32) + a0 * b1
    return a1 * b1 + (t >> s32) + (w1 >> s32)


@numba.njit(cache=True, nogil=True)
def _pcg64_noise(img: NDArray[np.uint8], s_hi: np.uint64, s_lo: np.uint64, inc_hi: np.uint64,
                 inc_lo: np.uint64, lut: NDArray[np.uint8]
                 ) -> NDArray[np.uint8]:  # pragma: no cover (compiled)
    """lut[img · 256 + u] with u the bytes of the PCG64 words that follow the
    state (s_hi, s_lo), increment (inc_hi, inc_lo): NumPy's PCG64 — the
    128-bit state stepped by ·multiplier + increment, then XSL-RR output (the
    halves' xor rotated right by the top 6 bits) — one word per 8 bytes,
    little-endian. ``img.size`` must be a multiple of 8."""
    out = np.empty_like(img)
    mh, ml = _PCG_MULT_HI, _PCG_MULT_LO
    s58, s64m = np.uint64(58), np.uint64(63)
    eight, ff = np.uint64(8), np.uint64(0xFF)
    hi, lo = s_hi, s_lo
    for k in range(img.size // 8):
        nlo = lo * ml
        nhi = _mul_hi64(lo, ml) + lo * mh + hi * ml
        lo = nlo + inc_lo
        hi = nhi + inc_hi + (np.uint64(1) if lo < nlo else np.uint64(0))
        x = hi ^ lo
        r = hi >> s58
        w = (x >> r) | (x << ((np.uint64(64) - r) & s64m))
        for j in range(8):
            i = 8 * k + j
            out[i] = lut[(np.int64(img[i]) << 8) | np.int64(w & ff)]
            w = w >> eight
    return out


_NO_PATCH = np.zeros((0, 0, 3), np.float32)


@numba.njit(cache=True, nogil=True)
def _expose(rad: NDArray[np.float32], gain: NDArray[np.float32], patch: NDArray[np.float32],
            y0: int, x0: int) -> NDArray[np.uint8]:  # pragma: no cover (compiled)
    """Radiance (H,W,3) to 8 bits: each channel times its gain in float32, its
    magnitude rounded half to even and saturated, as OpenCV's ``transform``
    with a diagonal matrix and then ``convertScaleAbs`` do, in one pass (theirs
    were two over a 1440×1080 frame's 19 MB of float32). ``patch`` stands in
    for the pixels from (y0, x0) on."""
    H, W, C = rad.shape
    ph, pw = patch.shape[0], patch.shape[1]
    out = np.empty(H * W * C, np.uint8)
    _quantise(rad.reshape(-1), 0, out, 0, H * W, gain)
    sub = patch.reshape(-1)
    for y in range(ph):
        _quantise(sub, y * pw * C, out, ((y0 + y) * W + x0) * C, pw, gain)
    return out.reshape(H, W, C)


@numba.njit(cache=True, nogil=True)
def _expose_mosaic(rad: NDArray[np.float32], gain: NDArray[np.float32],
                   patch: NDArray[np.float32], y0: int, x0: int
                   ) -> NDArray[np.uint8]:  # pragma: no cover (compiled)
    """``_bayer_mosaic(_expose(...))`` in one pass that quantises only the
    sample each pixel keeps (B at even rows and columns, R at odd ones, G
    between): a third of the work, the same values."""
    H, W = rad.shape[0], rad.shape[1]
    ph, pw = patch.shape[0], patch.shape[1]
    out = np.empty((H, W), np.uint8)
    src = rad.reshape(-1)
    dst = out.reshape(-1)
    for y in range(H):
        ce = y & 1  # B, G on even rows; G, R on odd ones
        ge, go = gain[ce], gain[ce + 1]
        s, d = (y * W) * 3 + ce, y * W
        for x in range(W // 2):
            dst[d + 2 * x] = _quantise_gain(src[s + 6 * x], ge)
            dst[d + 2 * x + 1] = _quantise_gain(src[s + 6 * x + 4], go)
        if W & 1:
            dst[d + W - 1] = _quantise_gain(src[s + 3 * (W - 1)], ge)
    for y in range(ph):
        for x in range(pw):
            yy, xx = y0 + y, x0 + x
            c = _bayer_channel(yy, xx)
            out[yy, xx] = _quantise_gain(patch[y, x, c], gain[c])
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _bayer_channel(y: int, x: int) -> int:  # pragma: no cover (compiled)
    """The BGR channel a BayerBG mosaic keeps at (y, x): B, G / G, R."""
    return 2 * (y & 1) if (x & 1) == (y & 1) else 1


@numba.njit(cache=True, nogil=True, inline="always")
def _quantise_gain(v: np.float32, g: np.float32) -> np.uint8:  # pragma: no cover (compiled)
    """One sample times its gain, as ``_quantise`` quantises it."""
    big = np.float32(8388608.0)
    top = np.float32(256.0)
    return np.uint8(min(np.int32((min(abs(v * g), top) + big) - big), 255))  # type: ignore[arg-type]


@numba.njit(cache=True, nogil=True)
def _quantise(src: NDArray[np.float32], s: int, out: NDArray[np.uint8], d: int, n: int,
              gain: NDArray[np.float32]) -> None:  # pragma: no cover (compiled)
    """``n`` BGR pixels from src[s] on into out[d] on. Adding and taking away
    2²³ rounds a float32 in [0, 2²³) half to even (the hardware's rounding, as
    OpenCV's), and the loop stays vectorised where ``rint``'s did not."""
    g0, g1, g2 = gain[0], gain[1], gain[2]
    big = np.float32(8388608.0)
    top = np.float32(256.0)
    for p in range(n):
        i, k = s + 3 * p, d + 3 * p
        out[k] = min(np.int32((min(abs(src[i] * g0), top) + big) - big), 255)  # type: ignore[call-overload]
        out[k + 1] = min(np.int32((min(abs(src[i + 1] * g1), top) + big) - big), 255)  # type: ignore[call-overload]
        out[k + 2] = min(np.int32((min(abs(src[i + 2] * g2), top) + big) - big), 255)  # type: ignore[call-overload]


@numba.njit(cache=True, nogil=True)
def _noise_lookup(img: NDArray[np.uint8], u: NDArray[np.uint8], lut: NDArray[np.uint8]
                  ) -> NDArray[np.uint8]:  # pragma: no cover (compiled)
    """lut[img · 256 + u] pixel by pixel: the noisy value of each level at the
    quantile u draws. One pass, where NumPy's widen, shift and gather took
    half of a frame's render time (47 of 95 ms at 1440×1080)."""
    out = np.empty_like(img)
    for i in range(img.size):
        out[i] = lut[(np.int64(img[i]) << 8) | np.int64(u[i])]
    return out


def _bayer_mosaic(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Single-channel mosaic, B at (0,0), R at (1,1): OpenCV's BayerRG2BGR undoes it."""
    h, w = img.shape[:2]
    m = np.empty((h, w), np.uint8)
    m[0::2, 0::2] = img[0::2, 0::2, 0]  # B
    m[0::2, 1::2] = img[0::2, 1::2, 1]  # G
    m[1::2, 0::2] = img[1::2, 0::2, 1]  # G
    m[1::2, 1::2] = img[1::2, 1::2, 2]  # R
    return m
