"""Real camera SDK paths, without hardware: pylon's emulator and GenICam's simulator producer.

pypylon's two emulated cameras replay the simulator's frames from a folder under
software trigger, so the frames go through the real SDK; harvesters drives the
``viky.cti`` GenTL producer shipped in the ``genicam`` wheel (no trigger there,
so the backend must notice and say the frames were free-running).
"""

from __future__ import annotations

import itertools
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

os.environ.setdefault("PYLON_CAMEMU", "2")

from spinscope.capture import open_capture
from spinscope.service.cameras import CameraError, CaptureRequest

pylon = pytest.importorskip("pypylon.pylon")
from spinscope.service import sdk_cameras  # noqa: E402
from spinscope.service.sdk_cameras import GenicamCameraRig, PylonCameraRig, to_bgr  # noqa: E402


def test_pylon_emulator_replays_simulator_frames_under_software_trigger(short_capture, tmp_path):
    cap, _ = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    out = tmp_path / "pylon"
    req = CaptureRequest(7, 4, 0, frames=24, fps=226.0, exposure_s=1e-3, rig=rig)
    PylonCameraRig(image_dirs=(cap / "left", cap / "right")).capture(req, out)
    c = open_capture(out)
    assert c.frame_count == 24
    meta = json.loads((out / "capture.json").read_text())
    assert meta["camera"]["backend"] == "pylon" and meta["camera"]["trigger"] == "software"
    t = np.asarray(meta["timestamps"]["left"])
    assert t[0] == 0 and np.all(np.diff(t) > 0)
    for i in (0, 11, 23):
        for view in ("left", "right"):
            src = cv2.imread(str(cap / view / f"{i:06d}.png"))
            assert np.array_equal(c.stream(view).read(i), src), (view, i)


def test_pylon_reads_back_what_the_cameras_run_at(short_capture, tmp_path):
    # The emulator's frame-rate limiter stops at 5000 FPS, and its exposure
    # (ExposureTimeAbs, the node that sets its frame timing) cannot go below
    # 100 µs: capture.json keeps what the cameras run at, not what was asked,
    # and says where they differ. The emulator also has an ExposureTime node
    # that takes any value and changes nothing: read back from there, 50 µs
    # would have been reported while the camera went on exposing 10 ms.
    cap, _ = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    cams = PylonCameraRig(image_dirs=(cap / "left", cap / "right"))
    req = CaptureRequest(7, 4, 0, frames=12, fps=6000.0, exposure_s=1.23456e-4, rig=rig)
    meta = json.loads((cams.capture(req, tmp_path / "fast") / "capture.json").read_text())
    cam = meta["camera"]
    got = cam["exposure_s_read_back"]
    assert set(got) == {"left", "right"} and got["left"] == pytest.approx(req.exposure_s)
    assert cam["max_fps_read_back"]["left"] == pytest.approx(5000.0)
    assert any("at most 5000.0 FPS" in w for w in cam["warnings"]), cam["warnings"]

    req = CaptureRequest(7, 4, 0, frames=12, fps=50.0, exposure_s=5e-5, rig=rig)
    out = cams.capture(req, tmp_path / "short")
    meta = json.loads((out / "capture.json").read_text())
    cam = meta["camera"]
    got = cam["exposure_s_read_back"]
    assert got == {"left": pytest.approx(0.01), "right": pytest.approx(0.01)}, got
    assert meta["exposure_s"] == got["left"] and cam["exposure_s_requested"] == req.exposure_s
    assert open_capture(out).meta.exposure_s == got["left"]
    assert any("exposes 10.000 ms, not the 0.050 ms asked" in w for w in cam["warnings"]), \
        cam["warnings"]


def test_pylon_refuses_a_rig_of_another_size_and_no_rig(short_capture, tmp_path):
    cap, _ = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    rig["image_size"] = [5000, 5000]
    with pytest.raises(CameraError, match="5000"):
        PylonCameraRig().capture(CaptureRequest(7, 4, 0, frames=3, rig=rig), tmp_path / "a")
    with pytest.raises(CameraError, match="POST /api/rigs"):
        PylonCameraRig().capture(CaptureRequest(7, 4, 0, frames=3), tmp_path / "b")
    with pytest.raises(CameraError, match="not found"):
        PylonCameraRig(serials=("nope", "0815-0001")).capture(
            CaptureRequest(7, 4, 0, frames=3, rig=json.loads((cap / "rig.json").read_text())),
            tmp_path / "c")


