"""Shared fixtures and builders for spinscope's tests."""

from __future__ import annotations

import atexit
import dataclasses
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from spinscope.rig import Camera, Rig
from spinscope.sim.scene import reference_rig

# Servers the tests start skip their workers' warm-up (each would render the
# simulated hall behind the tests that follow); tests/test_worker_warm_up.py
# runs it.
os.environ.setdefault("SPINSCOPE_WARM_UP", "off")
# Halls made by the simulator are kept for this run's processes (servers
# included), never in the user's own cache, and removed after the run.
if "SPINSCOPE_HALL_CACHE" not in os.environ:
    _HALLS = tempfile.mkdtemp(prefix="spinscope-halls-")
    os.environ["SPINSCOPE_HALL_CACHE"] = _HALLS
    atexit.register(shutil.rmtree, _HALLS, ignore_errors=True)


@pytest.fixture(autouse=True)
def _workers_start_cold(monkeypatch):
    """In-process workers skip their warm-up too (settings made with env={})."""
    from spinscope.service import worker

    monkeypatch.setattr(worker, "warm_up", lambda settings, detectors: None)


@pytest.fixture(scope="session")
def rig() -> Rig:
    """The reference rig in its default place behind the near end."""
    return reference_rig()


@pytest.fixture(scope="session")
def short_capture(tmp_path_factory):
    """A short simulated topspin serve (110 frames) and its truth, shared read-only."""
    from spinscope.sim.simulate import SimConfig, simulate_capture

    root = tmp_path_factory.mktemp("short-capture")
    res = simulate_capture(root / "serve", SimConfig(top=7, bottom=4, frames=110, seed=11,
                                                     t_launch=0.02), workers=2)
    return root / "serve", res.truth


@pytest.fixture(scope="session")
def tiny_capture(tmp_path_factory):
    """A 3-frame simulated capture (PNG): a recording to move around (uploads),
    not to measure."""
    from spinscope.sim.simulate import SimConfig, simulate_capture

    root = tmp_path_factory.mktemp("tiny-capture")
    simulate_capture(root / "serve", SimConfig(top=7, bottom=4, frames=3, seed=3), workers=1)
    return root / "serve"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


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


@pytest.fixture(scope="session")
def miscalibrate():
    """A function: the given rig as a rig.json a little off would have it."""
    return _miscalibrated


def _write_videos(capture_dir: Path, folder: Path, frames: int | None = None) -> None:
    """The capture's first ``frames`` frames (all by default) as ``folder``/left.avi
    and right.avi, MJPG at the capture's frame rate."""
    import cv2

    from spinscope.capture import open_capture

    cap = open_capture(capture_dir)
    n = cap.frame_count if frames is None else frames
    for view in ("left", "right"):
        w, h = cap.rig.image_size
        vw = cv2.VideoWriter(str(folder / f"{view}.avi"), cv2.VideoWriter_fourcc(*"MJPG"),
                             cap.meta.fps, (int(w), int(h)))
        for i in range(n):
            vw.write(cap.stream(view).read(i))
        vw.release()


@pytest.fixture(scope="session")
def write_videos():
    """A function: a capture's frames written as two MJPG videos into a folder."""
    return _write_videos


# -- real servers for the cluster tests (tests/servers.py) ---------------------------


@pytest.fixture(scope="session")
def postgres(tmp_path_factory):
    """A real PostgreSQL server for the session (Debian's, started with pg_ctl)."""
    from servers import Postgres

    pg = Postgres(tmp_path_factory.mktemp("postgres"))
    yield pg
    pg.stop()


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory):
    """A real redis-server for the session."""
    from servers import Redis

    r = Redis(tmp_path_factory.mktemp("redis"))
    yield r
    r.stop()


def on_postgres() -> bool:
    """Whether this run tests the service on PostgreSQL (``SPINSCOPE_TEST_DATABASE=
    postgresql``, as ``make test-cluster`` runs the service tests a second time)."""
    import os

    return os.environ.get("SPINSCOPE_TEST_DATABASE") == "postgresql"


@pytest.fixture(autouse=True)
def _service_on_postgres(request, monkeypatch):
    """On a PostgreSQL run, every data directory a test makes gets its own fresh
    database on the real server instead of its SQLite file: the service tests,
    unchanged, test the service on PostgreSQL (and with SPINSCOPE_TEST_TASK_ENGINE=
    dramatiq, with the task engine on a real redis)."""
    if not on_postgres():
        yield
        return
    import os

    from spinscope.service.settings import Settings

    pg = request.getfixturevalue("postgres")
    urls: dict[object, str] = {}

    def database(self):
        if self.database_url:
            return self.database_url
        key = Path(self.data).resolve()
        if key not in urls:
            urls[key] = pg.new_database()
        return urls[key]

    monkeypatch.setattr(Settings, "database", property(database))
    if os.environ.get("SPINSCOPE_TEST_TASK_ENGINE") == "dramatiq":
        # … and its jobs go through the Dramatiq task engine on a real redis.
        import redis

        broker = request.getfixturevalue("redis_server").url
        redis.Redis.from_url(broker).flushdb()  # no message left from another test
        init = Settings.__init__

        def with_engine(self, *args, **kwargs):
            init(self, *args, **kwargs)
            object.__setattr__(self, "task_engine", "dramatiq")
            object.__setattr__(self, "broker_url", broker)

        monkeypatch.setattr(Settings, "__init__", with_engine)
    yield


@pytest.fixture(scope="session")
def s3_server(tmp_path_factory):
    """An S3-compatible endpoint with a bucket (moto's standalone server)."""
    from servers import S3Server

    s = S3Server(tmp_path_factory.mktemp("s3"))
    yield s
    s.stop()
