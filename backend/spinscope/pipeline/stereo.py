"""Stereo stage: ball triangulation with candidate matching, markers on the sphere.

Ball: every frame's left × right candidates are triangulated (DLT); a pair is
kept when its reprojection error is below a threshold and the ball size it
implies (radius_px · depth / f) is a table-tennis ball's, so a round head in
the background cannot pair with the ball. Each point gets a measurement
covariance from the triangulation's Jacobian with respect to the pixels.

Markers (METHOD.md step 7, and its pitfalls): each view's marker ray is
intersected with the ball sphere around the (smoothed) centre — far more precise
than triangulating a 5-pixel blob, whose depth error exceeds the ball radius —
and an X becomes the dot's position by the antipode. A marker seen in one view
only is still used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from spinscope.rig import VIEWS, Rig, View, project, rays_world, triangulate, undistort_px

from .detection import FrameDetections, MarkerDetection, ViewDetection, kind_logit

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BallPoints:
    """Triangulated ball centres.

    ``frames`` (N,) frame indices; ``xyz_world`` (N,3) metres; ``reproj_px``
    (N,) mean reprojection error; ``cov_world`` (N,3,3) m² for 1 px of noise per
    pixel coordinate; ``px`` (N,2,3) the chosen (u, v, radius) per view.
    """

    frames: NDArray[np.int64]
    xyz_world: FloatArray
    reproj_px: FloatArray
    cov_world: FloatArray
    px: FloatArray
    rejected_reproj: int
    # Frames kept although their pair reprojects above the gate, because the
    # error follows its smooth trend along the flight (a rig.json a little off).
    kept_over_gate: int = 0

    def __post_init__(self) -> None:
        n = len(self.frames)
        assert self.xyz_world.shape == (n, 3) and self.cov_world.shape == (n, 3, 3)

    def subset(self, mask: NDArray[np.bool_]) -> BallPoints:
        return BallPoints(self.frames[mask], self.xyz_world[mask], self.reproj_px[mask],
                          self.cov_world[mask], self.px[mask], self.rejected_reproj,
                          self.kept_over_gate)


def _candidates(d: ViewDetection) -> list[tuple[float, float, float]]:
    out = []
    for c in (d, *d.alternatives):
        if c.ball is not None:
            out.append((c.ball.u, c.ball.v, c.ball.radius_px))
    return out


def triangulation_covariance(rig: Rig, px_left: FloatArray, px_right: FloatArray,
                             step: float = 0.25) -> FloatArray:
    """(N,3,3) world covariance of DLT points for 1 px σ per pixel coordinate."""
    base = triangulate(rig, px_left, px_right).points_world
    n = len(base)
    J = np.empty((n, 3, 4))
    for k in range(4):
        pl, pr = px_left.copy(), px_right.copy()
        if k < 2:
            pl[:, k] += step
        else:
            pr[:, k - 2] += step
        J[:, :, k] = (triangulate(rig, pl, pr).points_world - base) / step
    return np.asarray(J @ np.transpose(J, (0, 2, 1)))


# A frame whose every ball pair reprojects above the gate is kept where its
# best pair lies within this much (px) of the median best pair of the frames
# around it (TREND_FRAMES each side, at least TREND_MIN_FRAMES of them), and
# that median is within TREND_MAX_GATES gates: a rig.json a little off adds an
# error of its own that grows smoothly along the flight (2.4 to 4.2 px on one
# benchmark serve), while a mismatched pair stands out from its neighbours.
TREND_SLACK_PX = 1.5
TREND_FRAMES = 7
TREND_MIN_FRAMES = 4
TREND_MAX_GATES = 3.0

Pair = tuple[float, FloatArray, tuple[float, ...], tuple[float, ...]]


def triangulate_balls(rig: Rig, dets: FrameDetections, max_reproj_px: float = 3.0,
                      size_tolerance: float = 0.45, gate_m: float = 0.25) -> BallPoints:
    """Choose and triangulate the ball in every frame seen by both views.

    Every left × right candidate pair that reprojects within ``max_reproj_px``
    and implies a ball of the right size is kept (and, in a frame where none
    does, those in line with the smooth trend of the error along the flight:
    see :data:`TREND_SLACK_PX`); first the pair with the smallest reprojection
    error wins, then each frame re-chooses the pair nearest to the median of
    its neighbours' choices (within ``gate_m``), so a background blob that
    happens to pair up well cannot replace the ball.
    """
    fl = rig.left.K[0, 0]
    cam_l = rig.camera_center_world("left")
    options: dict[int, list[Pair]] = {}
    over_gate: dict[int, list[Pair]] = {}  # frames whose right-sized pairs all miss the gate
    best_err: dict[int, float] = {}
    for i, (dl, dr) in enumerate(zip(dets.left, dets.right, strict=True)):
        cl, cr = _candidates(dl), _candidates(dr)
        if not cl or not cr:
            continue
        L = np.array([[a[0], a[1]] for a in cl for _ in cr])
        R = np.array([[b[0], b[1]] for _ in cl for b in cr])
        radii = np.array([a[2] for a in cl for _ in cr])
        tri = triangulate(rig, L, R)
        depth = np.linalg.norm(tri.points_world - cam_l, axis=1)
        size_ok = np.abs(radii * depth / fl / rig.ball_radius_m - 1) < size_tolerance
        if not size_ok.any():
            continue
        best_err[i] = float(tri.error_px[size_ok].min())
        ok = (tri.error_px < max_reproj_px) & size_ok
        pairs: list[Pair] = sorted(
            ((float(tri.error_px[k]), tri.points_world[k], cl[k // len(cr)], cr[k % len(cr)])
             for k in np.nonzero(ok if ok.any() else size_ok)[0]), key=lambda o: o[0])
        (options if ok.any() else over_gate)[i] = pairs
    kept = _in_line_with_trend(best_err, over_gate, max_reproj_px)
    options.update(kept)
    rejected = len(over_gate) - len(kept)
    if not options:
        return BallPoints(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0),
                          np.zeros((0, 3, 3)), np.zeros((0, 2, 3)), rejected)
    frames = sorted(options)
    choice = {i: 0 for i in frames}
    for _ in range(3):
        pos = {i: options[i][choice[i]][1] for i in frames}
        changed = False
        for n, i in enumerate(frames):
            if len(options[i]) < 2:
                continue
            near = [pos[j] for j in frames[max(0, n - 3):n + 4] if j != i and abs(j - i) <= 4]
            if len(near) < 2:
                continue
            pred = np.median(np.array(near), axis=0)
            d = [float(np.linalg.norm(o[1] - pred)) for o in options[i]]
            k = int(np.argmin(d))
            if d[k] < gate_m and k != choice[i]:
                choice[i], changed = k, True
        if not changed:
            break
    chosen = [options[i][choice[i]] for i in frames]
    px = np.array([[o[2], o[3]] for o in chosen], dtype=float)
    cov = triangulation_covariance(rig, px[:, 0, :2], px[:, 1, :2])
    return BallPoints(np.array(frames), np.array([o[1] for o in chosen]),
                      np.array([o[0] for o in chosen]), cov, px, rejected, len(kept))


def _in_line_with_trend(best_err: dict[int, float], over_gate: dict[int, list[Pair]],
                        max_reproj_px: float) -> dict[int, list[Pair]]:
    """The frames over the gate whose best pair follows the error's trend,
    each with its pairs within :data:`TREND_SLACK_PX` of that trend."""
    kept: dict[int, list[Pair]] = {}
    if not over_gate:
        return kept
    frames = np.array(sorted(best_err))
    errs = np.array([best_err[int(f)] for f in frames])
    for i, pairs in over_gate.items():
        near = (np.abs(frames - i) <= TREND_FRAMES) & (frames != i)
        if near.sum() < TREND_MIN_FRAMES:
            continue
        trend = float(np.median(errs[near]))
        if trend > TREND_MAX_GATES * max_reproj_px:
            continue
        within = [o for o in pairs if o[0] <= trend + TREND_SLACK_PX]
        if within:
            kept[i] = within
    return kept


def _skew(m: FloatArray) -> FloatArray:
    return np.array([[0, -m[2], m[1]], [m[2], 0, -m[0]], [-m[1], m[0], 0]])


def _epipolar(rig: Rig, xl: FloatArray, xr: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Signed distance (normalised right-image units) of each undistorted
    right point ``xr`` from the epipolar line of its left point ``xl``, and
    the lines' unit normals (N,2)."""
    lines = np.c_[xl, np.ones(len(xl))] @ (_skew(rig.T) @ rig.R).T
    norm = np.linalg.norm(lines[:, :2], axis=1)
    d = (np.c_[xr, np.ones(len(xr))] * lines).sum(axis=1) / norm
    return d, lines[:, :2] / norm[:, None]