def _viky_cti() -> Path:
    import genicam

    cti = Path(genicam.__file__).parent / "viky.cti"
    if not cti.is_file():
        pytest.skip("genicam wheel without viky.cti")
    return cti


def test_harvesters_records_from_the_genicam_simulator_producer(short_capture, tmp_path):
    cap, _ = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    rig["image_size"] = [400, 400]  # what the simulator producer delivers
    for k in ("left", "right"):
        rig[k]["K"][0][2], rig[k]["K"][1][2] = 200.0, 200.0
    out = tmp_path / "genicam"
    GenicamCameraRig(cti=_viky_cti()).capture(CaptureRequest(7, 4, 0, frames=8, rig=rig), out)
    c = open_capture(out)
    assert c.frame_count == 8 and c.stream("left").read(0).shape == (400, 400, 3)
    meta = json.loads((out / "capture.json").read_text())
    assert meta["camera"]["backend"] == "genicam" and meta["exposure_s"] == 1e-3
    assert meta["camera"]["trigger"].startswith("free-running")  # viky has no trigger
    # Its RGBa8 frames are kept in colour (before: their first channel only, a
    # blank grey), and it runs at its frame-rate limiter's 200 FPS (the FPS
    # asked, capped): before, the limiter stayed at the producer's 20 FPS.
    assert meta["pixel_format"] == "RGB8" and np.load(out / "left.npy").ndim == 4
    assert c.stream("left").read(0).std() > 0
    assert meta["camera"]["achieved_fps"] > 60
    rig["image_size"] = [1440, 1080]
    with pytest.raises(CameraError, match="400×400"):
        GenicamCameraRig(cti=_viky_cti()).capture(CaptureRequest(7, 4, 0, frames=2, rig=rig),
                                                 tmp_path / "bad")
    with pytest.raises(CameraError, match="does not exist"):
        GenicamCameraRig(cti=tmp_path / "none.cti").capture(
            CaptureRequest(7, 4, 0, frames=2, rig=rig), tmp_path / "x")


def test_pixel_formats_to_bgr() -> None:
    rgb = np.zeros((2, 2, 3), np.uint8)
    rgb[..., 0] = 200  # red
    assert to_bgr(rgb, "RGB8")[0, 0].tolist() == [0, 0, 200]
    assert to_bgr(np.dstack([rgb, np.full((2, 2), 255, np.uint8)]), "RGBa8")[0, 0, 2] == 200
    assert to_bgr(np.full((4, 4), 77, np.uint8), "Mono8").shape == (4, 4, 3)
    assert to_bgr(np.full((4, 4), 4000, np.uint16), "Mono12")[0, 0, 0] == 250
    bayer = np.zeros((4, 4), np.uint8)
    bayer[0::2, 0::2] = 255  # R sites of an RG pattern
    assert to_bgr(bayer, "BayerRG8")[1, 1].tolist()[2] > 100  # red comes out red


def test_pylon_acquires_into_memory_and_stores_raw_streams(short_capture, tmp_path):
    """No PNG in the acquisition path: the ring of the cameras' own pixels is
    written once as left.npy / right.npy, with its pixel format."""
    cap, _ = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    rig["image_size"] = [640, 480]
    out = tmp_path / "mono"
    cam = PylonCameraRig(test_image="Testimage1", pixel_format="Mono8")
    cam.capture(CaptureRequest(7, 4, 0, frames=40, fps=226.0, rig=rig), out)
    meta = json.loads((out / "capture.json").read_text())
    assert meta["left"] == "left.npy" and meta["pixel_format"] == "Mono8"
    assert not (out / "left").exists()
    raw = np.load(out / "left.npy")
    assert raw.shape == (40, 480, 640) and raw.dtype == np.uint8 and raw.std() > 0
    c = open_capture(out)
    assert c.frame_count == 40 and c.left.read(3).shape == (480, 640, 3)
    assert meta["camera"]["frames_dropped"] == {"left": 0, "right": 0}
    assert meta["camera"]["frames_failed"] == {"left": 0, "right": 0}
    assert meta["camera"]["trigger"] == "software"
    assert 0 <= meta["camera"]["trigger_skew_ms"]["median"] < 5
    assert cam.last_stats["copy_ms_per_frame"] > 0
    with pytest.raises(CameraError, match="no pixel format YUV422"):
        PylonCameraRig(test_image="Testimage1", pixel_format="YUV422").capture(
            CaptureRequest(7, 4, 0, frames=2, rig=rig), tmp_path / "bad")


