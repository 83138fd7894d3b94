"""Accuracy of `spinscope analyze` against the simulator's truth.

    python bench/accuracy.py [--tier clean|hard|fast|all] [--draws N | --seed-offset N]
                             [--detector NAME] [--only NAME] [--keep DIR] [--json FILE]

Simulates a fixed, seeded set of serves, runs the pipeline on each capture
folder (the same code path as `spinscope analyze`) and prints first the number
of confident wrong readings (rate off by more than 3 % or the signed axis by
more than 10°: the one unacceptable output) and of refused captures, then per
tier and draw how many segments were confident and right, confident and wrong,
flagged, calculated (from the bounce, never a measurement) and not measured,
then per segment the true and measured rate, the rate error, the signed-axis
error (a flipped axis is 180°), the bounce frame error, the mean 3D centre error
and the detection rates; then the median and p90 of the rate and axis errors
over every segment reported (flagged or not) and over the confident ones alone.

Tiers:
- clean: 1 ms exposure, sharp images, the reference rig; 14 serves.
- hard: 3 ms exposure, Bayer and JPEG, small markers, a calibration error, a
  0.3 ms trigger skew, close and far rigs; 8 serves at 150–200 rps.
- fast: 12 serves at 100–220 rps, top, back and tilted side spin, both rigs,
  0.4–1 ms exposures, spin decaying in flight, and the lift a real ball has:
  a Magnus constant anywhere in 0.0001–0.006 (0.02–1.2× the pipeline's), half
  of them with a lift-crisis valley near spin parameter 0.5.

Every case also varies what a real hall varies — drag and Magnus constants,
restitution, friction, lighting, marker size, ball colour — away from the
pipeline's defaults (seeded, so reruns are identical).

The set is a draw: each serve's seed also picks the hall, the noise and how the
ball's markers sit on it. A serve whose markers lie near its spin axis (the
``mk°`` column: the marker's angle from the true axis) cannot be read from its
images: the confident share counts only segments whose markers are more than
10° from the axis. ``--seed-offset N`` draws all of that anew for the same
serves; ``--draws N`` runs offsets 0, 8, 16, … (N of them) one after another.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from spinscope.capture import open_capture
from spinscope.pipeline.analyze import AnalysisError, AnalysisOptions, analyze_capture
from spinscope.sim.physics import FlightParams, draw_lift
from spinscope.sim.render import Appearance
from spinscope.sim.scene import RigPlacement
from spinscope.sim.simulate import CalibrationError, SimConfig, simulate_capture


@dataclass(frozen=True)
class Case:
    name: str
    top: float
    bottom: float
    angle: float = 0.0
    target_rps: float | None = None  # scale the machine's spin to about this
    no_bounce: bool = False
    appearance: dict[str, object] = field(default_factory=dict)
    skew_ms: float = 0.0
    calib: CalibrationError = field(default_factory=CalibrationError)
    far: bool = False
    real_lift: bool = False  # draw the lift as a real ball's (0.02–1.2× the default)
    spin_decay: float = 0.0  # 1/s
    renderer: str = "spinscope"  # or "cycles": Blender's path tracer (spinscope.sim.cycles)
    hall: int | None = None  # the Cycles hall's seed
    placement: RigPlacement | None = None


CLEAN = [
    Case("topspin-20", 5, 2, target_rps=20),
    Case("topspin-60", 7, 4, target_rps=60),
    Case("topspin-100", 8, 2, target_rps=100),
    Case("topspin-140", 9, 3, target_rps=140),
    Case("backspin-15", 2, 5, target_rps=15),
    Case("backspin-45", 2, 8, target_rps=45),
    Case("backspin-90", 3, 9, target_rps=90),
    Case("near-zero", 3, 3, target_rps=2.5),
    Case("side+45", 6, 3, angle=45),
    Case("side-45", 6, 3, angle=-45),
    Case("half-turn-113", 8, 2, target_rps=113),
    Case("person-behind", 6, 3, appearance={"distractor": True, "orange_object": True}),
    Case("flicker-noise", 7, 4, appearance={"flicker": 0.35, "noise_sigma": 4.0}),
    Case("no-bounce", 8, 2, no_bounce=True),
]
HARD_APP = {"exposure_s": 3e-3, "bayer": True, "jpeg_quality": 85, "dot_diameter_m": 0.007,
            "x_size_m": 0.0077, "x_line_m": 0.00175}
HARD_CAL = CalibrationError(focal_rel=0.005, principal_px=2.0, rotation_deg=0.1, click_px=0.5)
HARD = [
    Case(f"hard-{name}", t, b, angle=ang, target_rps=rps, appearance=HARD_APP, skew_ms=0.3,
         calib=HARD_CAL, far=far)
    for name, t, b, ang, rps, far in [
        ("top-150", 9, 3, 0, 150, False), ("top-175", 9.9, 4, 0, 175, False),
        ("top-200", 9, 3, 0, 200, False), ("back-160", 3, 9, 0, 160, False),
        ("side-160", 9, 3, 45, 160, False), ("far-top-150", 9, 3, 0, 150, True),
        ("far-back-170", 3, 9, 0, 170, True), ("far-side-180", 9, 3, -45, 180, True),
    ]
]


FAST = [
    Case(f"fast-{name}", t, b, angle=ang, target_rps=rps, far=far, real_lift=True,
         spin_decay=decay, appearance={"exposure_s": exp_ms / 1000})
    for name, t, b, ang, rps, far, exp_ms, decay in [
        ("top-100", 8, 2, 0, 100, False, 1.0, 0.3), ("top-130", 8, 2, 0, 130, False, 0.5, 0.5),
        ("top-160", 9, 3, 0, 160, False, 0.4, 0.8), ("top-190", 9, 3, 0, 190, False, 0.4, 0.4),
        ("top-220", 9.9, 4, 0, 220, False, 0.4, 0.6), ("back-120", 3, 9, 0, 120, False, 0.5, 0.3),
        ("back-170", 3, 9, 0, 170, False, 0.4, 0.7), ("side-140", 9, 3, 45, 140, False, 0.5, 0.5),
        ("side-200", 9, 3, -45, 200, False, 0.4, 0.9),
        ("far-top-150", 9, 3, 0, 150, True, 0.5, 0.4),
        ("far-back-140", 3, 9, 0, 140, True, 0.5, 0.6),
        ("far-side-180", 9, 3, -45, 180, True, 0.4, 0.5),
    ]
]
# Held out for the physically based renderer: four Cycles halls (seeds 9001–9004,
# never used in training, whose halls are 1–99), each with its own rig placement.
CYCLES_HALLS = {
    9001: RigPlacement(),
    9002: RigPlacement(behind_m=1.4, height_m=0.75, aim_x_m=1.2, lateral_m=0.2),
    9003: RigPlacement(behind_m=4.7, height_m=1.0, aim_x_m=1.0),
    9004: RigPlacement(behind_m=1.9, height_m=0.55, aim_x_m=1.1, lateral_m=-0.15),
}
CYCLES = [
    Case(f"cycles-{name}", t, b, angle=ang, target_rps=rps, renderer="cycles", hall=hall,
         placement=CYCLES_HALLS[hall], real_lift=True, spin_decay=0.4,
         appearance={"exposure_s": exp_ms / 1000, **app})
    for name, t, b, ang, rps, hall, exp_ms, app in [
        ("top-60", 7, 4, 0, 60, 9001, 1.0, {"ball_colour": "orange"}),
        ("far-back-45", 2, 8, 0, 45, 9003, 1.0, {"ball_colour": "orange"}),
        ("side-80", 6, 3, 30, 80, 9002, 0.5, {"ball_colour": "white"}),
        ("top-120", 8, 2, 0, 120, 9004, 1.0, {"ball_colour": "orange"}),
        ("back-100", 3, 9, 0, 100, 9001, 0.5, {"ball_colour": "white"}),
        ("top-150", 9, 3, 0, 150, 9002, 0.5, {"ball_colour": "orange"}),
        ("far-top-30", 6, 3, 0, 30, 9003, 1.0, {"ball_colour": "orange"}),
        ("side-60-bayer-jpeg", 6, 3, -40, 60, 9004, 1.0,
         {"ball_colour": "orange", "bayer": True, "jpeg_quality": 90}),
        ("top-90-2ms", 8, 2, 0, 90, 9001, 2.0, {"ball_colour": "orange"}),
        ("far-back-70-person", 3, 9, 0, 70, 9003, 1.0,
         {"ball_colour": "white", "distractor": True}),
    ]
]
CYCLES_FRAMES = 260  # the cycles tier's frame count, whatever --frames says (its renders are kept)
# A reading is wrong beyond these (the issue's "confident wrong").
WRONG_RATE_PCT = 3.0
WRONG_AXIS_DEG = 10.0
# Markers closer than this to the true axis cannot show the rate: such
# segments are left out of the confident share's denominator.
NEAR_AXIS_DEG = 10.0


def hall_variation(seed: int) -> tuple[FlightParams, dict[str, object]]:
    """Seeded hall: physics and lighting away from the pipeline's defaults."""
    rng = np.random.default_rng(1000 + seed)
    base = FlightParams()
    params = replace(base, k_drag=base.k_drag * rng.uniform(0.85, 1.15),
                     k_magnus=base.k_magnus * rng.uniform(0.8, 1.25),
                     restitution=rng.uniform(0.85, 0.93), friction=rng.uniform(0.15, 0.3))
    marker = rng.uniform(0.009, 0.011)
    look = {"brightness": rng.uniform(0.8, 1.2), "dot_diameter_m": marker,
            "x_size_m": marker * 1.1, "x_line_m": marker * 0.25,
            "ball_colour": "white" if seed % 5 == 4 else "orange"}
    return params, look


