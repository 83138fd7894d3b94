"""2D detection quality and speed: the learned detector beside the classical one.

    python bench/detection.py [--detectors learned,classical] [--frames 200] [--json]
                              [--renderer spinscope|cycles] [--model-dir DIR]

Renders a fixed, seeded set of serves in memory (strong flicker and noise, long
exposure blur with Bayer + JPEG, a walking person and an orange box, a white
ball on a far rig, small markers) and runs each detector over every frame
pair, exactly as the pipeline does (``prepare`` on the background samples,
then ``detect`` frame by frame). Over the frames where the ball is in view it
prints per detector, in one table: ball found per view (%), ball centre error
(median / p95 px), false balls per 100 frame-views, dot and X found where they
face the camera (%), marker centre error (median / p95 px), false markers
(reported where that marker is clearly hidden or over half a radius away) per
100 balls found, and frame-views
per second for the whole detector on this machine. The truth comes from the
simulator's flight and true rig, never from a detector.

A facing marker is not always in the picture: a long exposure smears it over
its circle of latitude. So each serve is also rendered without noise, with and
without markers, and a facing marker counts as *visible* where its darkening
(3 × 3 mean, within half a radius of its mid-exposure centre) is at least
three times the noise of that mean over the ball (Bayer and JPEG artefacts
included); "found where visible" separates the detector's misses from the
physics'. ``--no-visibility`` skips those two extra renders.

``--renderer cycles`` runs the same figures on the ten held-out serves that
Blender's path tracer renders (``bench/accuracy.py``'s cycles tier, in four
halls no training serve used: LED panels, windows, spotlights, glossy and
matt balls with a seam, logo and wear, grey glossy ink with bled edges,
vignetting and defocus); their captures are rendered once into
``.cache/bench-cycles`` (``make cycles`` first; ~2 min per serve) and read
back from there. The visibility renders need spinscope's renderer, so that
column is left out there.

The dot/X identity (every marker blob found on a facing marker, by the kind
the detector's evidence decides) is printed per serve and view, with the kind
logit's calibration and the share right by where the blob sits on the ball:
within 0.6 radii of the centre, 0.6–0.85, and beyond 0.85, where a marker is
foreshortened to a sliver.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from spinscope.capture import open_capture
from spinscope.pipeline.analyze import AnalysisOptions
from spinscope.pipeline.detection import ViewDetection, make_detector
from spinscope.pipeline.stereo import SAME_BLOB_RADII, kind_evidence
from spinscope.sim.physics import FlightParams
from spinscope.sim.render import Appearance
from spinscope.sim.scene import RigPlacement
from spinscope.sim.simulate import SimConfig, image_truth, plan_flight, render_frames, true_rig

FACING_COS = 0.2  # a marker "faces the camera" above this cosine
HIDDEN_COS = -0.2  # and is clearly hidden below this one
VISIBLE_SNR = 3.0  # a facing marker is visible when it darkens the image this many noise σ

SERVES: list[tuple[str, dict[str, Any]]] = [
    ("flicker-noise-person", dict(top=7, bottom=3, seed=901, appearance=dict(
        flicker=0.35, noise_sigma=4.0, distractor=True, orange_object=True))),
    ("blur-bayer-jpeg", dict(top=9, bottom=3, seed=902, spin_scale=1.4, appearance=dict(
        exposure_s=3e-3, bayer=True, jpeg_quality=85, dot_diameter_m=0.007,
        x_size_m=0.0077, x_line_m=0.00175))),
    ("white-far", dict(top=3, bottom=8, seed=903, far=True, appearance=dict(
        ball_colour="white", brightness=0.8, distractor=True))),
    ("side-dim-orange-box", dict(top=7, bottom=4, angle_deg=35, seed=904, appearance=dict(
        brightness=0.65, orange_object=True, flicker=0.2, dot_diameter_m=0.008))),
]


TARGETS = {"found": "≥ 97", "centre": "≤ 0.7", "identity": 97}
CYCLES_TARGETS = {"found": "≥ 99", "centre": "≤ 0.5", "identity": 95}  # issue 28


def serves(renderer: str, frames: int, only: str | None
           ) -> Iterator[tuple[str, SimConfig, list[tuple[np.ndarray, np.ndarray]]]]:
    """(name, config, frame pairs) of the bench's serves for ``renderer``."""
    if renderer == "spinscope":
        for serve, spec in SERVES:
            if only and only not in serve:
                continue
            config = config_for(spec, frames)
            yield serve, config, [(left, right) for _i, left, right in render_frames(config)]
        return
    import accuracy  # bench/accuracy.py: its cycles tier is this set

    root = Path(".cache/bench-cycles") / "d0"
    root.mkdir(parents=True, exist_ok=True)
    for i, case in enumerate(accuracy.CYCLES):
        if only and only not in case.name:
            continue
        n = accuracy.CYCLES_FRAMES
        if accuracy.simulated(case, i, n, root, keep=True) is None:
            continue
        capture = open_capture(root / case.name)
        pairs = [(left, right) for _i, left, right in capture.frames()]
        yield case.name, accuracy.config_for(case, i, n), pairs[:frames] if frames < n else pairs