@pytest.mark.parametrize("trigger", ["line", "strobe"])
def test_a_hardware_trigger_is_configured_and_a_missing_pulse_is_named(short_capture, tmp_path,
                                                                       trigger):
    """The emulator has the trigger lines but no cable: the cameras are set up
    the GenICam way, and the capture stops with the wiring named, not a hang."""
    from pypylon import pylon as py

    cap, _ = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    rig["image_size"] = [320, 240]
    cam = PylonCameraRig(test_image="Testimage1", pixel_format="Mono8", trigger=trigger)
    seen: dict[int, dict[str, object]] = {}
    configure = cam._configure_trigger

    def spy(c, k, fps):
        configure(c, k, fps)
        seen[k] = {n: getattr(c, n).Value for n in ("TriggerMode", "TriggerSource",
                                                    "TriggerActivation", "LineSelector",
                                                    "LineMode", "LineSource")}
        seen[k]["rate"] = c.AcquisitionFrameRateAbs.Value

    cam._configure_trigger = spy
    want = "no pulse reached Line1" if trigger == "line" else "cable from the left camera's Line2"
    with pytest.raises(CameraError, match=want):
        cam.capture(CaptureRequest(7, 4, 0, frames=5, fps=226.0, rig=rig), tmp_path / "hw")
    assert seen[1]["TriggerMode"] == "On" and seen[1]["TriggerSource"] == "Line1"
    assert seen[1]["TriggerActivation"] == "RisingEdge" and seen[1]["LineMode"] == "Input"
    if trigger == "strobe":
        assert seen[0]["TriggerMode"] == "Off" and seen[0]["LineSelector"] == "Line2"
        assert seen[0]["LineMode"] == "Output" and seen[0]["LineSource"] == "ExposureActive"
        assert seen[0]["rate"] == pytest.approx(226.0)
    else:
        assert seen[0] == {**seen[1], "rate": seen[0]["rate"]}
    assert not (tmp_path / "hw" / "capture.json").exists()  # nothing half-written
    with pytest.raises(CameraError, match="camera_trigger must be one of"):
        PylonCameraRig(trigger="sometimes")
    assert py is not None


def test_a_recording_too_big_for_memory_is_refused_before_it_starts(monkeypatch) -> None:

    monkeypatch.setattr(sdk_cameras, "available_memory", lambda: 2 * 10**9)
    with pytest.raises(CameraError, match=r"need 9\.3 GB of memory .* 2\.0 GB are free"):
        sdk_cameras.FrameRing("left", 1000, (1440, 1080), "BGR8Packed")
    ring = sdk_cameras.FrameRing("left", 100, (1440, 1080), "BayerRG8")  # 0.3 GB: fine
    assert ring.frames.shape == (100, 1080, 1440) and ring.pixel_format == "BayerRG8"
    assert sdk_cameras.raw_format("Mono12") == "Mono8" and sdk_cameras.raw_format(
        "BGRA8Packed") == "BGR8"


def test_pylon_runs_on_for_live_mode_until_stopped(short_capture, tmp_path) -> None:
    import threading

    cap, _ = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    rig["image_size"] = [320, 240]
    stop = threading.Event()
    cam = PylonCameraRig(test_image="Testimage1", pixel_format="Mono8")
    stream = cam.live(CaptureRequest(7, 4, 0, fps=100.0, rig=rig), stop, tmp_path)
    got = []
    for t, left, right in stream.frames:
        got.append((t, left.shape, right.shape, left.dtype))
        if len(got) == 12:
            stop.set()
    assert len(got) == 12 and stream.pixel_format == "Mono8" and stream.rig == rig
    assert all(g[1] == g[2] == (240, 320) and g[3] == np.uint8 for g in got)
    ts = [g[0] for g in got]
    assert all(b > a for a, b in itertools.pairwise(ts))
    assert 0.05 < ts[-1] - ts[0] < 2.0  # paced at ~100 FPS by the host