def config_for(case: Case, seed: int, frames: int) -> SimConfig:
    from spinscope.sim import machine

    params, look = hall_variation(seed)
    if case.real_lift:
        params = draw_lift(np.random.default_rng([seed, 7]), params)
    params = replace(params, spin_decay_per_s=case.spin_decay)
    look.update(case.appearance)
    scale = 1.0
    if case.target_rps is not None:
        scale = case.target_rps / abs(machine.wheel_model().spin_rps(case.top, case.bottom))
    placement = case.placement or (RigPlacement(behind_m=4.7, height_m=1.0, aim_x_m=1.0)
                                   if case.far else RigPlacement())
    return SimConfig(top=case.top, bottom=case.bottom, angle_deg=case.angle,
                     bounce_x=-0.3 if case.no_bounce else 0.7, spin_scale=scale,
                     frames=frames, seed=seed, trigger_skew_s=case.skew_ms / 1000,
                     placement=placement, flight=params,
                     appearance=replace(Appearance(), **look),  # type: ignore[arg-type]
                     calibration_error=case.calib, renderer=case.renderer,
                     hall_seed=case.hall)


def axis_error_deg(a: list[float] | None, b: list[float] | None) -> float:
    if a is None or b is None:
        return math.nan
    # atan2 of |a×b| and a·b: exact for small angles, where acos rounds to 0.
    return math.degrees(math.atan2(float(np.linalg.norm(np.cross(a, b))), float(np.dot(a, b))))


