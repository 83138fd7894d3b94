"""Table corners found for you: how often the proposal lands on the true corners.

    python bench/corners.py [--halls 24] [--json out.json] [--keep DIR]

Renders ``--halls`` random empty halls (``spinscope.sim.halls``: rig 1.3–3.2 m
behind the table, 0.5–1.2 m high, off-centre up to 25 cm, lenses zoomed
0.8–1.1×; five table colours; brightness 0.55–1.4, light falling off up to
50 % along the table, a lamp's spot up to +80 %; sensor noise 1–4 DN, some
Bayer, some JPEG; both net posts with their clamps over the sides), runs
``propose_corners`` on the two frames and compares every proposed corner with
the exact projection of the table's corner. Prints per hall the worst corner
error per view and the score, then the share of corners within 2 px (target
≥ 95 %) and the error quantiles.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "backend"))

from spinscope.calibrate.table import CornerProposalError, propose_corners
from spinscope.sim.halls import hall_frames, random_hall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--halls", type=int, default=24)
    ap.add_argument("--first", type=int, default=0, help="seed of the first hall")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--keep", type=Path, help="keep each hall's frames here and reuse them "
                    "on later runs (the renders take most of the time)")
    a = ap.parse_args()
    errors: list[float] = []
    rows = []
    failed = 0
    t_total = 0.0
    print(f"{'hall':>4}  {'table':<10} {'left worst px':>13} {'right worst px':>14} "
          f"{'score':>6}  {'3D rms mm':>9}")
    for seed in range(a.first, a.first + a.halls):
        hall = random_hall(seed)
        tag = hashlib.sha1(np.round(hall.rig.table_corners_px["left"], 3).tobytes()).hexdigest()[:8]
        cached = {v: a.keep / f"hall{seed:02d}_{tag}_{v}.png" for v in ("left", "right")} \
            if a.keep else {}
        if cached and all(p.exists() for p in cached.values()):
            frames = {v: cv2.imread(str(p)) for v, p in cached.items()}
        else:
            frames = hall_frames(hall)
            if a.keep:
                a.keep.mkdir(parents=True, exist_ok=True)
                for v, img in frames.items():
                    cv2.imwrite(str(cached[v]), img)
        t0 = time.perf_counter()
        try:
            prop = propose_corners(hall.rig, frames["left"], frames["right"])
        except CornerProposalError as exc:
            t_total += time.perf_counter() - t0
            failed += 1
            errors += [np.inf] * 8
            rows.append({"hall": seed, "table": hall.table, "error": str(exc)})
            print(f"{seed:>4}  {hall.table:<10} refused: {exc}")
            continue
        t_total += time.perf_counter() - t0
        assert hall.rig.table_corners_px is not None
        err = {v: np.linalg.norm(getattr(prop, v) - hall.rig.table_corners_px[v], axis=1)
               for v in ("left", "right")}
        errors += [float(e) for v in err for e in err[v]]
        rows.append({"hall": seed, "table": hall.table, "describe": hall.describe(),
                     "error_px": {v: np.round(e, 3).tolist() for v, e in err.items()},
                     "score": prop.score, "rms_mm": prop.rms_mm})
        print(f"{seed:>4}  {hall.table:<10} {err['left'].max():13.2f} {err['right'].max():14.2f} "
              f"{prop.score:6.2f}  {prop.rms_mm:9.1f}")
    e = np.array(errors)
    within = float(np.mean(e <= 2.0))
    finite = e[np.isfinite(e)]
    print(f"\n{a.halls} halls, {len(e)} corners: {100 * within:.1f} % within 2 px (target ≥ 95 %); "
          f"{failed} halls refused")
    if len(finite):
        print(f"corner error px: median {np.median(finite):.2f}, p90 "
              f"{np.percentile(finite, 90):.2f}, p99 {np.percentile(finite, 99):.2f}, worst "
              f"{finite.max():.2f}")
    print(f"proposal time: {t_total / a.halls:.2f} s per hall (both views) on this machine")
    if a.json:
        a.json.write_text(json.dumps({"within_2px": within, "halls": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