class _SlowCamera:
    """A camera whose frames are never retrieved in this test: it is always
    ready for the next trigger and counts the ones it gets."""

    def __init__(self, fail_at: int | None = None) -> None:
        self.fired: list[float] = []
        self.fail_at = fail_at

    def WaitForFrameTriggerReady(self, timeout_ms, handling) -> bool:
        return True

    def ExecuteSoftwareTrigger(self) -> None:
        if self.fail_at is not None and len(self.fired) == self.fail_at:
            raise RuntimeError("trigger overrun")
        self.fired.append(time.perf_counter())


def test_software_triggers_are_paced_and_do_not_wait_for_the_frames() -> None:
    # Triggering and retrieving in turn made each frame wait for the last one
    # to arrive (195-217 FPS of 226 at 1440×1080 on the emulator). The
    # trigger thread fires every pair on time with nothing retrieved at all,
    # records each time before firing, and never fires early.
    from spinscope.service.sdk_cameras import _SoftwareTrigger

    cams = [_SlowCamera(), _SlowCamera()]
    skew: list[float] = []
    trig = _SoftwareTrigger.pylon(cams, pylon, 200.0, 20, skew, time.perf_counter())
    trig.start()
    trig.join(timeout=5.0)
    assert not trig.is_alive() and trig.error is None
    assert len(cams[0].fired) == len(cams[1].fired) == len(trig.times) == len(skew) == 20
    since = np.asarray(cams[0].fired) - trig.t_start
    assert np.all(since >= np.arange(20) / 200.0 - 1e-4)  # never before its time
    assert since[-1] < 19 / 200.0 + 0.5  # and all of them, nothing waited for

    bad = [_SlowCamera(fail_at=3), _SlowCamera()]
    trig = _SoftwareTrigger.pylon(bad, pylon, 200.0, 20, [], time.perf_counter())
    trig.start()
    trig.join(timeout=5.0)
    assert isinstance(trig.error, RuntimeError) and len(trig.times) == 4
    assert len(bad[0].fired) == 3  # the retrieving thread raises it (see _grab)


@pytest.mark.parametrize("min_gap_s", [0.0, 0.018])
def test_a_late_trigger_thread_does_not_fire_two_triggers_back_to_back(min_gap_s) -> None:
    """A GenICam camera cannot say when it is ready: a trigger thread held up
    for 100 ms fired the late triggers back to back, and a camera still
    reading out ignores such a trigger (no frame, and no gap in its frame
    numbers: every later pair one trigger apart). With the camera's shortest
    period as the least gap the triggers come late but apart, and catch up."""
    from spinscope.service.sdk_cameras import _SoftwareTrigger

    fired: list[float] = []

    def fire() -> None:
        fired.append(time.perf_counter())
        if len(fired) == 4:
            time.sleep(0.1)  # the host held the thread up

    trig = _SoftwareTrigger(fire, None, 50.0, 20, [], time.perf_counter(), min_gap_s=min_gap_s)
    trig.start()
    trig.join(timeout=10.0)
    assert not trig.is_alive() and trig.error is None and len(fired) == 20
    gaps = np.diff(fired)
    if min_gap_s:
        # (6 ms allowed for the host between the trigger's clock and the fake's)
        assert gaps[4:].min() > min_gap_s - 0.006, gaps
    else:  # before: the two triggers the stall held back went at once
        assert gaps[4:].min() < 0.006, gaps


# -- frame numbers: drops, a wrapping counter, incomplete transfers -----------
# What the SDKs number frames with, scripted: no camera needed.


def _scripted(numbers: dict[str, list[int]]):
    its = {v: iter(ns) for v, ns in numbers.items()}
    released: list[tuple[str, int]] = []

    def fetch(view: str):
        n = next(its[view])
        return n, (view, n)

    return fetch, released.append, released


