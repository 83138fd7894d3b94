"""End to end: a short simulated serve through `spinscope analyze`, and bad input."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from spinscope.cli import main
from spinscope.sim.simulate import SimConfig, simulate_capture


@pytest.fixture(scope="module")
def serve(short_capture):
    return short_capture


@pytest.fixture(scope="module")
def analysed(serve, tmp_path_factory):
    cap, truth = serve
    out = tmp_path_factory.mktemp("out") / "result.json"
    assert main(["analyze", str(cap), "--out", str(out)]) == 0
    return json.loads(out.read_text()), truth


def test_result_follows_the_format(analysed):
    res, _ = analysed
    assert res["format"] == "spinscope-result/1" and res["fps"] == 226.0
    for key in ("detection", "reprojection_px", "trajectory", "markers", "detections",
                "bounce", "segments", "warnings"):
        assert key in res
    d = res["detection"]
    assert 0 <= d["ball_left"] <= 1 and d["first_frame"] < d["last_frame"]
    det = res["detections"][len(res["detections"]) // 2]
    assert len(det["left"]["ball"]) == 3
    assert {m["kind"] for m in res["markers"]} <= {"dot", "x"}
    # The cameras are in sync: the delay estimated is within its uncertainty
    # of zero, and not compensated.
    skew = res["trigger_skew_estimate"]
    assert skew["uncertainty_ms"] >= skew["noise_stderr_ms"] > 0 and skew["frames"] >= 10
    assert abs(skew["ms"]) < 3 * skew["uncertainty_ms"] and not skew["compensated"]
    assert res["trigger_skew_ms"] == 0.0


def test_spin_and_axis_match_the_truth(analysed):
    res, truth = analysed
    t_pre = truth["segments"][0]
    m_pre = next(s for s in res["segments"] if s["phase"] == "pre_bounce")
    assert m_pre["spin_rps"] == pytest.approx(t_pre["spin_rps"], rel=0.01)
    ang = math.degrees(math.acos(np.clip(np.dot(m_pre["axis"], t_pre["axis"]), -1, 1)))
    assert ang < 3.0
    assert m_pre["markers_used"] >= 8 and m_pre["residual_deg"] < 15


def test_markers_sit_on_the_true_dot_with_their_kinds_redecided(analysed):
    # result.json's markers are dot positions (an X turned into its antipode)
    # after the fitted rotation re-decided which marker each sighting was.
    res, truth = analysed
    tf = {f["frame"]: f for f in truth["frames"]}
    seg = {s["phase"]: s["frames"] for s in res["segments"] if s["spin_rps"] is not None}
    err = []
    for m in res["markers"]:
        if not any(lo <= m["frame"] <= hi for lo, hi in seg.values()):
            continue
        f = tf[m["frame"]]
        d = np.array(m["xyz"]) - np.array(f["xyz"])
        err.append(math.degrees(math.acos(np.clip(d @ f["dot"] / np.linalg.norm(d), -1, 1))))
    assert len(err) > 20
    assert np.mean(np.array(err) < 20) > 0.9, np.percentile(err, [50, 90])
    assert all(m["detected_kind"] in ("dot", "x") for m in res["markers"])


def test_bounce_and_trajectory_match_the_truth(analysed):
    res, truth = analysed
    assert abs(res["bounce"]["frame"] - truth["bounce"]["frame"]) <= 1
    tf = {f["frame"]: np.array(f["xyz"]) for f in truth["frames"]}
    err = [np.linalg.norm(np.array(p["xyz"]) - tf[p["frame"]]) for p in res["trajectory"]]
    assert np.mean(err) < 0.003


def test_the_bounce_checks_the_two_segments(analysed):
    # Beyond FORMATS.md: the spin change the contact made, from the velocity
    # jump, and how the two readings compare with it.
    res, truth = analysed
    change = res["bounce"]["spin_change"]
    w = {s["phase"]: np.array(s["omega_rad_s"]) for s in truth["segments"]}
    true_change = w["post_bounce"] - w["pre_bounce"]
    assert np.linalg.norm(np.array(change["omega_rad_s"]) - true_change) < \
        0.1 * np.linalg.norm(true_change) + 2 * math.pi
    assert change["consistent"] is True and change["mismatch_rps"] < change["tolerance_rps"]
    assert not any("bounce_inconsistent" in s["flags"] for s in res["segments"])


def _copy(serve, tmp_path):
    cap, _ = serve
    dst = tmp_path / "cap"
    shutil.copytree(cap, dst)
    return dst


def _fails_cleanly(capsys, args, expect):
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2
    assert expect in err and "Traceback" not in err
    return err


def test_dropped_frames_and_a_camera_clock_not_at_zero(serve, analysed, tmp_path):
    # Two frame pairs lost in transfer (their timestamps with them), and
    # timestamps from a camera clock that started long before the serve.
    res_all, _ = analysed
    cap = _copy(serve, tmp_path)
    b = res_all["bounce"]["frame"]
    drop = {b - 20, b - 19}
    meta = json.loads((cap / "capture.json").read_text())
    for view in ("left", "right"):
        for i in drop:
            (cap / view / f"{i:06d}.png").unlink()
        meta["timestamps"][view] = [1000.0 + t for i, t in enumerate(meta["timestamps"][view])
                                    if i not in drop]
    meta["frame_count"] -= len(drop)
    (cap / "capture.json").write_text(json.dumps(meta))
    out = tmp_path / "result.json"
    assert main(["analyze", str(cap), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["bounce"]["frame"] == b - 2  # an index into the frames there are
    assert res["bounce"]["t"] == pytest.approx(1000.0 + res_all["bounce"]["t"], abs=1e-3)
    for got, full in zip(res["segments"], res_all["segments"], strict=True):
        assert got["spin_rps"] == pytest.approx(full["spin_rps"], rel=0.005)


def test_streams_whose_timestamps_fall_out_of_step(serve, tmp_path, capsys):
    # The right camera dropped its frame 41: from there its frame i is the
    # left's i + 1 (a constant offset between the two clocks is fine).
    cap = _copy(serve, tmp_path)
    meta = json.loads((cap / "capture.json").read_text())
    dt = 1 / meta["fps"]
    meta["timestamps"]["right"] = [5.0 + t + (dt if i >= 41 else 0.0)
                                   for i, t in enumerate(meta["timestamps"]["left"])]
    (cap / "capture.json").write_text(json.dumps(meta))
    _fails_cleanly(capsys, ["analyze", str(cap)], "out of step at frame 41")


@pytest.mark.parametrize("lost", ["right", "left", None])
def test_streams_swapped_or_a_whole_frame_apart_are_re_paired_and_said_so(
        serve, analysed, tmp_path, lost):
    # One camera lost its first frame (or the two were started apart): its
    # frame i shows the other's i + 1 for the whole recording, and the
    # timestamps, one trigger per frame, cannot tell. Or (lost None) the two
    # cameras' cables were swapped. The ball's pairs leave their epipolar
    # lines; the frames are re-paired and measured, and the warning says why.
    res_all, _ = analysed
    cap = _copy(serve, tmp_path)
    meta = json.loads((cap / "capture.json").read_text())
    n = meta["frame_count"]
    if lost is None:
        (cap / "left").rename(cap / "was-left")
        (cap / "right").rename(cap / "left")
        (cap / "was-left").rename(cap / "right")
    else:
        other = "left" if lost == "right" else "right"
        (cap / lost / "000000.png").unlink()
        (cap / other / f"{n - 1:06d}.png").unlink()
        meta["frame_count"] = n - 1
        meta["timestamps"] = {v: ts[:-1] for v, ts in meta["timestamps"].items()}
    (cap / "capture.json").write_text(json.dumps(meta))
    out = tmp_path / "result.json"
    assert main(["analyze", str(cap), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["right_frame_offsets"] == [{"from_frame": 0,
                                           "offset": {"right": -1, "left": 1, None: 0}[lost]}]
    assert res["streams_swapped"] == (lost is None)
    said = [w for w in res["warnings"] if "out of step" in w or "analysed swapped" in w]
    assert len(said) == 1, res["warnings"]
    expected = f"The {lost} camera lost its first frame" if lost else "Swap the two cameras'"
    assert expected in said[0], said
    assert not any("trigger skew" in w for w in res["warnings"])  # not read as a delay
    for got, full in zip(res["segments"], res_all["segments"], strict=True):
        assert got["spin_rps"] == pytest.approx(full["spin_rps"], rel=0.002)
        assert got["confident"] == full["confident"]
    assert res["detection"]["ball_left"] == pytest.approx(res_all["detection"]["ball_left"],
                                                          abs=0.02)
    assert res_all["right_frame_offsets"] == [{"from_frame": 0, "offset": 0}]
    assert not res_all["streams_swapped"]


def test_re_paired_frames_are_read_as_the_pairing_says():
    # The smeared-image fit reads frames through the pairing: each view's image
    # must be the one its detections came from.
    from spinscope.pipeline.analyze import MemoryPairs, RepairedPairs
    from spinscope.pipeline.stereo import StreamPairing

    def image(view: int, i: int) -> np.ndarray:
        return np.full((2, 2), 10 * i + view, np.uint8)

    pairs = MemoryPairs([(image(0, i), image(1, i)) for i in range(12)])
    slipping = StreamPairing(((0, 0), (5, -1)), True, {}, {})
    got = RepairedPairs(pairs, slipping)
    # Swapped: the stream named right is the left camera's. From frame 5 on,
    # right frame i - 1; frames 4 and 5 beside the seam have none.
    for i in range(12):
        left, right = got.read(i)
        assert left[0, 0] == 10 * i + 1
        j = {4: None, 5: None}.get(i, i if i < 5 else i - 1)
        assert right[0, 0] == (0 if j is None else 10 * j), (i, right)
    assert list(slipping.right_index(12)) == [0, 1, 2, 3, -1, -1, 5, 6, 7, 8, 9, 10]
    late = RepairedPairs(pairs, StreamPairing(((0, 2),), False, {}, {}))
    assert late.read(3)[1][0, 0] == 51 and late.read(10)[1][0, 0] == 0


def test_a_camera_that_drops_a_frame_without_timestamps_is_followed(serve, analysed, tmp_path):
    # Two videos or image folders with no timestamps: the right camera lost
    # the frame at 50, so from there its frame i shows the left's i + 1.
    # Before, the pairs after it were a frame apart and the flight a mix.
    res_all, _ = analysed
    cap = _copy(serve, tmp_path)
    meta = json.loads((cap / "capture.json").read_text())
    del meta["timestamps"]
    n = meta["frame_count"]
    (cap / "right" / "000050.png").unlink()
    (cap / "left" / f"{n - 1:06d}.png").unlink()
    meta["frame_count"] = n - 1
    (cap / "capture.json").write_text(json.dumps(meta))
    out = tmp_path / "result.json"
    assert main(["analyze", str(cap), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    steps = res["right_frame_offsets"]
    assert len(steps) == 2 and steps[1]["offset"] == -1, steps
    assert abs(steps[1]["from_frame"] - 50) <= 1, steps
    said = [w for w in res["warnings"] if "fell out of step" in w]
    assert len(said) == 1 and "the right camera lost 1 frame there" in said[0], said
    for got, full in zip(res["segments"], res_all["segments"], strict=True):
        assert got["spin_rps"] == pytest.approx(full["spin_rps"], rel=0.002)
        assert got["confident"] == full["confident"]


def test_missing_frame(serve, tmp_path, capsys):
    cap = _copy(serve, tmp_path)
    (cap / "left" / "000050.png").unlink()
    _fails_cleanly(capsys, ["analyze", str(cap)], "left has 109 frames but right has 110")


def test_unreadable_frame(serve, tmp_path, capsys):
    cap = _copy(serve, tmp_path)
    (cap / "right" / "000030.png").write_bytes(b"not a png")
    _fails_cleanly(capsys, ["analyze", str(cap)], "cannot read frame 30")
    assert not (cap / "result.json").exists()


def test_rig_of_another_camera(serve, tmp_path, capsys):
    cap = _copy(serve, tmp_path)
    rig = json.loads((cap / "rig.json").read_text())
    rig["image_size"] = [1280, 720]
    (cap / "rig.json").write_text(json.dumps(rig))
    _fails_cleanly(capsys, ["analyze", str(cap)], "image_size is 1280×720")


def test_a_frame_of_another_size_mid_capture(serve, tmp_path, capsys):
    import cv2

    cap = _copy(serve, tmp_path)
    cv2.imwrite(str(cap / "right" / "000040.png"), np.zeros((270, 360, 3), np.uint8))
    _fails_cleanly(capsys, ["analyze", str(cap)],
                   "frame 40 (right) is 360×270, but rig.json image_size is 1440×1080")
    assert not (cap / "result.json").exists()


def test_a_capture_too_short_for_a_flight(tmp_path, capsys):
    cap = tmp_path / "short"
    simulate_capture(cap, SimConfig(frames=2, seed=1), workers=1)
    _fails_cleanly(capsys, ["analyze", str(cap)], "the capture has 2 frames")


@pytest.mark.parametrize("exposure", [0.0, 0.01, "1 ms", True])
def test_impossible_exposure_is_named(serve, tmp_path, capsys, exposure):
    cap = _copy(serve, tmp_path)
    meta = json.loads((cap / "capture.json").read_text())
    meta["exposure_s"] = exposure
    (cap / "capture.json").write_text(json.dumps(meta))
    _fails_cleanly(capsys, ["analyze", str(cap)], "exposure_s must be the exposure time")


def test_not_a_capture(tmp_path, capsys):
    _fails_cleanly(capsys, ["analyze", str(tmp_path)], "no capture.json")


def test_ball_never_found(tmp_path, capsys):
    cap = tmp_path / "empty"
    simulate_capture(cap, SimConfig(frames=16, seed=1), workers=1)  # before the launch
    _fails_cleanly(capsys, ["analyze", str(cap)], "the ball was found in both views in only")


def test_frames_from_memory_give_the_same_answer(serve, analysed):
    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import MemoryPairs, analyze_frames

    cap_dir, _ = serve
    res_cli, _ = analysed
    cap = open_capture(cap_dir)
    pairs = MemoryPairs([(cap.left.read(i), cap.right.read(i)) for i in range(cap.frame_count)])
    calls: list[tuple[str, int, int]] = []
    res = analyze_frames(pairs, cap.rig, cap.meta.fps,
                         progress=lambda *c: calls.append(c)).result()
    for a, b in zip(res["segments"], res_cli["segments"], strict=True):
        assert a["spin_rps"] == pytest.approx(b["spin_rps"], rel=1e-9)
    # Progress: frames detected, then the segments' spin counted as each is read.
    assert calls[0][0] == "detect" and calls[calls.index(("reconstruct", 0, 1)) - 1] == \
        ("detect", cap.frame_count, cap.frame_count), calls
    assert calls[calls.index(("reconstruct", 0, 1)) + 1:] == \
        [("spin", 0, 2), ("spin", 1, 2), ("spin", 2, 2), ("done", 1, 1)], calls


def _raw_copy(cap_dir, dest, pixel_format=None, convert=None):
    """The capture's frames as one raw .npy stream per view (FORMATS.md)."""
    from spinscope.capture import open_capture, write_raw_stream

    cap = open_capture(cap_dir)
    dest.mkdir()
    for view in ("left", "right"):
        frames = np.stack([cap.stream(view).read(i) for i in range(cap.frame_count)])
        write_raw_stream(dest / f"{view}.npy", convert(frames) if convert else frames)
    meta = json.loads((cap_dir / "capture.json").read_text())
    meta.update(left="left.npy", right="right.npy")
    if pixel_format:
        meta["pixel_format"] = pixel_format
    (dest / "capture.json").write_text(json.dumps(meta))
    shutil.copy(cap_dir / "rig.json", dest / "rig.json")
    return dest


