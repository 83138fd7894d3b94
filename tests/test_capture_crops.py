"""The cropped stream a capture station uploads (``.crops.npz``): the still hall,
each frame's brightness, and only the boxes where something moved — read back
as the recorded pixels wherever anything moved (that it is measured the same:
tests/cluster/test_station_crops.py)."""

from __future__ import annotations

import numpy as np
import pytest

from spinscope.capture import CaptureError, CropStream, write_crop_stream


def _hall(rng, n=40, h=240, w=320, colour=True, flicker=0.2, noise=3.0):
    """A still hall (a gradient and some texture), mains flicker, sensor noise, and a
    white ball crossing it."""
    yy, xx = np.mgrid[0:h, 0:w]
    base = 40 + 0.2 * xx + 0.15 * yy + 20 * np.sin(xx / 7.0) * np.cos(yy / 11.0)
    frames, centres = [], []
    for i in range(n):
        g = 1 + flicker * np.sin(2 * np.pi * i / 3.7)
        f = g * base + rng.normal(0, noise, base.shape)
        cx, cy = 20 + 7 * i, 40 + 3 * i
        f[(xx - cx) ** 2 + (yy - cy) ** 2 < 36] = 235
        centres.append((cx, cy))
        f = np.clip(f, 0, 255).astype(np.uint8)
        frames.append(np.repeat(f[..., None], 3, axis=2) if colour else f)
    return np.stack(frames), centres


def test_where_the_ball_is_the_pixels_are_the_recorded_ones(tmp_path, rng) -> None:
    frames, centres = _hall(rng)
    fig = write_crop_stream(tmp_path / "left.crops.npz", frames, review=2)
    s = CropStream(tmp_path / "left.crops.npz")
    assert len(s) == len(frames)
    assert fig["kept"] < 0.2 and fig["boxes"] >= len(frames) - 2
    for i, (cx, cy) in enumerate(centres):
        got = s.read(i)
        box = (slice(cy - 12, cy + 13), slice(cx - 12, cx + 13))
        assert np.array_equal(got[box], frames[i][box]), i  # the ball and around it: exact
        # elsewhere the hall at this frame's brightness: within the sensor's noise
        err = np.abs(got.astype(int) - frames[i].astype(int))
        assert np.median(err) <= 4 and np.percentile(err, 99) <= 12, i
    assert np.array_equal(s.read(0), frames[0]) and np.array_equal(s.read(39), frames[39])


def test_bayer_boxes_keep_the_mosaic_phase(tmp_path, rng) -> None:
    frames, _ = _hall(rng, colour=False)
    write_crop_stream(tmp_path / "left.crops.npz", frames, review=0)
    s = CropStream(tmp_path / "left.crops.npz", "BayerRG8")
    assert np.all(s.boxes[:, 1] % 2 == 0) and np.all(s.boxes[:, 2] % 2 == 0)
    assert s.read(5).shape == (*frames.shape[1:], 3)


def test_a_damaged_cropped_stream_is_refused_with_the_reason(tmp_path, rng) -> None:
    frames, _ = _hall(rng, n=5)
    p = tmp_path / "left.crops.npz"
    write_crop_stream(p, frames)
    z = dict(np.load(p))
    z["boxes"] = z["boxes"].copy()
    z["boxes"][0, 3] = 10_000  # wider than the frame
    np.savez(tmp_path / "bad.crops.npz", **z)
    with pytest.raises(CaptureError, match="outside the frame"):
        CropStream(tmp_path / "bad.crops.npz")
    (tmp_path / "junk.crops.npz").write_bytes(b"not a zip")
    with pytest.raises(CaptureError, match="not a readable cropped stream"):
        CropStream(tmp_path / "junk.crops.npz")


def test_a_raw_stream_written_frame_by_frame_is_whole_or_absent(tmp_path) -> None:
    # The frames as they come, behind one header: np.load reads back what
    # went in, mono and colour; a wrong frame, a frame too many, too few, or
    # an error on the way leave no stream and no part file behind.
    from spinscope.capture import RawStreamWriter, write_raw_stream

    rng = np.random.default_rng(3)
    for shape in ((5, 7), (5, 7, 3)):
        frames = rng.integers(0, 256, (4, *shape), dtype=np.uint8)
        path = write_raw_stream(tmp_path / f"s{len(shape)}.npy", frames)
        assert np.array_equal(np.load(path), frames)
        with RawStreamWriter(tmp_path / f"w{len(shape)}.npy", 4, shape) as w:
            for f in frames:
                w.write(f)
        assert np.array_equal(np.load(tmp_path / f"w{len(shape)}.npy"), frames)
    bad = [lambda w: w.write(np.zeros((5, 8, 3), np.uint8)),
           lambda w: w.write(np.zeros((5, 7, 3), np.float32)),
           lambda w: [w.write(np.zeros((5, 7, 3), np.uint8)) for _ in range(3)]]
    for k, act in enumerate(bad):
        with pytest.raises(ValueError, match="frame"), RawStreamWriter(
                tmp_path / f"bad{k}.npy", 2, (5, 7, 3)) as w:
            act(w)
    with pytest.raises(ValueError, match="1 of 2 frames"), RawStreamWriter(
            tmp_path / "short.npy", 2, (5, 7, 3)) as w:
        w.write(np.zeros((5, 7, 3), np.uint8))
    with pytest.raises(RuntimeError), RawStreamWriter(tmp_path / "err.npy", 2, (5, 7)) as w:
        raise RuntimeError("the camera went away")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s2.npy", "s3.npy", "w2.npy", "w3.npy"]
