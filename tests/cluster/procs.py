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


class Proxy:
    """A TCP forwarder standing for the network between a station and the server:
    :meth:`cut` drops every connection and refuses new ones until :meth:`heal`."""

    def __init__(self, target_port: int):
        import socket
        import threading

        self.target = target_port
        self.port = free_port()
        self._cut = threading.Event()
        self._socks: list[socket.socket] = []
        self._lock = threading.Lock()
        self.srv = socket.create_server(("127.0.0.1", self.port))
        self.refused = 0
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _accept(self) -> None:
        import socket
        import threading

        while True:
            try:
                c, _ = self.srv.accept()
            except OSError:
                return
            if self._cut.is_set():
                self.refused += 1
                c.close()
                continue
            try:
                u = socket.create_connection(("127.0.0.1", self.target))
            except OSError:
                c.close()
                continue
            with self._lock:
                self._socks += [c, u]
            for a, b in ((c, u), (u, c)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    def _pipe(self, a, b) -> None:
        try:
            while not self._cut.is_set():
                data = a.recv(1 << 16)
                if not data:
                    break
                b.sendall(data)
        except OSError:
            pass
        finally:
            for s in (a, b):
                try:
                    s.close()
                except OSError:
                    pass

    def cut(self) -> None:
        import socket

        self._cut.set()
        with self._lock:
            for s in self._socks:
                try:
                    s.shutdown(socket.SHUT_RDWR)
                    s.close()
                except OSError:
                    pass
            self._socks = []

    def heal(self) -> None:
        self._cut.clear()

    def close(self) -> None:
        self.cut()
        self.srv.close()
