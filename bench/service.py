"""Service speed: capture request → stored result, and queue throughput.

    python bench/service.py [--workers 2] [--serves 10] [--frames 300] [--detector classical]

Starts the real server (`spinscope serve`) on a temporary data directory with
the simulated camera rig, then (1) captures one serve as soon as the server
is up and times the request until its result is stored, then a second one
alone (the worker warm), (2) queues ``--serves`` captures at once and times
until all are done. Prints both, with the machine's CPU count and each
serve's time per stage in the worker (recorded, measured, stored, trimmed:
its log lines). The simulated rig renders every frame, so capture time here
is rendering time that a real camera does not have; it is also printed
alone.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import re
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from host import host_line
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
    from spinscope.service.cameras import CaptureRequest, SimulatedCameraRig

    t = time.perf_counter()  # the worker's camera rig, its look and its threads
    SimulatedCameraRig().capture(CaptureRequest(8, 2, 0, frames=frames, seed=5), out)
    back.put(time.perf_counter() - t)


STAGE = re.compile(r"job (\d+): (.*)$")


def stages(log: Path) -> dict[int, dict[str, float]]:
    """Each job's seconds per stage, from the worker's "job N: recorded in
    X s, measured in Y s, …" log lines."""
    out: dict[int, dict[str, float]] = {}
    for line in log.read_text(errors="replace").splitlines():
        m = STAGE.search(line)
        if m:
            parts = (p.split(" in ") for p in m.group(2).split(", "))
            out[int(m.group(1))] = {k: float(v.rstrip(" s")) for k, v in parts}
    return out


def split(got: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.1f} s" for k, v in got.items())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--serves", type=int, default=10)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--detector", default="learned")
    args = ap.parse_args(argv)
    data = Path(tempfile.mkdtemp(prefix="spinscope-bench-"))
    try:  # its recordings: 0.9 GB a 300-frame serve (2.7 GB as BGR, which filled a disk once)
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
            first = j
            print(host_line())
            print(f"{os.cpu_count()} CPUs, {args.workers} worker(s), {args.frames}-frame serves, "
                  f"detector {args.detector}")
            print(f"one serve: capture request → stored result {latency:.1f} s "
                  f"(status {job['status']}; the first, asked for as the server started)")
            t0 = time.perf_counter()
            j = capture(2)
            job = wait(url, h, [j], 900)[j]
            print(f"the next serve alone: {time.perf_counter() - t0:.1f} s "
                  f"(status {job['status']})")
            alone = j
            t1 = time.perf_counter()
            jobs = [capture(100 + k) for k in range(args.serves)]
            results = wait(url, h, jobs, 3600)
            total = time.perf_counter() - t1
            ok = sum(1 for r in results.values() if r["status"] == "done")
            print(f"{args.serves} queued serves: all done in {total:.1f} s → "
                  f"{args.serves / total * 60:.2f} serves/min, {total / args.serves:.1f} s per "
                  f"serve ({ok}/{args.serves} succeeded)")
            t_end = time.time() + 60  # the worker logs a job's stages once it is trimmed
            while not set(jobs) <= set(got := stages(data / "server.log")) \
                    and time.time() < t_end:
                time.sleep(0.5)
            for name, k in (("the first serve", first), ("the next serve alone", alone)):
                if k in got:
                    print(f"  {name}, in the worker: {split(got[k])}")
            queued = [got[k] for k in jobs if k in got]
            if queued:
                med = {s: statistics.median(q[s] for q in queued) for s in queued[0]
                       if all(s in q for q in queued)}
                print(f"  a queued serve, in the worker (median of {len(queued)}): {split(med)}")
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
                  f"process as a worker, the worker's camera rig, its halls included): time a "
                  f"real camera does not spend")
    finally:
        shutil.rmtree(data, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
