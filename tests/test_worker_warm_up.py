"""A worker readies its detector and the simulated rig's hall as it starts."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from spinscope.service import worker as worker_mod
from spinscope.service.settings import SettingsError, load_settings
from spinscope.service.worker import warm_up as REAL_WARM_UP
from spinscope.sim import simulate as sim
from spinscope.sim.render import Appearance, Background


def _settings(tmp_path, **extra):
    return load_settings({"data": tmp_path / "data", "admin_password": "coach-pass-1",
                          "detector": "classical", **extra}, env={})


def test_the_warm_up_leaves_the_first_serve_nothing_to_make(tmp_path, monkeypatch) -> None:
    # After the warm-up the worker's detector is made, and a serve of the
    # reference hall (any exposure) finds both cameras' halls made: it
    # renders none.
    detectors = worker_mod.Detectors()
    REAL_WARM_UP(_settings(tmp_path), detectors)
    assert len(detectors._made) == 1
    made = []
    real = sim._render_background
    monkeypatch.setattr(sim, "_render_background", lambda *a: made.append(a) or real(*a))
    rig = sim.true_rig(sim.SimConfig())
    for view in ("left", "right"):
        bg = sim._background(rig, view, Appearance(exposure_s=0.5e-3))
        assert bg.radiance.shape == (1080, 1440, 3)
    assert not made


def test_the_warm_up_compiles_the_code_an_analysis_runs(tmp_path) -> None:
    # The flight integrator, the smoother's motion model and the rate vote are
    # compiled for the very argument types the analysis passes them: calling
    # them as it does adds no second compiled version (which would be compiled
    # during the first serve, ~8 s on a new install).
    from spinscope.pipeline import flight, trajectory
    from spinscope.pipeline.flight import FlightModel
    from spinscope.pipeline.spin import rate

    REAL_WARM_UP(_settings(tmp_path), worker_mod.Detectors())
    kernels = (flight._rk4_compiled, trajectory._fx_compiled, rate._vote_scores)
    before = [list(k.signatures) for k in kernels]
    assert all(len(b) >= 1 for b in before), before
    flight.propagate(np.zeros(3), np.array([-5.0, 0.0, 1.0]), np.zeros(3),
                     np.linspace(0, 0.01, 4), 0.1, 0.001, 9.81)
    trajectory._fx(np.arange(9.0), 1 / 226, FlightModel())
    rate._vote(np.array([0.1, 0.2, 0.4]), np.array([1.0, 2.0, 4.0]) / 226, 1400.0, 0.2, 8)
    assert [list(k.signatures) for k in kernels] == before


def test_two_threads_asking_for_one_hall_get_it_made_once(rig, monkeypatch) -> None:
    # The warm-up and a serve that comes meanwhile: the second waits for the
    # first's hall instead of making it again.
    made = []

    def slow(rig_, view, appearance):
        made.append(view)
        time.sleep(0.3)
        return Background(np.zeros((2, 2, 3), np.float32), np.zeros((2, 2), np.float32))

    monkeypatch.setattr(sim, "_render_background", slow)
    monkeypatch.setattr(sim, "_BG_CACHE", {})
    monkeypatch.setenv("SPINSCOPE_HALL_CACHE", "off")
    got = []
    look = Appearance(light_spot=0.123)
    threads = [threading.Thread(target=lambda: got.append(sim._background(rig, "left", look)))
               for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert made == ["left"] and len(got) == 3 and got[0] is got[1] is got[2]


def test_a_worker_warms_up_in_its_own_thread_unless_told_not_to(tmp_path, monkeypatch) -> None:
    seen = []
    monkeypatch.setattr(worker_mod, "warm_up",
                        lambda s, d: seen.append(threading.current_thread().name))
    stop = threading.Event()
    stop.set()  # the worker stops at once: only its start is looked at
    worker_mod.worker_main(_settings(tmp_path), stop=stop)
    for _ in range(100):
        if seen:
            break
        time.sleep(0.02)
    assert seen == ["warm-up"]
    worker_mod.worker_main(_settings(tmp_path, warm_up="off"), stop=stop)
    time.sleep(0.1)
    assert seen == ["warm-up"]


def test_a_failed_warm_up_is_logged_and_the_worker_goes_on(tmp_path, monkeypatch,
                                                           caplog) -> None:
    def broken(settings):
        raise worker_mod.CameraError("no cameras on the bus")

    monkeypatch.setattr(worker_mod, "make_camera_rig", broken)
    with caplog.at_level("WARNING", logger="spinscope.worker"):
        REAL_WARM_UP(_settings(tmp_path), worker_mod.Detectors())
    assert "warm-up failed (no cameras on the bus)" in caplog.text


@pytest.mark.parametrize(("word", "want"), [("on", True), ("OFF", False), ("0", False),
                                            ("yes", True)])
def test_the_warm_up_setting_reads_on_and_off(tmp_path, word, want) -> None:
    assert _settings(tmp_path, warm_up=word).warm_up is want
    assert load_settings({"data": tmp_path}, env={"SPINSCOPE_WARM_UP": word}).warm_up is want


def test_a_bad_warm_up_setting_says_what_to_write(tmp_path) -> None:
    with pytest.raises(SettingsError, match="warm_up.*use on or off"):
        _settings(tmp_path, warm_up="sometimes")