def test_a_raw_stream_capture_gives_the_png_capture_s_answer(serve, analysed, tmp_path):
    """The same pixels, memory-mapped instead of decoded: the same result,
    bit for bit, read by a detector a worker reuses from an earlier serve."""
    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import AnalysisOptions, analyze_capture
    from spinscope.pipeline.detection import make_detector

    raw = _raw_copy(serve[0], tmp_path / "raw")
    cap = open_capture(raw, confine=[raw])
    assert type(cap.left).__name__ == "RawStream"
    detector = make_detector("learned")
    analyze_capture(open_capture(serve[0]), AnalysisOptions(), detector=detector)  # a first serve
    got = analyze_capture(cap, AnalysisOptions(), detector=detector).result()
    want = analysed[0]
    for key in ("segments", "trajectory", "markers", "bounce", "detection", "flags"):
        assert got[key] == want[key], key


@pytest.mark.parametrize("fmt", ["Mono8", "BayerRG8"])
def test_raw_streams_of_mono_and_bayer_pixels_are_read_as_colour(serve, tmp_path, fmt):
    import cv2

    from spinscope.capture import RawStream, open_capture, write_raw_stream

    src = open_capture(serve[0])
    frames = np.stack([src.left.read(i) for i in (59, 60, 61)])
    if fmt == "Mono8":
        raw = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames])
    else:  # BayerRG: R at (0,0), G at (0,1) and (1,0), B at (1,1)
        raw = np.empty(frames.shape[:3], np.uint8)
        raw[:, 0::2, 0::2] = frames[:, 0::2, 0::2, 2]
        raw[:, 0::2, 1::2] = frames[:, 0::2, 1::2, 1]
        raw[:, 1::2, 0::2] = frames[:, 1::2, 0::2, 1]
        raw[:, 1::2, 1::2] = frames[:, 1::2, 1::2, 0]
    stream = RawStream(write_raw_stream(tmp_path / "left.npy", raw), fmt)
    assert len(stream) == 3
    got, want = stream.read(1).astype(int), frames[1].astype(int)
    assert got.shape == want.shape
    if fmt == "Mono8":
        assert np.all(got[..., 0] == got[..., 2])
        assert np.abs(got[..., 1] - cv2.cvtColor(frames[1], cv2.COLOR_BGR2GRAY)).max() == 0
    else:  # demosaiced in the right pattern: the colours come back, red stays red
        assert np.median(np.abs(got - want)) <= 2
        for c in (0, 2):
            assert abs(got[..., c].mean() - want[..., c].mean()) < 3