def config_for(spec: dict[str, Any], frames: int) -> SimConfig:
    spec = dict(spec)
    app = replace(Appearance(), **spec.pop("appearance", {}))
    far = spec.pop("far", False)
    placement = RigPlacement(behind_m=4.5, height_m=1.0, aim_x_m=1.0) if far else \
        RigPlacement()
    flight = replace(FlightParams(), k_drag=0.13, k_magnus=0.0062)  # not the pipeline's
    return SimConfig(frames=frames, appearance=app, placement=placement, flight=flight, **spec)


def new_stats() -> dict[str, Any]:
    """Empty counters of one detector's run (``merge`` adds runs up).

    ``kinds`` is the dot/X confusion per view: ``kinds[view][true][called]``
    counts marker blobs found on a facing marker, ``true`` the marker's kind and
    ``called`` the kind the detector's evidence decides (the kind whose score
    is the higher where both kinds were reported on the blob); ``calib`` holds
    (P(right) the kind logit claims, right) per blob for the logit's calibration;
    ``radial`` (distance from the ball centre in radii, right, an X called a
    dot, the ball's radius in px) per blob: near the silhouette a marker is
    foreshortened to a sliver a few pixels long.
    """
    return {"views": 0, "found": 0, "false": 0, "err": [], "mk_err": [], "dot": [0, 0],
            "x": [0, 0], "dot_vis": [0, 0], "x_vis": [0, 0], "views_all": 0, "seconds": 0.0,
            "mk_false": 0, "kinds": {v: {"dot": {"dot": 0, "x": 0}, "x": {"dot": 0, "x": 0}}
                                     for v in ("left", "right")}, "calib": [],
            "radial": [], "mk_radial": []}


def marker_blobs(d: ViewDetection) -> list[tuple[float, float, str, float]]:
    """A view's marker reports as blobs: a dot and an X reported on one place
    (within :data:`SAME_BLOB_RADII` ball radii) are one blob. Each blob as
    (u, v, decided kind, that kind's logit)."""
    assert d.ball is not None
    out: list[tuple[float, float, str, float]] = []
    for m in sorted(d.markers, key=lambda m: -m.score):
        if any(math.hypot(m.u - u, m.v - v) <= SAME_BLOB_RADII * d.ball.radius_px
               for u, v, _, _ in out):
            continue  # the weaker reading of a blob already counted
        out.append((m.u, m.v, m.kind, kind_evidence(m, d.markers, d.ball.radius_px)))
    return out


Visibility = dict[tuple[int, str, str], bool]