@pytest.mark.parametrize("left, right, pairs, dropped, unpaired, let_go", [
    # A USB3 camera's block ID counts from 0: a frame lost right after frame
    # 0 is a drop like any other (the count began at 1 and missed it).
    ([0, 2, 3], [0, 1, 2, 3], [0, 2, 3], {"left": 1, "right": 0}, {"left": 0, "right": 1},
     [("right", 1)]),
    # A GigE camera's 16-bit block ID runs to 65535 and starts again at 1; the
    # right camera lost 65535. Before, its 1 read as 65533 triggers behind.
    ([65534, 65535, 1, 2], [65534, 1, 2], [65534, 65536, 65537], {"left": 0, "right": 1},
     {"left": 1, "right": 0}, [("left", 65535)]),
])
def test_frames_pair_by_number_across_drops_and_a_counter_that_wraps(
        left, right, pairs, dropped, unpaired, let_go) -> None:
    rig = PylonCameraRig()
    grab = sdk_cameras._Grab()
    fetch, release, released = _scripted({"left": left, "right": right})
    got = [rig._pair(fetch, release, grab) for _ in pairs]
    assert [(p["left"][0], p["right"][0]) for p in got] == [(n, n) for n in pairs]
    assert grab.dropped == dropped and grab.unpaired == unpaired
    assert released == let_go


class _Result:
    """A pylon grab result: complete or not, with its block ID and the
    host's image number."""

    def __init__(self, ok: bool = True, block: int = 0, image: int = 1) -> None:
        self.ok, self.BlockID, self.ImageNumber, self.released = ok, block, image, False

    def IsValid(self) -> bool:
        return True

    def GrabSucceeded(self) -> bool:
        return self.ok

    def GetErrorDescription(self) -> str:
        return "The buffer was incompletely grabbed."

    def Release(self) -> None:
        self.released = True


def test_a_frame_that_arrives_incomplete_is_a_dropped_frame_not_a_lost_recording() -> None:
    """Before, one incomplete transfer stopped the recording and lost the serve."""
    grab = sdk_cameras._Grab()
    bad, good = _Result(False, 5), _Result(True, 6)
    results = iter([bad, good])
    none = lambda: CameraError("no frame")  # noqa: E731
    res = sdk_cameras._pylon_retrieve(lambda: next(results), "left", 5, grab, none)
    assert res is good and bad.released and grab.failed == {"left": 1, "right": 0}
    # Many in a row is a link that cannot carry the frames: stopped, saying so.
    with pytest.raises(CameraError, match="9 right frames in a row arrived incomplete.*cable"):
        sdk_cameras._pylon_retrieve(lambda: _Result(False), "right", 7, grab, none)
    assert grab.failed["right"] == 9
    with pytest.raises(CameraError, match="no frame"):
        sdk_cameras._pylon_retrieve(lambda: None, "left", 8, grab, none)


def test_pylon_numbers_frames_by_the_camera_s_block_id() -> None:
    """pylon's ImageNumber counts what the host retrieved and never has a gap;
    the block ID counts what the camera sent, so a lost frame shows."""
    numbering: dict[str, str] = {}
    usb = [_Result(block=b, image=k + 1) for k, b in enumerate([0, 1, 3])]
    assert [sdk_cameras._pylon_number(r, False, numbering, "left") for r in usb] == [0, 1, 3]
    # a GigE camera without block IDs (always 0): the host's count
    gige = [_Result(block=0, image=k) for k in (1, 2, 3)]
    assert [sdk_cameras._pylon_number(r, True, numbering, "right") for r in gige] == [1, 2, 3]
    assert sdk_cameras._pylon_number(_Result(block=2**64 - 1), False, {}, "left") is None


# -- the GenICam backend's triggers, on fake harvesters cameras ---------------
# The simulator producer has no trigger, so how the backend sets a camera up
# and paces it is checked on fakes that keep harvesters' shapes: a node map of
# nodes with ``.value``/``.max``/``.execute()``, and buffers from ``try_fetch``.


