"""The ``spinscope`` command line."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from .rig import (
    RigError,
    load_rig,
    rig_warnings,
    save_rig,
    with_world_from_left,
    world_from_corners,
)


def _err(msg: str) -> int:
    print(f"spinscope: error: {msg}", file=sys.stderr)
    return 2


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.replace(";", ",").split(",") if v.strip()]
    except ValueError as exc:
        raise ValueError(f"{what}: expected {n} numbers separated by commas, got {text!r}") from exc
    if len(vals) != n:
        raise ValueError(f"{what}: expected {n} numbers, got {len(vals)}")
    return vals


# ---------------------------------------------------------------------------
# simulate


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate", help="render a simulated serve as a capture folder plus its ground truth",
        description="Simulate a serve machine's ball filmed by a calibrated stereo rig. Writes "
        "the capture folder OUT (capture.json, rig.json, left/, right/) and the truth as "
        "OUT.truth.json beside it. Realism knobs default to a clean indoor hall.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--top", type=float, default=8.0, help="top wheel level 0.0–9.9")
    p.add_argument("--bottom", type=float, default=2.0, help="bottom wheel level 0.0–9.9")
    p.add_argument("--angle", type=float, default=0.0,
                   help="head angle in degrees (0 straight, ±45 side spin)")
    p.add_argument("--out", required=True, type=Path, help="capture folder to create")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=500)
    p.add_argument("--fps", type=float, default=226.0)
    p.add_argument("--rig", type=Path, help="rig.json of the true cameras (default: the "
                   "reference rig behind the near end)")
    p.add_argument("--direction", type=float, default=0.0, help="machine yaw, degrees")
    p.add_argument("--bounce-x", type=float, default=0.7,
                   help="where the ball should land (m from the near end)")
    p.add_argument("--no-bounce", action="store_true", help="serve long: never touch the table")
    p.add_argument("--spin-scale", type=float, default=1.0,
                   help="multiply the machine's spin (e.g. 1.8 for ~150 rps)")
    g = p.add_argument_group("realism knobs")
    g.add_argument("--exposure-ms", type=float, default=1.0, help="exposure 0.5–3 ms")
    g.add_argument("--ball-colour", choices=["orange", "white"], default="orange")
    g.add_argument("--marker-mm", type=float, default=10.0, help="dot diameter and X size")
    g.add_argument("--flicker", type=float, default=0.12, help="mains flicker, relative swing")
    g.add_argument("--noise", type=float, default=1.5, help="read noise, DN")
    g.add_argument("--bayer", action="store_true",
                   help="a Bayer colour camera: mosaic + demosaicing (with --frames-as npy the "
                   "streams hold the mosaic, BayerBG8)")
    g.add_argument("--jpeg", type=int, metavar="Q", help="JPEG-compress frames at quality Q")
    g.add_argument("--skew-ms", type=float, default=0.0,
                   help="right camera triggers this much later (0–0.5)")
    g.add_argument("--calib-error", metavar="FOCAL%,DEG", help="written rig.json off by this "
                   "focal error (%%) and stereo rotation (deg), e.g. 0.5,0.1")
    g.add_argument("--spin-decay", type=float, default=0.0, help="spin decay per second")
    g.add_argument("--far", action="store_true", help="rig 4.7 m behind the table (~12 px ball)")
    g.add_argument("--distractor", action="store_true", help="a person walking behind")
    g.add_argument("--orange-object", action="store_true", help="an orange box in the hall")
    g.add_argument("--drag-scale", type=float, default=1.0, help="× drag constant")
    g.add_argument("--magnus-scale", type=float, default=1.0,
                   help="× Magnus constant (real balls: about 0.02–1.1)")
    g.add_argument("--lift-crisis", type=float, default=0.0, metavar="DEPTH",
                   help="depth 0–1 of the lift-crisis valley near spin parameter 0.5 "
                        "(0: none)")
    g.add_argument("--restitution", type=float, default=0.90)
    g.add_argument("--friction", type=float, default=0.22)
    p.add_argument("--workers", type=int, default=2, help="processes (one per view)")
    p.add_argument("--frames-as", choices=("png", "npy"), default="png",
                   help="png: a folder of images per view (any tool reads them); npy: one raw "
                        "stream per view (left.npy, right.npy), nothing to encode or decode")
    p.add_argument("--renderer", choices=("spinscope", "cycles"), default="spinscope",
                   help="cycles: Blender's physically based path tracer (needs `make cycles`; "
                        "~0.5 s per frame with the ball, the hall once per camera)")
    p.add_argument("--hall", type=int, metavar="N",
                   help="the Cycles hall (lights, surfaces, boards, people) to draw: "
                        "default the seed")
    p.set_defaults(func=_cmd_simulate)


def sim_config_from_args(a: argparse.Namespace):
    from .sim.physics import FlightParams
    from .sim.render import Appearance
    from .sim.scene import RigPlacement
    from .sim.simulate import CalibrationError, SimConfig

    base = FlightParams()
    flight = replace(base, k_drag=base.k_drag * a.drag_scale,
                     k_magnus=base.k_magnus * a.magnus_scale, restitution=a.restitution,
                     friction=a.friction, spin_decay_per_s=a.spin_decay,
                     lift_crisis_depth=a.lift_crisis)
    marker = a.marker_mm / 1000.0
    app = Appearance(exposure_s=a.exposure_ms / 1000.0, ball_colour=a.ball_colour,
                     dot_diameter_m=marker, x_size_m=marker * 1.1, x_line_m=marker * 0.25,
                     flicker=a.flicker, noise_sigma=a.noise, bayer=a.bayer,
                     jpeg_quality=a.jpeg, distractor=a.distractor,
                     orange_object=a.orange_object)
    calib = CalibrationError()
    if a.calib_error:
        focal_pct, deg = _floats(a.calib_error, 2, "--calib-error")
        calib = CalibrationError(focal_rel=focal_pct / 100.0, principal_px=2.0,
                                 rotation_deg=deg, click_px=0.5)
    placement = RigPlacement(behind_m=4.7, height_m=1.0, aim_x_m=1.0) if a.far else RigPlacement()
    return SimConfig(top=a.top, bottom=a.bottom, angle_deg=a.angle, direction_deg=a.direction,
                     bounce_x=-0.3 if a.no_bounce else a.bounce_x, spin_scale=a.spin_scale,
                     fps=a.fps, frames=a.frames, seed=a.seed, trigger_skew_s=a.skew_ms / 1000.0,
                     placement=placement, flight=flight, appearance=app,
                     calibration_error=calib, renderer=getattr(a, "renderer", "spinscope"),
                     hall_seed=getattr(a, "hall", None))


def _cmd_simulate(a: argparse.Namespace) -> int:
    from .sim.cycles import CyclesUnavailable
    from .sim.machine import SettingsError
    from .sim.simulate import simulate_capture

    try:
        config = sim_config_from_args(a)
        rig = load_rig(a.rig) if a.rig else None
        t0 = time.perf_counter()
        res = simulate_capture(a.out, config, rig=rig, workers=a.workers,
                               frames_as=a.frames_as)
    except (SettingsError, RigError, ValueError, FileExistsError, CyclesUnavailable) as exc:
        return _err(str(exc))
    dt = time.perf_counter() - t0
    tr = res.truth
    print(f"capture  {res.capture_dir}")
    print(f"truth    {res.truth_path}")
    print(f"rendered {config.frames} frames × 2 views in {dt:.1f} s")
    for s in tr["segments"]:
        ax = ", ".join(f"{v:+.3f}" for v in s["axis"]) if s["axis"] else "-"
        print(f"{s['phase']:<12} {s['spin_rps']:7.2f} rps  axis ({ax})  frames {s['frames']}")
    if tr["bounce"]:
        print(f"bounce   frame {tr['bounce']['frame']} at {tr['bounce']['xyz']}")
    else:
        print("bounce   none (the ball never touched the table)")
    return 0


# ---------------------------------------------------------------------------
# calibrate / corners


def _add_calibrate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="stereo calibration from chessboard or ChArUco image pairs",
        description="Find the board in every left/right pair (paired by sorted file name), "
        "calibrate both cameras and the pair, check the result against itself (per-pair "
        "reprojection and epipolar errors; pairs far off the rest are dropped with their "
        "reason) and write rig.json. A rig whose stereo or epipolar RMS exceeds 1 px is not "
        "written. The world frame is the left camera until you set the table corners with "
        "'spinscope corners'.")
    p.add_argument("--left", required=True, type=Path, help="folder of left images")
    p.add_argument("--right", required=True, type=Path, help="folder of right images")
    p.add_argument("--board", default="9x6",
                   help="a chessboard's inner corners COLSxROWS (e.g. 9x6, with --square-mm), "
                   "or a ChArUco board charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT in squares "
                   "(e.g. charuco:7x5:40:30:DICT_4X4_50)")
    p.add_argument("--square-mm", type=float, default=25.0,
                   help="a chessboard's square size in mm (default 25)")
    p.add_argument("--force", action="store_true",
                   help="write the rig even when it fails the checks (the warning is stored "
                   "in rig.json and shown wherever the rig is used)")
    p.add_argument("--out", required=True, type=Path, help="rig.json to write")
    p.set_defaults(func=_cmd_calibrate)


def _cmd_calibrate(a: argparse.Namespace) -> int:
    from .calibrate import CalibrationError, calibrate_folders, parse_board

    try:
        board = parse_board(a.board, a.square_mm)
        rep = calibrate_folders(a.left, a.right, board, force=a.force)
    except CalibrationError as exc:
        return _err(str(exc))
    save_rig(rep.rig, a.out)
    print(rep.summary())
    if rep.warnings:
        print(f"wrote {a.out} anyway (--force); the warning is stored in it")
    else:
        print(f"wrote {a.out}")
    return 0


def _add_corners(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "corners", help="set the world (table) frame from clicked table corners",
        description="Triangulate the four table corners c0..c3 clicked in the raw left and "
        "right images and fit the table frame; prints the residual in mm and refuses corners "
        "clicked in the wrong order or on the wrong image.")
    p.add_argument("rig", type=Path, help="rig.json to update")
    p.add_argument("--left", required=True, help="u0,v0,u1,v1,u2,v2,u3,v3 in the left image")
    p.add_argument("--right", required=True, help="the same four corners in the right image")
    p.add_argument("--out", type=Path, help="write here instead of updating RIG")
    p.set_defaults(func=_cmd_corners)


def _cmd_corners(a: argparse.Namespace) -> int:
    import numpy as np

    try:
        rig = load_rig(a.rig)
        cl = np.array(_floats(a.left, 8, "--left")).reshape(4, 2)
        cr = np.array(_floats(a.right, 8, "--right")).reshape(4, 2)
        fit = world_from_corners(rig, cl, cr)
    except (RigError, ValueError) as exc:
        return _err(str(exc))
    from .rig import Rig

    placed = with_world_from_left(rig, fit.world_from_left)
    placed = Rig(**{**placed.__dict__, "table_corners_px": {"left": cl, "right": cr}})
    save_rig(placed, a.out or a.rig)
    res = ", ".join(f"c{i} {r:.1f}" for i, r in enumerate(fit.residual_mm))
    print(f"world frame fitted: rms residual {fit.rms_mm:.1f} mm ({res} mm); the corners "
          f"triangulate to a table at {100 * fit.scale:.2f} % of its size")
    for w in rig_warnings(placed):
        print(f"warning: {w}")
    print(f"wrote {a.out or a.rig}")
    return 0


def _add_rig(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="check a rig, or find its table corners",
                       description="Set-up tools for a calibrated rig.")
    rs = p.add_subparsers(dest="rig_command", metavar="RIG_COMMAND")
    p.set_defaults(func=lambda _a: (p.print_help(), 2)[1])
    c = rs.add_parser(
        "check", help="what this rig can measure, with advice",
        description="The rig check before the first serve, from the rig and the table alone: "
        "the ball's diameter in pixels at the near and the far end of the table per camera, "
        "the depth error per pixel of detection error, whether the far corners hide at the "
        "net's tape, the share of the table both cameras see, the fastest spin measurable "
        "at the exposure (a marker must turn less than 90° during one exposure), the rates "
        "that alias at the frame rate, the table's triangulated size and the "
        "calibration's own report. Exit status 1 when an item needs attention.")
    c.add_argument("rig", type=Path, help="rig.json")
    c.add_argument("--fps", type=float, default=226.0, help="frame rate (default 226)")
    c.add_argument("--exposure-ms", type=float, default=1.0,
                   help="exposure time in ms (default 1.0)")
    c.add_argument("--json", action="store_true", help="print the check as JSON")
    c.set_defaults(func=_cmd_rig_check)
    k = rs.add_parser(
        "corners", help="propose the four table corners from a left and a right frame",
        description="Find the table's white edge lines in a left and a right frame of the "
        "empty table, intersect them and name the corners c0..c3 as the world frame needs "
        "them (c0 at the end nearer the cameras, c1 along the long side). Prints the "
        "proposal with its score and the 'spinscope corners' command that accepts it; "
        "--write fits the world frame at once.")
    k.add_argument("rig", type=Path, help="rig.json")
    k.add_argument("--left-image", required=True, type=Path, help="a left frame (the table "
                   "in view, no one in front of it)")
    k.add_argument("--right-image", required=True, type=Path, help="the right frame")
    k.add_argument("--write", action="store_true",
                   help="fit the world frame from the proposal and update RIG")
    k.add_argument("--json", action="store_true", help="print the proposal as JSON")
    k.set_defaults(func=_cmd_rig_corners)


def _cmd_rig_check(a: argparse.Namespace) -> int:
    import json

    from .calibrate.check import check_rig

    try:
        rig = load_rig(a.rig)
        chk = check_rig(rig, a.fps, a.exposure_ms / 1000.0)
    except (RigError, ValueError) as exc:
        return _err(str(exc))
    print(json.dumps(chk.to_dict(), indent=1) if a.json else chk.summary())
    return 0 if chk.ok else 1


def _cmd_rig_corners(a: argparse.Namespace) -> int:
    import json

    import cv2
    import numpy as np

    from .calibrate.table import CornerProposalError, propose_corners

    try:
        rig = load_rig(a.rig)
        imgs = []
        for path in (a.left_image, a.right_image):
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise ValueError(f"cannot read the image {path}")
            imgs.append(np.asarray(img, np.uint8))
        prop = propose_corners(rig, imgs[0], imgs[1])
    except (RigError, ValueError, CornerProposalError) as exc:
        return _err(str(exc))
    if a.json:
        print(json.dumps(prop.to_dict(), indent=1))
    else:
        print(f"proposed table corners (score {prop.score:.2f}; they triangulate to the table "
              f"within {prop.rms_mm:.1f} mm rms, at {100 * prop.scale:.2f} % of its size)")
        for view in ("left", "right"):
            pts = getattr(prop, view)
            print(f"  {view:<5} " + "  ".join(f"c{i} ({u:.1f}, {v:.1f})"
                                              for i, (u, v) in enumerate(pts)))
        for n in prop.notes:
            print(f"note: {n}")
    flat = {v: ",".join(f"{x:.2f}" for x in getattr(prop, v).ravel()) for v in ("left", "right")}
    if not a.write:
        if not a.json:
            print("check them on the frames (the dashboard's rig page shows them), then:")
            print(f"  spinscope corners {a.rig} --left {flat['left']} --right {flat['right']}")
        return 0
    return _cmd_corners(argparse.Namespace(rig=a.rig, left=flat["left"], right=flat["right"],
                                           out=None))


# ---------------------------------------------------------------------------
# analyze


def _add_analyze(sub: argparse._SubParsersAction) -> None:
    from .pipeline.detection import available_detectors

    p = sub.add_parser(
        "analyze", help="measure the spin of a recorded serve (capture folder → result.json)",
        description="Detect the ball and its markers in both views, rebuild the 3D flight, "
        "find the bounce and measure the signed spin vector before and after it. Writes "
        "result.json (FORMATS.md) and prints a short summary.")
    p.add_argument("capture", type=Path, help="capture folder (with capture.json)")
    p.add_argument("--out", type=Path, help="result.json to write (default: "
                   "CAPTURE/result.json)")
    p.add_argument("--detector", default="learned", choices=available_detectors(),
                   help="detector backend")
    p.add_argument("--model-dir", type=Path, help="folder of the detector's models (learned: "
                   "ball.onnx, markers.onnx, model.json — default models/spinscope; yolo11: "
                   "detect.onnx, segment.onnx, classes.json)")
    p.add_argument("--progress", action="store_true", help="print progress to stderr")
    p.add_argument("--no-smear-fit", dest="smear_fit", action="store_false",
                   help="do not fit the spin to smeared marker images (faster; a long exposure "
                   "then leaves flagged marker readings)")
    p.add_argument("--no-bounce-check", dest="bounce_check", action="store_false",
                   help="do not compare the two segments with the spin change the bounce "
                   "made, nor fill in a doubtful one from the other")
    p.set_defaults(func=_cmd_analyze)


def _cmd_analyze(a: argparse.Namespace) -> int:
    import json

    from .capture import CaptureError, open_capture
    from .detect.onnx_models import ModelError
    from .pipeline.analyze import AnalysisError, AnalysisOptions, analyze_capture
    from .pipeline.detection import make_detector
    from .pipeline.result import summary

    def progress(stage: str, done: int, total: int) -> None:
        print(f"\r{stage:<12} {done}/{total}", end="\n" if done == total else "",
              file=sys.stderr, flush=True)

    try:
        cap = open_capture(a.capture)
        try:
            detector = make_detector(a.detector, **({"model_dir": a.model_dir}
                                                     if a.model_dir else {}))
        except TypeError:
            return _err(f"the {a.detector} detector takes no --model-dir")
        analysis = analyze_capture(cap, AnalysisOptions(detector=a.detector,
                                                        smear_fit=a.smear_fit,
                                                        bounce_check=a.bounce_check),
                                   detector=detector,
                                   progress=progress if a.progress else None)
    except (CaptureError, AnalysisError, RigError, ModelError) as exc:
        return _err(str(exc))
    result = analysis.result()
    out = a.out or a.capture / "result.json"
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(out)
    print(summary(result))
    print(f"wrote {out}")
    return 0


# ---------------------------------------------------------------------------
# curve


def _add_curve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "curve", help="fit measured spin against the wheel-level difference (JSON)",
        description="Fit rps = a·d² + b·d + c over d = top − bottom for one phase (as the "
        "thesis does) and print JSON: coefficients [a, b, c], r2, n (serves behind the fit), "
        "rmse, the predicted rps at each --at difference, and a joint quadratic fit on "
        "(top, bottom).")
    p.add_argument("--csv", type=Path, help="CSV with the columns of thesis_serves.csv "
                   "(top, bottom, angle_deg, pre_rps, post_rps); default: the thesis's "
                   "30 measured settings")
    p.add_argument("--phase", choices=["pre", "post"], default="pre")
    p.add_argument("--angle", type=float, help="only serves at this head angle (±2.5°); "
                   "default: all angles pooled")
    p.add_argument("--at", default="-10,-6,0,6,10",
                   help="level differences to predict at (comma separated)")
    p.set_defaults(func=_cmd_curve)


def _cmd_curve(a: argparse.Namespace) -> int:
    import json

    from .curve import CurveError, curve_report, read_csv, reference_samples

    try:
        at = [float(v) for v in a.at.split(",") if v.strip()]
    except ValueError:
        return _err(f"--at: expected numbers separated by commas, got {a.at!r}")
    try:
        samples = read_csv(a.csv) if a.csv else reference_samples()
        report = curve_report(samples, a.phase, a.angle, at)
    except CurveError as exc:
        return _err(str(exc))
    print(json.dumps(report, indent=2))
    return 0


# ---------------------------------------------------------------------------
# demo (the main job until the dashboard exists)


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="simulate one serve, measure it, say where it went",
                       description="Simulate one serve with the embedded simulated rig into "
                       "DATA/sessions/demo-<time>, print where it went and its true spin, "
                       "then analyse it and print the measured spin next to the truth.")
    p.add_argument("--data", type=Path, default=Path("sessions").resolve().parent,
                   help="data directory (sessions/ is created inside)")
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--no-analyze", action="store_true", help="only simulate")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(a: argparse.Namespace) -> int:
    import json

    from .sim.simulate import SimConfig, simulate_capture

    out = a.data / "sessions" / time.strftime("demo-%Y%m%d-%H%M%S")
    res = simulate_capture(out, SimConfig(frames=a.frames, seed=int(time.time()) % 10000))
    print(f"capture  {res.capture_dir}")
    print(f"truth    {res.truth_path}")
    for s in res.truth["segments"]:
        print(f"true     {s['phase']:<12} {s['spin_rps']:7.2f} rps  axis "
              f"({', '.join(f'{v:+.3f}' for v in s['axis'])})")
    if a.no_analyze:
        return 0
    from .capture import open_capture
    from .pipeline.analyze import AnalysisError, analyze_capture
    from .pipeline.result import summary

    try:
        result = analyze_capture(open_capture(out)).result()
    except AnalysisError as exc:
        return _err(str(exc))
    (out / "result.json").write_text(json.dumps(result, indent=1) + "\n")
    print("measured:")
    print(summary(result))
    print(f"result   {out / 'result.json'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="spinscope",
        description="Table-tennis spin measurement from a synchronised stereo camera pair.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"spinscope {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_demo(sub)
    _add_simulate(sub)
    _add_analyze(sub)
    _add_calibrate(sub)
    _add_corners(sub)
    _add_rig(sub)
    _add_curve(sub)
    from .service.server import add_commands

    add_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    # `--at -10,-6,0` would read as an option to argparse: glue it to its value.
    for i in range(len(argv) - 2, -1, -1):
        if argv[i] == "--at" and argv[i + 1].startswith("-"):
            argv[i:i + 2] = [f"--at={argv[i + 1]}"]
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())