def image_velocity(frames: NDArray[np.int64], px: FloatArray, times: FloatArray) -> FloatArray:
    """Pixel velocity (N,2) px/s of a track by finite differences over neighbours.

    Central where both neighbouring frames are present, one-sided otherwise;
    NaN for isolated points.
    """
    n = len(frames)
    vel = np.full((n, 2), np.nan)
    pos = {int(f): k for k, f in enumerate(frames)}
    for k, f in enumerate(frames):
        a, b = pos.get(int(f) - 1), pos.get(int(f) + 1)
        if a is not None and b is not None:
            vel[k] = (px[b] - px[a]) / (times[b] - times[a])
        elif b is not None:
            vel[k] = (px[b] - px[k]) / (times[b] - times[k])
        elif a is not None:
            vel[k] = (px[k] - px[a]) / (times[k] - times[a])
    return vel


# The detector's centre error grows with the ball's motion in the image (its
# blur, and the tracker's crop lagging it). Measured on the benchmark's serves:
# 0.15–0.25 px RMS below 10 px per frame, 0.3–0.4 px at 10–15, about 1 px at
# 20–25 (fast balls close to a camera).
DETECTION_PX_AT_REST = 0.15
DETECTION_PX_PER_SPEED2 = 0.002  # px per (px/frame)²


def detection_sigma_px(speed_px_per_frame: FloatArray) -> FloatArray:
    """Expected centre error (px) of a ball moving this fast in the image."""
    return np.asarray(DETECTION_PX_AT_REST + DETECTION_PX_PER_SPEED2
                      * np.asarray(speed_px_per_frame, float) ** 2)


