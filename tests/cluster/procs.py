"""Processes of a club's deployment, started the way docker-compose.yml starts
them (the same commands), for the cluster tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from servers import free_port

SPINSCOPE = [sys.executable, "-m", "spinscope"]


def club_env(data: Path, database_url: str, broker_url: str, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SPINSCOPE_")}
    env.update({"SPINSCOPE_DATA": str(data), "SPINSCOPE_DATABASE_URL": database_url,
                "SPINSCOPE_TASK_ENGINE": "dramatiq", "SPINSCOPE_BROKER_URL": broker_url,
                "SPINSCOPE_LEASE_S": "3", "SPINSCOPE_ADMIN_PASSWORD": "coach-pass-1",
                "PYTHONUNBUFFERED": "1", **extra})
    return env


class Procs:
    """Started processes, each with its log; all killed at the end."""

    def __init__(self, logs: Path):
        self.logs = logs
        logs.mkdir(parents=True, exist_ok=True)
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, name: str, args: list[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        log = (self.logs / f"{name}.log").open("wb")
        p = subprocess.Popen([*SPINSCOPE, *args], env=env, stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True)
        p.name = name  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    def api(self, name: str, env: dict[str, str]) -> str:
        port = free_port()
        self.start(name, ["serve", "--port", str(port), "--workers", "0"], env)
        url = f"http://127.0.0.1:{port}"
        wait_http(url + "/api/health", 60, self.logs / f"{name}.log")
        return url

    def log(self, name: str) -> str:
        return (self.logs / f"{name}.log").read_text(errors="replace")

    def stop_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def wait_http(url: str, timeout_s: float, log: Path | None = None) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            if httpx.get(url, timeout=2).status_code < 500:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise TimeoutError(f"{url} did not answer in {timeout_s} s"
                       + (f"; log:\n{log.read_text()[-3000:]}" if log else ""))


def wait_until(what, timeout_s: float, every_s: float = 0.1):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        got = what()
        if got:
            return got
        time.sleep(every_s)
    raise TimeoutError(f"not reached in {timeout_s} s")
