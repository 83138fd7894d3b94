"""Real database and broker servers for the cluster tests: Debian's PostgreSQL
(``initdb`` + ``pg_ctl`` in a temporary directory) and ``redis-server``, each on a
free loopback port, stopped at the end. No mocks.

``.ci/run`` installs the packages (``postgresql``, ``redis-server``); without them
the tests that need a server are skipped with the reason, unless
``SPINSCOPE_REQUIRE_CLUSTER=1`` (set by ``make test``), where they fail.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

import pytest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout_s: float, what: str) -> None:
    """Until something listens on the loopback ``port``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"{what} did not start on port {port} within {timeout_s} s")


def _missing(what: str) -> None:
    msg = (f"{what} is not installed (apt-get install postgresql redis-server; "
           f".ci/run does it)")
    if os.environ.get("SPINSCOPE_REQUIRE_CLUSTER") == "1":
        pytest.fail(msg)
    pytest.skip(msg)


def _as_postgres(cmd: list[str]) -> list[str]:
    """PostgreSQL refuses to run as root: as root, run it as the postgres user."""
    if os.geteuid() != 0:
        return cmd
    return ["runuser", "-u", "postgres", "--", *cmd]


class Postgres:
    """A throwaway PostgreSQL cluster; :meth:`new_database` gives each test its own."""

    def __init__(self, root: Path):
        bins = sorted(glob.glob("/usr/lib/postgresql/*/bin/pg_ctl"))
        if not bins:
            _missing("PostgreSQL")
        self.bin = Path(bins[-1]).parent
        if os.geteuid() == 0:  # the postgres user cannot enter root's 0700 temp folders
            root = Path(tempfile.mkdtemp(prefix="spinscope-pg-"))
            pw = pwd.getpwnam("postgres")
            os.chown(root, pw.pw_uid, pw.pw_gid)
        self.root = root
        self.port = free_port()
        self.data = root / "pgdata"
        root.mkdir(parents=True, exist_ok=True)
        subprocess.run(_as_postgres([str(self.bin / "initdb"), "-D", str(self.data), "-U",
                                     "spinscope", "--auth=trust", "-E", "UTF8",
                                     "--no-sync"]),
                       check=True, capture_output=True)
        opts = (f"-c listen_addresses=127.0.0.1 -c port={self.port} "
                f"-c unix_socket_directories={root} -c fsync=off "
                f"-c synchronous_commit=off -c full_page_writes=off -c max_connections=200")
        subprocess.run(_as_postgres([str(self.bin / "pg_ctl"), "-D", str(self.data), "-o", opts,
                                     "-l", str(root / "log"), "-w", "start"]),
                       check=True, capture_output=True)

    def url(self, database: str = "postgres") -> str:
        return f"postgresql://spinscope@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        import psycopg

        name = f"t_{uuid.uuid4().hex[:12]}"
        with psycopg.connect(self.url(), autocommit=True) as c:
            c.execute(f"CREATE DATABASE {name}")
        return self.url(name)

    def stop(self) -> None:
        subprocess.run(_as_postgres([str(self.bin / "pg_ctl"), "-D", str(self.data), "-m",
                                     "immediate", "stop"]), capture_output=True)
        shutil.rmtree(self.root, ignore_errors=True)


class Redis:
    def __init__(self, root: Path):
        exe = shutil.which("redis-server")
        if exe is None:
            _missing("redis-server")
        self.port = free_port()
        root.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen([exe, "--port", str(self.port), "--bind", "127.0.0.1",
                                      "--save", "", "--appendonly", "no", "--dir", str(root)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_port(self.port, 10, "redis-server")

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def stop(self) -> None:
        self.proc.kill()
        self.proc.wait()


class S3Server:
    """An S3-compatible HTTP endpoint (moto's standalone server, in its own
    process) with one bucket: what boto3 talks to, as it would to MinIO or AWS."""

    def __init__(self, root: Path, bucket: str = "spinscope-recordings"):
        try:
            import boto3  # noqa: F401
            import moto  # noqa: F401
        except ImportError:
            _missing("moto[server] and boto3")
        import sys

        self.port = free_port()
        self.proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1",
                                      "-p", str(self.port)], stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL)
        wait_port(self.port, 30, "the S3 server")
        self.bucket = bucket
        self.env = {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test",
                    "AWS_DEFAULT_REGION": "us-east-1"}
        self.client().create_bucket(Bucket=bucket)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def client(self):
        import boto3

        return boto3.client("s3", endpoint_url=self.url, aws_access_key_id="test",
                            aws_secret_access_key="test", region_name="us-east-1")

    def keys(self, prefix: str = "") -> list[str]:
        out = []
        for page in self.client().get_paginator("list_objects_v2").paginate(
                Bucket=self.bucket, Prefix=prefix):
            out += [o["Key"] for o in page.get("Contents", [])]
        return out

    def stop(self) -> None:
        self.proc.kill()
        self.proc.wait()