@dataclass(frozen=True)
class SkewEstimate:
    """Right-camera trigger delay (s) estimated from the epipolar residuals.

    ``stderr_s`` is the least-squares standard error from the residuals'
    scatter: it says whether the delay stands out from the frames' noise.
    ``uncertainty_s`` is how far the estimate itself may be off: the spread of
    the estimates with each eighth of the track left out in turn (a block
    jackknife, never below ``stderr_s``). Detection errors that drift along
    the flight, and a rig.json error the affine term does not absorb, are
    alike in neighbouring frames; the scatter misses them, the blocks do not.
    """

    skew_s: float
    stderr_s: float
    used: int
    uncertainty_s: float = math.inf

    @property
    def significant(self) -> bool:
        # Detector biases fake ~0.1 ms; a smaller real skew moves points < 1.5 mm.
        return self.used >= 10 and abs(self.skew_s) > max(4 * self.stderr_s, 1.2e-4)


SKEW_BLOCKS = 8


def block_jackknife_se(A: FloatArray, b: FloatArray, blocks: int = SKEW_BLOCKS) -> float:
    """Standard error of the first least-squares coefficient of ``A x = b``
    from leaving out each of ``blocks`` consecutive runs of rows in turn."""
    n = len(b)
    if n < 2 * blocks:
        return math.inf
    edges = np.linspace(0, n, blocks + 1).round().astype(int)
    keep = np.ones(n, bool)
    est = np.empty(blocks)
    for k in range(blocks):
        keep[:] = True
        keep[edges[k]:edges[k + 1]] = False
        est[k] = np.linalg.lstsq(A[keep], b[keep], rcond=None)[0][0]
    return float(np.sqrt((blocks - 1) / blocks * np.sum((est - est.mean()) ** 2)))


def estimate_trigger_skew(rig: Rig, balls: BallPoints, times: FloatArray) -> SkewEstimate:
    """Least-squares delay Δ of the right camera from the ball track.

    A right frame exposed Δ late shows the ball where it is at t + Δ; moving the
    right point back by Δ·(image velocity) must put it on the epipolar line of
    the left point. The signed epipolar distance is linear in Δ, with slope g
    (the distance's rate of change per second of shift).

    A rig.json slightly off (a tenth of a degree, a pixel of principal point)
    adds its own epipolar distance, which varies smoothly over the image and
    would otherwise be read as skew wherever the ball moves one way. That part
    is fitted alongside, as an affine function of the left image position; the
    skew is what changes with the ball's motion (the bounce reverses it).

    Each frame weighs by the detections' expected error at its image speed: a
    fast ball close to a camera is found a pixel or two off, and a few such
    frames, where the slope g is largest, otherwise fake a skew of 0.2 ms.
    """
    if len(balls.frames) < 10:
        return SkewEstimate(0.0, math.inf, 0)
    t = times[balls.frames]
    pl, pr = balls.px[:, 0, :2], balls.px[:, 1, :2]
    xl = undistort_px(rig.left, pl)
    xr = undistort_px(rig.right, pr)
    vel_px = image_velocity(balls.frames, pr, t)
    ok = np.all(np.isfinite(vel_px), axis=1)
    step = 1e-3  # seconds of shift, for the normalised-coordinate velocity
    xr_shift = undistort_px(rig.right, pr - np.nan_to_num(vel_px) * step)
    vel_n = (xr_shift - xr) / step  # d(normalised)/d(Δ) of the corrected point, per s
    d0, normal = _epipolar(rig, xl, xr)
    g = (vel_n * normal).sum(axis=1)  # d(distance)/dΔ
    ok &= np.isfinite(g) & (np.abs(g) > 1e-9)
    if ok.sum() < 10:
        return SkewEstimate(0.0, math.inf, int(ok.sum()))
    frame_dt = float(np.median(np.diff(times))) if len(times) > 1 else 1.0
    speeds = [np.linalg.norm(np.nan_to_num(v), axis=1) * frame_dt
              for v in (image_velocity(balls.frames, pl, t), vel_px)]
    weight = 1.0 / np.hypot(*(detection_sigma_px(sp) for sp in speeds))
    # Columns: skew, then the calibration's epipolar offset (1, x, y).
    A = np.c_[g, np.ones(len(g)), xl] * weight[:, None]
    b = -d0 * weight
    # Robust: two passes, dropping points beyond 4 robust sigmas.
    sel = ok
    coef = np.zeros(A.shape[1])
    for _ in range(2):
        coef = np.linalg.lstsq(A[sel], b[sel], rcond=None)[0]
        r = A @ coef - b
        mad = float(np.median(np.abs(r[ok]))) + 1e-12
        sel = ok & (np.abs(r) < 4 * 1.4826 * mad)
    r = A[sel] @ coef - b[sel]
    sigma = float(np.sqrt(np.sum(r**2) / max(int(sel.sum()) - A.shape[1], 1)))
    stderr = sigma * float(np.sqrt(np.linalg.pinv(A[sel].T @ A[sel])[0, 0]))
    # The rows are in frame order, so the blocks are stretches of the flight.
    spread = block_jackknife_se(A[sel], b[sel])
    return SkewEstimate(float(coef[0]), stderr, int(sel.sum()), max(spread, stderr))


