"""Live session mode's serve cutter, on a stream made of a simulated serve's frames."""

from __future__ import annotations

import numpy as np
import pytest

from spinscope.capture import open_capture
from spinscope.live import ServeCutter, Window, mouth_window


@pytest.fixture(scope="module")
def serve_frames(short_capture):
    cap_dir, truth = short_capture
    cap = open_capture(cap_dir)
    frames = [np.array(cap.left.read(i)) for i in range(cap.frame_count)]
    seen = [f["frame"] for f in truth["frames"] if f["in_view"]["left"]]
    return cap, frames, (min(seen), max(seen))


def _idle(frame: np.ndarray, n: int, rng: np.random.Generator, flicker: float = 0.12):
    """The empty hall: the serve's first frame (the ball not yet fired) with
    sensor noise (σ 1.5 DN, four fields in turn) and mains flicker each frame."""
    noise = [rng.normal(0, 1.5, frame.shape[:2]).astype(np.float32)[..., None]
             for _ in range(4)]
    base = frame.astype(np.float32)
    for k in range(n):
        gain = 1 + flicker * np.sin(2.3 * k)
        yield np.clip(base * gain + noise[k % 4], 0, 255).astype(np.uint8)


def _run(cutter: ServeCutter, stream) -> list:
    cuts = []
    for i, f in enumerate(stream):
        c = cutter.push(i, f)
        if c is not None:
            cuts.append(c)
    return cuts


def test_each_fired_ball_is_cut_out_of_the_stream_whole(serve_frames):
    cap, frames, (first, last) = serve_frames
    rng = np.random.default_rng(3)
    window = mouth_window(cap.rig)
    # The machine's mouth is in the window: where the ball is first seen.
    assert window.w > 50 and window.h > 50
    idle0 = frames[0]
    stream = [*_idle(idle0, 30, rng), *frames, *_idle(idle0, 40, rng), *frames,
              *_idle(idle0, 30, rng)]
    cutter = ServeCutter(window, cap.meta.fps)
    cuts = _run(cutter, stream)
    assert len(cuts) == 2, cuts
    starts = (30, 30 + len(frames) + 40)
    for cut, s in zip(cuts, starts, strict=True):
        # The whole flight in view, and little more: from the launch (a few
        # frames before the ball is seen) to its leaving the view.
        assert cut.first <= s + first <= s + last <= cut.last, (cut, s + first, s + last)
        assert cut.first >= s + first - 10 and cut.last <= s + last + 15, (cut, first, last)
    assert cutter.dropped == 0 and not cutter.recording


def test_flicker_noise_and_a_still_hall_start_nothing(serve_frames):
    cap, frames, _ = serve_frames
    rng = np.random.default_rng(4)
    cutter = ServeCutter(mouth_window(cap.rig), cap.meta.fps)
    assert _run(cutter, _idle(frames[0], 120, rng, flicker=0.35)) == []
    assert cutter.dropped == 0 and not cutter.recording


def test_a_brief_movement_in_the_window_is_dropped_not_a_serve(serve_frames):
    cap, frames, _ = serve_frames
    rng = np.random.default_rng(5)
    w = mouth_window(cap.rig)
    idle = list(_idle(frames[0], 60, rng))
    for k in (20, 21, 22):  # a hand by the machine for three frames
        idle[k] = idle[k].copy()
        idle[k][w.y + 20:w.y + 60, w.x + 20:w.x + 60] = 250
    cutter = ServeCutter(w, cap.meta.fps)
    assert _run(cutter, idle) == []
    assert cutter.dropped == 1


def test_a_ball_outside_the_window_does_not_start_a_recording(serve_frames):
    cap, frames, _ = serve_frames
    rng = np.random.default_rng(6)
    W, H = cap.rig.image_size
    far_corner = Window(0, H - 60, 60, 60)  # nowhere near the flight
    cutter = ServeCutter(far_corner, cap.meta.fps)
    assert _run(cutter, [*_idle(frames[0], 20, rng), *frames]) == []
    assert Window(-5, -5, 10 ** 5, 10 ** 5).clipped((W, H)) == Window(0, 0, W, H)


def test_a_person_walking_behind_does_not_keep_a_recording_going(serve_frames):
    """Movement elsewhere in the view — someone walking through the hall the
    whole time — neither starts a recording nor holds one open after the
    ball has gone: the cutter follows the ball from the machine's mouth."""
    cap, frames, (first, last) = serve_frames
    rng = np.random.default_rng(8)
    _, H = cap.rig.image_size
    idle0 = frames[0]
    stream = [*_idle(idle0, 30, rng), *frames, *_idle(idle0, 60, rng), *frames,
              *_idle(idle0, 60, rng)]
    walked = []
    for k, f in enumerate(stream):  # a dark figure crossing the lower left, back and forth
        g = f.copy()
        x = int(40 + (k * 6) % 500)
        g[H - 420:H - 100, x:x + 90] = (40, 50, 60)
        walked.append(g)
    cutter = ServeCutter(mouth_window(cap.rig), cap.meta.fps)
    cuts = _run(cutter, walked)
    assert len(cuts) == 2, cuts
    for cut, s in zip(cuts, (30, 30 + len(frames) + 60), strict=True):
        assert cut.first <= s + first and cut.last >= s + last - 2, (cut, s + first, s + last)
        assert cut.last <= s + last + 15, (cut, s + last)  # ended when the ball left
