"""``result.json`` (FORMATS.md ``spinscope-result/1``) and the human summary."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from spinscope.rig import project

from .spin import SpinResult, pole_signs

if TYPE_CHECKING:
    from .analyze import Analysis
    from .rebound import BounceSpin

RESULT_FORMAT = "spinscope-result/1"
# An arc this close (RMS, m) to one free flight has no bounce hidden in it
# (a serve with its contact out of view fits to ~1 mm, a missed bounce ~60 mm).
SINGLE_FLIGHT_MAX_RMS_M = 0.010
# Median scatter (px) of a segment's ball detections about the rig's smooth
# offset: above it the two cameras disagree frame by frame, beyond noise.
HIGH_SCATTER_PX = 1.0


def _r(x: float | None, nd: int = 4) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def _vec(v: Any, nd: int = 4) -> list[float]:
    return [round(float(a), nd) for a in v]


def _nanmean(vals: list[float]) -> float:
    return float(np.nanmean(vals)) if vals and np.isfinite(vals).any() else math.nan


def _scatter_px(a: Analysis, phase: str) -> float:
    """Median scatter of the segment's ball detections about the smooth offset
    (the mean over the two views)."""
    return _nanmean([v.scatter_px for v in a.offsets.get(phase, ())])


def _mean_over_views(a: Analysis, what: str) -> float:
    return _nanmean([getattr(v, what) for pair in a.offsets.values() for v in pair])


def _detections(a: Analysis) -> list[dict[str, Any]]:
    out = []
    for i, (dl, dr) in enumerate(zip(a.detections.left, a.detections.right, strict=True)):
        if dl.ball is None and dr.ball is None and not dl.markers and not dr.markers:
            continue
        entry: dict[str, Any] = {"frame": i}
        for view, d in (("left", dl), ("right", dr)):
            dot, x = d.best("dot"), d.best("x")
            entry[view] = {
                "ball": _vec([d.ball.u, d.ball.v, d.ball.radius_px], 2) if d.ball else None,
                "dot": _vec([dot.u, dot.v], 2) if dot else None,
                "x": _vec([x.u, x.v], 2) if x else None,
            }
        out.append(entry)
    return out


def _rates(a: Analysis) -> dict[str, Any]:
    seen = [i for i, (dl, dr) in enumerate(zip(a.detections.left, a.detections.right,
                                                strict=True))
            if dl.ball is not None or dr.ball is not None]
    inl_frames = a.balls.frames[a.inlier]
    first = int(inl_frames.min()) if len(inl_frames) else (seen[0] if seen else 0)
    last = int(inl_frames.max()) if len(inl_frames) else (seen[-1] if seen else 0)
    span = range(first, last + 1)
    n = max(len(span), 1)

    def frac(view: str, what: str) -> float:
        seq = a.detections.left if view == "left" else a.detections.right
        if what == "ball":
            return sum(seq[i].ball is not None for i in span) / n
        return sum(bool(seq[i].markers) for i in span) / n

    return {"ball_left": _r(frac("left", "ball")), "ball_right": _r(frac("right", "ball")),
            "marker_left": _r(frac("left", "marker")),
            "marker_right": _r(frac("right", "marker")),
            "first_frame": first, "last_frame": last,
            # Beyond FORMATS.md: frames 0 .. searched_frames − 1 were searched;
            # the rest came after the ball had left both views.
            "searched_frames": int(a.detections.info.get("searched_frames", a.frame_count))}


def _marker_reprojection(a: Analysis) -> float:
    """Mean error of markers seen in both views: the averaged surface point
    reprojected into both images."""
    s = a.sightings
    errs = []
    for f in np.unique(s.frames):
        sel = np.nonzero(s.frames == f)[0]
        for kind in ("dot", "x"):
            lk = [i for i in sel if s.kinds[i] == kind and s.views[i] == "left"]
            rk = [i for i in sel if s.kinds[i] == kind and s.views[i] == "right"]
            if lk and rk:
                p = 0.5 * (s.surface_world[lk[0]] + s.surface_world[rk[0]])
                e = 0.0
                for view, _idx in (("left", lk[0]), ("right", rk[0])):
                    seq = a.detections.left if view == "left" else a.detections.right
                    m = seq[int(f)].best(kind)
                    if m is None:
                        continue
                    e += float(np.linalg.norm(project(a.rig, p, view)[0]  # type: ignore[arg-type]
                                              - [m.u, m.v]))
                errs.append(e / 2)
    return float(np.mean(errs)) if errs else math.nan


def _redecided_signs(a: Analysis) -> NDArray[np.float64]:
    """Per sighting, +1 where its segment's fitted rotation agrees with the
    detector's kind and −1 where the sighting was the other marker (a blurred
    dot and X look alike); +1 outside a measured segment."""
    s = a.sightings
    signs = np.ones(len(s))
    fits = {phase: sp.rotation for phase, sp in a.spins if sp.rotation is not None}
    t = s.times(a.times, a.trigger_skew_s)
    for phase, _arc, frames in a.arcs:
        if phase in fits:
            sel = np.isin(s.frames, frames)
            signs[sel] = pole_signs(fits[phase], t[sel], s.dirs_world[sel])
    return signs


def build_result(a: Analysis) -> dict[str, Any]:
    """The result.json object for an :class:`Analysis`."""
    times = a.times
    trajectory = []
    speeds: dict[str, float] = {}
    seg_frames: dict[str, list[int]] = {}
    centre_of: dict[int, Any] = {}
    for phase, arc, frames in a.arcs:
        xyz = arc.at(times[frames])
        for f, p in zip(frames, xyz, strict=True):
            trajectory.append({"frame": int(f), "t": _r(times[f], 6), "xyz": _vec(p, 5)})
            centre_of[int(f)] = p
        speeds[phase] = float(np.mean(np.linalg.norm(arc.vel_world, axis=1)))
        seg_frames[phase] = [int(frames[0]), int(frames[-1])]
    markers = []
    r = a.rig.ball_radius_m
    s = a.sightings
    signs = _redecided_signs(a)
    for i in range(len(s)):
        c = centre_of.get(int(s.frames[i]))
        if c is None:
            continue
        seen = str(s.kinds[i])
        kind = seen if signs[i] > 0 else ("x" if seen == "dot" else "dot")
        markers.append({"frame": int(s.frames[i]),
                        "xyz": _vec(c + r * signs[i] * s.dirs_world[i], 5),
                        "kind": kind, "detected_kind": seen, "view": str(s.views[i]),
                        "weight": _r(s.weights[i], 3)})
    warnings = list(a.warnings)
    flags_all: list[str] = []
    ball_reproj = float(np.mean(a.balls.reproj_px[a.inlier])) if a.inlier.any() else math.nan
    segments = []
    for phase, sp in a.spins:
        flags = list(sp.flags)
        notes: list[str] = []
        if a.bounce is None:
            # No contact in view is a fact about the footage, not a doubt about
            # the spin, where the arc flies as one free flight; a bounce that
            # was missed inside the arc is a doubt.
            one_flight = a.single_arc_rms_m is not None and \
                a.single_arc_rms_m <= SINGLE_FLIGHT_MAX_RMS_M
            (notes if one_flight else flags).append("bounce_not_found")
        if _scatter_px(a, phase) > HIGH_SCATTER_PX:
            flags.append("high_reprojection_error")
        entry: dict[str, Any] = {"phase": phase, "frames": seg_frames.get(phase)}
        om = sp.omega_rad_s
        measured = sp.measured
        rate = float(np.linalg.norm(om)) / (2 * math.pi) if om is not None else None
        entry["spin_rps"] = _r(rate, 3) if rate is not None else None
        entry["axis"] = _vec(om / np.linalg.norm(om)) if measured and om is not None else None
        entry["speed_mps"] = _r(speeds.get(phase, math.nan), 3)
        entry["markers_used"] = sp.markers_used
        entry["residual_deg"] = _r(sp.residual_deg, 2) if sp.residual_deg is not None else None
        # Beyond FORMATS.md: the agreeing sightings' summed detector weights.
        entry["marker_weight"] = _r(sp.marker_weight, 2)
        entry["rpm"] = _r(rate * 60.0, 1) if rate is not None else None
        entry["omega_rad_s"] = _vec(om, 3) if om is not None else None
        entry["flags"] = flags
        entry["confident"] = measured and not flags
        entry["candidates"] = [{"spin_rps": _r(c.spin_rps, 3), "sense": "+" if
                                float(np.dot(c.omega_rad_s, sp.candidates[0].omega_rad_s)) > 0
                                else "-", "flight_rms_mm": _r(c.rms_m * 1000, 3),
                                "k_magnus_fit": _r(c.k_magnus_fit, 6),
                                "flight_rms_bounded_mm": _r(c.rms_bounded_m * 1000, 3),
                                "markers_used": c.markers_used,
                                "marker_residual_deg": _r(c.residual_deg, 2),
                                "label_llr": _r(c.label_llr, 2),
                                "ruled_out_by": c.ruled_out_by}
                               for c in sp.candidates]
        entry["kinds_redecided"] = sp.kinds_flipped
        entry["method"] = sp.method
        # Beyond FORMATS.md: what the reading is, in one word, and its evidence.
        entry["notes"] = notes
        entry["reading"] = _reading_kind(sp, flags)
        if sp.method == "bounce" and a.bounce_spin is not None and \
                a.bounce_spin.tolerance_rad_s is not None:
            entry["uncertainty_rps"] = _r(a.bounce_spin.tolerance_rad_s / (2 * math.pi), 3)
        elif sp.rate_uncertainty_rad_s is not None and math.isfinite(sp.rate_uncertainty_rad_s):
            # The rate's standard uncertainty from the marker fit (spin.checks).
            entry["uncertainty_rps"] = _r(sp.rate_uncertainty_rad_s / (2 * math.pi), 3)
        entry["alias_decided_by"] = sp.alias_decided_by
        entry["runner_up"] = None if sp.runner_up is None else {
            "spin_rps": _r(sp.runner_up.spin_rps, 3),
            "axis": _vec(sp.runner_up.omega_rad_s / max(float(np.linalg.norm(
                sp.runner_up.omega_rad_s)), 1e-12)),
            "omega_rad_s": _vec(sp.runner_up.omega_rad_s, 3)}
        entry["marker_axis_deg"] = _r(sp.marker_axis_deg, 2)
        flags_all.extend(flags)
        segments.append(entry)
    present = {p for p, _ in a.spins}
    for phase, _arc, frames in a.arcs:
        if phase not in present:
            segments.append({"phase": phase, "frames": [int(frames[0]), int(frames[-1])],
                             "spin_rps": None, "axis": None, "speed_mps": None,
                             "markers_used": 0, "residual_deg": None, "flags": ["few_markers"]})
    bounce: dict[str, Any] | None = None
    if a.bounce is not None:
        # The frame exposed nearest the contact (by the capture's own frame
        # times: frames may be dropped, and a camera's clock need not start at 0).
        bounce = {"frame": int(np.argmin(np.abs(a.times - a.bounce.t))), "t": _r(a.bounce.t, 6),
                  "xyz": _vec(a.bounce.xyz_world, 4)}
        if a.bounce_spin is not None:  # beyond FORMATS.md
            bounce["spin_change"] = _spin_change(a.bounce_spin)
    return {
        "format": RESULT_FORMAT,
        "fps": a.fps,
        "frames": a.frame_count,
        "detection": _rates(a),
        "reprojection_px": {"ball_mean": _r(ball_reproj, 3),
                            "marker_mean": _r(_marker_reprojection(a), 3),
                            # Beyond FORMATS.md: the ball's offset split into the
                            # rig's smooth part and the scatter about it.
                            "ball_rig_offset": _r(_mean_over_views(a, "bias_px"), 3),
                            "ball_scatter": _r(_mean_over_views(a, "scatter_px"), 3)},
        "trajectory": trajectory,
        "markers": markers,
        "detections": _detections(a),
        "bounce": bounce,
        "segments": segments,
        "warnings": warnings,
        # Beyond FORMATS.md:
        "detector": a.detector_name,
        "raw_points": [{"frame": int(f), "xyz": _vec(p, 5), "inlier": bool(k)}
                       for f, p, k in zip(a.balls.frames, a.balls.xyz_world, a.inlier,
                                          strict=True)],
        "timing_s": {k: round(v, 3) for k, v in a.timing_s.items()},
        "trigger_skew_ms": round(a.trigger_skew_s * 1000, 4),
        "trigger_skew_estimate": _skew_estimate(a),
        # How the streams were re-paired ("detections" pairs them so too): the
        # stream named left was the right camera's, and from each step's
        # first frame on, right frame f + offset showed left frame f's instant.
        "streams_swapped": bool(a.pairing and a.pairing.swapped),
        "right_frame_offsets": [{"from_frame": f, "offset": k}
                                for f, k in (a.pairing.steps if a.pairing else ((0, 0),))],
        "flags": sorted(set(flags_all)),
    }


def _reading_kind(sp: SpinResult, flags: list[str]) -> str:
    """What a segment's number is: "measured" (its own images, no doubt),
    "calculated" (from the other segment across the bounce: never a
    measurement), "doubtful" (its own, with a flag), "no_rotation" or "none"."""
    if sp.omega_rad_s is None:
        return "none"
    if sp.method == "bounce":
        return "calculated"
    if "no_rotation" in sp.flags and not set(flags) - {"no_rotation"}:
        return "no_rotation"
    return "doubtful" if flags else "measured"


def _skew_estimate(a: Analysis) -> dict[str, Any] | None:
    """The right camera's trigger delay as estimated, whether or not it was
    compensated (``trigger_skew_ms`` is the delay compensated)."""
    e = a.skew_estimate
    if e is None or not e.used or not math.isfinite(e.stderr_s):
        return None
    spread = round(e.uncertainty_s * 1000, 4) if math.isfinite(e.uncertainty_s) else None
    return {"ms": round(e.skew_s * 1000, 4), "uncertainty_ms": spread,
            "noise_stderr_ms": round(e.stderr_s * 1000, 4), "frames": e.used,
            "compensated": a.trigger_skew_s != 0.0}


def _spin_change(b: BounceSpin) -> dict[str, Any]:
    """The spin change the contact made, measured from the velocity jump, and
    how the segments' readings compare with it (rps)."""
    def rps(x: float | None) -> float | None:
        return None if x is None else _r(x / (2 * math.pi), 3)

    return {"omega_rad_s": _vec(b.change_rad_s, 3),
            "spin_rps": rps(float(np.linalg.norm(b.change_rad_s))),
            "velocity_before": _vec(b.v_before, 4), "velocity_after": _vec(b.v_after, 4),
            "mismatch_rps": rps(b.mismatch_rad_s), "tolerance_rps": rps(b.tolerance_rad_s),
            "consistent": b.consistent, "transferred_to": b.transferred_to}


