"""Analysis workers: separate processes that take jobs from the queue.

A job of kind ``capture`` records the serve with the configured camera rig
and then analyses it; ``analyze`` analyses a capture folder already on disk.
While it runs, a heartbeat thread renews the job's lease and the pipeline's
progress (stage, frames done) is written to the job row, where the API's
event stream reads it. The result, the serve's status and the job's
completion are written in one transaction, and only while this worker still
holds the lease, so a job taken over after a timeout never stores two
results. Errors in the recording (bad capture, ball never found, wrong rig)
fail the job at once with the pipeline's message; anything unexpected is
retried up to ``max_attempts``. The recording is never deleted on failure.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import signal
import socket
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from spinscope.capture import CaptureError, open_capture
from spinscope.detect.onnx_models import ModelError
from spinscope.pipeline.analyze import (
    AnalysisError,
    AnalysisOptions,
    FramePairs,
    analyze_capture,
    analyze_frames,
    compile_kernels,
)
from spinscope.pipeline.detection import make_detector
from spinscope.rig import RigError, rig_to_dict

from . import storage, store
from .cameras import CameraError, CaptureRequest, make_camera_rig
from .db import OperationalError, connect, migrate, now, passing_trouble, transaction
from .jobs import Job, LeaseLost, SQLiteJobQueue
from .settings import Settings

log = logging.getLogger("spinscope.worker")
PERMANENT = (CaptureError, AnalysisError, RigError, ModelError, CameraError, ValueError)


class _Heartbeat(threading.Thread):
    """Renews the lease and publishes the latest progress every second."""

    def __init__(self, db_path: Path | str, queue: SQLiteJobQueue, job: Job, worker: str):
        super().__init__(daemon=True)
        self.db_path = db_path
        self.queue, self.job, self.worker = queue, job, worker
        self.state = ("starting", 0, 0)
        self.stop = threading.Event()
        self.lost = False

    def run(self) -> None:
        conn = connect(self.db_path)
        q = SQLiteJobQueue(conn, self.queue.lease_s, self.queue.max_attempts)
        interval = min(1.0, self.queue.lease_s / 4)
        while not self.stop.wait(interval):
            try:
                q.progress(self.job.id, self.worker, *self.state)
            except LeaseLost:
                self.lost = True
                return
            except Exception:  # a busy database: try again next beat
                log.exception("heartbeat")
        conn.close()


class Detectors:
    """A worker's detectors, built once and reused from serve to serve: loading
    the learned detector's two networks costs ~0.3 s, paid once per worker,
    not per serve (``prepare`` starts each serve afresh)."""

    def __init__(self) -> None:
        self._made: dict[tuple[str, str], Any] = {}
        self._lock = threading.Lock()  # the warm-up's thread and the jobs' ask at once

    def get(self, settings: Settings) -> Any:
        key = (settings.detector, str(settings.model_dir or ""))
        with self._lock:
            if key not in self._made:
                opts = {"model_dir": settings.model_dir} if settings.model_dir else {}
                self._made[key] = make_detector(settings.detector, **opts)
            return self._made[key]


def warm_up(settings: Settings, detectors: Detectors) -> None:
    """What a worker's first serve would otherwise wait for, done as the
    worker starts: its detector loaded, the camera rig readied (the
    simulated rig renders the hall and compiles its renderer: ~10 s of a
    first serve) and the analysis's compiled code made (~8 s on a new
    install, whose numba cache is empty; loaded from it after). A serve that
    comes meanwhile waits only for what is still being made. Failures are
    logged, not raised: the serve would meet them and report them."""
    t = time.perf_counter()
    try:
        detectors.get(settings)
        ready = getattr(make_camera_rig(settings), "prepare", None)
        if ready is not None:
            ready()
        compile_kernels()
    except Exception as exc:  # a warm-up must not take the worker down
        log.warning("warm-up failed (%s); the first serve will try again", exc)
        return
    log.info("warmed up in %.1f s", time.perf_counter() - t)  # the logger names the worker


def _start_warm_up(settings: Settings, detectors: Detectors) -> None:
    if settings.warm_up:
        threading.Thread(target=warm_up, args=(settings, detectors), name="warm-up",
                         daemon=True).start()


def process(job: Job, settings: Settings, queue: SQLiteJobQueue, worker: str,
            detectors: Detectors | None = None, frames: FramePairs | None = None) -> None:
    """Record (a ``capture`` job) and measure one serve; ``frames``: the
    serve's frames already in memory (a live session's cut), read instead of
    its capture folder's."""
    conn = queue.conn
    serve = store.get(conn, "serves", job.serve_id, "serve")
    beat = _Heartbeat(settings.database, queue, job, worker)
    beat.start()

    def progress(stage: str, done: int, total: int) -> None:
        beat.state = (stage, done, total)

    recordings = storage.recordings(settings)
    capture_dir = recordings.local(serve["capture_dir"])
    took: dict[str, float] = {}  # seconds per stage, for the log
    t = time.perf_counter()
    try:
        if recordings.remote:  # the recording from the store (an upload may still be arriving)
            try:
                recordings.ensure_local(capture_dir, wait_s=0 if job.kind == "capture" else 60)
            except storage.StorageError:
                if job.kind != "capture":
                    raise
        if job.kind == "capture" and not _complete_capture(capture_dir):
            # A retry after a crash mid-recording starts the recording again.
            if capture_dir.exists():
                shutil.rmtree(capture_dir)
            store.update(conn, "serves", serve["id"], {"status": "capturing", "updated_at": now()})
            req = CaptureRequest(**job.payload["request"])
            make_camera_rig(settings).capture(req, capture_dir, progress)
            recordings.publish(capture_dir)  # safe in the store before it is measured
            took["recorded"] = time.perf_counter() - t
            t = time.perf_counter()
        store.update(conn, "serves", serve["id"], {"status": "analyzing", "updated_at": now(),
                                                   "disk_bytes": storage.disk_bytes(capture_dir)})
        options = AnalysisOptions(detector=settings.detector)
        detector = (detectors or Detectors()).get(settings)
        cap = open_capture(capture_dir, confine=[capture_dir])
        analysis_rig = cap.rig
        if frames is not None and len(frames) == cap.frame_count:
            analysis = analyze_frames(frames, cap.rig, cap.meta.fps, cap.meta.frame_times("left"),
                                      options, detector, progress,
                                      exposure_s=cap.meta.exposure_s)
        else:
            analysis = analyze_capture(cap, options, detector=detector, progress=progress)
        result = analysis.result()
        took["measured"] = time.perf_counter() - t
        t = time.perf_counter()
        result_path = capture_dir / "result.json"
        tmp = result_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result, indent=1) + "\n")
        tmp.replace(result_path)
        recordings.publish(capture_dir)  # result.json in the store before the result is told
        beat.stop.set()
        beat.join()
        if beat.lost:
            raise LeaseLost(f"job {job.id} was taken over while analysing")
        # The serve keeps the rig it was measured with, as a stored rig version.
        rig_row = store.add_rig(conn, _rig_name(conn, serve), rig_to_dict(analysis_rig))
        with transaction(conn):
            queue.complete(job.id, worker, conn=conn)
            store.store_result(conn, serve["id"], result, result_path)
            store.mark_done(conn, serve["id"], rig_row["id"])
        took["stored"] = time.perf_counter() - t
        t = time.perf_counter()
    except BaseException:
        if recordings.remote:
            recordings.evict(capture_dir)  # the store keeps it; the next attempt fetches it
        raise
    finally:
        beat.stop.set()
    # After success only: trim / crop the recording as configured.
    try:
        kept, size = storage.prune_after_success(capture_dir, result, settings)
        recordings.publish(capture_dir)  # the store keeps what the volume would
        store.update(conn, "serves", serve["id"], {"frames_kept": kept, "disk_bytes": size})
    except Exception:
        log.exception("pruning %s failed; the full recording is kept", capture_dir)
    finally:
        if recordings.remote:
            recordings.evict(capture_dir)
    took["trimmed"] = time.perf_counter() - t
    log.info("job %s: %s", job.id, ", ".join(f"{k} in {v:.1f} s" for k, v in took.items()))


