"""Stereo stage: trigger skew and where the ball is seen, with a rig.json that is off."""

from __future__ import annotations

import numpy as np
import pytest

from spinscope.pipeline.detection import (
    BallDetection,
    FrameDetections,
    MarkerDetection,
    ViewDetection,
)
from spinscope.pipeline.stereo import (
    BallPoints,
    estimate_trigger_skew,
    find_pairing,
    image_offsets,
    marker_sightings,
    triangulate_balls,
)
from spinscope.rig import Rig, project, triangulate

FPS = 226.0


def _bouncing_track(t: np.ndarray) -> np.ndarray:
    """A ball (world, m) flying up the table towards the cameras at 7 m/s,
    bouncing at t = 0.2 s."""
    tb = 0.2
    x = 2.4 - 7.0 * t
    y = 0.7 + 0.2 * t
    s = np.abs(t - tb)
    z = 0.02 + np.where(t < tb, 2.4, 2.0) * s - 4.905 * s**2
    return np.stack([x, y, z], 1)


def _seen(rig: Rig, skew_s: float, noise_px: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    frames = np.arange(90)
    t = frames / FPS
    left = project(rig, _bouncing_track(t), "left") + rng.normal(0, noise_px, (90, 2))
    right = project(rig, _bouncing_track(t + skew_s), "right") + rng.normal(0, noise_px, (90, 2))
    return frames, t, left, right


def _ball_points(rig: Rig, frames, left, right) -> BallPoints:
    tri = triangulate(rig, left, right)
    px = np.zeros((len(frames), 2, 3))
    px[:, 0, :2], px[:, 1, :2], px[:, :, 2] = left, right, 8.0
    cov = np.repeat(np.eye(3)[None] * 1e-6, len(frames), axis=0)
    return BallPoints(frames, tri.points_world, tri.error_px, cov, px, 0)


@pytest.mark.parametrize("skew_ms", [0.0, 0.3, -0.5])
def test_trigger_skew_is_not_confused_with_a_rig_that_is_off(rig, miscalibrate, skew_ms):
    frames, t, left, right = _seen(rig, skew_ms / 1000, noise_px=0.15)
    wrong = miscalibrate(rig)
    est = estimate_trigger_skew(wrong, _ball_points(wrong, frames, left, right), t)
    # The rig's own epipolar error is 2–3 px here, the skew's about 1.5 px per 0.3 ms.
    assert est.skew_s * 1000 == pytest.approx(skew_ms, abs=0.06)
    assert est.significant == (skew_ms != 0.0)


def _with_radius(rig: Rig, px: np.ndarray, t: np.ndarray, view: str) -> np.ndarray:
    """(T,3) u, v and the ball's true image radius seen from ``view``."""
    depth = np.linalg.norm(_bouncing_track(t) - rig.camera_center_world(view), axis=1)
    return np.c_[px, rig.camera(view).K[0, 0] * rig.ball_radius_m / depth]


def _apart(left: np.ndarray, right: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The two streams as recorded when right frame f + k showed left frame
    f's instant: the frames beyond each stream's end are not seen."""
    n = len(left)
    r = np.full_like(right, np.nan)
    for f in range(n):
        if 0 <= f + k < n:
            r[f + k] = right[f]
    return left, r


@pytest.mark.parametrize("k", [1, -1, 2, -5, 25])
@pytest.mark.parametrize("swapped", [False, True])
def test_streams_swapped_or_whole_frames_apart_are_found(rig, miscalibrate, k, swapped):
    # On the rig a little off (2–3 px of its own epipolar error) and with
    # 0.3 ms of trigger skew on top: the whole frames are found, the fraction
    # is left to the skew estimate. Swapped: the stream named left is the
    # right camera's (cables or serial numbers mixed up).
    _, t, left, right = _seen(rig, 0.3e-3, noise_px=0.3)
    left, right = _with_radius(rig, left, t, "left"), _with_radius(rig, right, t, "right")
    left, right = _apart(left, right, k)
    right[30:34] = np.nan  # a few frames the right view missed
    if swapped:
        left, right = right, left
    p = find_pairing(miscalibrate(rig), left, right)
    assert (p.frames, p.swapped) == (k, swapped), p
    assert p.chosen_px < 0.5 and 5 * p.chosen_px < p.as_given_px


def test_swapped_streams_in_step_are_found(rig):
    _, t, left, right = _seen(rig, 0.0, noise_px=0.3)
    left, right = _with_radius(rig, left, t, "left"), _with_radius(rig, right, t, "right")
    p = find_pairing(rig, right, left)
    assert p.swapped and p.frames == 0, p
    assert p.reprojection_px[False] > 10 > 1 > p.reprojection_px[True], p
    assert p.size_factor[False] > 1.45 > 1.05 > p.size_factor[True], p
    assert not find_pairing(rig, left, right).changed


def _lost(px: np.ndarray, at: list[int]) -> np.ndarray:
    """The stream as recorded by a camera that lost the frames ``at``: each
    later frame moves up one (no timestamps say so), NaN at the end."""
    keep = np.delete(px, at, axis=0)
    return np.r_[keep, np.full((len(at), px.shape[1]), np.nan)]


@pytest.mark.parametrize(("view", "at", "steps"), [
    ("right", [40], ((0, 0), (40, -1))),
    ("left", [25], ((0, 0), (25, 1))),
    ("right", [20, 60], ((0, 0), (20, -1), (60, -2))),
])
def test_a_stream_that_loses_frames_mid_way_is_followed(rig, miscalibrate, view, at, steps):
    # On the rig a little off and with 0.3 ms of skew: from each lost frame on,
    # the pairs are a frame further apart, and the path follows them.
    _, t, left, right = _seen(rig, 0.3e-3, noise_px=0.3)
    left, right = _with_radius(rig, left, t, "left"), _with_radius(rig, right, t, "right")
    if view == "right":
        right = _lost(right, at)
    else:
        left = _lost(left, at)
    p = find_pairing(miscalibrate(rig), left, right)
    assert not p.swapped and len(p.steps) == len(steps), p.steps
    for (first, k), (want_first, want_k) in zip(p.steps, steps, strict=True):
        assert k == want_k and abs(first - want_first) <= 1, p.steps
    j = p.right_index(len(left))
    # Every pair kept shows one instant; the frames whose instant the right
    # camera lost have none.
    true_right = np.arange(len(left)) if view == "left" else np.delete(np.arange(90), at)
    true_left = np.delete(np.arange(90), at) if view == "left" else np.arange(90)
    for f, r in enumerate(j):
        if r >= 0 and f < len(true_left) and r < len(true_right):
            assert true_left[f] == true_right[r], (f, r)
    if view == "right":
        assert all(j[a - 1:a + 1].min() < 0 for a in at)


@pytest.mark.parametrize("n", [0, 3, 40])
def test_too_few_ball_pairs_leave_the_pairing_as_it_is(rig, n):
    # A short recording, or a ball one view never saw: nothing to judge by.
    left = np.full((n, 3), np.nan)
    right = np.full((n, 3), np.nan)
    left[: n // 2] = 100.0
    p = find_pairing(rig, left, right)
    assert not p.changed and p.steps == ((0, 0),) and list(p.right_index(n)) == list(range(n))


def test_a_slow_ball_on_a_rig_a_little_off_is_not_stepped(monkeypatch):
    # The hard tier's far rig (draw 16, back-170): the ball crosses the image at
    # ~2 px a frame, while the rig.json error moves its epipolar distance by
    # 2.5 px over the flight. The path alone stepped from -1 to 0 at frame 73
    # where nothing was lost, and two right readings became doubtful ones; the
    # frames on each side of a step must bear it out.
    import json
    from pathlib import Path

    from spinscope.pipeline import stereo
    from spinscope.rig import load_rig

    data = json.loads((Path(__file__).parent / "data" / "far-rig-ball-track.json").read_text())
    far = load_rig(data["rig"])
    left, right = (np.array([[np.nan if x is None else x for x in row] for row in data[v]])
                   for v in ("left", "right"))
    assert not find_pairing(far, left, right).changed
    monkeypatch.setattr(stereo, "_held_steps", lambda rig, a, b, steps, best: steps)
    assert len(find_pairing(far, left, right).steps) > 1  # what the path alone did


def test_a_few_frames_found_wrong_do_not_move_the_pairing(rig, miscalibrate):
    # Six frames in a row where the right view took something else for the
    # ball (a head, a light): a run too short, and fitting no other offset.
    _, t, left, right = _seen(rig, 0.0, noise_px=0.3)
    left, right = _with_radius(rig, left, t, "left"), _with_radius(rig, right, t, "right")
    right[50:56, :2] += np.array([35.0, -20.0])
    assert not find_pairing(miscalibrate(rig), left, right).changed


@pytest.mark.parametrize("skew_ms", [0.0, 0.5, 2.2, -2.2])
def test_streams_in_step_are_left_as_they_are(rig, miscalibrate, skew_ms):
    # Half a frame of skew pairs as badly one way as the other: it is a delay
    # for the skew estimate, not whole frames.
    _, t, left, right = _seen(rig, skew_ms / 1000, noise_px=0.3)
    left, right = _with_radius(rig, left, t, "left"), _with_radius(rig, right, t, "right")
    assert not find_pairing(miscalibrate(rig), left, right).changed


def test_a_flight_along_the_epipolar_lines_is_left_in_step(rig):
    # A ball that moves only along the baseline stays on its epipolar lines at
    # every offset: nothing says which pairing is right, so none is changed.
    t = np.arange(60) / FPS
    xyz = np.stack([np.full_like(t, 1.5), 0.2 + 3.0 * t, np.full_like(t, 0.3)], 1)
    left, right = (np.c_[project(rig, xyz, v), np.full(len(t), 8.0)] for v in ("left", "right"))
    left, right = _apart(left, right, 2)
    p = find_pairing(rig, left, right)
    assert not p.changed and max(v for (sw, _), v in p.epipolar_px.items() if not sw) < 1.0, p


def test_image_offsets_follow_the_ball_not_the_noise(rig, miscalibrate):
    frames, _, left, right = _seen(rig, 0.0, noise_px=0.0)
    wrong = miscalibrate(rig)
    centres = triangulate(wrong, left, right).points_world
    rng = np.random.default_rng(3)

    def dets(px):
        noisy = px + rng.normal(0, 0.2, px.shape)
        out = [ViewDetection(BallDetection(float(u), float(v), 8.0)) for u, v in noisy]
        out[10] = ViewDetection(BallDetection(float(noisy[10, 0]) + 9.0, float(noisy[10, 1]), 8.0))
        out[20] = ViewDetection()
        return out

    d = FrameDetections(dets(left), dets(right))
    for view, seen in (("left", left), ("right", right)):
        true_off = seen - project(wrong, centres, view)
        assert np.abs(true_off).max() > 0.3  # the compromise is visible at all
        off = image_offsets(wrong, d, view, frames, centres)
        assert np.abs(off.smooth - true_off).max() < 0.15
        assert off.bias_px == pytest.approx(np.linalg.norm(true_off, axis=1).mean(), abs=0.05)
        # 0.2 px of noise per coordinate: a median distance of 0.24 px.
        assert 0.18 < off.scatter_px < 0.3


def test_markers_are_placed_by_where_they_sit_on_the_ball_seen(rig, miscalibrate):
    frames, _, left, right = _seen(rig, 0.0, noise_px=0.0)
    wrong = miscalibrate(rig)
    centres = triangulate(wrong, left, right).points_world

    def dets(px):  # a dot at the middle of the ball's image, every frame
        return [ViewDetection(BallDetection(float(u), float(v), 8.0),
                              (MarkerDetection(float(u), float(v), "dot"),)) for u, v in px]

    d = FrameDetections(dets(left), dets(right))
    offsets = (image_offsets(wrong, d, "left", frames, centres).smooth,
               image_offsets(wrong, d, "right", frames, centres).smooth)

    def worst_error_deg(s):
        towards = np.array([wrong.camera_center_world(str(v)) for v in s.views]) - \
            centres[s.frames]
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        cos = np.clip(np.einsum("ij,ij->i", s.dirs_world, towards), -1, 1)
        return float(np.degrees(np.arccos(cos)).max())

    placed = marker_sightings(wrong, d, frames, centres, offsets_px=offsets)
    assert len(placed) == 2 * len(frames)
    assert worst_error_deg(placed) < 1.0
    # Placed around where the compromise centre projects, the same dots are off.
    assert worst_error_deg(marker_sightings(wrong, d, frames, centres)) > 4.0


def test_fast_frames_found_a_little_off_do_not_fake_a_skew(rig, monkeypatch):
    # A detector finds a fast ball close to a camera a pixel or two off (its
    # blur, the tracker's crop lagging it). Here the right view's 8 fastest
    # frames lag the ball by 15 % of a frame's motion (1.6–2.2 px): those few
    # frames, where the epipolar slope is largest, read as a skew unless each
    # frame weighs by the error expected at its image speed.
    from spinscope.pipeline import stereo

    frames, t, left, right = _seen(rig, 0.0, noise_px=0.15)
    motion = np.gradient(right, axis=0)  # px per frame
    speed = np.linalg.norm(motion, axis=1)
    fast = speed >= np.sort(speed)[-8]
    right = right - np.where(fast[:, None], 0.15 * motion, 0.0)
    points = _ball_points(rig, frames, left, right)
    est = estimate_trigger_skew(rig, points, t)
    assert not est.significant and abs(est.skew_s) < 0.1e-3, est
    monkeypatch.setattr(stereo, "DETECTION_PX_PER_SPEED2", 0.0)  # every frame alike
    assert abs(estimate_trigger_skew(rig, points, t).skew_s) > 0.15e-3


def test_the_skew_uncertainty_covers_detection_errors_that_drift_along_the_flight(rig):
    # The right view's centres drift by 0.3 px over a fifth of a second (a blur
    # or crop bias that changes slowly): neighbouring frames are off alike, so
    # the residuals' scatter understates how far the estimate is off, and the
    # block jackknife does not.
    def errors(drift_px: float) -> np.ndarray:
        out = []
        for seed in range(20):
            frames, t, left, right = _seen(rig, 0.3e-3, noise_px=0.15, seed=seed)
            phase = np.random.default_rng(100 + seed).uniform(0, 2 * np.pi, 2)
            right = right + drift_px * np.c_[np.sin(2 * np.pi * t / 0.2 + phase[0]),
                                             np.cos(2 * np.pi * t / 0.2 + phase[1])]
            est = estimate_trigger_skew(rig, _ball_points(rig, frames, left, right), t)
            out.append((abs(est.skew_s - 0.3e-3), est.stderr_s, est.uncertainty_s))
        return np.array(out)

    err, stderr, unc = errors(0.3).T
    assert (err > 3 * stderr).sum() >= 8  # the scatter's standard error is optimistic
    assert (err > 3 * unc).sum() <= 2
    err, stderr, unc = errors(0.0).T  # independent noise: about the same as the scatter's
    assert np.all(unc >= stderr) and np.median(unc / stderr) < 1.6
    assert (err > 3 * unc).sum() == 0


def test_pairs_over_the_gate_that_follow_the_rig_errors_trend_are_kept(rig):
    # The right view's ball sits a growing 2.0 -> 4.5 px off its epipolar line
    # (a rig.json a little off, smoothly across the image), and in one frame
    # the only right candidate is a blob 8 px off it: the trend's frames are
    # kept past the 3 px gate, the blob's is not.
    frames, t, left, right = _seen(rig, 0.0, noise_px=0.05)
    depth = np.linalg.norm(_bouncing_track(t) - rig.camera_center_world("left"), axis=1)
    radius = rig.left.K[0, 0] * rig.ball_radius_m / depth
    normal = np.array([0.0, 1.0])  # across the epipolar lines of this rig (side by side)
    drift = np.linspace(2.0, 4.5, len(frames))
    right_off = right + 2 * drift[:, None] * normal  # the pair's mean error: half of it
    right_off[50] = right[50] + 2 * 8.0 * normal

    def dets(px):
        return [ViewDetection(BallDetection(float(u), float(v), float(r)))
                for (u, v), r in zip(px, radius, strict=True)]

    balls = triangulate_balls(rig, FrameDetections(dets(left), dets(right_off)))
    assert 50 not in balls.frames and balls.rejected_reproj == 1
    assert len(balls.frames) == len(frames) - 1
    over = balls.reproj_px > 3.0
    assert over.sum() == balls.kept_over_gate > 20
    # With the rig right, nothing is over the gate and nothing changes.
    clean = triangulate_balls(rig, FrameDetections(dets(left), dets(right)))
    assert clean.kept_over_gate == 0 and clean.rejected_reproj == 0