# Frame i of both streams shows one instant (FORMATS.md), and the stream named
# left is the left camera's. A camera that lost its first frame, or two streams
# started apart (two videos recorded on their own), break the first for the
# whole recording: every pair is a whole number of frames apart; one that
# drops a frame mid-way, where no timestamps show it, from there on. Two
# cameras' cables or serial numbers mixed up break the second.
#
# Every offset up to MAX_FRAME_OFFSET, with the streams as named and swapped,
# is scored by how far its ball pairs lie from their epipolar lines once the
# part a rig.json a little off gives is taken out (:func:`_off_calibration_px`).
# A constant offset is taken where the streams as given score above
# PAIRING_MIN_PX and it at most PAIRING_GAIN times as much: detection noise
# adds alike at every offset, so only pairs that are truly apart score that
# much better shifted (in step, simulated serves score 0.03–0.3 px and one
# frame off 0.6–2.4 px). A fraction of a frame is left to the trigger-skew
# estimate: half a frame of skew scores alike at both neighbouring offsets.
# Where the offset changes along the recording, the frame-by-frame path of
# least cost (:func:`_offset_path`) follows it.
MAX_FRAME_OFFSET = 30
PAIRING_MIN_PX = 0.5
PAIRING_GAIN = 0.3
PAIRING_MIN_PAIRS = 8
# Swapped: the streams as named triangulate above the stereo stage's 3 px gate
# and imply a ball more than 1.45× or under 1/1.45× its size (its size gate),
# and swapped they do neither (on the reference rig, 13.6 px and half the
# depth as named, 0.12 px swapped).
PAIRING_SWAP_MIN_PX = 3.0
PAIRING_SIZE_LN = math.log(1.45)
# The offset path: each frame costs its pair's epipolar distance in units of
# its noise (the pairs' scatter, at least PATH_NOISE_FLOOR_PX, or the
# detector's error at the ball's image speed if more), capped at PATH_COST_CAP
# (one pair found wrong costs no more than that); each change of offset costs
# PATH_SWITCH_COST, so a change needs a run of frames that clearly pair
# better across it.
PATH_NOISE_FLOOR_PX = 0.2
PATH_COST_CAP = 6.0
PATH_SWITCH_COST = 40.0


@dataclass(frozen=True)
class StreamPairing:
    """How the two streams pair. ``swapped``: the stream named left is the
    right camera's and the other the left's. ``steps``: (after any swap)
    right frame ``f + offset`` shows the instant of left frame ``f`` from
    each step's first left frame on, as (first frame, offset) pairs in
    order; ``((0, 0),)`` and not swapped where the streams are as named and
    in step. ``epipolar_px`` is the score (px) of the ball's pairs for each
    (swapped, constant offset) tried, ``pairs`` how many pairs each had."""

    steps: tuple[tuple[int, int], ...]
    swapped: bool
    epipolar_px: dict[tuple[bool, int], float]
    pairs: dict[tuple[bool, int], int]
    # Per order (swapped or not), at its best constant offset: the pairs'
    # median reprojection error (px) and the ball size they imply over the
    # real one.
    reprojection_px: dict[bool, float] = field(default_factory=dict)
    size_factor: dict[bool, float] = field(default_factory=dict)

    @property
    def frames(self) -> int:
        """The offset the recording starts with (the only one unless it slips)."""
        return self.steps[0][1]

    @property
    def as_given_px(self) -> float:
        """The streams' score as named and in step (after a swap: swapped and
        in step, since the offset is judged among the swapped pairs)."""
        return self.epipolar_px.get((self.swapped, 0), math.nan)

    @property
    def chosen_px(self) -> float:
        return self.epipolar_px.get((self.swapped, self.frames), math.nan)

    @property
    def changed(self) -> bool:
        return self.swapped or self.steps != ((0, 0),)

    def right_index(self, n: int) -> NDArray[np.int64]:
        """(n,) the right frame paired with each left frame, -1 for none:
        beyond the recording, or beside a step where the offset falls (the
        left frames whose instant the right camera lost)."""
        f = np.arange(n)
        off = np.zeros(n, np.int64)
        for first, k in self.steps:
            off[first:] = k
        j = f + off
        j[(j < 0) | (j >= n)] = -1
        for (first, k), (_, k_before) in zip(self.steps[1:], self.steps[:-1], strict=True):
            if k < k_before:
                # The right camera lost frames here: their left frames have no
                # pair, and the path may put the step a frame either side.
                lost = k_before - k
                j[max(first - lost, 0):first + lost] = -1
        return j


def _off_calibration_px(d: FloatArray) -> float:
    """Median |epipolar distance| (px) left after the part a rig.json a little
    off gives. Along one flight that part is all but constant (0.1° and 2 px
    of principal point off: 3.46–3.65 px over a serve, 0.06 px about its
    mean), so its median is taken out; an affine term in image position, as
    the skew estimate fits, would also absorb much of the error of pairs
    that are apart, which grows smoothly along the flight."""
    return float(np.median(np.abs(d - np.median(d))))


def _undistorted(rig: Rig, first: FloatArray, second: FloatArray
                 ) -> tuple[FloatArray, FloatArray]:
    """The (T,3) u, v, radius rows with their undistorted normalised
    coordinates appended (T,5): ``first`` as the left camera saw them,
    ``second`` as the right did."""
    return (np.c_[first, undistort_px(rig.left, first[:, :2])],
            np.c_[second, undistort_px(rig.right, second[:, :2])])


def _epipolar_px(rig: Rig, first: FloatArray, second: FloatArray) -> FloatArray:
    """(N,) distance (right-image pixels) of each ``second`` point from the
    epipolar line of its ``first`` point, rows from :func:`_undistorted`: 0
    for a pair that shows one instant of one point (rig.json errors and
    detection noise aside)."""
    return np.asarray(_epipolar(rig, first[:, 3:5], second[:, 3:5])[0] * rig.right.K[0, 0])


