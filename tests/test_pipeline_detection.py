"""The classical detector on rendered frames whose answer is known."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from spinscope.pipeline.detection import FrameDetections, make_detector
from spinscope.pipeline.stereo import triangulate_balls
from spinscope.rig import project
from spinscope.sim.render import Appearance
from spinscope.sim.simulate import SimConfig, ViewRenderer, plan_flight


@pytest.fixture(scope="module")
def scene(rig):
    config = SimConfig(top=6, bottom=3, frames=120, seed=21, t_launch=0.01,
                       appearance=replace(Appearance(), distractor=True, orange_object=True,
                                          flicker=0.3))
    _, flight, _ = plan_flight(config, rig)
    views = {v: ViewRenderer(config, rig, v, flight) for v in ("left", "right")}
    frames = {i: (views["left"].frame(i), views["right"].frame(i)) for i in range(0, 120, 6)}
    return config, flight, frames


def test_ball_found_where_the_projection_says_despite_person_box_and_flicker(scene, rig):
    config, flight, frames = scene
    det = make_detector("classical")
    idx = sorted(frames)
    det.prepare([frames[i][0] for i in idx[::2]], [frames[i][1] for i in idx[::2]])
    errors, missed = [], 0
    left, right, flying = [], [], []
    for i in idx:
        t = i / config.fps - config.t_launch
        dl, dr = det.detect(i, *frames[i])
        left.append(dl)
        right.append(dr)
        flying.append(0 <= t <= flight.t_end)
        for view, d in (("left", dl), ("right", dr)):
            if not 0 <= t <= flight.t_end:
                continue
            u, v = project(rig, flight.state(t)[0], view)[0]
            if not (0 <= u < 1440 and 0 <= v < 1080):
                continue
            cands = [c.ball for c in (d, *d.alternatives) if c.ball is not None]
            if not cands:
                missed += 1
                continue
            # The ball must be among the candidates (the stereo stage picks it).
            errors.append(min(np.hypot(c.u - u, c.v - v) for c in cands))
    assert missed == 0
    assert np.median(errors) < 0.5 and max(errors) < 2.0
    # Stereo matching finds the ball in the flying frames, within a centimetre
    # (stray person blobs that happen to pair up are left to the trajectory
    # stage's outlier tests).
    balls = triangulate_balls(rig, FrameDetections(left, right))
    good = 0
    for k, p in zip(balls.frames, balls.xyz_world, strict=True):
        i = idx[k]
        if flying[k] and np.linalg.norm(p - flight.state(i / config.fps - config.t_launch)[0]) \
                < 0.01:
            good += 1
    assert good >= sum(flying) - 2


def test_unknown_detector_lists_the_known_ones():
    with pytest.raises(ValueError, match="available: classical"):
        make_detector("nope")


def test_kind_logit_weighs_a_marker_s_score_against_the_other_kind_s():
    from spinscope.pipeline.detection import MAX_KIND_LOGIT, kind_logit

    assert kind_logit(0.9, None) > kind_logit(0.3, None) > 0  # the other kind did not fire
    assert kind_logit(0.5, 0.5) == 0.0  # a blurred blob read both ways: no evidence
    assert kind_logit(0.3, 0.8) < 0  # the other kind is the clearer
    assert kind_logit(1.0, 0.0) == MAX_KIND_LOGIT  # capped
    assert kind_logit(0.0, 1.0) == -MAX_KIND_LOGIT


def test_sightings_carry_the_kind_evidence_of_each_marker():
    from spinscope.pipeline.detection import (
        BallDetection,
        FrameDetections,
        MarkerDetection,
        ViewDetection,
        kind_logit,
    )
    from spinscope.pipeline.stereo import marker_sightings
    from spinscope.rig import project
    from spinscope.sim.scene import reference_rig

    rig = reference_rig()
    centre = np.array([1.0, 0.76, 0.25])
    views = []
    for view in ("left", "right"):
        u, v = project(rig, centre, view)[0]
        if view == "left":  # one blob read as a dot (0.8) with the X channel at 0.2
            markers = (MarkerDetection(u + 2, v, "dot", 0.8, 0.1, other_score=0.2),)
        else:  # a detector without other-kind scores: a dot and an X on one blob
            markers = (MarkerDetection(u + 1, v, "dot", 0.4, 0.1),
                       MarkerDetection(u + 1.5, v, "x", 0.6, 0.1))
        views.append(ViewDetection(BallDetection(u, v, 12.0), markers))
    dets = FrameDetections([views[0]], [views[1]])
    s = marker_sightings(rig, dets, np.array([0]), centre[None])
    by = {(str(v), str(k)): float(g) for v, k, g in zip(s.views, s.kinds, s.logits, strict=True)}
    assert by[("left", "dot")] == pytest.approx(kind_logit(0.8, 0.2))
    assert by[("right", "dot")] == pytest.approx(kind_logit(0.4, 0.6))
    assert by[("right", "x")] == pytest.approx(kind_logit(0.6, 0.4))
    assert by[("right", "dot")] < 0 < by[("right", "x")]
    assert len(s.subset(s.views == "left").logits) == 1


def _ball(u, v, r=10.0):
    from spinscope.pipeline.detection import BallDetection, ViewDetection
    return ViewDetection(BallDetection(u, v, r))


def _run_watch(watch, tracks):
    """Feed per-frame (left, right) centres (None: nothing found); the first
    frame after which the watch says stop, or None."""
    from spinscope.pipeline.detection import ViewDetection
    for i, pair in enumerate(tracks):
        dets = [ViewDetection() if c is None else _ball(*c) for c in pair]
        if watch.update(i, *dets):
            return i
    return None


def test_the_search_stops_once_the_ball_has_left_both_views_for_good():
    from spinscope.pipeline.detection import ExitWatch
    # The left view loses it through the right border (frame 20), the right
    # view through the bottom (frame 25); quiet for 8 frames after the later.
    left = [(1300 + 7 * i, 500) for i in range(20)] + [None] * 40
    right = [(700, 900 + 7 * i) for i in range(25)] + [None] * 35
    tracks = list(zip(left, right, strict=True))
    assert _run_watch(ExitWatch((1440, 1080)), tracks) == 25 + 8 - 1
    # Nothing stops before the flight has been seen in both views in min_seen frames.
    assert _run_watch(ExitWatch((1440, 1080), min_seen=21), tracks) is None
    # Something found after (a second ball, a person) undoes that view's exit.
    late = list(tracks)
    late[30] = (late[30][0], (200.0, 300.0))
    assert _run_watch(ExitWatch((1440, 1080)), late) is None


@pytest.mark.parametrize("case", ["rising out of the top", "lost mid-image", "a gap in the track",
                                  "out through the world-up border of a rolled camera"])
def test_a_ball_that_may_come_back_keeps_every_frame_searched(case):
    from spinscope.pipeline.detection import ExitWatch
    up = ((0.0, -1.0), (0.0, -1.0))
    right = [(700, 300 + 7 * i) for i in range(20)] + [None] * 40  # out through the bottom
    if case == "rising out of the top":  # a lob: it falls back into the picture
        left = [(700, 140 - 7 * i) for i in range(20)] + [None] * 40
    elif case == "lost mid-image":  # behind the net post, a person, missed frames
        left = [(300 + 7 * i, 500) for i in range(20)] + [None] * 40
    elif case == "a gap in the track":  # no step to carry on: where was it going?
        left = [(1300 + 7 * i, 500) for i in range(18)] + [None, (1433, 500)] + [None] * 40
        left[17] = None
    else:  # a camera on its side: the right border is up in the world
        left = [(1300 + 7 * i, 500) for i in range(20)] + [None] * 40
        up = ((1.0, 0.0), (0.0, -1.0))
    tracks = list(zip(left, right, strict=True))
    assert _run_watch(ExitWatch((1440, 1080), up), tracks) is None
