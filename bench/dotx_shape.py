"""Can a classical shape feature tell the dot from the X better than the
learned detector's own two heat maps? (issue 22's dot/X identity)

    python bench/dotx_shape.py [--frames 120]

Renders the ≤ 1 ms serves of ``bench/detection.py`` and two more seeds of
each, runs the learned detector, and for every blob found on a facing marker
measures, on the frame itself around the blob (foreshortening undone, the
ball's local brightness as the reference): the ink mass, the peak darkness,
their ratio (fill), the 4-fold and 2-fold angular moments (an X's arms), the
radial spread, and the blob's distance from the ball centre. It prints each
feature's median and 10–90 % range for dots and for Xs, then the share right
on held-out appearances (leave one appearance out, logistic regression) for
the detector's kind logit alone, the shape features alone, and both.

Measured on 2026-12-18 (9 serves, 1267 blobs, ball radius median 8.6 px):
the detector alone 79.6 %, the shape features alone 57.0 %, both 77.9 %.
At these sizes (an X is ~5 px across with a 1 px stroke) the shape adds
nothing the heat maps do not already hold; the errors sit at the silhouette
(see ``bench/detection.py``'s split by position).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection import FACING_COS, SERVES, config_for, marker_blobs
from spinscope.pipeline.analyze import AnalysisOptions
from spinscope.pipeline.detection import make_detector
from spinscope.sim.simulate import image_truth, plan_flight, render_frames, true_rig


def features(gray: np.ndarray, bu: float, bv: float, R: float, mu: float, mv: float) -> list[float]:
    H, W = gray.shape
    rad = min(math.hypot(mu - bu, mv - bv) / max(R, 1e-6), 0.98)
    cosf = math.sqrt(1 - rad * rad)
    half = int(math.ceil(0.45 * R)) + 2
    x0, x1 = int(mu) - half, int(mu) + half + 1
    y0, y1 = int(mv) - half, int(mv) + half + 1
    if x0 < 0 or y0 < 0 or x1 > W or y1 > H:
        return []
    patch = gray[y0:y1, x0:x1]
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(float)
    dx, dy = xx - mu, yy - mv
    # local ball brightness: the ball ring outside the marker neighbourhood
    bx0, bx1 = max(int(bu - R), 0), min(int(bu + R) + 1, W)
    by0, by1 = max(int(bv - R), 0), min(int(bv + R) + 1, H)
    byy, bxx = np.mgrid[by0:by1, bx0:bx1].astype(float)
    ball = gray[by0:by1, bx0:bx1]
    ring = (np.hypot(bxx - bu, byy - bv) < 0.85 * R) & (np.hypot(bxx - mu, byy - mv) > 0.45 * R)
    if ring.sum() < 5:
        return []
    bright = float(np.percentile(ball[ring], 60))
    D = np.clip(bright - patch, 0, None) / max(bright, 1.0)
    # undo the foreshortening: stretch the radial component by 1 / cos
    er = np.array([mu - bu, mv - bv]) / max(math.hypot(mu - bu, mv - bv), 1e-6)
    a = (dx * er[0] + dy * er[1]) / max(cosf, 0.2)
    b = -dx * er[1] + dy * er[0]
    rr = np.hypot(a, b) / R
    th = np.arctan2(b, a)
    inside = rr < 0.4
    w = D * inside
    mass = float(w.sum()) / (R * R) / max(cosf, 0.2)
    if mass <= 1e-6:
        return []
    peak = float(cv2.GaussianBlur(D.astype(np.float32), (3, 3), 0).max())
    ring_w = w * (rr > 0.08)
    m4 = abs(np.sum(ring_w * np.exp(4j * th))) / max(ring_w.sum(), 1e-9)
    m2 = abs(np.sum(ring_w * np.exp(2j * th))) / max(ring_w.sum(), 1e-9)
    # radial profile: share of the darkness beyond 0.15 R (the X's arms reach out)
    outer = float((w * (rr > 0.15)).sum()) / max(float(w.sum()), 1e-9)
    r2 = float((w * rr**2).sum()) / max(float(w.sum()), 1e-9)
    fill = mass / max(peak, 1e-3)
    return [mass, peak, m4, m2, outer, r2, fill, rad]


def collect(name: str, spec: dict, frames: int) -> list[dict]:
    config = config_for(spec, frames)
    rig = true_rig(config)
    _l, flight, _ = plan_flight(config, rig)
    fr = [(l, r) for _i, l, r in render_frames(config)]
    truth = [{v: image_truth(config, rig, flight, v, i) for v in ("left", "right")}
             for i in range(len(fr))]
    det = make_detector("learned")
    n_bg = min(len(fr), AnalysisOptions().background_samples)
    idx = np.unique(np.linspace(0, len(fr) - 1, n_bg).round().astype(int))
    det.prepare([fr[i][0] for i in idx], [fr[i][1] for i in idx])
    rows = []
    for i, (left, right) in enumerate(fr):
        pair = det.detect(i, left, right)
        for k, view in enumerate(("left", "right")):
            lab, d = truth[i][view], pair[k]
            if lab is None or d.ball is None:
                continue
            if math.hypot(d.ball.u - lab["u"], d.ball.v - lab["v"]) > max(lab["r"], 3):
                continue
            gray = cv2.cvtColor((left, right)[k], cv2.COLOR_BGR2GRAY).astype(np.float32)
            facing = [(kind, *lab[kind][:2]) for kind in ("dot", "x") if lab[kind][2] > FACING_COS]
            for u, v, called, logit in marker_blobs(d):
                near = [(math.hypot(u - mu, v - mv), kind) for kind, mu, mv in facing]
                if not near or min(near)[0] > 0.5 * lab["r"]:
                    continue
                f = features(gray, d.ball.u, d.ball.v, d.ball.radius_px, u, v)
                if not f:
                    continue
                rows.append({"serve": name, "true": min(near)[1], "called": called,
                             "logit": logit, "f": f, "R": d.ball.radius_px})
    return rows


NAMES = ["mass", "peak", "m4", "m2", "outer", "r2", "fill", "rad"]


def logreg(X: np.ndarray, y: np.ndarray, l2: float = 1e-2, it: int = 60) -> np.ndarray:
    w = np.zeros(X.shape[1])
    for _ in range(it):
        p = 1 / (1 + np.exp(-X @ w))
        g = X.T @ (p - y) / len(y) + l2 * w
        h = (X * (p * (1 - p))[:, None]).T @ X / len(y) + l2 * np.eye(X.shape[1])
        w -= np.linalg.solve(h, g)
    return w


def design(F: np.ndarray, own: np.ndarray, which: tuple[str, ...]) -> np.ndarray:
    cols = [np.ones(len(F))]
    if "own" in which:
        cols.append(own)
    if "shape" in which:
        logs = np.log(np.clip(F[:, [0, 1, 6]], 1e-4, None))
        cols += [logs[:, 0], logs[:, 1], logs[:, 2], F[:, 2], F[:, 3], F[:, 4], F[:, 5], F[:, 7]]
    return np.stack(cols, 1)


def report(rows: list[dict]) -> None:
    y = np.array([r["true"] == "dot" for r in rows], float)
    own = np.array([r["logit"] if r["called"] == "dot" else -r["logit"] for r in rows])
    F = np.array([r["f"] for r in rows])
    serve = np.array([r["serve"].split("-s")[0] for r in rows])
    R = np.array([r["R"] for r in rows])
    right = 100 * ((own > 0) == (y > 0)).mean()
    print(f"{len(rows)} blobs ({int(y.sum())} on the dot), ball radius median "
          f"{np.median(R):.1f} px; the detector right on {right:.1f} %")
    for j, n in enumerate(NAMES):
        a, b = F[y == 1, j], F[y == 0, j]
        print(f"  {n:6s} dot {np.median(a):.4f} [{np.percentile(a, 10):.4f}, "
              f"{np.percentile(a, 90):.4f}]   X {np.median(b):.4f} [{np.percentile(b, 10):.4f}, "
              f"{np.percentile(b, 90):.4f}]")
    for which in (("own",), ("shape",), ("own", "shape")):
        X = design(F, own, which)
        X[:, 1:] = (X[:, 1:] - X[:, 1:].mean(0)) / (X[:, 1:].std(0) + 1e-9)
        right, per = 0, {}
        for s in sorted(set(serve)):
            tr, te = serve != s, serve == s
            w = logreg(X[tr], y[tr])
            ok = (X[te] @ w > 0) == (y[te] > 0)
            right += int(ok.sum())
            per[str(s)] = round(100 * float(ok.mean()), 1)
        print(f"  {' + '.join(which):<12} held-out right {100 * right / len(y):.1f} %  {per}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=120)
    args = ap.parse_args(argv)
    specs = [(n, s) for n, s in SERVES if config_for(s, 1).appearance.exposure_s <= 1e-3]
    extra = [(f"{n}-s{k}", {**s, "seed": s["seed"] + 100 * k}) for n, s in specs for k in (1, 2)]
    rows: list[dict] = []
    for n, s in specs + extra:
        got = collect(n, s, args.frames)
        print(f"  {n}: {len(got)} blobs", file=sys.stderr, flush=True)
        rows += got
    report(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
