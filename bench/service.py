"""Service speed: capture request → stored result, and queue throughput.

    python bench/service.py [--workers 2] [--serves 10] [--frames 300] [--detector classical]

Starts the real server (`spinscope serve`) on a temporary data directory with
the simulated camera rig, then (1) captures one serve as soon as the server
is up and times the request until its result is stored, then a second one
alone (the worker warm), (2) queues ``--serves`` captures at once and times
until all are done. Prints both, with the machine's CPU count: the
simulated rig renders every frame, so capture time here is rendering time that
a real camera does not have — it is printed separately.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from live_server import live_server

PASSWORD = "bench-pass-1"


def wait(url: str, h: dict[str, str], job_ids: list[int], timeout: float) -> dict[int, dict]:
    done: dict[int, dict] = {}
    t_end = time.time() + timeout
    while len(done) < len(job_ids) and time.time() < t_end:
        for j in job_ids:
            if j in done:
                continue
            job = httpx.get(f"{url}/api/jobs/{j}", headers=h, timeout=30).json()
            if job["status"] in ("done", "failed"):
                done[j] = job
        time.sleep(0.5)
    if len(done) < len(job_ids):
        raise TimeoutError(f"{len(job_ids) - len(done)} jobs not finished after {timeout} s")
    return done


def _render_alone(out: Path, frames: int, back: Any) -> None:
    from spinscope.sim.simulate import SimConfig, simulate_capture

    t = time.perf_counter()
    simulate_capture(out, SimConfig(frames=frames, seed=5), workers=2, frames_as="npy")
    back.put(time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--serves", type=int, default=10)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--detector", default="learned")
    args = ap.parse_args(argv)
    data = Path(tempfile.mkdtemp(prefix="spinscope-bench-"))
    try:  # its recordings: 2.7 GB a 300-frame serve, which filled a disk once
        with live_server(data, PASSWORD, "--workers", str(args.workers), "--sim-frames",
                         str(args.frames), "--detector", args.detector) as live:
            url, h = live.url, live.headers
            sid = httpx.post(f"{url}/api/sessions", json={}, headers=h).json()["id"]

            def capture(seed: int) -> int:
                r = httpx.post(f"{url}/api/serves/capture", headers=h, timeout=30, json={
                    "session_id": sid, "top": 8, "bottom": 2, "seed": seed})
                r.raise_for_status()
                return int(r.json()["job"]["id"])

            t0 = time.perf_counter()
            j = capture(1)
            job = wait(url, h, [j], 900)[j]
            latency = time.perf_counter() - t0
            # Stage split from the server log is not needed: time the capture alone.
            print(f"{os.cpu_count()} CPUs, {args.workers} worker(s), {args.frames}-frame serves, "
                  f"detector {args.detector}")
            print(f"one serve: capture request → stored result {latency:.1f} s "
                  f"(status {job['status']}; the first, asked for as the server started)")
            t0 = time.perf_counter()
            j = capture(2)
            job = wait(url, h, [j], 900)[j]
            print(f"the next serve alone: {time.perf_counter() - t0:.1f} s "
                  f"(status {job['status']})")
            t1 = time.perf_counter()
            jobs = [capture(100 + k) for k in range(args.serves)]
            results = wait(url, h, jobs, 3600)
            total = time.perf_counter() - t1
            ok = sum(1 for r in results.values() if r["status"] == "done")
            print(f"{args.serves} queued serves: all done in {total:.1f} s → "
                  f"{args.serves / total * 60:.2f} serves/min, {total / args.serves:.1f} s per "
                  f"serve ({ok}/{args.serves} succeeded)")
            # As the service's worker renders: a new daemonic process, the two
            # views in two threads, raw streams, its first serve (halls included).
            ctx = mp.get_context("spawn")
            back = ctx.Queue()
            p = ctx.Process(target=_render_alone, args=(data / "render-only", args.frames, back),
                            daemon=True)
            p.start()
            took = back.get(timeout=900)
            p.join()
            print(f"of which rendering one simulated serve alone takes {took:.1f} s (a daemonic "
                  f"process as a worker, raw streams, its halls included): time a real camera "
                  f"does not spend")
    finally:
        shutil.rmtree(data, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