def _partners(first: FloatArray, second: FloatArray, f: NDArray[np.int64],
              k: int) -> NDArray[np.bool_]:
    """Which of left frames ``f`` saw the ball and have a partner ``f + k``
    inside the recording that saw it too."""
    j = f + k
    ok = np.all(np.isfinite(first[f, :2]), axis=1) & (j >= 0) & (j < len(second))
    ok[ok] = np.all(np.isfinite(second[j[ok], :2]), axis=1)
    return ok


def _paired(first: FloatArray, second: FloatArray, k: int) -> tuple[FloatArray, FloatArray]:
    """The rows of ``first`` at f and ``second`` at f + k where both saw the ball."""
    f = np.arange(len(first))
    f = f[_partners(first, second, f, k)]
    return first[f], second[f + k]


def _stereo_fit(rig: Rig, first: FloatArray, second: FloatArray) -> tuple[float, float]:
    """Median reprojection error (px) of the pairs triangulated, and median
    |ln| of the ball size they imply over a table-tennis ball's (0: right)."""
    tri = triangulate(rig, first[:, :2], second[:, :2])
    depth = np.linalg.norm(tri.points_world - rig.camera_center_world("left"), axis=1)
    size = first[:, 2] * depth / rig.left.K[0, 0] / rig.ball_radius_m
    # A pair whose rays meet behind the cameras has no finite error: the worst.
    err = np.where(np.isfinite(tri.error_px), tri.error_px, 1e3)
    size_ln = np.where(np.isfinite(size), np.abs(np.log(np.maximum(size, 1e-6))), 10.0)
    return float(np.median(err)), float(np.median(size_ln))


def _offset_path(rig: Rig, first: FloatArray, second: FloatArray, k_best: int,
                 offsets: list[int]) -> NDArray[np.int64]:
    """(n,) the offset each left frame pairs at: the path of least cost
    (Viterbi) over ``offsets``, each frame costing its pair's distance from
    its epipolar line (less the pairs' median at ``k_best``: the
    calibration's part) and each change :data:`PATH_SWITCH_COST`. Frames
    where the left view has no ball cost nothing."""
    n = len(first)
    a, b = _paired(first, second, k_best)
    d = _epipolar_px(rig, a, b)
    calib = float(np.median(d))
    noise = max(_off_calibration_px(d), PATH_NOISE_FLOOR_PX)
    seen = np.all(np.isfinite(first[:, :2]), axis=1)
    # Each frame's noise: the pairs' own scatter, or what the detector's error
    # at the ball's image speed gives in the two views, if more (a fast ball
    # close to a camera is found a pixel or two off).
    speed = np.full(n, np.nan)
    speed[seen] = np.linalg.norm(np.nan_to_num(image_velocity(
        np.flatnonzero(seen), first[seen, :2], np.flatnonzero(seen).astype(float))), axis=1)
    sigma = np.maximum(noise, math.sqrt(2.0) * detection_sigma_px(np.nan_to_num(speed)))
    # A ball seen on the left whose partner shows none (or lies beyond the
    # recording) costs the cap, as a wrong pair does: a frame the other view
    # missed then costs alike at every offset, and an offset that pairs with
    # nothing does not come free.
    cost = np.where(seen[:, None], PATH_COST_CAP, 0.0) * np.ones((1, len(offsets)))
    frames = np.arange(n)
    for c, k in enumerate(offsets):
        ok = _partners(first, second, frames, k)
        if not ok.any():
            continue
        r = np.abs(_epipolar_px(rig, first[ok], second[frames[ok] + k]) - calib) / sigma[ok]
        cost[ok, c] = np.minimum(r, PATH_COST_CAP)
    total = cost[0].copy()
    back = np.zeros((n, len(offsets)), np.int64)
    for f in range(1, n):
        stay = total
        move = total.min() + PATH_SWITCH_COST
        back[f] = np.where(stay <= move, np.arange(len(offsets)), int(np.argmin(total)))
        total = np.minimum(stay, move) + cost[f]
    path = np.empty(n, np.int64)
    path[-1] = int(np.argmin(total))
    for f in range(n - 1, 0, -1):
        path[f - 1] = back[f, path[f]]
    return np.asarray(offsets)[path]


def _steps(path: NDArray[np.int64], seen: NDArray[np.bool_]) -> tuple[tuple[int, int], ...]:
    """The path's (first frame, offset) steps; a step with fewer than
    :data:`PAIRING_MIN_PAIRS` ball frames is merged into the one before (or,
    first, after) it: too few pairs to say so. None where no step has that
    many."""
    starts = [0, *np.flatnonzero(np.diff(path)) + 1]
    runs = [(int(s), int(path[s]), int(seen[s:e].sum()))
            for s, e in zip(starts, [*starts[1:], len(path)], strict=True)]
    kept: list[tuple[int, int]] = []
    for s, k, m in runs:
        if m >= PAIRING_MIN_PAIRS and (not kept or kept[-1][1] != k):
            kept.append((s, k))
    return ((0, kept[0][1]), *kept[1:]) if kept else ()


def _piece_score(rig: Rig, first: FloatArray, second: FloatArray, lo: int, hi: int,
                 ks: tuple[int, int]) -> tuple[float, float] | None:
    """The scores (:func:`_off_calibration_px`) of left frames ``lo``…``hi``
    paired at each of the two offsets, over the frames both pair; None with
    fewer than :data:`PAIRING_MIN_PAIRS` of them."""
    f = np.arange(lo, hi)
    ok = _partners(first, second, f, ks[0]) & _partners(first, second, f, ks[1])
    if ok.sum() < PAIRING_MIN_PAIRS:
        return None
    a, b = (_off_calibration_px(_epipolar_px(rig, first[f[ok]], second[f[ok] + k]))
            for k in ks)
    return a, b