def marker_visibility(config: SimConfig, frames: list[tuple[np.ndarray, np.ndarray]],
                      truth: list[dict[str, Any]]) -> Visibility:
    """``(frame, view, kind) -> visible`` for every facing marker (see the module text)."""
    app = replace(config.appearance, noise_sigma=0.0, shot_gain=0.0, jpeg_quality=None,
                  bayer=False)
    bare = replace(app, dot_diameter_m=1e-5, x_size_m=1e-5, x_line_m=1e-6)
    out: Visibility = {}
    renders = zip(render_frames(replace(config, appearance=app)),
                  render_frames(replace(config, appearance=bare)), strict=True)
    for (i, *clean), (_, *no_ink) in renders:
        for k, view in enumerate(("left", "right")):
            lab = truth[i][view]
            if lab is None:
                continue
            u, v, r = lab["u"], lab["v"], lab["r"]
            y0, x0 = int(v - r), int(u - r)
            y1, x1 = int(v + r) + 1, int(u + r) + 1
            H, W = frames[i][k].shape[:2]
            if y0 < 0 or x0 < 0 or y1 > H or x1 > W:
                continue
            c = clean[k][y0:y1, x0:x1].astype(np.float32).mean(axis=2)
            ink = cv2.blur(no_ink[k][y0:y1, x0:x1].astype(np.float32).mean(axis=2) - c, (3, 3))
            noise = cv2.blur(frames[i][k][y0:y1, x0:x1].astype(np.float32).mean(axis=2) - c,
                             (3, 3))
            yy, xx = np.mgrid[y0:y1, x0:x1]
            disc = np.hypot(xx - u, yy - v) < 0.8 * r
            sigma = max(float(np.std(noise[disc])), 0.5)
            for kind in ("dot", "x"):
                mu, mv, cos = lab[kind]
                near = np.hypot(xx - mu, yy - mv) < 0.5 * r
                if cos > FACING_COS:
                    peak = float(ink[near].max()) if near.any() else 0.0
                    out[(i, view, kind)] = peak >= VISIBLE_SNR * sigma
    return out


def run_detector(name: str, frames: list[tuple[np.ndarray, np.ndarray]],
                 truth: list[dict[str, Any]], visible: Visibility | None = None,
                 model_dir: Path | None = None) -> dict[str, Any]:
    det = make_detector(name, model_dir=model_dir) if model_dir and name == "learned" \
        else make_detector(name)
    n = len(frames)
    idx = np.unique(np.linspace(0, n - 1, min(n, AnalysisOptions().background_samples))
                    .round().astype(int))
    det.prepare([frames[i][0] for i in idx], [frames[i][1] for i in idx])
    t0 = time.perf_counter()
    out = [det.detect(i, left, right) for i, (left, right) in enumerate(frames)]
    seconds = time.perf_counter() - t0
    stats = new_stats()
    stats["views_all"], stats["seconds"] = 2 * n, seconds
    for i, pair in enumerate(out):
        for k, view in enumerate(("left", "right")):
            lab = truth[i][view]
            d = pair[k]
            if lab is None:
                stats["false"] += d.ball is not None
                continue
            stats["views"] += 1
            if d.ball is None:
                continue
            e = math.hypot(d.ball.u - lab["u"], d.ball.v - lab["v"])
            if e > max(lab["r"], 3.0):
                stats["false"] += 1
                continue
            stats["found"] += 1
            stats["err"].append(e)
            for kind in ("dot", "x"):
                mu, mv, cos = lab[kind]
                m = d.best(kind)  # type: ignore[arg-type]
                em = math.hypot(m.u - mu, m.v - mv) if m is not None else math.inf
                # A marker reported where this one is clearly hidden (a blurred
                # marker just behind the limb shows for part of the exposure),
                # or far from where it is.
                stats["mk_false"] += m is not None and (cos <= HIDDEN_COS or
                                                        em > 0.5 * lab["r"])
                if cos <= FACING_COS:
                    continue
                hit = em <= 0.5 * lab["r"]
                stats[kind][1] += 1
                stats[kind][0] += hit
                if hit:
                    stats["mk_err"].append(em)
                    # where on the ball (radii from the true centre): near the
                    # limb a marker is a foreshortened sliver
                    stats["mk_radial"].append((math.hypot(mu - lab["u"], mv - lab["v"])
                                               / max(lab["r"], 1e-6), em))
                if visible is not None and visible.get((i, view, kind), False):
                    stats[f"{kind}_vis"][1] += 1
                    stats[f"{kind}_vis"][0] += hit
            # Dot/X identity: every blob on a facing marker, by its decided kind.
            facing = [(kind, *lab[kind][:2]) for kind in ("dot", "x")
                      if lab[kind][2] > FACING_COS]
            for u, v, called, logit in marker_blobs(d):
                near = [(math.hypot(u - mu, v - mv), kind) for kind, mu, mv in facing]
                if not near or min(near)[0] > 0.5 * lab["r"]:
                    continue
                true = min(near)[1]
                stats["kinds"][view][true][called] += 1
                stats["calib"].append((1.0 / (1.0 + math.exp(-logit)), called == true))
                stats["radial"].append((math.hypot(u - d.ball.u, v - d.ball.v)
                                        / max(d.ball.radius_px, 1e-6), called == true,
                                        true == "x" and called == "dot", d.ball.radius_px))
    return stats