class _Node:
    def __init__(self, value=None, maximum=None, on_execute=None) -> None:
        self.value, self.max, self._on_execute = value, maximum, on_execute

    def execute(self) -> None:
        assert self._on_execute is not None
        self._on_execute()


class _FakeGenicam:
    """One GenICam camera: 64×48 Mono8; under software trigger a frame per
    TriggerSoftware; free-running without a trigger; no frame on a line that
    gets no pulse. ``skip`` frame ids are never delivered (dropped)."""

    def __init__(self, triggerable: bool = True, skip: tuple[int, ...] = (),
                 incomplete: tuple[int, ...] = ()) -> None:
        import queue

        nodes = {"Width": _Node(64), "Height": _Node(48), "PixelFormat": _Node("Mono8"),
                 "ExposureTime": _Node(5000.0), "AcquisitionFrameRateEnable": _Node(False),
                 "AcquisitionFrameRate": _Node(30.0, 1000.0),
                 "ResultingFrameRate": _Node(900.0)}
        if triggerable:
            nodes.update({k: _Node() for k in ("TriggerSelector", "TriggerMode",
                                               "TriggerSource", "TriggerActivation",
                                               "LineSelector", "LineMode", "LineSource")})
            nodes["TriggerSoftware"] = _Node(on_execute=self._exposed)
        self.remote_device = type("Dev", (), {})()
        self.remote_device.node_map = type("NodeMap", (), nodes)()
        self.nodes = nodes
        self.num_buffers = 3
        self.fired: list[float] = []
        self.started_at: float | None = None
        self.skip, self.incomplete = skip, incomplete
        self.callbacks: dict = {}
        self._queue: queue.Queue = queue.Queue()
        self._next_id = 1
        self.queued: list[int] = []  # buffers handed back to the producer

    def _exposed(self) -> None:
        self.fired.append(time.perf_counter())
        fid = self._next_id
        self._next_id += 1
        if fid not in self.skip:
            self._queue.put(fid)

    def add_callback(self, event, callback) -> None:
        self.callbacks[event] = callback

    def start(self) -> None:
        self.started_at = time.perf_counter()

    def stop(self) -> None: ...

    def destroy(self) -> None: ...

    def try_fetch(self, timeout: float):
        import queue

        mode = self.nodes.get("TriggerMode")
        if mode is None or mode.value == "Off":  # free-running
            time.sleep(1.0 / self.nodes["AcquisitionFrameRate"].value)
            self._exposed()
        try:
            fid = self._queue.get(timeout=min(timeout, 0.05))
        except queue.Empty:
            return None
        if fid in self.incomplete:  # as harvesters does: queued back, an event, None
            from harvesters.core import ImageAcquirer

            callback = self.callbacks.get(ImageAcquirer.Events.INCOMPLETE_BUFFER)
            if callback is not None:
                callback.emit(context=self)
            return None
        comp = type("Comp", (), {"data": np.full(64 * 48, fid % 256, np.uint8), "width": 64,
                                 "height": 48, "num_components_per_pixel": 1})()
        buf = type("Buf", (), {})()
        buf.module = type("Mod", (), {"frame_id": fid})()
        buf.payload = type("Payload", (), {"components": [comp]})()
        buf.timestamp, buf.timestamp_frequency = 0, 1_000_000_000
        buf.queue = lambda: self.queued.append(fid)
        return buf


def _fake_genicam_rig(monkeypatch, cams, **kw):
    rig = GenicamCameraRig(**kw)
    reset = []
    monkeypatch.setattr(rig, "_open", lambda: (type("H", (), {"reset": lambda s: reset.append(
        1)})(), cams))
    return rig, reset


def _small_rig(short_capture, size=(64, 48)):
    cap, _ = short_capture
    rig = json.loads((cap / "rig.json").read_text())
    rig["image_size"] = list(size)
    return rig


