"""Live session mode's serve cutter on streams of simulated serves that vary what a hall varies.

    python bench/live_cutter.py [--frames 300] [--keep DIR]

Each case renders one serve (raw streams), then feeds the cutter a stream:
0.3 s of the empty hall (the serve's first frame, new noise and flicker each
frame), the serve, 0.5 s of the empty hall again, the serve once more, and
0.5 s of empty hall. For each case it prints the cuts found, where each
starts and ends against the frames the ball is truly in the left view
(truth), the share of those frames inside the cut, the serves missed and the
false cuts, and the cutter's cost per frame. A cut is right when it holds
the whole flight in view — the longest run of consecutive frames with the
ball in the left view (a ball can peep back into a corner of the view for a
few frames after it has left; those are counted in the share, not required)
— and starts at most 10 frames before the ball is first seen.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from spinscope.capture import open_capture
from spinscope.live import ServeCutter, mouth_window
from spinscope.sim.render import Appearance
from spinscope.sim.scene import RigPlacement
from spinscope.sim.simulate import SimConfig, simulate_capture

CASES = [  # name, SimConfig changes, Appearance changes
    ("topspin 8/2", {}, {}),
    ("backspin 3/9", {"top": 3, "bottom": 9}, {}),
    ("side +45", {"top": 6, "bottom": 3, "angle_deg": 45}, {}),
    ("serve long, no bounce", {"bounce_x": -0.3}, {}),
    ("person walking behind", {}, {"distractor": True, "orange_object": True}),
    ("flicker 35 %, noise 4 DN", {}, {"flicker": 0.35, "noise_sigma": 4.0}),
    ("dim hall (0.5x)", {}, {"brightness": 0.5}),
    ("far rig", {"placement": RigPlacement(behind_m=4.7, height_m=1.0, aim_x_m=1.0)}, {}),
    ("white ball, 0.5 ms", {}, {"ball_colour": "white", "exposure_s": 5e-4}),
]


def idle(frame: np.ndarray, n: int, rng: np.random.Generator, flicker: float, noise: float):
    base = frame.astype(np.float32)
    for k in range(n):
        gain = 1 + flicker * np.sin(2.3 * k + 0.7)
        yield np.clip(base * gain + rng.normal(0, noise, base.shape[:2])[..., None], 0,
                      255).astype(np.uint8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--keep", type=Path)
    a = ap.parse_args()
    root = a.keep or Path(tempfile.mkdtemp(prefix="spinscope-cutter-"))
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        for k, (name, cfg, look) in enumerate(CASES):
            app_kwargs = dict(look)
            if "brightness" in app_kwargs and not hasattr(Appearance(), "brightness"):
                print(f"  [{name}] skipped: the renderer has no brightness knob",
                      file=sys.stderr)
                continue
            out = root / f"case-{k}"
            if not out.with_name(out.name + ".truth.json").is_file():
                shutil.rmtree(out, ignore_errors=True)
                simulate_capture(out, SimConfig(frames=a.frames, seed=40 + k,
                                                appearance=Appearance(**app_kwargs), **cfg),
                                 workers=2, frames_as="npy")
            truth = json.loads(out.with_name(out.name + ".truth.json").read_text())
            seen = [f["frame"] for f in truth["frames"] if f["in_view"]["left"]]
            runs: list[list[int]] = []
            for f in seen:
                if runs and f == runs[-1][-1] + 1:
                    runs[-1].append(f)
                else:
                    runs.append([f])
            flight = max(runs, key=len)
            cap = open_capture(out)
            frames = [np.asarray(cap.left.read(i)) for i in range(cap.frame_count)]
            rng = np.random.default_rng(k)
            ap_ = Appearance(**app_kwargs)
            fl, nz = ap_.flicker, max(ap_.noise_sigma, 0.5)
            fps = cap.meta.fps
            gap0, gap = int(0.3 * fps), int(0.5 * fps)
            starts = [gap0, gap0 + len(frames) + gap]
            stream = [*idle(frames[0], gap0, rng, fl, nz), *frames,
                      *idle(frames[0], gap, rng, fl, nz), *frames,
                      *idle(frames[0], gap, rng, fl, nz)]
            cutter = ServeCutter(mouth_window(cap.rig), fps)
            cuts = []
            t0 = time.perf_counter()
            for i, f in enumerate(stream):
                c = cutter.push(i, f)
                if c is not None:
                    cuts.append(c)
            ms = (time.perf_counter() - t0) / len(stream) * 1e3
            right, false = 0, 0
            spans = []
            for c in cuts:
                s = next((s for s in starts if c.first <= s + max(seen) and c.last >= s +
                          min(seen)), None)
                if s is None:
                    false += 1
                    continue
                inside = sum(c.first <= s + f <= c.last for f in seen) / len(seen)
                ok = c.first <= s + flight[0] and c.last >= s + flight[-1] and \
                    c.first >= s + min(seen) - 10
                right += ok
                spans.append(f"{c.first - s - flight[0]:+d}/{c.last - s - flight[-1]:+d} "
                             f"({100 * inside:.0f} %)")
            rows.append((name, len(flight), right, 2 - right, false, cutter.dropped, spans, ms))
            print(f"  [{name}] cuts {len(cuts)}, right {right}/2", file=sys.stderr, flush=True)
    finally:
        if not a.keep:
            shutil.rmtree(root, ignore_errors=True)
    print(f"{'case':<28}{'flight':>8}{'right':>7}{'missed':>8}{'false':>7}{'dropped':>9}"
          f"  start/end vs in view (frames, share inside)   ms/frame")
    for name, nv, r, m, f, d, spans, ms in rows:
        print(f"{name:<28}{nv:>8}{r:>7}{m:>8}{f:>7}{d:>9}  {', '.join(spans):<44}{ms:8.2f}")
    total_r = sum(r[2] for r in rows)
    print(f"right {total_r} of {2 * len(rows)} serves; false cuts {sum(r[4] for r in rows)}")


if __name__ == "__main__":
    main()