def identity(s: dict[str, Any]) -> tuple[float, int]:
    """Share of marker blobs whose kind was decided right, and their number."""
    right = total = 0
    for view in s["kinds"].values():
        for true, called in view.items():
            right += called[true]
            total += sum(called.values())
    return (100.0 * right / total if total else math.nan), total


def print_confusion(label: str, s: dict[str, Any]) -> None:
    """The dot/X confusion per view and the kind logit's calibration."""
    for view, m in s["kinds"].items():
        n = sum(sum(c.values()) for c in m.values())
        ok = m["dot"]["dot"] + m["x"]["x"]
        print(f"  {label:<34} {view:<5} true dot → dot {m['dot']['dot']:5d} / x "
              f"{m['dot']['x']:4d};  true X → x {m['x']['x']:5d} / dot {m['x']['dot']:4d};  "
              f"right {100 * ok / max(n, 1):5.1f} % of {n}")
    if s["calib"]:
        p = np.array([c[0] for c in s["calib"]])
        r = np.array([c[1] for c in s["calib"]], float)
        bins = [(0.5, 0.7), (0.7, 0.85), (0.85, 0.93), (0.93, 1.01)]
        cells = [f"claims {lo:.2f}-{min(hi, 1):.2f}: {100 * r[(p >= lo) & (p < hi)].mean():.0f} "
                 f"% right (n={int(((p >= lo) & (p < hi)).sum())})"
                 for lo, hi in bins if ((p >= lo) & (p < hi)).any()]
        print(f"  {'':<34} kind logit: " + "; ".join(cells))
    print_radial(s)


RADIAL_BINS = [(0.0, 0.6), (0.6, 0.85), (0.85, 1.06)]  # the detector reports to 1.05


def print_radial(s: dict[str, Any], indent: str = f"  {'':<34} ") -> None:
    """Dot/X right by where the blob sits on the ball (radii from the centre)."""
    if not s["radial"]:
        return
    a = np.array([(r, ok, xd, R) for r, ok, xd, R in s["radial"]], float)
    cells = []
    for lo, hi in RADIAL_BINS:
        m = (a[:, 0] >= lo) & (a[:, 0] < hi)
        if m.any():
            cells.append(f"{lo:.2f}-{min(hi, 1.05):.2f} R: {100 * a[m, 1].mean():.1f} % right, "
                         f"X called dot {int(a[m, 2].sum())} (n={int(m.sum())})")
    print(f"{indent}by position: " + "; ".join(cells) +
          f"; ball radius median {np.median(a[:, 3]):.1f} px")
    if s["mk_radial"]:
        m = np.array(s["mk_radial"], float)
        cells = [f"{lo:.2f}-{min(hi, 1.05):.2f} R: {np.median(m[sel, 1]):.2f} px (n={sel.sum()})"
                 for lo, hi in RADIAL_BINS if (sel := (m[:, 0] >= lo) & (m[:, 0] < hi)).any()]
        print(f"{indent}marker centre error median by position: " + "; ".join(cells))


