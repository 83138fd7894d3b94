"""Start and drive a real `spinscope serve` process (used by the server and browser tests)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

PASSWORD = "server-pass-1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    def __init__(self, data: Path, workers: int = 1):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        # Seeded simulated serves: the browser tests see the same serves every run.
        env = {**os.environ, "SPINSCOPE_ADMIN_PASSWORD": PASSWORD, "SPINSCOPE_LEASE_S": "3",
               "SPINSCOPE_SIM_SEED": "1000"}
        self.log = (data.parent / f"server-{self.port}.log").open("w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "spinscope", "serve", "--data", str(data), "--port",
             str(self.port), "--workers", str(workers), "--sim-frames", "170"],
            env=env, stdout=self.log, stderr=subprocess.STDOUT)
        t_end = time.time() + 60
        while time.time() < t_end:
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        else:
            raise RuntimeError("server did not start: " + Path(self.log.name).read_text())
        r = httpx.post(f"{self.url}/api/auth/login",
                       json={"username": "admin", "password": PASSWORD})
        self.h = {"Authorization": f"Bearer {r.json()['token']}"}

    def get(self, path: str) -> httpx.Response:
        return httpx.get(self.url + path, headers=self.h, timeout=30)

    def post(self, path: str, body: dict) -> httpx.Response:
        return httpx.post(self.url + path, json=body, headers=self.h, timeout=30)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()