def test_genicam_software_trigger_is_paced_counts_drops_and_reports_skew(
        short_capture, tmp_path, monkeypatch) -> None:
    """Before: the GenICam backend triggered and fetched in turn, never set
    the frame-rate limiter (GenICam's simulator producer then ran at its
    default 20 FPS of 226 asked), and kept no skew or drops."""
    cams = [_FakeGenicam(), _FakeGenicam(skip=(5,))]
    rig, reset = _fake_genicam_rig(monkeypatch, cams)
    monkeypatch.setattr(sdk_cameras._SoftwareTrigger, "time_of",
                        lambda self, i: 1000.0 + 0.002 * i)
    req = CaptureRequest(7, 4, 0, frames=30, fps=500.0, exposure_s=1e-3,
                         rig=_small_rig(short_capture))
    out = rig.capture(req, tmp_path / "gc")
    meta = json.loads((out / "capture.json").read_text())
    cam = meta["camera"]
    assert cam["backend"] == "genicam" and cam["trigger"] == "software"
    assert cam["frames_dropped"] == {"left": 0, "right": 1}
    assert 0 <= cam["trigger_skew_ms"]["median"] < 5
    assert cam["exposure_s_read_back"] == {"left": 1e-3, "right": 1e-3}
    for c in cams:
        n = c.nodes
        assert n["TriggerMode"].value == "On" and n["TriggerSource"].value == "Software"
        assert n["TriggerSelector"].value == "FrameStart"
        assert n["AcquisitionFrameRate"].value == pytest.approx(525.0)  # above the FPS
        assert n["AcquisitionFrameRateEnable"].value is True and c.num_buffers == 32
    # paced from the host clock at the FPS asked, both cameras per pair
    fired = np.asarray(cams[0].fired)
    assert float(np.median(np.diff(fired))) == pytest.approx(1 / 500.0, rel=0.5)
    assert len(cams[1].fired) >= 31  # the lost frame was made up by a later trigger
    # The right camera lost frame 5: the left's frame 5 has no partner and
    # is let go, so every pair is one trigger, and the recording reads back
    # in step (before, each later pair was two instants one trigger apart).
    assert cam["frames_unpaired"] == {"left": 1, "right": 0}
    t = meta["timestamps"]
    assert t["left"] == t["right"] and len(t["left"]) == 30
    for view in ("left", "right"):
        raw = np.load(out / f"{view}.npy")
        assert raw[:, 0, 0].tolist() == [1, 2, 3, 4, *range(6, 32)], view
    # each frame is stamped with its own trigger's time (found by frame
    # number), so the pair after the lost frame is two triggers on; the
    # triggers' times are pinned so that no scheduling delay can blur that
    gaps = np.round(np.diff(t["left"]) / 0.002, 6).tolist()
    assert gaps == [1.0, 1.0, 1.0, 2.0, *[1.0] * 25]
    assert open_capture(out).frame_count == 30
    assert 5 in cams[0].queued and sorted(cams[1].queued)[:4] == [1, 2, 3, 4]
    assert reset == [1]


def test_a_genicam_frame_that_arrives_incomplete_is_a_dropped_frame(short_capture, tmp_path,
                                                                     monkeypatch) -> None:
    """harvesters lets an incomplete buffer go and its try_fetch returns None,
    as when no frame comes. Before, that stopped the recording with "no right
    frame 4 within 2 s after its software trigger" and the serve was lost."""
    cams = [_FakeGenicam(), _FakeGenicam(incomplete=(5,))]
    rig, _ = _fake_genicam_rig(monkeypatch, cams)
    req = CaptureRequest(7, 4, 0, frames=20, fps=500.0, exposure_s=1e-3,
                         rig=_small_rig(short_capture))
    meta = json.loads((rig.capture(req, tmp_path / "gc") / "capture.json").read_text())
    cam = meta["camera"]
    assert cam["frames_failed"] == {"left": 0, "right": 1}
    assert cam["frames_dropped"] == {"left": 0, "right": 1}  # its number is missing too
    assert cam["frames_unpaired"] == {"left": 1, "right": 0}
    raw = np.load(tmp_path / "gc" / "right.npy")
    assert raw[:, 0, 0].tolist() == [1, 2, 3, 4, *range(6, 22)]
    # A link that loses every frame: stopped, saying what to check.
    cams = [_FakeGenicam(), _FakeGenicam(incomplete=tuple(range(3, 100)))]
    rig, _ = _fake_genicam_rig(monkeypatch, cams)
    with pytest.raises(CameraError, match="9 right frames in a row arrived incomplete.*cable"):
        rig.capture(req, tmp_path / "bad")
    assert not (tmp_path / "bad" / "capture.json").exists()