def _held_steps(rig: Rig, first: FloatArray, second: FloatArray,
                steps: tuple[tuple[int, int], ...], best: int) -> tuple[tuple[int, int], ...]:
    """The path's steps that its frames bear out: on each side of a step, the
    side's own offset must score at most :data:`PAIRING_GAIN` times what the
    other side's offset scores on the same frames (the test a constant offset
    passes against the frames as given). A step that fails is dropped, its
    later side joining the earlier; with none left, the best constant offset
    ``best`` (judged then as any constant offset is). Where the ball crosses
    the image slowly (a rig far behind the table: 2 px a frame), a frame's
    offset moves it less than a rig.json a little off does over the flight,
    and the path alone would step where nothing was lost."""
    n = len(first)
    while len(steps) > 1:
        ends = [s[0] for s in steps[1:]] + [n]
        dropped = None
        for i in range(1, len(steps)):
            before = _piece_score(rig, first, second, steps[i - 1][0], steps[i][0],
                                  (steps[i - 1][1], steps[i][1]))
            after = _piece_score(rig, first, second, steps[i][0], ends[i],
                                 (steps[i][1], steps[i - 1][1]))
            if before is None or after is None or before[0] >= PAIRING_GAIN * before[1] \
                    or after[0] >= PAIRING_GAIN * after[1]:
                dropped = i
                break
        if dropped is None:
            return steps
        kept = steps[:dropped] + steps[dropped + 1:]
        steps = tuple(st for m, st in enumerate(kept) if m == 0 or st[1] != kept[m - 1][1])
    return ((0, best),)


def find_pairing(rig: Rig, ball_left: FloatArray, ball_right: FloatArray,
                 max_offset: int = MAX_FRAME_OFFSET) -> StreamPairing:
    """How the streams pair, from the ball's detections (``ball_left`` /
    ``ball_right`` (T,3) u, v, radius px per frame of the streams as named,
    NaN where not seen).

    A ball in flight moves tens of pixels per frame, across the epipolar lines
    wherever it rises or falls, so pairs a frame apart leave its epipolar
    lines by pixels and pairs of one instant sit on them. Where the flight
    runs along the epipolar lines every offset pairs well, and the frames as
    given are kept. The epipolar lines of a rig side by side run alike in
    both images, so swapped views keep to them too (up to an offset the
    calibration term takes out); their rays meet nowhere near the ball,
    though: the triangulation, its reprojection error and the ball's size,
    tells them apart."""
    score: dict[tuple[bool, int], float] = {}
    count: dict[tuple[bool, int], int] = {}
    # Per order, the streams with their points undistorted once: the first
    # as the left camera's, the second as the right's.
    orders = {sw: _undistorted(rig, *((ball_right, ball_left) if sw else (ball_left, ball_right)))
              for sw in (False, True)}
    for swapped, (first, second) in orders.items():
        for k in range(-max_offset, max_offset + 1):
            a, b = _paired(first, second, k)
            if len(a) < PAIRING_MIN_PAIRS:
                continue
            score[swapped, k] = _off_calibration_px(_epipolar_px(rig, a, b))
            count[swapped, k] = len(a)
    if (False, 0) not in score or len(score) < 2:
        return StreamPairing(((0, 0),), False, score, count)
    fits: dict[bool, tuple[int, float, float]] = {}
    for swapped in (False, True):
        ks = [k for (sw, k) in score if sw == swapped]
        if ks:
            k = min(ks, key=lambda k: score[swapped, k])
            fits[swapped] = (k, *_stereo_fit(rig, *_paired(*orders[swapped], k)))
    swap = (True in fits and fits[False][1] > PAIRING_SWAP_MIN_PX
            and fits[True][1] < PAIRING_GAIN * fits[False][1]
            and fits[True][2] < PAIRING_SIZE_LN < fits[False][2])
    reproj = {sw: f[1] for sw, f in fits.items()}
    size = {sw: math.exp(f[2]) for sw, f in fits.items()}
    first, second = orders[swap]
    best = fits[swap][0]
    offsets = sorted(k for (sw, k) in score if sw == swap)
    path = _offset_path(rig, first, second, best, offsets)
    seen = np.all(np.isfinite(first[:, :2]), axis=1)
    steps = _held_steps(rig, first, second, _steps(path, seen), best)
    if len(steps) == 1:
        # One offset all along: taken only where it pairs clearly better than
        # the frames as they are.
        k = steps[0][1]
        given = score.get((swap, 0), math.inf)
        if not (k != 0 and given > PAIRING_MIN_PX and score[swap, k] < PAIRING_GAIN * given):
            steps = ((0, 0),)
    return StreamPairing(steps, swap, score, count, reproj, size)


def repair_detections(dets: FrameDetections, pairing: StreamPairing) -> FrameDetections:
    """The detections as ``pairing`` pairs them: the views swapped where it
    says so, then each left frame with its right frame
    (:meth:`StreamPairing.right_index`; an empty right view where it has
    none)."""
    left, right = (dets.right, dets.left) if pairing.swapped else (dets.left, dets.right)
    j = pairing.right_index(len(dets))
    paired = [right[i] if i >= 0 else ViewDetection() for i in j]
    return FrameDetections(list(left), paired, dict(dets.info))