def summarise(s: dict[str, Any]) -> dict[str, float]:
    def q(a: list[float], p: float) -> float:
        return float(np.percentile(a, p)) if a else math.nan

    return {
        "ball_found_pct": 100 * s["found"] / max(s["views"], 1),
        "centre_median_px": q(s["err"], 50), "centre_p95_px": q(s["err"], 95),
        "false_per_100": 100 * s["false"] / max(s["views_all"], 1),
        "dot_found_pct": 100 * s["dot"][0] / max(s["dot"][1], 1),
        "x_found_pct": 100 * s["x"][0] / max(s["x"][1], 1),
        "dot_visible_pct": 100 * s["dot_vis"][1] / max(s["dot"][1], 1),
        "x_visible_pct": 100 * s["x_vis"][1] / max(s["x"][1], 1),
        "dot_found_visible_pct": 100 * s["dot_vis"][0] / max(s["dot_vis"][1], 1),
        "x_found_visible_pct": 100 * s["x_vis"][0] / max(s["x_vis"][1], 1),
        "marker_median_px": q(s["mk_err"], 50), "marker_p95_px": q(s["mk_err"], 95),
        "false_markers_per_100": 100 * s["mk_false"] / max(s["found"], 1),
        "views_per_s": s["views_all"] / max(s["seconds"], 1e-9),
    }


