"""Service settings: defaults < config file (TOML) < environment < command line.

Every setting has an environment variable ``SPINSCOPE_<NAME>`` and a key of the
same name (lower case) in the config file given by ``--config`` or
``SPINSCOPE_CONFIG``. The database file and the recordings live under one
data directory: ``DATA/spinscope.db`` and ``DATA/sessions/``.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any


class SettingsError(ValueError):
    pass


@dataclass(frozen=True)
class Settings:
    host: str = "127.0.0.1"
    port: int = 8000
    data: Path = Path(".")
    database_url: str | None = None  # postgresql://… (a club's shared database); None: SQLite
    task_engine: str = "builtin"  # builtin (the jobs table, polled) | dramatiq (on redis)
    broker_url: str | None = None  # redis://host:6379/0 (task_engine=dramatiq)
    storage_url: str | None = None  # s3://bucket/prefix; None: the recordings stay in data/
    s3_endpoint_url: str | None = None  # an S3-compatible store's address (MinIO, Ceph…)
    workers: int = 1
    admin_password: str | None = None
    detector: str = "learned"
    model_dir: Path | None = None
    camera: str = "simulated"  # simulated | pylon | genicam
    camera_serials: tuple[str, ...] = field(default_factory=tuple)  # left, right
    genicam_cti: Path | None = None
    camera_trigger: str = "software"  # software | line | strobe (sdk_cameras, both SDKs)
    camera_trigger_line: str = "Line1"  # the cameras' trigger input (line, strobe)
    camera_strobe_line: str = "Line2"  # the left camera's output to the right's input (strobe)
    max_attempts: int = 3
    lease_s: float = 60.0  # a running job whose worker is silent this long is requeued
    keep_frames: str = "crops"  # after success: all | crops | none
    keep_full_frames: int = 3
    crop_margin: float = 2.5  # kept crop side = margin × ball diameter
    max_upload_mb: int = 4096
    disk_warn_gb: float = 5.0
    token_hours: float = 12.0
    sim_frames: int = 300
    sim_seed: int | None = None  # serve N of the simulated rig is seeded sim_seed + N
    viewer_port: int = 0  # loopback port of the viser server (0: 8099 or the next free)
    cors_origins: tuple[str, ...] = field(default_factory=tuple)
    warm_up: bool = True  # a worker readies its detector and the simulated halls as it starts

    @property
    def db_path(self) -> Path:
        return self.data / "spinscope.db"

    @property
    def database(self) -> Path | str:
        """What :func:`~.db.connect` opens: the PostgreSQL URL, or the SQLite file."""
        return self.database_url or self.db_path

    @property
    def sessions_dir(self) -> Path:
        return self.data / "sessions"

    @property
    def import_dir(self) -> Path:
        return self.data / "imports"


HELP = {
    "host": "address to listen on",
    "port": "port to listen on",
    "data": "data directory: spinscope.db and sessions/ live here",
    "database_url": "postgresql://user:password@host/db: a club's shared database "
                    "(unset: SQLite in the data directory)",
    "task_engine": "builtin (the database's own job table, polled by the workers) or "
                   "dramatiq (the Dramatiq task engine on redis: workers on any machine)",
    "broker_url": "redis://host:6379/0 of the task engine (task_engine=dramatiq)",
    "storage_url": "s3://bucket/prefix: the recordings in an S3-compatible store (unset: "
                   "in the data directory's sessions/, a local disk or a shared volume)",
    "s3_endpoint_url": "the S3-compatible store's URL (MinIO, Ceph; unset: AWS)",
    "workers": "analysis worker processes",
    "admin_password": "password of the first admin (else one is printed once)",
    "detector": "detector for analysis (classical, learned, yolo11)",
    "model_dir": "model folder for a learned detector",
    "camera": "camera rig backend: simulated (default), pylon (Basler), genicam",
    "camera_serials": "serial numbers of the left and right camera, comma separated",
    "genicam_cti": "GenTL producer (.cti) of the GenICam cameras",
    "camera_trigger": "software (host triggers both), line (an external pulse on both "
                      "cameras' trigger input) or strobe (the left camera's exposure output "
                      "triggers the right)",
    "camera_trigger_line": "the cameras' trigger input line (line and strobe triggers)",
    "camera_strobe_line": "the left camera's output line wired to the right's input (strobe)",
    "max_attempts": "a job is tried this many times before it fails for good",
    "lease_s": "seconds without a worker heartbeat before a running job is requeued",
    "keep_frames": "after a successful analysis keep all frames, ball crops, or none",
    "keep_full_frames": "full frames kept for review with keep_frames=crops",
    "crop_margin": "kept crop side in ball diameters",
    "max_upload_mb": "largest accepted capture upload",
    "disk_warn_gb": "below this much free disk (GB) warn, and refuse new captures",
    "token_hours": "login token lifetime",
    "sim_frames": "frames per simulated capture",
    "sim_seed": "repeatable simulated serves: serve N is seeded SIM_SEED + N (unset: the clock)",
    "viewer_port": "loopback port of the 3D viewer (viser); never exposed, the API proxies it",
    "cors_origins": "comma-separated browser origins allowed to call the API",
    "warm_up": "on: each worker loads its detector and (simulated camera) renders the "
               "hall as it starts, so the first serve does not wait for them; off: on "
               "first use",
}


_BOOL_WORDS = {"on": True, "off": False, "true": True, "false": False, "yes": True, "no": False,
               "1": True, "0": False}


def _convert(name: str, typ: Any, value: Any) -> Any:
    if value is None:
        return None
    try:
        if name in ("port", "workers", "max_attempts", "keep_full_frames", "max_upload_mb",
                    "sim_frames", "sim_seed", "viewer_port"):
            return int(value)
        if name in ("lease_s", "crop_margin", "disk_warn_gb", "token_hours"):
            return float(value)
        if name in ("data", "model_dir", "genicam_cti"):
            return Path(value)
        if name == "warm_up":
            if isinstance(value, bool):
                return value
            word = str(value).strip().lower()
            if word not in _BOOL_WORDS:
                raise ValueError("use on or off")
            return _BOOL_WORDS[word]
        if name in ("cors_origins", "camera_serials"):
            if isinstance(value, str):
                return tuple(v.strip() for v in value.split(",") if v.strip())
            return tuple(value)
        return str(value)
    except (TypeError, ValueError) as exc:
        raise SettingsError(f"setting {name}: cannot use {value!r} ({exc})") from exc


def load_settings(cli: Mapping[str, Any] | None = None, env: Mapping[str, str] | None = None,
                  config_file: Path | None = None) -> Settings:
    """Merge the sources; raises :class:`SettingsError` naming the bad setting."""
    env = os.environ if env is None else env
    cfg: dict[str, Any] = {}
    path = config_file or (Path(env["SPINSCOPE_CONFIG"]) if env.get("SPINSCOPE_CONFIG") else None)
    if path is not None:
        if not path.is_file():
            raise SettingsError(f"config file {path} does not exist")
        try:
            cfg = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise SettingsError(f"config file {path}: not valid TOML ({exc})") from exc
        unknown = set(cfg) - {f.name for f in fields(Settings)}
        if unknown:
            raise SettingsError(f"config file {path}: unknown setting(s) "
                                f"{', '.join(sorted(unknown))}")
    s = Settings()
    values: dict[str, Any] = {}
    for f in fields(Settings):
        v = cfg.get(f.name)
        e = env.get(f"SPINSCOPE_{f.name.upper()}")
        if e not in (None, ""):
            v = e
        if cli and cli.get(f.name) is not None:
            v = cli[f.name]
        if v is not None:
            values[f.name] = _convert(f.name, f.type, v)
    s = replace(s, **values)
    check(s)
    return s


def check(s: Settings) -> None:
    if not 0 < s.port < 65536:
        raise SettingsError(f"port must be 1–65535, got {s.port}")
    if s.workers < 0:
        raise SettingsError(f"workers must be ≥ 0, got {s.workers}")
    if s.keep_frames not in ("all", "crops", "none"):
        raise SettingsError(f"keep_frames must be all, crops or none, got {s.keep_frames!r}")
    if s.camera not in ("simulated", "pylon", "genicam"):
        raise SettingsError(f"camera must be simulated, pylon or genicam, got {s.camera!r}")
    if s.camera_trigger not in ("software", "line", "strobe"):
        raise SettingsError(f"camera_trigger must be software, line or strobe, got "
                            f"{s.camera_trigger!r}")
    if s.camera_trigger != "software" and s.camera not in ("pylon", "genicam"):
        raise SettingsError(f"camera_trigger={s.camera_trigger} needs real cameras "
                            f"(camera=pylon or genicam): the simulated rig has no trigger "
                            f"lines")
    if s.camera_serials and len(s.camera_serials) != 2:
        raise SettingsError("camera_serials must name two cameras: LEFT,RIGHT")
    if s.database_url is not None and not s.database_url.startswith(
            ("postgresql://", "postgres://")):
        raise SettingsError(f"database_url must be a postgresql://user:password@host/db URL "
                            f"(unset it for SQLite in the data directory), got "
                            f"{s.database_url.split('://')[0]}://…")
    if s.task_engine not in ("builtin", "dramatiq"):
        raise SettingsError(f"task_engine must be builtin or dramatiq, got {s.task_engine!r}")
    if s.task_engine == "dramatiq" and not (s.broker_url or "").startswith(
            ("redis://", "rediss://", "unix://")):
        raise SettingsError("task_engine=dramatiq needs broker_url: the redis server's "
                            "redis://host:6379/0 (SPINSCOPE_BROKER_URL)")
    if s.storage_url is not None:
        bucket = s.storage_url.removeprefix("s3://").split("/")[0]
        if not s.storage_url.startswith("s3://") or not bucket:
            raise SettingsError(f"storage_url must be s3://bucket[/prefix] (unset it to keep "
                                f"the recordings in the data directory), got {s.storage_url!r}")
    if s.max_attempts < 1:
        raise SettingsError("max_attempts must be ≥ 1")
    if s.lease_s <= 1:
        raise SettingsError("lease_s must be > 1 second")
    for name in ("lease_s", "crop_margin", "disk_warn_gb", "token_hours"):
        v = getattr(s, name)
        if not math.isfinite(v):
            raise SettingsError(f"{name} must be a finite number, got {v}")
    if not 0 < s.token_hours <= 24 * 90:
        raise SettingsError(f"token_hours must be above 0 and at most 2160 (90 days), got "
                            f"{s.token_hours}")
    if s.crop_margin < 1:
        raise SettingsError(f"crop_margin must be ≥ 1 (times the ball's diameter), got "
                            f"{s.crop_margin}")
    if s.disk_warn_gb < 0:
        raise SettingsError(f"disk_warn_gb must be ≥ 0, got {s.disk_warn_gb}")
    if s.keep_full_frames < 0:
        raise SettingsError(f"keep_full_frames must be ≥ 0, got {s.keep_full_frames}")
    if not 1 <= s.max_upload_mb <= 1 << 20:
        raise SettingsError(f"max_upload_mb must be 1–1048576, got {s.max_upload_mb}")
    if not 1 <= s.sim_frames <= 100_000:
        raise SettingsError(f"sim_frames must be 1–100000, got {s.sim_frames}")
    if s.sim_seed is not None and not 0 <= s.sim_seed < 2**32:
        raise SettingsError(f"sim_seed must be 0–4294967295, got {s.sim_seed}")
    if not 0 <= s.viewer_port < 65536:
        raise SettingsError(f"viewer_port must be 0–65535, got {s.viewer_port}")
    for origin in s.cors_origins:
        if not (origin.startswith(("http://", "https://")) and "/" not in origin[8:]):
            raise SettingsError(f"cors_origins: {origin!r} is not an origin such as "
                                f"https://club.example:8443 (scheme, host, port; no path)")
    if s.admin_password is not None:
        from .auth import password_problem

        problem = password_problem(s.admin_password)
        if problem:
            raise SettingsError(f"admin_password: {problem}")