def summary(result: dict[str, Any]) -> str:
    """A few lines for a person: spin per segment in rps and rpm, axis, speed."""
    lines = []
    for s in result["segments"]:
        if s.get("spin_rps") is None:
            lines.append(f"{s['phase']:<12} not measured")
            continue
        ax = s.get("axis")
        axs = "(" + ", ".join(f"{v:+.3f}" for v in ax) + ")" if ax else "undefined"
        flag = "" if not s.get("flags") else "  [" + ", ".join(s["flags"]) + "]"
        lines.append(f"{s['phase']:<12} {s['spin_rps']:7.2f} rps {s['spin_rps'] * 60:8.0f} rpm  "
                     f"axis {axs}  speed {s.get('speed_mps') or 0:.2f} m/s  "
                     + _source(s)
                     + flag)
    b = result.get("bounce")
    lines.append(f"bounce       frame {b['frame']} at {b['xyz']}" if b else "bounce       none")
    d = result["detection"]
    lines.append(f"detection    ball {d['ball_left']:.0%} / {d['ball_right']:.0%}, markers "
                 f"{d['marker_left']:.0%} / {d['marker_right']:.0%} (left / right)")
    for w in result["warnings"]:
        lines.append(f"warning      {w}")
    return "\n".join(lines)


def _source(segment: dict[str, Any]) -> str:
    """What a segment's reading was made from, in words."""
    method = segment.get("method")
    if method == "smear":
        return f"frames {segment['markers_used']} (from the smeared images)"
    if method == "bounce":
        return "from the other segment, across the bounce"
    return f"markers {segment['markers_used']}"