def compensate_skew(rig: Rig, balls: BallPoints, times: FloatArray, skew_s: float) -> BallPoints:
    """Re-triangulate with each right point moved back by skew × its image velocity."""
    t = times[balls.frames]
    vel = image_velocity(balls.frames, balls.px[:, 1, :2], t)
    px = balls.px.copy()
    px[:, 1, :2] -= np.nan_to_num(vel) * skew_s
    tri = triangulate(rig, px[:, 0, :2], px[:, 1, :2])
    cov = triangulation_covariance(rig, px[:, 0, :2], px[:, 1, :2])
    return BallPoints(balls.frames, tri.points_world, tri.error_px, cov, px,
                      balls.rejected_reproj, balls.kept_over_gate)


@dataclass(frozen=True)
class Sightings:
    """Marker sightings turned into dot directions.

    ``frames`` (M,), ``views`` (M,) 'left'/'right', ``kinds`` (M,) 'dot'/'x' as
    detected, ``dirs_world`` (M,3) unit vector centre → dot (an X already
    flipped), ``weights`` (M,) 0–1 (foreshortening near the silhouette),
    ``surface_world`` (M,3) the marker's own point on the ball surface,
    ``kind_logits`` (M,) the image's evidence (log-odds) that the detected kind
    is right (:func:`~spinscope.pipeline.detection.kind_logit`; 0 = none).
    """

    frames: NDArray[np.int64]
    views: NDArray[np.str_]
    kinds: NDArray[np.str_]
    dirs_world: FloatArray
    weights: FloatArray
    surface_world: FloatArray
    kind_logits: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.kind_logits is None:
            object.__setattr__(self, "kind_logits", np.zeros(len(self.frames)))
        assert self.kind_logits is not None and len(self.kind_logits) == len(self.frames), \
            "Sightings: kind_logits must have one entry per sighting"

    @property
    def logits(self) -> FloatArray:
        """``kind_logits`` (never None once built)."""
        assert self.kind_logits is not None
        return self.kind_logits

    def __len__(self) -> int:
        return len(self.frames)

    def subset(self, mask: NDArray[np.bool_]) -> Sightings:
        return Sightings(self.frames[mask], self.views[mask], self.kinds[mask],
                         self.dirs_world[mask], self.weights[mask], self.surface_world[mask],
                         self.logits[mask])

    def times(self, frame_times: FloatArray, right_delay_s: float = 0.0) -> FloatArray:
        """When each sighting was exposed: its frame's time, plus the right
        camera's trigger delay for the right view's."""
        return np.asarray(frame_times[self.frames] +
                          np.where(self.views == "right", right_delay_s, 0.0))