def marker_axis_deg(truth: dict, segment: dict) -> float:
    """The smaller angle between the ball's markers (the dot, and the X opposite
    it) and the segment's true spin axis, at its first frame: constant while the
    ball spins freely. Near 0° the markers only turn on the spot."""
    first = segment["frames"][0]
    dot = next((f["dot"] for f in truth["frames"] if f["frame"] == first), None)
    if dot is None or segment["spin_rps"] <= 0:
        return math.nan
    ang = axis_error_deg(dot, segment["axis"])
    return min(ang, 180.0 - ang)


def truth_over(truth: dict, segment: dict, frames: list[int] | None) -> dict:
    """The true segment as the pipeline measured it: a spin decaying in flight
    averaged over the frames the measured segment spans (the truth file's own
    average is over every frame the ball is in view, which a segment cut short
    by the edge of the image does not see)."""
    if not frames:
        return segment
    f0, f1 = frames
    lo, hi = segment["frames"]
    omegas = [f["omega_rad_s"] for f in truth["frames"]
              if max(f0, lo) <= f["frame"] <= min(f1, hi) and "omega_rad_s" in f]
    if not omegas:
        return segment
    w = np.mean(omegas, axis=0)
    rate = float(np.linalg.norm(w))
    if rate == 0:
        return segment
    return {**segment, "spin_rps": rate / (2 * math.pi), "axis": list(w / rate)}


