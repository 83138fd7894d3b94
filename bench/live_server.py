"""A real `spinscope serve` on a free loopback port, for the service benchmarks."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Live:
    url: str
    port: int
    token: str

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}


@contextmanager
def live_server(data: Path, password: str, *options: str) -> Iterator[Live]:
    """Start the server on ``data`` (``options``: more `spinscope serve` flags),
    wait until it answers, log in as admin; stop it (and its workers) after."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log = (data / "server.log").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "spinscope", "serve", "--data", str(data),
                             "--port", str(port), *options],
                            env={**os.environ, "SPINSCOPE_ADMIN_PASSWORD": password},
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        for _ in range(300):
            try:
                httpx.get(f"{url}/api/health", timeout=1)
                break
            except httpx.HTTPError:
                time.sleep(0.2)
        tok = httpx.post(f"{url}/api/auth/login",
                         json={"username": "admin", "password": password}).json()["token"]
        yield Live(url, port, tok)
    finally:
        proc.terminate()
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