def _complete_capture(capture_dir: Path) -> bool:
    """True when an earlier attempt already recorded the whole capture."""
    if not (capture_dir / "capture.json").is_file():
        return False
    try:
        open_capture(capture_dir, confine=[capture_dir])
    except (CaptureError, RigError):
        return False
    return True


def _rig_name(conn: Any, serve: dict[str, Any]) -> str:
    """Name a capture's rig after the session's rig, so its versions line up."""
    return store.session_rig_name(conn, serve["session_id"]) or "capture rig"


def transient(exc: BaseException) -> bool:
    """A database error that passes (:func:`db.passing_trouble`): a worker waits it
    out instead of exiting."""
    return passing_trouble(exc) is not None


def run_job(job: Job, settings: Settings, queue: SQLiteJobQueue, worker: str,
            detectors: Detectors | None = None, frames: FramePairs | None = None) -> None:
    """Process one job and record how it ended."""
    log.info("job %s (%s, serve %s) claimed by %s, attempt %s", job.id, job.kind,
             job.serve_id, worker, job.attempts)
    try:
        process(job, settings, queue, worker, detectors, frames)
        log.info("job %s done", job.id)
    except LeaseLost as exc:
        log.warning("%s", exc)
    except PERMANENT as exc:
        _failed(queue, job, worker, f"{type(exc).__name__}: {exc}", retry=False)
    except OSError as exc:
        if exc.errno == errno.ENOSPC:
            # The real reason, kept: not "the worker stopped".
            _failed(queue, job, worker, f"no space left on the data volume ({exc}): free "
                                        f"disk space, then retry the job", retry=False)
        else:
            log.error("job %s crashed:\n%s", job.id, traceback.format_exc())
            _failed(queue, job, worker, f"unexpected {type(exc).__name__}: {exc}", retry=True)
    except Exception as exc:
        log.error("job %s crashed:\n%s", job.id, traceback.format_exc())
        _failed(queue, job, worker, f"unexpected {type(exc).__name__}: {exc}", retry=True)