def test_a_bad_raw_stream_is_named(serve, tmp_path, capsys):
    raw = tmp_path / "raw"
    raw.mkdir()
    meta = json.loads((serve[0] / "capture.json").read_text())
    meta.update(left="left.npy", right="right.npy")
    shutil.copy(serve[0] / "rig.json", raw / "rig.json")
    good = np.zeros((meta["frame_count"], 4, 6, 3), np.uint8)

    def attempt(left, pixel_format=None):
        np.save(raw / "right.npy", good)
        if isinstance(left, bytes):
            (raw / "left.npy").write_bytes(left)
        else:
            np.save(raw / "left.npy", left)
        m = dict(meta, **({"pixel_format": pixel_format} if pixel_format else {}))
        (raw / "capture.json").write_text(json.dumps(m))
        assert main(["analyze", str(raw)]) != 0
        return capsys.readouterr().err

    err = attempt(np.zeros((4, 3, 2), np.float32))
    assert "left.npy" in err and "float32" in err and "uint8" in err
    assert "3 channels per pixel but capture.json says pixel_format BayerRG8" in \
        attempt(good, "BayerRG8")
    assert "pixel_format must be one of" in attempt(good, "YUV422")
    assert "not a readable .npy array" in attempt(b"not an array")
    assert "left has 3 frames but right has" in attempt(good[:3])
    # the right size of frames, the wrong cameras: the analysis names the rig
    assert "rig does not belong to these cameras" in attempt(good)


