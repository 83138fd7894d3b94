"""Renderer and capture writer: the picture agrees with the geometry and the truth."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import cv2
import numpy as np
import pytest

from spinscope.capture import open_capture
from spinscope.rig import load_rig, project
from spinscope.sim.render import Appearance, exposure_samples, flicker_gain
from spinscope.sim.simulate import SimConfig, ViewRenderer, plan_flight, simulate_capture

CLEAN = Appearance(exposure_s=0.2e-3, flicker=0.0, noise_sigma=0.0, shot_gain=0.0)


@pytest.fixture(scope="module")
def clean_serve(rig):
    config = SimConfig(top=5, bottom=2, frames=120, seed=7, appearance=CLEAN)
    _, flight, _ = plan_flight(config, rig)
    views = {v: ViewRenderer(config, rig, v, flight) for v in ("left", "right")}
    return config, flight, views


def _ball_mask(img, bg, box):
    x0, y0, x1, y1 = box
    d = np.abs(img[y0:y1, x0:x1].astype(float) - bg[y0:y1, x0:x1].astype(float)).sum(axis=2)
    return d


@pytest.mark.parametrize("frame", [45, 60, 75])
@pytest.mark.parametrize("view", ["left", "right"])
def test_rendered_ball_centre_is_where_the_projection_says(clean_serve, rig, frame, view):
    config, flight, views = clean_serve
    r = views[view]
    img = r.frame(frame)
    bg = r.sensor.record(r.background.radiance, np.ones(3))
    t = frame / config.fps - config.t_launch
    centre = flight.state(t)[0]
    u, v = project(rig, centre, view)[0]
    box = (int(u) - 30, int(v) - 30, int(u) + 30, int(v) + 30)
    d = _ball_mask(img, bg, box)
    mask = (d > 2.0).astype(np.uint8)  # no noise: any change is the ball
    _n, labels, stats, _cents = cv2.connectedComponentsWithStats(mask)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    cnts, _ = cv2.findContours((labels == biggest).astype(np.uint8), cv2.RETR_EXTERNAL,
                               cv2.CHAIN_APPROX_NONE)
    (cx, cy), _radius = cv2.minEnclosingCircle(cnts[0])
    assert np.hypot(cx + box[0] - u, cy + box[1] - v) <= 1.0


def test_markers_are_where_the_truth_says(clean_serve, rig):
    config, flight, views = clean_serve
    # Oracle: the same frame rendered without markers; the difference is the markers.
    bare_cfg = replace(config, appearance=replace(CLEAN, dot_diameter_m=1e-6, x_size_m=0.0))
    bare = {v: ViewRenderer(bare_cfg, rig, v, flight) for v in ("left", "right")}
    checked = 0
    for frame in range(40, 110, 2):
        t = frame / config.fps - config.t_launch
        if t > flight.t_end:
            break
        p, _, _, rot = flight.state(t)
        dot = rot.apply([0, 0, 1.0])
        for view, r in views.items():
            c = rig.camera_center_world(view)
            to_cam = (c - p) / np.linalg.norm(c - p)
            for sign in (1.0, -1.0):  # the dot, then the X on the opposite pole
                if sign * dot @ to_cam < 0.7:  # face-on only: no foreshortening bias
                    continue
                diff = (bare[view].frame(frame).astype(float)
                        - r.frame(frame).astype(float)).sum(axis=2)
                u, v = project(rig, p + sign * rig.ball_radius_m * dot, view)[0]
                y0, x0 = int(v) - 8, int(u) - 8
                win = np.clip(diff[y0:y0 + 17, x0:x0 + 17], 0, None)
                assert win.sum() > 0, (frame, view, sign)
                yy, xx = np.mgrid[0:17, 0:17]
                cx = (win * xx).sum() / win.sum() + x0
                cy = (win * yy).sum() / win.sum() + y0
                assert np.hypot(cx - u, cy - v) < 1.0, (frame, view, sign)
                checked += 1
    assert checked >= 5


def test_flicker_changes_brightness_frame_to_frame():
    a = Appearance(flicker=0.2)
    gains = np.array([flicker_gain(i / 226.0, a, 0.3)[0] for i in range(20)])
    assert gains.std() > 0.05
    longer = Appearance(flicker=0.2, exposure_s=3e-3)
    g_long = np.array([flicker_gain(i / 226.0, longer, 0.3)[0] for i in range(20)])
    assert g_long.std() < gains.std()  # a longer exposure averages the flicker


def test_more_motion_and_spin_need_more_time_samples():
    assert exposure_samples(150, 4000, 3e-3) > exposure_samples(20, 1000, 1e-3) >= 3


def test_capture_folder_rereads_cleanly_and_truth_stays_outside(tmp_path, rig):
    out = tmp_path / "serve-0001"
    config = SimConfig(frames=40, seed=3, t_launch=0.02,
                       appearance=replace(Appearance(), distractor=True, orange_object=True))
    res = simulate_capture(out, config, workers=2)
    cap = open_capture(out)
    assert cap.frame_count == 40 and cap.meta.fps == 226.0
    assert cap.meta.serve is not None and cap.meta.serve.top == 8.0
    left0 = cap.left.read(0)
    assert left0.shape == (1080, 1440, 3) and left0.dtype == np.uint8
    assert not any(p.name.endswith("truth.json") for p in out.rglob("*"))
    truth = json.loads((tmp_path / "serve-0001.truth.json").read_text())
    assert truth["format"] == "spinscope-truth/1" and len(truth["frames"]) == 40
    assert truth["realism"]["appearance"]["distractor"] is True
    seen = [f for f in truth["frames"] if f["in_view"]["left"]]
    assert seen, "the ball should be in view within 40 frames"
    f = seen[-1]
    expect = project(load_rig(out / "rig.json"), f["xyz"], "left")[0]
    assert np.allclose(f["px"]["left"], expect, atol=1e-3)
    assert res.truth["segments"][0]["phase"] == "pre_bounce"


def test_refuses_to_overwrite_a_capture(tmp_path):
    (tmp_path / "cap").mkdir()
    (tmp_path / "cap" / "x").write_text("keep me")
    with pytest.raises(FileExistsError):
        simulate_capture(tmp_path / "cap", SimConfig(frames=2))
    assert (tmp_path / "cap" / "x").read_text() == "keep me"


def test_a_raw_stream_render_reports_its_progress_view_by_view(tmp_path) -> None:
    """The recording's progress bar counts the slower view's frames, also while
    one view is finished and the other still renders (one process)."""
    import threading
    import time

    from spinscope.sim.simulate import SimConfig, rendered_count, simulate_capture

    out = tmp_path / "serve"
    seen: list[tuple[int, int]] = []
    done = threading.Event()

    def watch() -> None:
        while not done.is_set():
            seen.append((rendered_count(out, "left"), rendered_count(out, "right")))
            time.sleep(0.05)

    t = threading.Thread(target=watch)
    t.start()
    try:
        simulate_capture(out, SimConfig(frames=30, seed=2), workers=1, frames_as="npy")
    finally:
        done.set()
        t.join()
    assert rendered_count(out, "left") == rendered_count(out, "right") == 30
    slower = [min(a, b) for a, b in seen]
    assert slower == sorted(slower) and any(0 < m < 30 for m in slower), seen
    assert any(a == 30 and 0 < b < 30 for a, b in seen), seen


def test_the_compiled_noise_is_the_lookup_it_replaced() -> None:
    # The sensor's noise: lut[level · 256 + u] with u the generator's bytes,
    # pixel by pixel; the compiled pass against NumPy's widen, shift and gather,
    # the same generator state on both sides.
    from spinscope.sim.render import Sensor

    img = np.random.default_rng(1).integers(0, 256, (37, 53, 3), dtype=np.uint8)
    a = Sensor(Appearance(noise_sigma=4.0), np.random.default_rng(5))
    b = Sensor(Appearance(noise_sigma=4.0), np.random.default_rng(5))
    for _ in range(2):
        u = np.frombuffer(a.rng.bytes(img.size), np.uint8).reshape(img.shape)
        want = a.lut[(img.astype(np.uint16) << 8) | u]
        got = b._noise(img)
        assert got.dtype == np.uint8 and got.shape == img.shape
        assert np.array_equal(got, want)
    assert not np.array_equal(got, img)  # σ = 4 DN moves most pixels


def test_a_raw_stream_holds_the_frames_rendered_in_memory(tmp_path) -> None:
    # The .npy streams are written frame by frame behind their header: what
    # np.load reads back is what render_frames gives, one view after the other
    # as two at once in two threads, and again for the next serve (the halls
    # and the ball's rays kept).
    from spinscope.sim import simulate as sim

    config = SimConfig(frames=6, seed=4, t_launch=0.0)
    frames = list(sim.render_frames(config))
    sim.simulate_capture(tmp_path / "one", config, workers=1, frames_as="npy")
    sim.simulate_capture(tmp_path / "pair", config, workers=2, frames_as="npy")
    sim.simulate_capture(tmp_path / "again", config, workers=2, frames_as="npy")
    for name in ("one", "pair", "again"):
        for k, view in ((1, "left"), (2, "right")):
            stream = np.load(tmp_path / name / f"{view}.npy", mmap_mode="r")
            assert stream.shape == (6, 1080, 1440, 3) and stream.dtype == np.uint8
            assert all(np.array_equal(stream[i], f[k]) for i, f in enumerate(frames))
        assert not list((tmp_path / name).glob("*.part"))


def test_a_bayer_camera_s_raw_stream_is_its_mosaic_and_reads_as_its_frames(tmp_path) -> None:
    # A Bayer look's raw stream holds the camera's mosaic (a third of the
    # bytes), and capture.json says which: reading it back demosaics it into
    # the very frames the renderer gives in memory, both views. A look with a
    # JPEG stage after the mosaic keeps its BGR frames.
    from spinscope.sim import simulate as sim

    config = SimConfig(frames=5, seed=4, t_launch=0.0, appearance=Appearance(bayer=True))
    frames = list(sim.render_frames(config))
    sim.simulate_capture(tmp_path / "raw", config, workers=2, frames_as="npy")
    meta = json.loads((tmp_path / "raw" / "capture.json").read_text())
    assert meta["pixel_format"] == "BayerBG8"
    assert np.load(tmp_path / "raw" / "left.npy", mmap_mode="r").shape == (5, 1080, 1440)
    cap = open_capture(tmp_path / "raw")
    for i, left, right in frames:
        assert np.array_equal(cap.left.read(i), left) and np.array_equal(cap.right.read(i), right)
    jpeg = replace(config, appearance=Appearance(bayer=True, jpeg_quality=90))
    sim.simulate_capture(tmp_path / "jpeg", jpeg, workers=1, frames_as="npy")
    assert json.loads((tmp_path / "jpeg" / "capture.json").read_text())["pixel_format"] == "BGR8"
    assert np.load(tmp_path / "jpeg" / "left.npy", mmap_mode="r").shape == (5, 1080, 1440, 3)


@pytest.mark.parametrize("size", [(1080, 1440), (37, 53)])
def test_the_mosaic_exposure_is_the_exposure_then_the_mosaic(size) -> None:
    # The one pass that quantises only the samples a Bayer mosaic keeps gives
    # what exposing all three channels and then picking them gave, with the
    # ball's window anywhere (at a corner, against the far edges), odd sizes
    # and out-of-range radiance included.
    from spinscope.sim.render import _NO_PATCH, _bayer_mosaic, _expose, _expose_mosaic

    rng = np.random.default_rng(3)
    h, w = size
    rad = rng.uniform(0.0, 1.3, (h, w, 3)).astype(np.float32)
    rad[1, 2], rad[2, 1], rad[3, 3] = -0.4, 1e9, np.float32(0.5) / np.float32(190.7)
    patch = rng.uniform(0.0, 1.3, (9, 11, 3)).astype(np.float32)
    gain = np.array([150.3, 170.1, 190.7], np.float32)
    for sub, y0, x0 in ((_NO_PATCH, 0, 0), (patch, 0, 0), (patch, 3, 7), (patch, h - 9, w - 11)):
        want = _bayer_mosaic(_expose(rad, gain, sub, y0, x0))
        got = _expose_mosaic(rad, gain, sub, y0, x0)
        assert got.shape == (h, w) and np.array_equal(got, want)


def test_one_pass_exposure_is_opencv_s_transform_and_convert() -> None:
    # Gain in float32, |·| rounded half to even, saturated: what
    # cv2.transform (diagonal) then cv2.convertScaleAbs gave, value for value,
    # ties and saturation included; a patch stands in for the pixels it covers.
    from spinscope.sim.render import _NO_PATCH, _expose

    rng = np.random.default_rng(0)
    for trial in range(6):
        h, w = rng.integers(1, 70, 2)
        rad = rng.uniform(-0.2, 1.9, (h, w, 3)).astype(np.float32)
        flat = rad.reshape(-1)
        k = flat.size // 3
        g = (np.array([1.0, 1.1, 0.93]) * rng.uniform(120, 200)).astype(np.float32)
        if trial % 2:  # exact halves: 0.5, 1.5, … 299.5 after the gain
            g = np.ones(3, np.float32)
            flat[:k] = rng.integers(-300, 300, k) + 0.5
        flat[k:k + k // 4] = 0.0
        want = cv2.convertScaleAbs(cv2.transform(rad, np.diag(g)))
        assert np.array_equal(_expose(rad, g, _NO_PATCH, 0, 0), want), trial
        y0, x0 = int(rng.integers(0, h)), int(rng.integers(0, w))
        sub = rng.uniform(0, 1.5, (int(rng.integers(1, h - y0 + 1)),
                                   int(rng.integers(1, w - x0 + 1)), 3)).astype(np.float32)
        full = rad.copy()
        full[y0:y0 + sub.shape[0], x0:x0 + sub.shape[1]] = sub
        got = _expose(rad, g, sub, y0, x0)
        assert np.array_equal(got, cv2.convertScaleAbs(cv2.transform(full, np.diag(g)))), trial
        assert not np.array_equal(got, want) or np.array_equal(full, rad)


def test_the_sensor_s_words_are_the_generator_s_bytes() -> None:
    # The compiled PCG64 stands in for rng.bytes only where its words are
    # those bytes; a length that leaves half a word held over falls back. The
    # noise is the lookup at the generator's bytes either way, and the
    # generator goes on from where rng.bytes would have left it.
    from spinscope.sim.render import Sensor

    pick = np.random.default_rng(3)
    for sizes in ([4_665_600, 24, 4_665_600], [12, 8, 40], [5, 16, 3, 64]):
        for seed in (9, 2**63 + 11):
            a = Sensor(Appearance(noise_sigma=4.0), np.random.default_rng(seed))
            b = np.random.default_rng(seed)
            for n in sizes:
                img = pick.integers(0, 256, n, dtype=np.uint8)
                u = np.frombuffer(b.bytes(n), np.uint8)
                got = a._noise(img)
                assert got.dtype == np.uint8 and got.shape == (n,)
                assert np.array_equal(got, a.lut[(img.astype(np.uint16) << 8) | u]), (sizes, n)
            assert a.rng.integers(0, 2**62, 5).tolist() == b.integers(0, 2**62, 5).tolist()


def test_a_recorded_frame_is_the_exposure_then_the_noise() -> None:
    # What the sensor records: _expose, then the lookup at rng.bytes; with
    # and without a patch, on sizes whose bytes are whole PCG64 words and on
    # sizes that fall back; the generator goes on alike.
    from spinscope.sim.render import Sensor, _expose

    rng = np.random.default_rng(8)
    for h, w in ((37, 64), (5, 8), (1080, 1440), (7, 13), (3, 5)):
        a = Sensor(Appearance(noise_sigma=3.0), np.random.default_rng(21))
        b = np.random.default_rng(21)
        for with_patch in (False, True, False):
            rad = rng.uniform(0, 1.3, (h, w, 3)).astype(np.float32)
            gain = rng.uniform(0.8, 1.2, 3)
            patch = None
            if with_patch:
                y0, x0 = int(rng.integers(0, h)), int(rng.integers(0, w))
                sub = rng.uniform(0, 1.5, (int(rng.integers(1, h - y0 + 1)),
                                           int(rng.integers(1, w - x0 + 1)), 3)
                                  ).astype(np.float32)
                patch = (y0, x0, sub)
            got = a.record(rad, gain, patch)
            g = (gain * a.level).astype(np.float32)
            y0, x0, sub = patch or (0, 0, np.zeros((0, 0, 3), np.float32))
            level = _expose(rad, g, sub, y0, x0)
            u = np.frombuffer(b.bytes(level.size), np.uint8).reshape(level.shape)
            assert np.array_equal(got, a.lut[(level.astype(np.uint16) << 8) | u]), (h, w)
        assert a.rng.integers(0, 2**62, 3).tolist() == b.integers(0, 2**62, 3).tolist()


def test_ball_window_rays_are_the_pixel_rays_and_kept(rig) -> None:
    # Tiles of rays, kept: a window across tile borders gets the rays
    # pixel_rays gives for its super-sampled points, and a second window over
    # the same tiles undistorts nothing again.
    from spinscope.sim import render
    from spinscope.sim.render import RayTiles, pixel_rays

    tiles = RayTiles(rig, "left", supersample=3, tile=32)
    x0, y0, x1, y1 = 1400, 50, 1440, 131  # the image's right edge, three tile rows
    o, d = tiles.window(x0, y0, x1, y1)
    sub = (np.arange(3) + 0.5) / 3 - 0.5
    uu, vv = np.meshgrid((np.arange(x0, x1)[:, None] + sub).ravel(),
                         (np.arange(y0, y1)[:, None] + sub).ravel())
    o2, d2 = pixel_rays(rig, "left", np.stack([uu, vv], axis=-1).reshape(-1, 2))
    assert d.shape == d2.shape == ((y1 - y0) * 3 * (x1 - x0) * 3, 3)
    assert np.array_equal(o, o2)
    assert np.abs(d - d2).max() < 1e-14
    calls = []
    real = render.pixel_rays
    try:
        render.pixel_rays = lambda *a: calls.append(a) or real(*a)
        again = tiles.window(x0 + 5, y0 + 7, x1 - 3, y1 - 20)[1]
        assert not calls
        tiles.window(0, 0, 10, 10)
        assert len(calls) == 1
    finally:
        render.pixel_rays = real
    full = d.reshape((y1 - y0) * 3, (x1 - x0) * 3, 3)
    assert np.array_equal(again, full[7 * 3:(y1 - 20 - y0) * 3, 5 * 3:(x1 - 3 - x0) * 3]
                          .reshape(-1, 3))


def test_the_compiled_shading_is_ball_colour_bgr_sample_by_sample() -> None:
    # The compiled window: for each time sample, rays that miss the ball see
    # the hall, rays that hit it the colour ball_colour_bgr gives their body
    # and world normals; dot and X hits included, and a sample outside the
    # flight sees only the hall.
    from scipy.spatial.transform import Rotation

    from spinscope.sim.render import MARKER_BGR, _marker_params, _shade_window, ball_colour_bgr

    rng = np.random.default_rng(4)
    r = 0.02
    a = Appearance()
    o = np.array([0.1, -2.0, 0.5])
    centres = np.array([[0.0, 0.0, 0.3], [0.004, 0.0, 0.301], [0.0, 0.0, 0.0]])
    rots = Rotation.random(3, random_state=5)
    body = np.stack([rots[k].inv().as_matrix() for k in range(3)])
    alive = np.array([True, True, False])
    aim = centres[0] + rng.uniform(-1.3 * r, 1.3 * r, (6000, 3)) - o
    d = aim / np.linalg.norm(aim, axis=1, keepdims=True)
    bg = rng.uniform(0, 1, (6000, 3))
    acc, drawn = _shade_window(o, d, bg, centres, body, alive, r, *_marker_params(a, r))
    want = np.zeros_like(bg)
    hits = marks = 0
    for k in (0, 1):  # as the NumPy renderer drew each sample
        oc = o - centres[k]
        b = d @ oc
        disc = b * b - (oc @ oc - r * r)
        hit = disc > 0
        th = -b[hit] - np.sqrt(disc[hit])
        nw = (o + th[:, None] * d[hit] - centres[k]) / r
        colour = bg.copy()
        colour[hit] = ball_colour_bgr(rots[k].inv().apply(nw), nw, a, r)
        want += colour
        hits += int(hit.sum())
        ratio = colour[hit] / np.asarray(MARKER_BGR)
        marks += int((np.ptp(ratio, axis=1) < 1e-9).sum())  # a marker's colour, shaded
    want += bg  # the sample outside the flight
    assert drawn and hits > 4000 and marks > 50, (hits, marks)
    assert np.abs(acc - want).max() < 1e-12
    wide = aim + np.array([0.0, 0.0, 12 * r])  # every ray passes above the ball
    wide /= np.linalg.norm(wide, axis=1, keepdims=True)
    none, drawn = _shade_window(o, wide, bg, centres, body, alive, r, *_marker_params(a, r))
    assert not drawn and np.array_equal(none, 3 * bg)


def test_the_ball_is_drawn_over_the_hall_never_into_it(clean_serve) -> None:
    # Every frame is drawn over the one hall the renderer keeps: it is
    # read-only, and a ball frame leaves it as it was.
    config, _flight, views = clean_serve
    r = views["left"]
    before = r.background.radiance.copy()
    assert not r.background.radiance.flags.writeable
    assert not r.background.depth_m.flags.writeable
    with_ball = r.frame(60)
    assert np.array_equal(r.background.radiance, before)
    empty = r.sensor.record(r.background.radiance, flicker_gain(60 / config.fps,
                                                                config.appearance, 0.0))
    assert (np.abs(with_ball.astype(int) - empty.astype(int)).sum(axis=2) > 30).sum() > 50


def _render_in_daemon(out: str, back) -> None:  # a daemonic process's target
    import threading

    from spinscope.sim import simulate as sim

    seen = set()
    real = sim._write_view

    def spy(*a):
        seen.add(threading.current_thread().name)
        return real(*a)

    sim._write_view = spy
    try:
        sim.simulate_capture(out, SimConfig(frames=4, seed=4, t_launch=0.0), workers=2,
                             frames_as="npy")
        back.put(sorted(seen))
    except Exception as e:  # reported to the test
        back.put(repr(e))


def test_a_daemonic_process_renders_both_views_at_once_in_threads(tmp_path) -> None:
    # The service's workers are daemonic: they may start no render processes,
    # and render the two views in two threads, to the same frames.
    import multiprocessing as mp

    from spinscope.sim import simulate as sim

    ctx = mp.get_context("spawn")
    back = ctx.Queue()
    p = ctx.Process(target=_render_in_daemon, args=(str(tmp_path / "d"), back), daemon=True)
    p.start()
    threads = back.get(timeout=240)
    p.join(30)
    assert isinstance(threads, list) and len(threads) == 2, threads
    assert all(t.startswith("render") for t in threads), threads
    frames = list(sim.render_frames(SimConfig(frames=4, seed=4, t_launch=0.0)))
    for k, view in ((1, "left"), (2, "right")):
        stream = np.load(tmp_path / "d" / f"{view}.npy")
        assert all(np.array_equal(stream[i], f[k]) for i, f in enumerate(frames))


def test_a_kept_hall_is_kept_for_its_own_look_only(rig, monkeypatch) -> None:
    # The hall is kept per camera and look: a serve in a hall with posts, an
    # uneven light or another table colour is not drawn over the last
    # serve's hall, and the same look (another exposure) gets the hall kept.
    from spinscope.sim import simulate as sim
    from spinscope.sim.render import Background

    drawn = []

    def fake(rig_, view, appearance):  # the render itself is tested above
        drawn.append(appearance)
        return Background(np.zeros((2, 2, 3), np.float32), np.zeros((2, 2), np.float32))

    monkeypatch.setattr(sim, "_render_background", fake)
    monkeypatch.setattr(sim, "_BG_CACHE", {})
    monkeypatch.setenv("SPINSCOPE_HALL_CACHE", "off")  # this process's halls only
    base = Appearance()
    first = sim._background(rig, "left", base)
    assert sim._background(rig, "left", replace(base, exposure_s=3e-3, flicker=0.0)) is first
    assert sim._background(rig, "right", base) is not first
    for change in ({"light_falloff": 0.4}, {"light_spot": 0.5}, {"net_posts": True},
                   {"table_bgr": (0.1, 0.3, 0.1)}, {"light_spot_xy": (0.5, 0.5)},
                   {"brightness": 0.7}, {"orange_object": True}):
        look = replace(base, **change)
        assert sim._background(rig, "left", look) is not first, change
        assert sim._background(rig, "left", look) is sim._background(rig, "left", look)
    assert len(drawn) == 2 + 7


def test_a_made_hall_is_kept_on_disk_for_the_next_process(rig, monkeypatch, tmp_path) -> None:
    # The next process reads the hall back instead of ray-tracing it: the
    # same arrays, read-only. A damaged or foreign file is made again; the
    # code that makes halls is part of the key; only the newest few are
    # kept; a disk that cannot be written to costs only the next ray-trace.
    import subprocess
    import sys

    from spinscope.sim import simulate as sim
    from spinscope.sim.render import Background

    drawn = []

    def fake(rig_, view, appearance):
        drawn.append(view)
        H, W = rig_.image_size[1], rig_.image_size[0]
        rad = np.random.default_rng(len(drawn)).random((H, W, 3), dtype=np.float32)
        return Background(rad, np.full((H, W), np.inf, np.float32))

    monkeypatch.setattr(sim, "_render_background", fake)
    monkeypatch.setattr(sim, "_BG_CACHE", {})
    monkeypatch.setenv("SPINSCOPE_HALL_CACHE", str(tmp_path / "halls"))
    look = Appearance(light_spot=0.321)
    first = sim._background(rig, "left", look)
    files = list((tmp_path / "halls").glob("hall-*.npz"))
    assert drawn == ["left"] and len(files) == 1
    monkeypatch.setattr(sim, "_BG_CACHE", {})  # as a new process
    again = sim._background(rig, "left", look)
    assert drawn == ["left"] and again is not first
    assert np.array_equal(again.radiance, first.radiance)
    assert np.array_equal(again.depth_m, first.depth_m)
    assert not again.radiance.flags.writeable
    # Another process names the same file for the same camera and look.
    code = ("import sys; from spinscope.sim import simulate as s; from spinscope.sim.render "
            "import Appearance; from spinscope.sim.scene import reference_rig; r = "
            "reference_rig(); a = Appearance(light_spot=0.321); "
            "print(s._hall_file(s._hall_key(r, 'left', a)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ}, check=True).stdout.strip()
    assert out == str(files[0])
    files[0].write_bytes(b"not a hall")  # damaged: made again and written again
    monkeypatch.setattr(sim, "_BG_CACHE", {})
    sim._background(rig, "left", look)
    assert drawn == ["left", "left"]
    monkeypatch.setattr(sim, "_BG_CACHE", {})
    sim._background(rig, "left", look)
    assert drawn == ["left", "left"]
    monkeypatch.setattr(sim, "_hall_code_version", lambda: "other code")
    monkeypatch.setattr(sim, "_BG_CACHE", {})
    sim._background(rig, "left", look)
    assert drawn == ["left"] * 3
    monkeypatch.setattr(sim, "HALLS_KEPT_ON_DISK", 2)
    for k in range(3):
        sim._background(rig, "right", Appearance(light_spot=0.1 * k))
    assert len(list((tmp_path / "halls").glob("hall-*.npz"))) == 2
    assert not list((tmp_path / "halls").glob(".*.tmp"))
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("SPINSCOPE_HALL_CACHE", str(tmp_path / "file" / "halls"))
    assert sim._background(rig, "right", Appearance(light_spot=0.9)).radiance.shape[2] == 3
    monkeypatch.setenv("SPINSCOPE_HALL_CACHE", "off")
    assert sim.hall_cache_dir() is None