def merge(stats: list[dict[str, Any]]) -> dict[str, Any]:
    out = new_stats()
    for s in stats:
        for k in ("views", "found", "false", "views_all", "seconds", "mk_false"):
            out[k] += s[k]
        out["err"] += s["err"]
        out["mk_err"] += s["mk_err"]
        out["calib"] += s["calib"]
        out["radial"] += s["radial"]
        out["mk_radial"] += s["mk_radial"]
        for view in ("left", "right"):
            for true in ("dot", "x"):
                for called in ("dot", "x"):
                    out["kinds"][view][true][called] += s["kinds"][view][true][called]
        for k in ("dot", "x", "dot_vis", "x_vis"):
            out[k] = [out[k][0] + s[k][0], out[k][1] + s[k][1]]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--detectors", default="learned,classical")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--only", default=None, help="run only serves whose name contains this")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON too")
    ap.add_argument("--no-visibility", action="store_true",
                    help="skip the noise-free renders that tell which facing markers are visible")
    ap.add_argument("--renderer", choices=["spinscope", "cycles"], default="spinscope",
                    help="cycles: the held-out serves of Blender's path tracer (make cycles)")
    ap.add_argument("--model-dir", type=Path, default=None,
                    help="the learned detector's models from this folder (default: the "
                         "shipped models/spinscope), e.g. weights trained on one renderer")
    args = ap.parse_args(argv)
    if args.renderer == "cycles":
        args.no_visibility = True
        targets = CYCLES_TARGETS
    else:
        targets = TARGETS
    names = args.detectors.split(",")
    per: dict[str, list[dict[str, Any]]] = {n: [] for n in names}
    print(f"{os.cpu_count()} CPUs; {args.frames} frames per serve", file=sys.stderr)
    done: list[tuple[str, SimConfig]] = []
    for serve, config, frames in serves(args.renderer, args.frames, args.only):
        done.append((serve, config))
        rig = true_rig(config)
        _launch, flight, _ = plan_flight(config, rig)
        truth = [{v: image_truth(config, rig, flight, v, i) for v in ("left", "right")}
                 for i in range(len(frames))]
        visible = None if args.no_visibility else marker_visibility(config, frames, truth)
        for n in names:
            s = run_detector(n, frames, truth, visible, args.model_dir)
            per[n].append(s)
            f = summarise(s)
            print(f"  {serve:<22} {n:<10} ball {f['ball_found_pct']:5.1f} %  centre "
                  f"{f['centre_median_px']:.2f}/{f['centre_p95_px']:.2f} px  false "
                  f"{f['false_per_100']:.2f}  dot {f['dot_found_pct']:5.1f} %  X "
                  f"{f['x_found_pct']:5.1f} %  "
                  + ("" if visible is None else f"(of visible {f['dot_found_visible_pct']:5.1f}"
                     f" / {f['x_found_visible_pct']:5.1f} %)  ")
                  + f"marker {f['marker_median_px']:.2f}/"
                  f"{f['marker_p95_px']:.2f} px  false markers "
                  f"{f['false_markers_per_100']:.1f}  {f['views_per_s']:.0f} views/s",
                  file=sys.stderr, flush=True)
    print("\ndot/X identity per serve (exposure) and view, blobs found on a facing marker:")
    for n in names:
        for (serve, config), st in zip(done, per[n], strict=True):
            exp_ms = 1000 * config.appearance.exposure_s
            print_confusion(f"{n} {serve} ({exp_ms:g} ms)", st)
        short = [st for (serve, config), st in zip(done, per[n], strict=True)
                 if config.appearance.exposure_s <= 1e-3]
        if short:
            share, count = identity(merge(short))
            print(f"  {n}: dot/X right at ≤ 1 ms: {share:.1f} % of {count} blobs "
                  f"(target ≥ {targets['identity']})")
            print_radial(merge(short), indent=f"  {n}: ≤ 1 ms ")
    table = {n: summarise(merge(per[n])) for n in names}
    print(f"\nrenderer: {args.renderer}"
          + (f"; learned models from {args.model_dir}" if args.model_dir else ""))
    rows = [("ball found per view (%)", "ball_found_pct", "{:.1f}", targets["found"]),
            ("ball centre median (px)", "centre_median_px", "{:.2f}", targets["centre"]),
            ("ball centre p95 (px)", "centre_p95_px", "{:.2f}", ""),
            ("false balls / 100 views", "false_per_100", "{:.2f}", "≤ 0.5"),
            ("dot found, facing (%)", "dot_found_pct", "{:.1f}", "≥ 90"),
            ("X found, facing (%)", "x_found_pct", "{:.1f}", "≥ 90"),
            ("  facing dot visible (%)", "dot_visible_pct", "{:.1f}", ""),
            ("  facing X visible (%)", "x_visible_pct", "{:.1f}", ""),
            ("  dot found, visible (%)", "dot_found_visible_pct", "{:.1f}", ""),
            ("  X found, visible (%)", "x_found_visible_pct", "{:.1f}", ""),
            ("marker centre median (px)", "marker_median_px", "{:.2f}", "≤ 1"),
            ("marker centre p95 (px)", "marker_p95_px", "{:.2f}", ""),
            ("false markers / 100 balls", "false_markers_per_100", "{:.1f}", ""),
            ("frame-views per second", "views_per_s", "{:.0f}", "≥ 300")]
    if args.no_visibility:  # not measured: leave the rows out rather than print zeros
        rows = [r for r in rows if "visible" not in r[1]]
    print(f"\n{'':<27}" + "".join(f"{n:>12}" for n in names) + f"{'target':>10}")
    for label, key, spec, target in rows:
        print(f"{label:<27}" + "".join(f"{spec.format(table[n][key]):>12}" for n in names)
              + f"{target:>10}")
    if args.json:
        print(json.dumps(table, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