def ray_sphere_front(origin: FloatArray, dirs: FloatArray, centres: FloatArray,
                     radius: float) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Nearest intersection of rays (N,3) with spheres (N,3); misses are clamped
    to the silhouette (closest point of the ray) and flagged False."""
    oc = origin - centres
    b = np.einsum("ij,ij->i", dirs, oc)
    c = np.einsum("ij,ij->i", oc, oc) - radius**2
    disc = b * b - c
    hit = disc >= 0
    t = -b - np.sqrt(np.clip(disc, 0, None))
    return origin + t[:, None] * dirs, hit


@dataclass(frozen=True)
class ImageOffsets:
    """Where one view sees the ball relative to where the smoothed centre of
    each frame of a segment projects (px).

    With a rig.json slightly off, the triangulated centre is a compromise
    between two rays that do not meet, and it projects a pixel or two beside
    the ball in each view, each its own way. ``seen`` (K,2) is the detection's
    offset (NaN where the view missed the ball); ``smooth`` (K,2) the rig's
    smooth part of it (see :func:`image_offsets`).
    """

    seen: FloatArray
    smooth: FloatArray
    radius_px: float = math.nan  # the ball's median radius as detected

    @property
    def bias_px(self) -> float:
        """Mean size of the smooth offset: how far off the rig is, here."""
        return float(np.mean(np.linalg.norm(self.smooth, axis=1))) if len(self.smooth) else 0.0

    @property
    def scatter_px(self) -> float:
        """Median distance of the detections from the smooth offset (NaN with
        none): the frame-to-frame disagreement, blind to a stray detection."""
        d = np.linalg.norm(self.seen - self.smooth, axis=1)
        return float(np.nanmedian(d)) if np.isfinite(d).any() else math.nan


def image_offsets(rig: Rig, dets: FrameDetections, view: View, frames: NDArray[np.int64],
                  centres_world: FloatArray, degree: int = 2) -> ImageOffsets:
    """The ball's offsets in one view over ``frames`` (K,) with centres (K,3).

    The smooth part is a polynomial of ``degree`` in frame number through the
    detections (outliers beyond 4 robust sigmas dropped), zero where fewer
    than 3 × (degree + 1) frames saw the ball.
    """
    seq = dets.left if view == "left" else dets.right
    det = np.full((len(frames), 3), np.nan)
    for k, f in enumerate(frames):
        b = seq[int(f)].ball
        if b is not None:
            det[k] = b.u, b.v, b.radius_px
    seen_px = det[:, :2] - project(rig, centres_world, view)
    smooth = np.zeros((len(frames), 2))
    ok = np.isfinite(seen_px[:, 0])
    radius = float(np.median(det[ok, 2])) if ok.any() else math.nan
    if ok.sum() < 3 * (degree + 1):
        return ImageOffsets(seen_px, smooth, radius)
    x = (frames - frames[0]) / max(float(np.ptp(frames)), 1.0)
    for k in range(2):
        keep = ok.copy()
        for _ in range(2):
            coef = np.polyfit(x[keep], seen_px[keep, k], degree)
            r = np.abs(seen_px[:, k] - np.polyval(coef, x))
            mad = float(np.median(r[keep])) + 1e-6
            keep = ok & (np.nan_to_num(r, nan=np.inf) < 4 * 1.4826 * mad)
        smooth[:, k] = np.polyval(coef, x)
    return ImageOffsets(seen_px, smooth, radius)


def marker_weight(radial: float, limb_weight: float = 0.0) -> float:
    """Full weight inside 0.5 ball radii, none beyond 0.85 (METHOD.md pitfalls)
    — or ``limb_weight`` out to the silhouette, for segments whose markers
    never leave the limb."""
    if radial > 0.85:
        return limb_weight if radial <= 1.0 else 0.0
    return float(np.clip((0.85 - radial) / 0.35, 0.0, 1.0))


def marker_sightings(rig: Rig, dets: FrameDetections, frames: NDArray[np.int64],
                     centres_world: FloatArray,
                     centres_right_world: FloatArray | None = None,
                     limb_weight: float = 0.0,
                     offsets_px: tuple[FloatArray, FloatArray] | None = None) -> Sightings:
    """Intersect every marker ray with the ball sphere at the given centres.

    ``frames`` (T,) and ``centres_world`` (T,3) give the ball centre of each frame
    with a trustworthy centre; markers of other frames are ignored.
    ``centres_right_world`` gives the centres at the right camera's own exposure
    times when it triggers late (default: the same as the left).
    ``limb_weight`` > 0 keeps markers near the silhouette at that weight.
    ``offsets_px`` (left, right; T×2 each) are where the ball is seen relative to
    where its centre projects (:func:`image_offsets`); each marker is placed on
    the ball by where it sits relative to the ball seen.
    """
    r = rig.ball_radius_m
    centre_of = {int(f): c for f, c in zip(frames, centres_world, strict=True)}
    right_of = centre_of if centres_right_world is None else {
        int(f): c for f, c in zip(frames, centres_right_world, strict=True)}
    rows: list[tuple[int, str, str, float, float, float, float]] = []
    for side, view in enumerate(VIEWS):
        seq = dets.left if view == "left" else dets.right
        shift_of = {} if offsets_px is None else {
            int(f): o for f, o in zip(frames, offsets_px[side], strict=True)}
        for i, d in enumerate(seq):
            if i not in centre_of or d.ball is None:
                continue
            du, dv = shift_of.get(i, (0.0, 0.0))
            for m in d.markers:
                w = marker_weight(m.radial, limb_weight) * m.score
                if w > 0:
                    rows.append((i, view, m.kind, m.u - du, m.v - dv, w,
                                 kind_evidence(m, d.markers, d.ball.radius_px)))
    if not rows:
        e = np.zeros((0, 3))
        return Sightings(np.zeros(0, np.int64), np.array([], str), np.array([], str), e,
                         np.zeros(0), e)
    f = np.array([x[0] for x in rows])
    views = np.array([x[1] for x in rows])
    kinds = np.array([x[2] for x in rows])
    px = np.array([[x[3], x[4]] for x in rows])
    wts = np.array([x[5] for x in rows])
    logits = np.array([x[6] for x in rows])
    surf = np.zeros((len(rows), 3))
    good = np.zeros(len(rows), bool)
    centres = np.array([(centre_of if v == "left" else right_of)[int(i)]
                        for i, v in zip(f, views, strict=True)])
    for view in VIEWS:
        sel = views == view
        if not sel.any():
            continue
        origin, dirs = rays_world(rig, view, px[sel])
        pts, hit = ray_sphere_front(origin, dirs, centres[sel], r)
        surf[sel] = pts
        good[sel] = hit
    u = (surf - centres) / r
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    dirs_dot = np.where((kinds == "x")[:, None], -u, u)
    keep = good
    return Sightings(f[keep], views[keep], kinds[keep], dirs_dot[keep], wts[keep], surf[keep],
                     logits[keep])


# A report of the other kind this close (in ball radii) is the same blob read
# both ways, for a detector that gives no score for the other kind itself.
SAME_BLOB_RADII = 0.35


def kind_evidence(m: MarkerDetection, markers: tuple[MarkerDetection, ...],
                   radius_px: float) -> float:
    """Log-odds that ``m`` is the kind it was reported as: its score against the
    other kind's at the same place (the detector's own, or a report of the
    other kind on the same blob)."""
    other = m.other_score
    if other is None:
        near = [o.score for o in markers if o.kind != m.kind and
                math.hypot(o.u - m.u, o.v - m.v) <= SAME_BLOB_RADII * radius_px]
        other = max(near) if near else None
    return kind_logit(m.score, other)


def seen_in_both_views(s: Sightings) -> NDArray[np.bool_]:
    """True for sightings whose frame has the same kind of marker in both views."""
    key_l = {(int(f), str(k)) for f, v, k in zip(s.frames, s.views, s.kinds, strict=True)
             if v == "left"}
    key_r = {(int(f), str(k)) for f, v, k in zip(s.frames, s.views, s.kinds, strict=True)
             if v == "right"}
    both = key_l & key_r
    return np.array([(int(f), str(k)) in both for f, k in zip(s.frames, s.kinds, strict=True)],
                    dtype=bool)


__all__ = ["BallPoints", "Sightings", "marker_sightings", "triangulate_balls"]
