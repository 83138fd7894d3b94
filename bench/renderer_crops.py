"""Ball crops of both renderers side by side, for the eye.

    python bench/renderer_crops.py [--out docs/img/renderers.png] [--per-serve 3]

For each of the Cycles tier's held-out serves (``bench/accuracy.py --tier
cycles``; rendered once into ``.cache/bench-cycles``), takes frames spread over
the flight and puts the left camera's crop around the ball from Cycles next
to the same frame from spinscope's own renderer (same serve, same flight,
same rig), each 4× enlarged, with the true ball outline and the facing
markers' true centres drawn in (green: ball, red: dot, blue: X).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

import accuracy
from spinscope.capture import open_capture
from spinscope.sim.simulate import image_truth, plan_flight, true_rig, view_renderer

HALF = 24  # crop half-size, px


def crop(img: np.ndarray, u: float, v: float) -> np.ndarray:
    pad = cv2.copyMakeBorder(img, HALF, HALF, HALF, HALF, cv2.BORDER_CONSTANT)
    x, y = int(round(u)) + HALF, int(round(v)) + HALF
    return pad[y - HALF:y + HALF, x - HALF:x + HALF]


def annotate(c: np.ndarray, lab: dict, u0: int, v0: int, scale: int = 4) -> np.ndarray:
    big = cv2.resize(c, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def at(u: float, v: float) -> tuple[int, int]:
        return (int((u - u0 + HALF + 0.5) * scale), int((v - v0 + HALF + 0.5) * scale))

    cv2.circle(big, at(lab["u"], lab["v"]), int(lab["r"] * scale), (0, 200, 0), 1)
    for kind, colour in (("dot", (0, 0, 255)), ("x", (255, 0, 0))):
        mu, mv, cos = lab[kind]
        if cos > 0.2:
            cv2.circle(big, at(mu, mv), 3, colour, -1)
    return big


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("docs/img/renderers.png"))
    ap.add_argument("--per-serve", type=int, default=3)
    ap.add_argument("--serves", type=int, default=5)
    a = ap.parse_args()
    root = Path(".cache/bench-cycles") / "d0"
    rows = []
    for i, case in enumerate(accuracy.CYCLES[:a.serves]):
        n = accuracy.CYCLES_FRAMES
        if accuracy.simulated(case, i, n, root, keep=True) is None:
            continue
        config = accuracy.config_for(case, i, n)
        rig = true_rig(config)
        _launch, flight, _ = plan_flight(config, rig)
        frames = [k for k in range(n) if image_truth(config, rig, flight, "left", k)]
        pick = [frames[int(j)] for j in np.linspace(len(frames) * 0.15, len(frames) * 0.85,
                                                     a.per_serve)]
        capture = open_capture(root / case.name)
        cycles_frames = {k: left for k, left, _right in capture.frames() if k in pick}
        ours = view_renderer(replace(config, renderer="spinscope"), rig, "left", flight)
        cells = []
        for k in pick:
            lab = image_truth(config, rig, flight, "left", k)
            assert lab is not None
            u0, v0 = int(round(lab["u"])), int(round(lab["v"]))
            pair = [annotate(crop(img, lab["u"], lab["v"]), lab, u0, v0)
                    for img in (cycles_frames[k], ours.frame(k))]
            cells.append(np.hstack([pair[0], np.full((pair[0].shape[0], 4, 3), 255, np.uint8),
                                    pair[1]]))
            cells.append(np.full((cells[-1].shape[0], 16, 3), 255, np.uint8))
        row = np.hstack(cells[:-1])
        label = np.full((22, row.shape[1], 3), 255, np.uint8)
        cv2.putText(label, f"{case.name}: Cycles | spinscope, frames {pick}", (4, 16),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        rows += [label, row]
        print(f"  {case.name}: frames {pick}", file=sys.stderr)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    width = max(r.shape[1] for r in rows)
    rows = [cv2.copyMakeBorder(r, 0, 0, 0, width - r.shape[1], cv2.BORDER_CONSTANT,
                               value=(255, 255, 255)) for r in rows]
    cv2.imwrite(str(a.out), np.vstack(rows))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