@pytest.mark.parametrize("trigger", ["line", "strobe"])
def test_genicam_hardware_trigger_is_configured_and_a_missing_pulse_is_named(
        short_capture, tmp_path, monkeypatch, trigger) -> None:
    cams = [_FakeGenicam(), _FakeGenicam()]
    started: list[int] = []
    for k, c in enumerate(cams):
        c.start = lambda k=k: started.append(k)
    rig, reset = _fake_genicam_rig(monkeypatch, cams, trigger=trigger)
    req = CaptureRequest(7, 4, 0, frames=5, fps=226.0, rig=_small_rig(short_capture))
    monkeypatch.setattr(time, "perf_counter", time.perf_counter)
    want = "no pulse reached Line1" if trigger == "line" else "cable from the left camera's Line2"
    t0 = time.perf_counter()
    with pytest.raises(CameraError, match=want):
        # The strobe's leader free-runs (it delivers), the follower gets no pulse.
        rig.capture(req, tmp_path / "hw")
    assert time.perf_counter() - t0 < 10
    follower = cams[1].nodes
    assert follower["TriggerMode"].value == "On" and follower["TriggerSource"].value == "Line1"
    assert follower["TriggerActivation"].value == "RisingEdge"
    assert follower["LineSelector"].value == "Line1" and follower["LineMode"].value == "Input"
    if trigger == "strobe":
        lead = cams[0].nodes
        assert lead["TriggerMode"].value == "Off" and lead["LineSelector"].value == "Line2"
        assert lead["LineMode"].value == "Output" and lead["LineSource"].value == "ExposureActive"
        assert lead["AcquisitionFrameRate"].value == pytest.approx(226.0)
        assert started == [1, 0]  # the follower listens before the leader runs
    else:
        assert started == [0, 1]
    assert not (tmp_path / "hw" / "capture.json").exists() and reset == [1]


def test_genicam_runs_on_for_live_mode_until_stopped(short_capture, tmp_path,
                                                     monkeypatch) -> None:
    import threading

    cams = [_FakeGenicam(), _FakeGenicam()]
    rig, _ = _fake_genicam_rig(monkeypatch, cams)
    stop = threading.Event()
    stream = rig.live(CaptureRequest(7, 4, 0, fps=200.0, rig=_small_rig(short_capture)),
                      stop, tmp_path)
    got = []
    for t, left, right in stream.frames:
        got.append((t, left.shape, int(left[0, 0]), int(right[0, 0])))
        if len(got) == 10:
            stop.set()
    assert len(got) == 10 and stream.pixel_format == "Mono8"
    assert [g[2] for g in got] == [g[3] for g in got] == list(range(1, 11))
    ts = [g[0] for g in got]
    assert all(b > a for a, b in itertools.pairwise(ts)) and ts[-1] - ts[0] < 2.0


def test_genicam_camera_without_software_trigger_free_runs_not_left_waiting(
        short_capture, tmp_path, monkeypatch) -> None:
    # A camera with trigger nodes but no TriggerSoftware, left in TriggerMode
    # On by an earlier set-up, would wait for a trigger that never comes.
    cams = [_FakeGenicam(), _FakeGenicam()]
    for c in cams:
        delattr(type(c.remote_device.node_map), "TriggerSoftware")
        c.nodes["TriggerMode"].value = "On"
    rig, _ = _fake_genicam_rig(monkeypatch, cams)
    req = CaptureRequest(7, 4, 0, frames=6, fps=200.0, rig=_small_rig(short_capture))
    meta = json.loads((rig.capture(req, tmp_path / "free") / "capture.json").read_text())
    assert meta["camera"]["trigger"].startswith("free-running") and meta["frame_count"] == 6
    assert all(c.nodes["TriggerMode"].value == "Off" for c in cams)
    assert all(c.nodes["AcquisitionFrameRate"].value == pytest.approx(200.0) for c in cams)