def simulated(case: Case, seed: int, frames: int, root: Path, keep: bool
              ) -> dict | None:
    """The case's truth, simulating its capture into ``root`` unless ``keep``
    finds one there made from the same configuration."""
    cap_dir = root / case.name
    config = config_for(case, seed, frames)
    stamp = root / f"{case.name}.config"
    truth_path = root / f"{case.name}.truth.json"
    if keep and stamp.is_file() and stamp.read_text() == repr(config) and \
            truth_path.is_file() and (cap_dir / "capture.json").is_file():
        return dict(json.loads(truth_path.read_text()))
    shutil.rmtree(cap_dir, ignore_errors=True)  # a stale or half-written one
    stamp.unlink(missing_ok=True)
    try:
        sim = simulate_capture(cap_dir, config, workers=2)
    except ValueError as exc:  # the machine cannot serve it: say so, do not crash
        print(f"  {case.name}: cannot simulate ({exc})", file=sys.stderr)
        return None
    if keep:  # simulate_capture wrote the truth beside the capture
        stamp.write_text(repr(config))
    return dict(sim.truth)


def run_case(case: Case, seed: int, frames: int, root: Path, detector: str,
             single_view: bool = True, keep: bool = False) -> list[dict]:
    cap_dir = root / case.name
    t0 = time.perf_counter()
    truth = simulated(case, seed, frames, root, keep)
    if truth is None:
        return []
    t_sim = time.perf_counter() - t0
    rows = []
    t1 = time.perf_counter()
    try:
        analysis = analyze_capture(open_capture(cap_dir), AnalysisOptions(
            detector=detector, single_view_markers=single_view))
        res = analysis.result()
    except AnalysisError as exc:
        res = {"segments": [], "warnings": [str(exc)], "trajectory": [], "bounce": None,
               "detection": {}, "refused": True}
    t_an = time.perf_counter() - t1
    tf = {f["frame"]: np.array(f["xyz"]) for f in truth["frames"]}
    # Centre error against the truth world frame. With a calibration error the
    # measured world frame itself is off (as in a real hall); compare anyway.
    cerr = [np.linalg.norm(np.array(p["xyz"]) - tf[p["frame"]]) for p in res["trajectory"]]
    centre_mm = float(np.mean(cerr) * 1000) if cerr else math.nan
    bounce_err = math.nan
    if truth["bounce"] and res.get("bounce"):
        bounce_err = res["bounce"]["frame"] - truth["bounce"]["frame"]
    measured = {s["phase"]: s for s in res["segments"]}
    for ts in truth["segments"]:
        ms = measured.get(ts["phase"], {})
        ts = truth_over(truth, ts, ms.get("frames"))
        rate = ms.get("spin_rps")
        rows.append({
            "case": case.name, "phase": ts["phase"], "true_rps": ts["spin_rps"],
            "rps": rate, "rate_err_pct": abs(rate - ts["spin_rps"]) / ts["spin_rps"] * 100
            if rate is not None and ts["spin_rps"] > 0 else math.nan,
            "axis_err_deg": axis_error_deg(ms.get("axis"), ts["axis"]),
            "marker_axis_deg": marker_axis_deg(truth, ts),
            "bounce_err": bounce_err, "centre_mm": centre_mm,
            "det": res.get("detection", {}), "flags": ms.get("flags", ["not_measured"]),
            "confident": bool(ms.get("confident")), "t_sim": t_sim, "t_an": t_an,
            "method": ms.get("method"), "reading": ms.get("reading"),
            "marker_weight": ms.get("marker_weight"),
            "refused": bool(res.get("refused")), "k_magnus": config_for(case, seed, frames)
            .flight.k_magnus, "runner_up": (ms.get("runner_up") or {}).get("spin_rps"),
            "markers_used": ms.get("markers_used"), "residual_deg": ms.get("residual_deg"),
            "warnings": res.get("warnings", []),
        })
    if not keep:
        shutil.rmtree(cap_dir, ignore_errors=True)
        (root / f"{case.name}.truth.json").unlink(missing_ok=True)
    return rows