def _failed(queue: SQLiteJobQueue, job: Job, worker: str, error: str, retry: bool) -> None:
    try:
        final = queue.fail(job.id, worker, error, retry)
    except LeaseLost:
        return
    except OperationalError as exc:
        if not transient(exc):
            raise
        # (the lease runs out and the job is requeued; its reason is logged here)
        log.error("job %s failed (%s) but the database could not record it: %s", job.id,
                  error, exc)
        return
    status = "failed" if final else "queued"
    store.update(queue.conn, "serves", job.serve_id,
                 {"status": status, "error": error, "updated_at": now()})
    log.warning("job %s %s: %s", job.id, "failed" if final else "will be retried", error)


def _took_live(conn: Any, settings: Settings, worker: str, stop: threading.Event,
               detectors: Detectors) -> bool:
    """Take an armed live session (or one whose worker went silent) and run it
    until it ends; False when there is none."""
    live = store.claim_live(conn, worker, settings.lease_s)
    if live is None:
        return False
    from .live import run_live

    log.info("live session %s (practice session %s) taken by %s", live["id"],
             live["session_id"], worker)
    run_live(live, settings, worker, stop, detectors)
    return True


def worker_main(settings: Settings, stop: threading.Event | None = None,
                poll_s: float = 0.5, max_jobs: int | None = None) -> int:
    """Take and run jobs until stopped (SIGTERM / SIGINT, ``stop`` or ``max_jobs``)."""
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: stop.set())
    if settings.task_engine == "dramatiq":
        return _dramatiq_main(settings, stop, poll_s, max_jobs)
    conn = connect(settings.database)
    migrate(conn)
    queue = SQLiteJobQueue(conn, settings.lease_s, settings.max_attempts)
    worker = f"{socket.gethostname()}:{os.getpid()}"
    done = 0
    delay = 1.0
    detectors = Detectors()
    _start_warm_up(settings, detectors)
    while not stop.is_set():
        try:
            if _took_live(conn, settings, worker, stop, detectors):
                continue
            job = queue.claim(worker)
        except OperationalError as exc:
            if not transient(exc):
                raise
            log.warning("database unavailable (%s); trying again in %.0f s", exc, delay)
            stop.wait(delay)
            delay = min(2 * delay, 30.0)
            continue
        delay = 1.0
        if job is None:
            stop.wait(poll_s)
            continue
        run_job(job, settings, queue, worker, detectors)
        done += 1
        if max_jobs is not None and done >= max_jobs:
            break
    conn.close()
    return done


