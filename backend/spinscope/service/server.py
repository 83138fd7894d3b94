"""``spinscope serve`` and ``spinscope worker``: the processes of a hall's server.

``serve`` runs the API (uvicorn, one process) and, unless ``--workers 0``,
its analysis workers as child processes that it restarts if they die (a
``kill -9`` of a worker loses no job: the job's lease runs out and a worker
takes it again). ``worker`` runs workers alone, for a deployment that puts
them in their own container (docker-compose.yml).
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import os
import signal
import sys
import threading
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from .settings import HELP, Settings, SettingsError, load_settings

log = logging.getLogger("spinscope.server")


def add_setting_options(p: argparse.ArgumentParser, names: list[str]) -> None:
    p.add_argument("--config", type=Path, help="TOML config file (also SPINSCOPE_CONFIG)")
    defaults = Settings()
    for f in fields(Settings):
        if f.name not in names:
            continue
        default = getattr(defaults, f.name)
        if isinstance(default, bool):
            default = "on" if default else "off"
        p.add_argument(f"--{f.name.replace('_', '-')}", dest=f.name, default=None,
                       metavar=f.name.upper(),
                       help=f"{HELP[f.name]} (env SPINSCOPE_{f.name.upper()}; default "
                            f"{default if default not in (None, ()) else 'none'})")


SERVE_OPTIONS = [f.name for f in fields(Settings)]


def settings_from_args(a: argparse.Namespace) -> Settings:
    cli = {k: getattr(a, k) for k in SERVE_OPTIONS if getattr(a, k, None) is not None}
    return load_settings(cli, config_file=a.config)


class WorkerPool:
    """N worker processes, restarted when one dies."""

    def __init__(self, settings: Settings, n: int):
        self.settings = settings
        self.n = n
        self.procs: list[Any] = []
        self.stop = threading.Event()
        self.ctx = mp.get_context("spawn")
        self.restarts = 0

    def _start_one(self) -> Any:
        from .worker import spawn_target

        p = self.ctx.Process(target=spawn_target, args=(asdict(self.settings), os.getpid()),
                             daemon=True, name="spinscope-worker")
        p.start()
        return p

    def start(self) -> None:
        self.procs = [self._start_one() for _ in range(self.n)]
        threading.Thread(target=self._watch, daemon=True).start()

    def _watch(self) -> None:
        while not self.stop.wait(1.0):
            for i, p in enumerate(self.procs):
                if not p.is_alive():
                    log.warning("worker pid %s exited (code %s); starting another", p.pid,
                                p.exitcode)
                    self.restarts += 1
                    self.procs[i] = self._start_one()

    def shutdown(self) -> None:
        self.stop.set()
        for p in self.procs:
            p.terminate()
        for p in self.procs:
            p.join(10)


def prepare_data(settings: Settings) -> None:
    """Create the data directory and database; create and announce the first admin."""
    from . import store
    from .auth import ensure_admin
    from .db import connect, migrate

    settings.data.mkdir(parents=True, exist_ok=True)
    settings.sessions_dir.mkdir(exist_ok=True)
    settings.import_dir.mkdir(exist_ok=True)
    conn = connect(settings.database)
    migrate(conn)
    store.ensure_reference_machine(conn)
    generated = ensure_admin(conn, settings.admin_password)
    conn.close()
    if generated:
        print(f"spinscope: created user 'admin' with password {generated} — write it down, "
              f"it is shown only once (set SPINSCOPE_ADMIN_PASSWORD to choose it)", flush=True)


def _start(a: argparse.Namespace) -> Settings | None:
    """Settings from the command line, logging, and a ready data directory
    (None after printing what is wrong with the settings)."""
    try:
        settings = settings_from_args(a)
    except SettingsError as exc:
        print(f"spinscope: error: {exc}", file=sys.stderr)
        return None
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    prepare_data(settings)
    return settings


def cmd_serve(a: argparse.Namespace) -> int:
    import uvicorn

    from .app import create_app

    settings = _start(a)
    if settings is None:
        return 2
    pool = WorkerPool(settings, settings.workers)
    pool.start()
    print(f"spinscope: API on http://{settings.host}:{settings.port}/ (docs /api/docs), "
          f"{settings.workers} worker(s), data in {settings.data.resolve()}", flush=True)
    # uvicorn shuts down on SIGTERM and then re-raises the signal with the
    # handler it found; with the default one the process died there and left
    # its workers running. This one unwinds through the finally instead.
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        # Slow or idle clients: idle keep-alive connections close after 5 s, a
        # request's headers may not exceed 16 kB, and beyond 256 open connections
        # new ones get a 503 instead of queueing (bodies are limited by BodyLimit).
        uvicorn.run(create_app(settings), host=settings.host, port=settings.port,
                    log_level="warning", timeout_keep_alive=5, limit_concurrency=256,
                    h11_max_incomplete_event_size=16 * 1024)
    finally:
        pool.shutdown()
    return 0


def _exit_on_sigterm(signum: int, _frame: Any) -> None:
    raise SystemExit(0)


def cmd_worker(a: argparse.Namespace) -> int:
    settings = _start(a)
    if settings is None:
        return 2
    if settings.workers <= 1:
        from .worker import worker_main

        worker_main(settings)
        return 0
    pool = WorkerPool(settings, settings.workers)
    pool.start()
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        pool.shutdown()
    return 0


def add_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve", help="start the API and its analysis workers",
        description="Start the spinscope API (FastAPI on uvicorn) and its analysis workers on "
        "the embedded default: SQLite and the simulated camera rig under the data directory. "
        "Every option is also an environment variable SPINSCOPE_<NAME> and a key in the "
        "TOML config file. The first start creates the user 'admin' and prints its password "
        "once, unless SPINSCOPE_ADMIN_PASSWORD sets it.")
    add_setting_options(p, SERVE_OPTIONS)
    p.set_defaults(func=cmd_serve)
    w = sub.add_parser(
        "worker", help="run analysis workers only (for a separate worker container)",
        description="Take jobs from the queue in the data directory and run them; --workers N "
        "starts N processes. Same settings as `spinscope serve`.")
    add_setting_options(w, SERVE_OPTIONS)
    w.set_defaults(func=cmd_worker)
    st = sub.add_parser(
        "station", help="a capture station: record a table's serves, upload them to the server",
        description="Run on the computer beside one table's cameras: the cameras run on, each "
        "ball the machine fires is cut out of the stream (launch to leaving the view) and "
        "kept in the outbox on local disk, then uploaded to the club's server (resumable), "
        "where its workers analyse it. Through a network outage recording goes on and the "
        "recordings wait in the outbox. A coach creates the station and its key: "
        "POST /api/stations (or the dashboard's Stations page).")
    st.add_argument("--server", required=True, metavar="URL",
                    help="the club's spinscope server, e.g. http://club-server:8000")
    st.add_argument("--rig", type=int, default=None, metavar="ID",
                    help="the stored rig (id on the server) of this table's cameras "
                    "(default: the station's rig)")
    st.add_argument("--key", default=None,
                    help="the station's key (env SPINSCOPE_STATION_KEY; safer than the "
                    "command line, which other users of the machine can read)")
    st.add_argument("--outbox", type=Path, default=Path("station-outbox"),
                    help="where recordings wait for the server (default ./station-outbox)")
    st.add_argument("--top", type=float, default=7.0, help="the machine's top wheel level")
    st.add_argument("--bottom", type=float, default=4.0,
                    help="the machine's bottom wheel level")
    st.add_argument("--angle-deg", type=float, default=0.0, help="the machine's head angle")
    st.add_argument("--label", default="", help="a label for every serve recorded")
    st.add_argument("--fps", type=float, default=226.0)
    st.add_argument("--exposure-ms", type=float, default=1.0)
    st.add_argument("--frames", type=int, default=150,
                    help="simulated cameras: frames rendered per ball (covers its flight)")
    st.add_argument("--interval-s", type=float, default=2.0,
                    help="simulated machine: seconds between balls")
    st.add_argument("--distinct-balls", type=int, default=1,
                    help="simulated machine: balls rendered once and fired in turn (0: "
                    "every ball new, slower than real time)")
    st.add_argument("--serves", type=int, default=None,
                    help="stop after this many serves, once all are delivered (default: run "
                    "until stopped)")
    st.add_argument("--full-frames", action="store_true",
                    help="upload every full frame instead of the cropped recording (~30× "
                    "the bytes)")
    st.add_argument("--upload-only", action="store_true",
                    help="record nothing: deliver what the outbox holds, then exit")
    add_setting_options(st, ["camera", "camera_serials", "genicam_cti", "camera_trigger",
                             "camera_trigger_line", "camera_strobe_line", "sim_seed"])
    st.set_defaults(func=cmd_station)
    hc = sub.add_parser(
        "health", help="a container's health check: the database, the broker, an API, a station",
        description="Exit 0 when what is asked for answers, 1 (saying what failed) when not: "
        "--queue the database and (task_engine=dramatiq) the broker of the settings, --url an "
        "API's /api/health, --outbox a station's outbox (its loop touches .alive every few "
        "seconds, also through a network outage).")
    hc.add_argument("--queue", action="store_true", help="the database and the broker")
    hc.add_argument("--url", help="an API, e.g. http://127.0.0.1:8000")
    hc.add_argument("--outbox", type=Path, help="a station's outbox folder")
    add_setting_options(hc, ["data", "database_url", "task_engine", "broker_url"])
    hc.set_defaults(func=cmd_health)
    d = sub.add_parser("db", help="the service's database: move it to PostgreSQL",
                       description="The service's database.")
    ds = d.add_subparsers(dest="db_command", metavar="COMMAND")
    d.set_defaults(func=lambda _a: (d.print_help(), 2)[1])
    m = ds.add_parser(
        "migrate", help="copy a hall's SQLite database into a club's PostgreSQL",
        description="Copy every row of the SQLite database (players, users and logins, rigs, "
        "machines, sessions, serves, results, jobs) with its id into an empty PostgreSQL "
        "database, in one transaction: all of it or nothing. The SQLite file is only read "
        "(its schema brought up to date first, as `spinscope serve` does). Recordings stay "
        "in the data directory's sessions/: point the club's API and workers at the same "
        "data directory (a shared volume) and set SPINSCOPE_DATABASE_URL to the target.")
    m.add_argument("--to", required=True, metavar="URL",
                   help="the target: postgresql://user:password@host:port/database (empty)")
    src = m.add_mutually_exclusive_group()
    src.add_argument("--data", type=Path, default=Path("."),
                     help="data directory holding spinscope.db (default: .)")
    src.add_argument("--from", dest="source", type=Path, help="the SQLite file itself")
    m.set_defaults(func=cmd_db_migrate)


def cmd_station(a: argparse.Namespace) -> int:
    from .station import StationError, run_station

    key = a.key or os.environ.get("SPINSCOPE_STATION_KEY", "")
    if not key:
        print("spinscope: error: give the station's key: --key or SPINSCOPE_STATION_KEY (a "
              "coach creates it: POST /api/stations)", file=sys.stderr)
        return 2
    try:
        cli = {k: getattr(a, k) for k in ("camera", "camera_serials", "genicam_cti",
                                          "camera_trigger", "camera_trigger_line",
                                          "camera_strobe_line", "sim_seed")
               if getattr(a, k, None) is not None}
        settings = load_settings({**cli, "data": a.outbox}, config_file=a.config)
    except SettingsError as exc:
        print(f"spinscope: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s station %(message)s")
    logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per chunk otherwise
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    request = {"top": a.top, "bottom": a.bottom, "angle_deg": a.angle_deg, "frames": a.frames,
               "fps": a.fps, "exposure_s": a.exposure_ms / 1000, "note": a.label,
               "seed": settings.sim_seed}
    try:
        n = run_station(settings, a.server, key, a.rig, a.outbox, request, a.serves,
                        a.interval_s, a.distinct_balls, stop, record_serves=not a.upload_only,
                        full_frames=a.full_frames)
    except StationError as exc:
        print(f"spinscope: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        stop.set()
        return 0
    print(f"spinscope: station delivered {n} recording(s)", flush=True)
    return 0


def cmd_health(a: argparse.Namespace) -> int:
    import time
    import urllib.request

    problems = []
    if a.queue:
        try:
            settings = settings_from_args(a)
            from .db import connect, schema_version

            conn = connect(settings.database, busy_s=5)
            schema_version(conn)
            conn.close()
            if settings.task_engine == "dramatiq":
                import redis

                redis.Redis.from_url(str(settings.broker_url), socket_timeout=5).ping()
        except Exception as exc:  # any failure is the answer
            problems.append(f"queue: {type(exc).__name__}: {exc}")
    if a.url:
        try:
            urllib.request.urlopen(a.url.rstrip("/") + "/api/health", timeout=5)
        except Exception as exc:
            problems.append(f"api {a.url}: {exc}")
    if a.outbox:
        alive = a.outbox / ".alive"
        age = time.time() - alive.stat().st_mtime if alive.exists() else None
        if age is None or age > 60:
            problems.append(f"station: {alive} not touched for "
                            f"{'ever' if age is None else f'{age:.0f} s'}")
    for p in problems:
        print(f"spinscope: unhealthy: {p}", file=sys.stderr)
    return 1 if problems else 0


def cmd_db_migrate(a: argparse.Namespace) -> int:
    from .db import OperationalError, SchemaError
    from .dbcopy import MigrateError, migrate_sqlite_to_postgres

    source = a.source or a.data / "spinscope.db"
    refused: tuple[type[Exception], ...] = (MigrateError, SchemaError, *OperationalError)
    try:
        copied = migrate_sqlite_to_postgres(source, a.to)
    except refused as exc:
        print(f"spinscope: error: {exc}", file=sys.stderr)
        return 1
    for table, n in copied.items():
        print(f"  {table:<18} {n:>7} rows")
    print(f"spinscope: {sum(copied.values())} rows copied from {source} into the PostgreSQL "
          f"database; start the service with SPINSCOPE_DATABASE_URL set to it", flush=True)
    return 0