def fmt(x: float | None, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def is_wrong(r: dict) -> bool:
    """A reading off by more than the issue's bounds (NaN errors are not wrong)."""
    return bool(r["rate_err_pct"] > WRONG_RATE_PCT or r["axis_err_deg"] > WRONG_AXIS_DEG)


def outcome(r: dict) -> str:
    """One word per segment: right / wrong (both confident), flagged,
    calculated (from the bounce), not measured, refused (the capture)."""
    if r["refused"]:
        return "refused"
    if r["rps"] is None:
        return "not measured"
    if r["method"] == "bounce":
        return "calculated"
    if not r["confident"]:
        return "flagged"
    return "wrong" if is_wrong(r) else "right"


def readable(r: dict) -> bool:
    """Whether the segment's markers are far enough from its axis to show its rate."""
    mk = r.get("marker_axis_deg")
    return mk is None or math.isnan(mk) or mk > NEAR_AXIS_DEG


OUTCOMES = ("right", "wrong", "flagged", "calculated", "not measured", "refused")


def outcome_table(blocks: list[tuple[str, str, list[dict]]]) -> None:
    """One row per tier and draw: counts of each outcome and the confident share."""
    print(f"{'tier':<8} {'draw':>4} {'segs':>4} " + " ".join(f"{o:>12}" for o in OUTCOMES)
          + f" {'confident %':>12} {'(readable)':>10}")
    for tier, draw, rows in blocks:
        counts = {o: sum(outcome(r) == o for r in rows) for o in OUTCOMES}
        ok = [r for r in rows if readable(r)]
        share = 100 * np.mean([outcome(r) in ("right", "wrong") for r in ok]) if ok else math.nan
        print(f"{tier:<8} {draw:>4} {len(rows):>4} "
              + " ".join(f"{counts[o]:>12}" for o in OUTCOMES)
              + f" {share:>12.0f} {len(ok):>10}")


def report(title: str, rows: list[dict], targets: dict[str, float]) -> None:
    print(f"\n== {title} ==")
    print(f"{'case':<20} {'phase':<12} {'true':>7} {'meas':>7} {'rate%':>7} {'axis°':>6} "
          f"{'mk°':>5} {'bnc':>4} {'ctr mm':>6} {'ballL/R':>9} {'mrkL/R':>9} {'used':>4} "
          f"{'res°':>5} {'k_M':>7} {'2nd':>6}  outcome: flags")
    for r in rows:
        d = r["det"] or {}
        print(f"{r['case']:<20} {r['phase']:<12} {r['true_rps']:7.2f} {fmt(r['rps'], '7.2f')} "
              f"{fmt(r['rate_err_pct'], '7.3f')} {fmt(r['axis_err_deg'], '6.2f')} "
              f"{fmt(r.get('marker_axis_deg'), '5.1f')} "
              f"{fmt(r['bounce_err'], '4.0f')} {fmt(r['centre_mm'], '6.2f')} "
              f"{fmt(d.get('ball_left'), '4.2f')}/{fmt(d.get('ball_right'), '4.2f')} "
              f"{fmt(d.get('marker_left'), '4.2f')}/{fmt(d.get('marker_right'), '4.2f')} "
              f"{fmt(r['markers_used'], '4d')} {fmt(r['residual_deg'], '5.1f')} "
              f"{fmt(r.get('k_magnus'), '7.4f')} {fmt(r.get('runner_up'), '6.1f')}  "
              f"{outcome(r)}: {','.join(r['flags'])}")
    rate = np.array([r["rate_err_pct"] for r in rows if r["rps"] is not None
                     and not math.isnan(r["rate_err_pct"])])
    axis = np.array([r["axis_err_deg"] for r in rows if not math.isnan(r["axis_err_deg"])])
    ok = [r for r in rows if readable(r)]
    measured = np.mean([outcome(r) in ("right", "wrong") for r in ok]) if ok else math.nan
    reported = np.mean([r["rps"] is not None for r in rows])
    wrong = [r for r in rows if outcome(r) == "wrong"]
    centre = np.array([r["centre_mm"] for r in rows if not math.isnan(r["centre_mm"])])

    def q(a: np.ndarray, p: float) -> float:
        return float(np.percentile(a, p)) if len(a) else math.nan

    print(f"rate error %:  median {q(rate, 50):.3f}  p90 {q(rate, 90):.3f}   (all reported)")
    print(f"axis error °:  median {q(axis, 50):.2f}  p90 {q(axis, 90):.2f}")
    sure = [r for r in rows if r["rps"] is not None and r["confident"]]
    if sure:  # the targets are over the readings given without a flag
        s_rate = np.array([r["rate_err_pct"] for r in sure])
        s_axis = np.array([r["axis_err_deg"] for r in sure])
        print(f"  over the {len(sure)} confident: rate median {q(s_rate, 50):.3f} "
              f"p90 {q(s_rate, 90):.3f} worst {s_rate.max():.3f} (targets "
              f"{targets['rate_med']} / {targets['rate_p90']}); axis median "
              f"{q(s_axis, 50):.2f} p90 {q(s_axis, 90):.2f} worst {s_axis.max():.2f} "
              f"(targets {targets['axis_med']} / {targets['axis_p90']})")
    print(f"measured confidently: {measured:.0%} of {len(ok)} segments whose markers are "
          f"> {NEAR_AXIS_DEG:.0f}° from the axis (target {targets['share']:.0%}; reported "
          f"at all: {reported:.0%} of {len(rows)}); confident wrong answers: {len(wrong)}")
    if len(centre):
        print(f"centre error mm: mean over cases {np.mean(centre):.2f}, "
              f"worst {np.max(centre):.2f}")
    for r in wrong:
        print(f"  CONFIDENT WRONG: {r['case']} {r['phase']} {r['rps']} vs {r['true_rps']}")


TIERS = {
    "clean": (CLEAN, {"rate_med": 0.1, "rate_p90": 0.5, "axis_med": 1, "axis_p90": 2,
                      "share": 0.97}),
    "hard": (HARD, {"rate_med": 1, "rate_p90": 3, "axis_med": 2, "axis_p90": 6,
                    "share": 0.85}),
    "fast": (FAST, {"rate_med": 1, "rate_p90": 3, "axis_med": 2, "axis_p90": 6,
                    "share": 0.80}),
    "cycles": (CYCLES, {"rate_med": 0.5, "rate_p90": 3, "axis_med": 2, "axis_p90": 6,
                        "share": 0.90}),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tier", choices=["clean", "hard", "fast", "cycles", "all"], default="all",
                    help="all = clean, hard and fast; cycles (Blender's path tracer, needs "
                         "`make cycles`) keeps its captures in .cache/bench-cycles unless --keep")
    ap.add_argument("--detector", default="learned")
    ap.add_argument("--frames", type=int, default=260)
    ap.add_argument("--only", help="run only cases whose name contains this")
    ap.add_argument("--seed-offset", type=int, default=0, metavar="N",
                    help="draw the halls, noise and marker placements anew: case i uses "
                         "seed N + i (0, the default, is the fixed set)")
    ap.add_argument("--draws", type=int, default=1, metavar="N",
                    help="run N draws, at seed offsets S, S+8, S+16, … (S = --seed-offset)")
    ap.add_argument("--json", type=Path, help="also write the rows as JSON here")
    ap.add_argument("--both-views-only", action="store_true",
                    help="use only markers seen by both cameras (the thesis's rule)")
    ap.add_argument("--keep", type=Path, metavar="DIR",
                    help="keep the simulated captures in DIR and reuse them on later runs "
                         "(~1 GB per case; for comparing detectors or models)")
    a = ap.parse_args()
    if a.tier == "cycles" and a.keep is None:  # ~2 min of rendering per serve: keep them
        a.keep = Path(".cache/bench-cycles")
    keep = a.keep is not None
    root = a.keep if keep else Path(tempfile.mkdtemp(prefix="spinscope-acc-"))
    root.mkdir(parents=True, exist_ok=True)
    names = ["clean", "hard", "fast"] if a.tier == "all" else [a.tier]
    offsets = [a.seed_offset + 8 * k for k in range(max(1, a.draws))]
    blocks: list[tuple[str, str, list[dict]]] = []
    everything: dict[str, list[dict]] = {}
    try:
        for offset in offsets:
            for name in names:
                cases, _targets = TIERS[name]
                rows: list[dict] = []
                for i, case in enumerate(cases):
                    if a.only and a.only not in case.name:
                        continue
                    sub = root / f"d{offset}" if keep else root
                    sub.mkdir(parents=True, exist_ok=True)
                    frames = CYCLES_FRAMES if case.renderer == "cycles" else a.frames
                    got = run_case(case, offset + i, frames, sub, a.detector,
                                   single_view=not a.both_views_only, keep=keep)
                    for r in got:
                        r["draw"] = offset
                    rows.extend(got)
                    print(f"  [{name} draw {offset}] {case.name}: sim {got[0]['t_sim']:.0f} s, "
                          f"analyze {got[0]['t_an']:.1f} s, "
                          + ", ".join(outcome(r) for r in got) if got
                          else f"  {case.name}: no segments", file=sys.stderr, flush=True)
                if rows:
                    blocks.append((name, str(offset), rows))
                    everything[f"{name} tier, draw {offset}"] = rows
                    if a.json:  # written as it goes: a long run is never lost
                        a.json.write_text(json.dumps(everything, indent=1, default=str))
    finally:
        if not keep:
            shutil.rmtree(root, ignore_errors=True)
    all_rows = [r for _, _, rows in blocks for r in rows]
    wrong = sum(outcome(r) == "wrong" for r in all_rows)
    refused = len({(r["draw"], r["case"]) for r in all_rows if r["refused"]})
    print(f"CONFIDENT WRONG: {wrong} of {len(all_rows)} segments; refused captures: {refused}")
    outcome_table(blocks)
    for name in names:
        rows = [r for tier, _, rs in blocks if tier == name for r in rs]
        if rows:
            draws = ", ".join(d for tier, d, _ in blocks if tier == name)
            report(f"{name} tier ({a.detector} detector, draws {draws})", rows, TIERS[name][1])


if __name__ == "__main__":
    main()