def test_a_capture_of_two_video_files_is_analysed_as_its_frames_are(serve, analysed, tmp_path,
                                                                    write_videos):
    # The analysis decodes frames ahead on two threads; one cv2.VideoCapture
    # read from two threads at once aborted the process inside FFmpeg, so the
    # analysis runs in a child process that such a crash cannot take pytest down with.
    import subprocess
    import sys

    from spinscope.capture import open_capture, write_video_capture

    cap = open_capture(serve[0])
    write_videos(serve[0], tmp_path)
    video = tmp_path / "video-capture"
    write_video_capture(video, tmp_path / "left.avi", tmp_path / "right.avi", cap.rig,
                        cap.meta.fps, (None, None, None))
    out = tmp_path / "result.json"
    run = subprocess.run([sys.executable, "-m", "spinscope", "analyze", str(video), "--out",
                          str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, (run.returncode, run.stderr[-2000:])
    got = {s["phase"]: s for s in json.loads(out.read_text())["segments"]}
    for s in analysed[0]["segments"]:
        # MJPG is lossy: the same serve, read from slightly different pixels.
        assert got[s["phase"]]["spin_rps"] == pytest.approx(s["spin_rps"], rel=0.005)


def test_a_video_read_from_several_threads_gives_every_frame_once(tmp_path):
    import subprocess
    import sys

    script = f"""
import cv2, numpy as np
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from spinscope.capture import VideoStream
path = Path({str(tmp_path / "bits.avi")!r})
vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 100.0, (256, 32))
for i in range(120):  # the frame's index in 8 black or white squares
    img = np.zeros((32, 256, 3), np.uint8)
    for b in range(8):
        img[:, b * 32:(b + 1) * 32] = 255 * ((i >> b) & 1)
    vw.write(img)
vw.release()
stream = VideoStream(path)
def index(i):
    img = stream.read(i)
    return sum(int(img[:, b * 32 + 8:b * 32 + 24].mean() > 128) << b for b in range(8))
order = [*range(0, 120, 2), *range(119, 0, -2)]  # forward, then seeking back
with ThreadPoolExecutor(max_workers=4) as pool:
    got = list(pool.map(index, order))
print(sum(g != i for g, i in zip(got, order)))
# Readers a frame or two out of order (two threads decoding ahead) make it
# decode on and keep what it decoded, not seek.
stream = VideoStream(path)
order = [i ^ 1 for i in range(120)]  # 1, 0, 3, 2, ...
got = [index(i) for i in order]
print(sum(g != i for g, i in zip(got, order)), stream.seeks)
"""
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, (run.returncode, run.stderr[-2000:])
    assert run.stdout.split() == ["0", "0", "0"]


def test_a_rig_json_a_little_off_is_reported_and_allowed_for(serve, analysed, miscalibrate):
    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import CapturePairs, analyze_frames

    good, truth = analysed
    assert good["reprojection_px"]["ball_rig_offset"] < 0.3
    assert good["reprojection_px"]["ball_scatter"] < 0.3
    assert not any("rig.json looks off" in w for w in good["warnings"])
    cap = open_capture(serve[0])
    off = analyze_frames(CapturePairs(cap), miscalibrate(cap.rig), cap.meta.fps).result()
    assert any("rig.json looks off" in w for w in off["warnings"]), off["warnings"]
    assert off["reprojection_px"]["ball_rig_offset"] > 1.0
    # Not read as trigger skew (the cameras are in sync), not flagged as disagreement.
    assert abs(off["trigger_skew_ms"]) < 0.1 or not any("trigger skew" in w
                                                       for w in off["warnings"])
    pre = next(s for s in off["segments"] if s["phase"] == "pre_bounce")
    assert "high_reprojection_error" not in pre["flags"]
    t_pre = truth["segments"][0]
    assert pre["spin_rps"] == pytest.approx(t_pre["spin_rps"], rel=0.01)
    ang = math.degrees(math.acos(np.clip(np.dot(pre["axis"], t_pre["axis"]), -1, 1)))
    assert ang < 3.0


def test_single_view_markers_add_sightings(serve):
    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import AnalysisOptions, analyze_capture

    cap = open_capture(serve[0])
    # Without the silhouette fallback, which would swap in the limb markers.
    both = analyze_capture(cap, AnalysisOptions(single_view_markers=False, limb_weight=0.0))
    one = analyze_capture(cap, AnalysisOptions(limb_weight=0.0))
    # On this serve a marker is seldom seen by both cameras at once (0–4 of ~80
    # sightings, by the weights): the single-view ones are what the spin needs.
    assert len(one.sightings) > len(both.sightings) + 40


def test_missing_learned_model_is_a_clear_error(serve, tmp_path, capsys):
    cap, _ = serve
    _fails_cleanly(capsys, ["analyze", str(cap), "--detector", "yolo11", "--model-dir",
                            str(tmp_path / "nowhere")], "classes.json does not exist")


def _replayed(serve, radial_of):
    """The serve's own detections with each marker's radial set by
    ``radial_of(frame, marker)``, over blank frames: (capture, analyse(options))."""
    from dataclasses import replace

    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import analyze_capture, analyze_frames
    from spinscope.pipeline.detection import FrameDetections

    cap = open_capture(serve[0])
    base = analyze_capture(cap)

    def moved(i, d):
        return replace(d, markers=tuple(replace(m, radial=radial_of(i, m)) for m in d.markers))

    dets = FrameDetections([moved(i, d) for i, d in enumerate(base.detections.left)],
                           [moved(i, d) for i, d in enumerate(base.detections.right)])

    class Replay:
        name = "replay"

        def prepare(self, left, right):
            pass

        def detect(self, i, left, right):
            return dets.left[i], dets.right[i]

    W, H = cap.rig.image_size
    blank = np.zeros((H, W, 3), np.uint8)

    class Blank:
        def __len__(self):
            return cap.frame_count

        def read(self, i):
            return blank, blank

    def analyse(options=None):
        return analyze_frames(Blank(), cap.rig, cap.meta.fps, cap.meta.frame_times("left"),
                              options, detector=Replay())
    return analyse


def _assert_pre_bounce_right(analysis, truth):
    t_pre = truth["segments"][0]
    pre = dict(analysis.spins)["pre_bounce"]
    assert pre.omega_rad_s is not None
    rps = np.linalg.norm(pre.omega_rad_s) / (2 * math.pi)
    assert rps == pytest.approx(t_pre["spin_rps"], rel=0.01)
    axis = pre.omega_rad_s / np.linalg.norm(pre.omega_rad_s)
    assert math.degrees(math.acos(np.clip(axis @ t_pre["axis"], -1, 1))) < 3.0
    return pre


def test_markers_only_near_the_silhouette_are_used_as_a_last_resort(serve):
    """When every marker of a segment is near the ball's silhouette (weight 0
    normally), the segment is still measured from them, weakly, and says so."""
    from spinscope.pipeline.analyze import AnalysisOptions

    analyse = _replayed(serve, lambda i, m: 0.9)
    never = analyse(AnalysisOptions(limb_weight=0.0))
    assert all(sp.omega_rad_s is None and "few_markers" in sp.flags for _, sp in never.spins)
    got = analyse()
    _assert_pre_bounce_right(got, serve[1])
    assert any("gave no reading" in w and "near it" in w for w in got.warnings)
    assert np.all(got.sightings.weights <= 0.15 + 1e-9)


def test_a_segment_its_few_central_markers_cannot_read_is_read_with_the_limb(serve):
    """Markers near the axis, with the axis across the view, leave the
    silhouette in only a few frames; those few give no constant rate."""
    from spinscope.pipeline.analyze import AnalysisOptions

    # Before the bounce only: markers of even frames alone cannot tell ω from
    # ω + π·fps (its kinds swap on odd frames), so a segment read from them
    # alone is alias_ambiguous; the post-bounce segment keeps all its markers.
    bounce = serve[1]["bounce"]["frame"]
    analyse = _replayed(serve, lambda i, m: m.radial if i % 2 == 0 or i > bounce else 0.9)
    # (Without the bounce's transfer from the measured post-bounce segment.)
    few = dict(analyse(AnalysisOptions(limb_weight=0.0, bounce_check=False)).spins)["pre_bounce"]
    assert few.omega_rad_s is None and {"rate_not_found", "few_markers"} & set(few.flags)
    moved = _assert_pre_bounce_right(analyse(AnalysisOptions(limb_weight=0.0)), serve[1])
    assert moved.method == "bounce" and moved.flags == ["from_bounce"]
    got = analyse()
    assert not _assert_pre_bounce_right(got, serve[1]).flags
    assert any("gave no reading (" in w for w in got.warnings)


@pytest.mark.slow
def test_a_doubtful_reading_of_few_central_markers_gives_way_to_one_with_the_limb(tmp_path):
    # Seed 64982 of the simulated rig's default serve (8 / 2): its markers sit
    # near the axis; the 19 sightings away from the silhouette read 146 rps
    # about the flight direction, flagged. With the limb: 79.68 rps.
    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import analyze_capture
    from spinscope.sim.render import Appearance

    res = simulate_capture(tmp_path / "serve", SimConfig(
        top=8.0, bottom=2.0, frames=170, seed=64982, appearance=Appearance(exposure_s=0.001)),
        workers=2)
    got = analyze_capture(open_capture(res.capture_dir))
    assert not _assert_pre_bounce_right(got, res.truth).flags
    assert any("gave a doubtful reading" in w for w in got.warnings)


@pytest.mark.slow
def test_a_long_exposure_is_measured_from_the_smeared_images(tmp_path):
    """3 ms at ~150 rps: the markers are half-turn arcs; the spin still comes out."""
    from spinscope.sim.render import Appearance

    cfg = SimConfig(top=9, bottom=3, frames=120, seed=21, t_launch=0.02, spin_scale=1.9,
                    appearance=Appearance(exposure_s=3.0e-3))
    cap = tmp_path / "serve"
    truth = simulate_capture(cap, cfg, workers=2).truth
    out = tmp_path / "result.json"
    assert main(["analyze", str(cap), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    t_pre = truth["segments"][0]
    m_pre = next(s for s in res["segments"] if s["phase"] == "pre_bounce")
    assert t_pre["spin_rps"] > 140
    assert m_pre["method"] == "smear" and m_pre["confident"]
    assert m_pre["spin_rps"] == pytest.approx(t_pre["spin_rps"], rel=0.01)
    ang = math.degrees(math.acos(np.clip(np.dot(m_pre["axis"], t_pre["axis"]), -1, 1)))
    assert ang < 3.0


def test_a_serve_whose_contact_is_out_of_view_is_no_reason_for_doubt(serve):
    """The capture cut before the bounce: one free flight, so "no bounce found"
    is a note, not a flag; an arc that does not fly as one flight keeps it."""
    from dataclasses import replace

    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import MemoryPairs, analyze_frames

    cap_dir, truth = serve
    cap = open_capture(cap_dir)
    last = truth["bounce"]["frame"] - 3
    pairs = MemoryPairs([(cap.left.read(i), cap.right.read(i)) for i in range(last)])
    a = analyze_frames(pairs, cap.rig, cap.meta.fps, cap.meta.frame_times("left")[:last])
    assert a.bounce is None and a.single_arc_rms_m is not None and a.single_arc_rms_m < 0.005
    (seg,) = a.result()["segments"]
    assert seg["notes"] == ["bounce_not_found"] and "bounce_not_found" not in seg["flags"]
    assert seg["reading"] == ("measured" if not seg["flags"] else "doubtful")
    hidden = replace(a, single_arc_rms_m=0.06).result()["segments"][0]
    assert "bounce_not_found" in hidden["flags"] and not hidden["confident"]
    assert hidden["reading"] == "doubtful"


def test_result_segments_say_what_their_number_is(analysed):
    res, _ = analysed
    for seg in res["segments"]:
        assert seg["reading"] in ("measured", "calculated", "doubtful", "no_rotation", "none")
        assert seg["reading"] == "measured" or not seg["confident"]
        assert seg["alias_decided_by"] in ("markers", "images", "flight", "lift", None)
        assert seg["runner_up"] is None or "alias_ambiguous" in seg["flags"]
        for c in seg["candidates"]:
            assert c["ruled_out_by"] in (None, "markers", "images", "flight")
        if seg["method"] == "bounce":
            assert seg["reading"] == "calculated" and seg["uncertainty_rps"] > 0


@pytest.mark.slow
def test_a_near_zero_spin_is_told_from_its_whole_turn_alias_by_the_smear(tmp_path):
    # 2.5 rps and 228.5 rps put the markers in the same places at 226 FPS, and
    # the flight cannot tell (any lift from none up is a ball's); at 1 ms the
    # alias would smear each marker over 82°, which the images do not show.
    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import analyze_capture
    from spinscope.sim import machine

    scale = 2.5 / abs(machine.wheel_model().spin_rps(3, 3))
    res = simulate_capture(tmp_path / "serve", SimConfig(
        top=3, bottom=3, spin_scale=scale, frames=200, seed=7), workers=2)
    got = analyze_capture(open_capture(res.capture_dir))
    pre = dict(got.spins)["pre_bounce"]
    assert not pre.flags, pre.warnings
    assert pre.alias_decided_by == "smear"
    t_pre = res.truth["segments"][0]
    assert np.linalg.norm(pre.omega_rad_s) / (2 * math.pi) == pytest.approx(
        t_pre["spin_rps"], rel=0.03)


def test_the_reference_rig_adds_no_rig_check_warning(analysed):
    res, _ = analysed
    assert not [w for w in res["warnings"] if w.startswith("rig check:")], res["warnings"]


def test_a_capture_repeats_the_rig_checks_warnings(serve, tmp_path, monkeypatch):
    """With the ball-size limit above the reference rig's 14 px far-end ball, the
    result carries the rig check's advice (the same function the rig page shows)."""
    import spinscope.calibrate.check as check

    monkeypatch.setattr(check, "MIN_BALL_PX", 20.0)
    cap, _ = serve
    out = tmp_path / "result.json"
    assert main(["analyze", str(cap), "--out", str(out)]) == 0
    warns = json.loads(out.read_text())["warnings"]
    hit = [w for w in warns if w.startswith("rig check: the ball is")]
    assert len(hit) == 1 and "closer" in hit[0], warns


def test_a_slow_spin_s_plus_minus_does_not_send_it_to_the_smeared_images():
    # Clean draw 8's backspin after the bounce, 0.79 ± 0.05 rps for 0.80: asked
    # again from the smeared images because it was flagged, it became the
    # half-turn alias 113.8 rps, and then the bounce's 0.39.
    import numpy as np

    from spinscope.pipeline.analyze import _doubtful
    from spinscope.pipeline.spin import SpinResult

    slow = SpinResult(np.array([0.0, 5.0, 0.0]), 170, 1.3, flags=["rate_uncertain"])
    assert not _doubtful(slow)
    assert _doubtful(SpinResult(np.array([0.0, 5.0, 0.0]), 170, 1.3,
                                flags=["rate_uncertain", "high_marker_residual"]))
    assert not _doubtful(SpinResult(np.zeros(3), 40, 3.0, flags=["no_rotation"]))


def test_frames_after_the_ball_has_left_both_views_are_not_searched(tmp_path):
    """A recording that runs on after the ball is gone: the frames after it left
    both views are skipped, and what was searched is found exactly as a search
    of every frame finds it (every later stage is a function of the
    detections and the frames, so the answer is the same to the last digit)."""
    from spinscope.capture import open_capture
    from spinscope.pipeline.analyze import (
        AnalysisOptions,
        CapturePairs,
        _detect_all,
        analyze_capture,
    )
    from spinscope.pipeline.detection import make_detector

    cap_dir = tmp_path / "serve"
    simulate_capture(cap_dir, SimConfig(top=9, bottom=4, frames=170, seed=11, t_launch=0.02),
                     workers=2, frames_as="npy")
    cap = open_capture(cap_dir)
    det = make_detector("learned")
    cut = analyze_capture(cap, detector=det)
    res = cut.result()
    searched = res["detection"]["searched_frames"]
    full = _detect_all(CapturePairs(cap), det, AnalysisOptions().background_samples, None,
                       cap.rig.image_size)
    assert full.info["searched_frames"] == len(full) == 170
    # The ball's last frame, then a few more (8 quiet frames after the later
    # view loses it); nothing is found in what was skipped.
    last = max(i for i in range(170) if full.left[i].ball or full.right[i].ball)
    assert res["detection"]["last_frame"] <= last < searched <= last + 12 < 170
    assert cut.detections.left == full.left and cut.detections.right == full.right
    assert res["segments"][1]["confident"], res["segments"]
