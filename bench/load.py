"""Load on a live server while a job runs: latency of the two busiest reads.

    python bench/load.py [--requests 2000] [--concurrency 20] [--serves 200]

Starts the real server (`spinscope serve`, one worker, the simulated rig) on a
temporary data directory holding ``--serves`` stored serves with results,
queues captures so that the worker renders and analyses the whole time, then
sends ``--requests`` requests over loopback, ``--concurrency`` at a time,
alternating ``GET /api/serves`` (a coach's first page: 50 serves with their
results) and ``GET /api/health`` (no login). Prints first each path's latency
at rest (200 requests one at a time before any job), then under load per path
the median, p95, p99 and worst latency, the errors (any answer but 200, or
none), and whether a job was running from the first request to the last.

Target (issue 24): p99 under 300 ms on both paths, 0 errors.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import tempfile
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np

from live_server import live_server

PASSWORD = "bench-pass-1"
TARGET_P99_MS = 300.0


def seed_serves(data: Path, n: int) -> None:
    """``n`` stored serves, each with a two-segment result, as the service stores them."""
    from spinscope.service import store
    from spinscope.service.db import connect, migrate, transaction
    from spinscope.service.settings import load_settings

    s = load_settings({"data": data}, env={})
    conn = connect(s.db_path)
    migrate(conn)
    store.ensure_reference_machine(conn)
    sid = store.insert(conn, "practice_sessions", {"date": "2026-12-18", "coach": "bench",
                                                   "machine_id": 1, "created_at": 0.0})
    rng = np.random.default_rng(0)
    traj = [{"frame": i, "xyz": [2.7 - 0.03 * i, 0.76, 0.3 - 0.001 * i]} for i in range(60)]
    with transaction(conn):
        for k in range(n):
            serve_id, cap = store.new_serve(conn, sid, None, "sim", (8.0, 2.0, 0.0),
                                            f"drill {k}", s.sessions_dir)
            rps = float(rng.uniform(20, 150))
            result = {"fps": 226.0, "frames": 300, "bounce": {"frame": 30, "xyz": [1.2, 0.7,
                                                                                  0.02]},
                      "detection": {}, "warnings": [], "trajectory": traj, "segments": [
                          {"phase": ph, "frames": [a, b], "spin_rps": rps * f,
                           "axis": [0.0, -1.0, 0.0], "speed_mps": 8.0, "markers_used": 120,
                           "residual_deg": 2.0, "confident": True, "flags": []}
                          for ph, a, b, f in (("pre_bounce", 0, 29, 1.0),
                                              ("post_bounce", 31, 59, 0.8))]}
            store.store_result(conn, serve_id, result, cap / "result.json")
            conn.execute("UPDATE serves SET status = 'done' WHERE id = ?", (serve_id,))
    conn.close()


async def _get(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, host: str,
               path: str, token: str | None) -> int:
    """One keep-alive HTTP/1.1 GET on an open connection; returns the status. A
    bare client: the load generator must not be what is measured (httpx costs
    more CPU per request than the server's health check)."""
    auth = f"Authorization: Bearer {token}\r\n" if token else ""
    writer.write(f"GET {path} HTTP/1.1\r\nHost: {host}\r\n{auth}\r\n".encode())
    await writer.drain()
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    length = next((int(v) for k, _, v in (ln.partition(":") for ln in lines[1:])
                   if k.lower() == "content-length"), None)
    if length is None:
        raise ConnectionError("answer without Content-Length")
    await reader.readexactly(length)
    return status


async def fire(host: str, port: int, token: str, n: int, conc: int
               ) -> tuple[dict[str, list[float]], dict[str, int], float, Counter[str]]:
    paths = ["/api/serves", "/api/health"]
    lat: dict[str, list[float]] = {p: [] for p in paths}
    errors: dict[str, int] = {p: 0 for p in paths}
    kinds: Counter[str] = Counter()
    counter = iter(range(n))

    async def one_client() -> None:
        conn: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None
        for i in counter:
            path = paths[i % 2]
            t0 = time.perf_counter()
            try:
                if conn is None:
                    conn = await asyncio.open_connection(host, port)
                status = await asyncio.wait_for(
                    _get(*conn, f"{host}:{port}", path,
                         token if path == "/api/serves" else None), 30)
                ok = status == 200
                if not ok:
                    kinds[f"HTTP {status}"] += 1
            except (TimeoutError, OSError, asyncio.IncompleteReadError, ValueError) as exc:
                ok, conn = False, None
                kinds[type(exc).__name__] += 1
            lat[path].append(time.perf_counter() - t0)
            if not ok:
                errors[path] += 1
        if conn is not None:
            conn[1].close()

    t0 = time.perf_counter()
    await asyncio.gather(*(one_client() for _ in range(conc)))
    return lat, errors, time.perf_counter() - t0, kinds


async def at_rest(host: str, port: int, token: str, n: int) -> dict[str, list[float]]:
    """``n`` requests per path one after the other on one connection, no job running."""
    reader, writer = await asyncio.open_connection(host, port)
    out: dict[str, list[float]] = {}
    for path, tok in (("/api/serves", token), ("/api/health", None)):
        out[path] = []
        for _ in range(n):
            t0 = time.perf_counter()
            await _get(reader, writer, f"{host}:{port}", path, tok)
            out[path].append(time.perf_counter() - t0)
    writer.close()
    return out


def running(url: str, h: dict[str, str]) -> bool:
    return bool(httpx.get(f"{url}/api/jobs?status=running", headers=h, timeout=30).json())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--requests", type=int, default=2000)
    ap.add_argument("--concurrency", type=int, default=20)
    ap.add_argument("--serves", type=int, default=200, help="stored serves to list from")
    args = ap.parse_args(argv)
    data = Path(tempfile.mkdtemp(prefix="spinscope-load-"))
    seed_serves(data, args.serves)
    with live_server(data, PASSWORD, "--workers", "1", "--sim-frames", "300") as live:
        url, h, tok, port = live.url, live.headers, live.token, live.port
        rest = asyncio.run(at_rest("127.0.0.1", port, tok, 200))
        sid = httpx.post(f"{url}/api/sessions", json={}, headers=h).json()["id"]
        for seed in range(3):  # ~1 min each on the simulated rig: the worker stays busy
            httpx.post(f"{url}/api/serves/capture", headers=h, timeout=30, json={
                "session_id": sid, "top": 8, "bottom": 2, "seed": seed}).raise_for_status()
        t_end = time.time() + 120
        while not running(url, h) and time.time() < t_end:
            time.sleep(0.2)
        busy_before = running(url, h)
        cpu0 = time.process_time()
        lat, errors, wall, kinds = asyncio.run(fire("127.0.0.1", port, tok, args.requests,
                                                    args.concurrency))
        client_cpu = time.process_time() - cpu0
        busy_after = running(url, h)
        print(f"{os.cpu_count()} CPUs; {args.requests} requests, concurrency "
              f"{args.concurrency}, {args.serves} stored serves; a job running at the first "
              f"request: {busy_before}, at the last: {busy_after}")
        print(f"{args.requests / wall:.0f} requests/s over {wall:.1f} s (the load generator "
              f"used {client_cpu:.1f} s of CPU)")
        for path, xs in rest.items():
            ms = np.asarray(xs) * 1000
            print(f"{path:<14} at rest (one at a time, no job): median "
                  f"{np.median(ms):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms")
        print("under load, while the worker runs:")
        print(f"{'path':<14} {'n':>5} {'median ms':>10} {'p95 ms':>8} {'p99 ms':>8} "
              f"{'worst ms':>9} {'errors':>7}")
        met = busy_before and busy_after
        for path, xs in lat.items():
            ms = np.asarray(xs) * 1000
            p50, p95, p99 = np.percentile(ms, [50, 95, 99])
            print(f"{path:<14} {len(ms):>5} {p50:>10.1f} {p95:>8.1f} {p99:>8.1f} "
                  f"{ms.max():>9.1f} {errors[path]:>7}")
            met = met and p99 < TARGET_P99_MS and errors[path] == 0
        for kind, n in kinds.most_common():
            print(f"  error: {n} × {kind}")
        print(f"target p99 < {TARGET_P99_MS:.0f} ms and 0 errors on both, while a job runs: "
              f"{'met' if met else 'NOT met'}")
        return 0 if met else 1


if __name__ == "__main__":
    raise SystemExit(main())
