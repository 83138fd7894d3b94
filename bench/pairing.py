"""Streams out of step or swapped: does the stereo stage find how they pair?

    python bench/pairing.py [--frames 220] [--only NAME] [--json FILE]

Renders six simulated serves (raw streams, in memory afterwards) and
analyses each as recorded, then as a real rig can break FORMATS.md's "frame i
of both streams shows one instant, the stream named left is the left
camera's" with no timestamp to show it: the right stream 1, −1, 3 or −5
frames apart (a camera that lost its first frames, two videos started apart),
the views swapped (cables or serial numbers mixed up), and the right camera's
frame 60 lost mid-way. For each it prints the pairing found
(``right_frame_offsets`` steps, swapped), the readings beside the same
serve's in step, whether each is confident, and the worst difference over
the confident readings. The truth of every variant is known by construction.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

from spinscope.capture import open_capture
from spinscope.pipeline.analyze import MemoryPairs, analyze_frames
from spinscope.sim.scene import RigPlacement
from spinscope.sim.simulate import CalibrationError, SimConfig, simulate_capture

SERVES: list[tuple[str, dict[str, Any], float | None]] = [  # name, SimConfig, exposure
    ("topspin 8/2", dict(top=8, bottom=2, seed=5), None),
    ("far rig, backspin 2/8", dict(top=2, bottom=8, seed=6, placement=RigPlacement(
        behind_m=4.7, height_m=1.0, aim_x_m=1.0)), None),
    ("side 35°", dict(top=7, bottom=4, angle_deg=35, seed=7), None),
    ("near-still 3/3", dict(top=3, bottom=3, seed=8), None),
    ("136 rps, 3 ms", dict(top=9, bottom=2, seed=9, spin_scale=1.6), 3e-3),
    # The hard tier's rig.json (0.5 % focal, 2 px, 0.1° off) and 0.3 ms of skew.
    ("rig off, 0.3 ms skew", dict(top=7, bottom=3, seed=10, trigger_skew_s=3e-4,
                                  calibration_error=CalibrationError(
                                      focal_rel=0.005, principal_px=2.0, rotation_deg=0.1,
                                      click_px=0.5)), None),
]

LOST_AT = 60


def variants(left: list[Any], right: list[Any]) -> list[tuple[str, list[Any], Any]]:
    """(name, frame pairs, the pairing expected as (steps, swapped))."""
    out: list[tuple[str, list[Any], Any]] = [("in step", list(zip(left, right, strict=True)),
                                              (((0, 0),), False))]
    for k in (1, -1, 3, -5):  # the right stream k frames late: right f shows instant f + k
        pairs = list(zip(left[:len(left) - k], right[k:], strict=True)) if k >= 0 else \
            list(zip(left[-k:], right[:len(right) + k], strict=True))
        out.append((f"right {k:+d} frames", pairs, (((0, -k),), False)))
    out.append(("swapped", list(zip(right, left, strict=True)), (((0, 0),), True)))
    lost = right[:LOST_AT] + right[LOST_AT + 1:]
    out.append((f"right frame {LOST_AT} lost", list(zip(left[:len(lost)], lost, strict=True)),
                (((0, 0), (LOST_AT, -1)), False)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=220)
    ap.add_argument("--only", help="run only the serves whose name contains this")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []
    found = total = 0
    worst = 0.0
    with tempfile.TemporaryDirectory(prefix="spinscope-pairing-") as tmp:
        for n, (name, cfg, exposure) in enumerate(SERVES):
            if args.only and args.only not in name:
                continue
            config = SimConfig(frames=args.frames, **cfg)
            if exposure:
                config = replace(config, appearance=replace(config.appearance,
                                                            exposure_s=exposure))
            simulate_capture(Path(tmp) / f"s{n}", config, frames_as="npy")
            cap = open_capture(Path(tmp) / f"s{n}")
            left = [cap.left.read(i) for i in range(cap.frame_count)]
            right = [cap.right.read(i) for i in range(cap.frame_count)]
            base: dict[str, float] = {}
            for label, pairs, (steps, swapped) in variants(left, right):
                a = analyze_frames(MemoryPairs(pairs), cap.rig, cap.meta.fps,
                                   exposure_s=cap.meta.exposure_s)
                p = a.pairing
                assert p is not None
                got_steps = tuple(p.steps)
                right_pairing = (p.swapped == swapped and len(got_steps) == len(steps) and all(
                    g[1] == s[1] and abs(g[0] - s[0]) <= 1
                    for g, s in zip(got_steps, steps, strict=True)))
                total += 1
                found += right_pairing
                readings = {seg["phase"]: (seg.get("spin_rps"), bool(seg.get("confident")))
                            for seg in a.result()["segments"]}
                if label == "in step":
                    base = {ph: r for ph, (r, _) in readings.items() if r is not None}
                diffs = [abs(r - base[ph]) for ph, (r, conf) in readings.items()
                         if conf and r is not None and ph in base]
                worst = max([worst, *diffs])
                text = "  ".join(f"{ph[:4]} {r:7.2f}{'' if conf else ' (doubt)'}"
                                 if r is not None else f"{ph[:4]} —"
                                 for ph, (r, conf) in readings.items())
                print(f"{name:24s} {label:22s} pairing {'right' if right_pairing else 'WRONG'}"
                      f" {list(got_steps)}{' swapped' if p.swapped else ''}   {text}",
                      flush=True)
                rows.append({"serve": name, "variant": label, "steps": got_steps,
                             "swapped": p.swapped, "pairing_right": right_pairing,
                             "readings": readings})
    print(f"\npairing found: {found} of {total}; confident readings differ from the serve in "
          f"step by at most {worst:.3f} rps")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0 if found == total else 1


if __name__ == "__main__":
    sys.exit(main())
