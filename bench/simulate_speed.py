"""Render time of a simulated 500-frame stereo serve (target ≤ 60 s on 2 cores).

    python bench/simulate_speed.py [--frames 500] [--keep DIR]

Prints the wall time, the per-frame cost and the disk use of the capture.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from spinscope.sim.simulate import SimConfig, simulate_capture


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--keep", type=Path, help="keep the capture here instead of deleting it")
    a = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="spinscope-bench-"))
    out = a.keep or root / "serve"
    try:
        for label, config in [
            ("clean 8/2", SimConfig(frames=a.frames, seed=1)),
            ("distractor+orange box", SimConfig(frames=a.frames, seed=2, top=2, bottom=8,
                                                appearance=SimConfig().appearance.__class__(
                                                    distractor=True, orange_object=True))),
        ]:
            target = out if label.startswith("clean") else root / "serve2"
            t0 = time.perf_counter()
            simulate_capture(target, config, workers=2)
            dt = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in target.rglob("*") if p.is_file())
            print(f"{label:<24} {a.frames} frames x 2 views: {dt:6.1f} s  "
                  f"({1000 * dt / a.frames:5.1f} ms per stereo frame, {size / 1e9:.2f} GB)")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
