"""Finding 4 (in part): slow or idle clients cannot hold the server's
connections. On a live `spinscope serve`: an idle keep-alive connection is
closed after 5 s, and a request whose headers grow past 16 kB is answered and
closed instead of being buffered."""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from server_process import Server


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("slow") / "data", workers=0)
    yield s
    s.stop()


def _connect(server) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=15)
    return sock


def test_an_idle_keep_alive_connection_is_closed(server):
    sock = _connect(server)
    sock.sendall(b"GET /api/health HTTP/1.1\r\nHost: x\r\n\r\n")
    first = sock.recv(65536)
    assert first.startswith(b"HTTP/1.1 200")
    t0 = time.monotonic()
    rest = b""
    while chunk := sock.recv(65536):  # b"" once the server closes it
        rest += chunk
    waited = time.monotonic() - t0
    assert 3.0 < waited < 12.0, waited
    sock.close()


def test_headers_past_16_kb_are_refused_not_buffered(server):
    sock = _connect(server)
    sock.sendall(b"GET /api/health HTTP/1.1\r\nHost: x\r\nX-Pad: " + b"a" * 40_000)
    answer = b""
    try:
        while chunk := sock.recv(65536):
            answer += chunk
    except ConnectionResetError:
        pass
    assert not answer.startswith(b"HTTP/1.1 200"), answer[:80]
    assert answer == b"" or answer.startswith(b"HTTP/1.1 4"), answer[:80]
    sock.close()
