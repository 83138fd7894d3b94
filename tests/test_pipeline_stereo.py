"""Stereo stage: trigger skew and where the ball is seen, with a rig.json that is off."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from spinscope.pipeline.detection import BallDetection, FrameDetections, ViewDetection
from spinscope.pipeline.stereo import BallPoints, estimate_trigger_skew, image_offsets
from spinscope.rig import Camera, Rig, project, triangulate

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


def _miscalibrated(rig: Rig, rotation_deg: float = 0.1, principal_px: float = 2.0) -> Rig:
    """The same rig as rig.json might have it: R off by a tenth of a degree,
    the right principal point off by two pixels."""
    a = math.radians(rotation_deg)
    axis = np.array([0.6, 0.8, 0.0])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    turn = np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k
    K = rig.right.K.copy()
    K[0, 2] += principal_px
    K[1, 2] -= principal_px
    return dataclasses.replace(rig, R=turn @ rig.R, right=Camera(K, rig.right.dist))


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
def test_trigger_skew_is_not_confused_with_a_rig_that_is_off(rig, skew_ms):
    frames, t, left, right = _seen(rig, skew_ms / 1000, noise_px=0.15)
    wrong = _miscalibrated(rig)
    est = estimate_trigger_skew(wrong, _ball_points(wrong, frames, left, right), t)
    # The rig's own epipolar error is 2–3 px here, the skew's about 1.5 px per 0.3 ms.
    assert est.skew_s * 1000 == pytest.approx(skew_ms, abs=0.06)
    assert est.significant == (skew_ms != 0.0)


def test_image_offsets_follow_the_ball_not_the_noise(rig):
    frames, _, left, right = _seen(rig, 0.0, noise_px=0.0)
    wrong = _miscalibrated(rig)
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
        assert np.abs(off - true_off).max() < 0.15