def _dramatiq_main(settings: Settings, stop: threading.Event, poll_s: float,
                   max_jobs: int | None) -> int:
    """A worker of the Dramatiq task engine: one Dramatiq worker thread takes job
    ids from redis (one at a time: prefetch 1, so a long job never holds back
    another worker's next one) and runs each through the jobs table's claim by
    id; this thread takes live sessions and re-sends jobs left without a message."""
    import dramatiq

    from .jobs import DRAMATIQ_QUEUE, DramatiqJobQueue, dramatiq_actor

    conn = connect(settings.database)
    migrate(conn)
    worker = f"{socket.gethostname()}:{os.getpid()}"
    detectors = Detectors()
    _start_warm_up(settings, detectors)
    done = [0]
    job_conn = connect(settings.database)  # the Dramatiq thread's own
    job_queue = DramatiqJobQueue(job_conn, settings.lease_s, settings.max_attempts,
                                 str(settings.broker_url))

    def handle(job_id: int) -> None:
        if stop.is_set():  # stopping: hand the message back for another worker
            job_queue.send(job_id, delay_s=1.0)
            return
        job = job_queue.claim(worker, job_id=job_id)
        if job is None:
            row = store.job_row(job_conn, job_id)
            if row is not None and row["status"] in ("running", "queued"):
                # Held by another worker (alive, or dead with its lease still running):
                # look again when that lease ends.
                wait = (row["lease_until"] or now()) - now()
                job_queue.send(job_id, delay_s=max(1.0, wait + 0.5))
            return  # done, failed or deleted: a duplicate message
        run_job(job, settings, job_queue, worker, detectors)
        done[0] += 1
        if max_jobs is not None and done[0] >= max_jobs:
            stop.set()

    actor = dramatiq_actor(str(settings.broker_url), settings.lease_s, fn=handle)
    # worker_timeout: how long the consumer sleeps at most between looks at the queue
    # (Dramatiq's default 1 s would sit between a finished job and the next one).
    engine = dramatiq.Worker(actor.broker, queues={DRAMATIQ_QUEUE}, worker_threads=1,
                             worker_timeout=100)
    engine.queue_prefetch = 1
    engine.start()
    sweeper = DramatiqJobQueue(conn, settings.lease_s, settings.max_attempts,
                               str(settings.broker_url))
    last_sweep = 0.0
    try:
        while not stop.is_set():
            try:
                if _took_live(conn, settings, worker, stop, detectors):
                    continue
                if time.monotonic() - last_sweep > 2.0:
                    last_sweep = time.monotonic()
                    sweeper.resend_unsent()
            except OperationalError as exc:
                if not transient(exc):
                    raise
                log.warning("database unavailable (%s); trying again", exc)
            stop.wait(poll_s)
    finally:
        engine.stop(timeout=int(settings.lease_s * 1000) * 10)
        actor.broker.close()
        job_conn.close()
        conn.close()
    return done[0]


def spawn_target(settings_dict: dict[str, Any], parent: int | None = None) -> None:
    """Entry point of a worker process started by ``spinscope serve`` (process
    ``parent``). It stops (after the job in hand) when its parent goes, even
    by ``kill -9`` — also when that happened while it was still starting."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s worker %(message)s")
    settings = Settings(**settings_dict)
    stop = threading.Event()
    parent = os.getppid() if parent is None else parent

    def watch_parent() -> None:
        while True:
            if os.getppid() != parent:
                log.warning("parent %s is gone; stopping after the current job", parent)
                stop.set()
            if stop.wait(1.0):
                return

    threading.Thread(target=watch_parent, daemon=True, name="parent-watch").start()
    worker_main(settings, stop=stop)


def wait_for(conn: Any, job_id: int, timeout_s: float) -> dict[str, Any]:
    """Poll a job until it is done or failed (tests and scripts)."""
    t_end = time.time() + timeout_s
    while time.time() < t_end:
        row = store.job_row(conn, job_id)
        if row is not None and row["status"] in ("done", "failed"):
            return row
        time.sleep(0.2)
    raise TimeoutError(f"job {job_id} not finished after {timeout_s} s")
