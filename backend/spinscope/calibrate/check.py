"""A rig check before the first serve: what this rig can measure, and what to change.

Computed from the rig and the table alone (no footage):

- the ball's diameter in pixels at the near and the far end of the table, per camera;
- the depth error per pixel of detection error there;
- the share of the table both cameras see;
- the highest spin rate measurable at the exposure (a marker must turn less than
  a quarter turn during one exposure, or it smears into a ring);
- at the frame rate, which spin rates look alike to sampled markers;
- the table's triangulated size (the calibration's scale) and the calibration's
  own report, when the rig carries one.

Each item carries plain-language advice when it falls short; the warnings that
apply to a capture are repeated in its result (:func:`capture_warnings`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..rig import (
    NET_HEIGHT_M,
    TABLE_LENGTH_M,
    TABLE_WIDTH_M,
    Rig,
    View,
    fit_corners,
    project,
    table_warnings,
    triangulate,
)

FloatArray = NDArray[np.float64]
VIEWS: tuple[View, View] = ("left", "right")

#: the ball's centre this high over the table for the size and depth figures (m)
BALL_HEIGHT_M = 0.15
#: below this diameter (px) a marker (¼ of the ball) is under 2.5 px: dot and X blur together
MIN_BALL_PX = 10.0
#: the diameter to aim for when advising a move
GOOD_BALL_PX = 14.0
#: depth error per pixel of detection error (mm/px) beyond which speeds and bounce
#: positions lose their centimetre
MAX_DEPTH_MM_PER_PX = 25.0
#: share of the table surface both cameras should see
MIN_TABLE_SHARE = 0.95
#: a marker may turn this far during one exposure (degrees)
MAX_TURN_PER_EXPOSURE_DEG = 90.0
#: the net's white tape is this deep; the net reaches this far past each side
NET_TAPE_M = 0.015
NET_OVERHANG_M = 0.1525
#: a corner seen this little under (or over) the tape merges with it in the image
TAPE_MARGIN_M = 0.015
#: a far corner whose line of sight crosses the net's plane this high or higher
#: (up to the tape's top plus the margin) sits at the tape
TAPE_ZONE_LOW_M = NET_HEIGHT_M - NET_TAPE_M - TAPE_MARGIN_M
#: the spins the machine serves and the analysis considers (rps)
DEFAULT_MAX_RATE_RPS = 230.0


@dataclass(frozen=True)
class CheckItem:
    """One figure of the rig check: ``ok`` False means ``advice`` says what to change."""

    key: str
    title: str
    text: str
    value: dict[str, Any]
    ok: bool = True
    advice: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "title": self.title, "text": self.text, "value": self.value,
                "ok": self.ok, "advice": self.advice}


@dataclass(frozen=True)
class RigCheck:
    fps: float
    exposure_s: float
    items: list[CheckItem] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(i.ok for i in self.items)

    def item(self, key: str) -> CheckItem:
        return next(i for i in self.items if i.key == key)

    @property
    def warnings(self) -> list[str]:
        return [f"rig check: {i.advice}" for i in self.items if not i.ok and i.advice]

    def summary(self) -> str:
        lines = [f"rig check at {self.fps:g} FPS, exposure {self.exposure_s * 1000:g} ms"]
        for i in self.items:
            lines.append(f"[{'ok' if i.ok else '!!'}] {i.title}: {i.text}")
            if i.advice:
                lines.append(f"     {'→ ' if not i.ok else ''}{i.advice}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"fps": self.fps, "exposure_s": self.exposure_s, "ok": self.ok,
                "items": [i.to_dict() for i in self.items], "warnings": self.warnings}


# ---------------------------------------------------------------------------
# The figures (pure functions of the rig)


def is_placed(rig: Rig) -> bool:
    """Whether the rig's world frame is the table (corners set), not the left camera."""
    if rig.table_corners_px is not None:
        return True
    cal = rig.extra.get("calibration")
    if isinstance(cal, dict) and "corners not set" in str(cal.get("world_frame", "")):
        return False
    return not (np.allclose(rig.world_from_left.R, np.eye(3))
                and np.allclose(rig.world_from_left.t, 0))


def ball_diameter_px(rig: Rig, view: View, centre_world: FloatArray) -> float:
    """Apparent diameter (px) of the ball centred at ``centre_world`` (3,)."""
    o = rig.camera_center_world(view)
    los = centre_world - o
    dist = float(np.linalg.norm(los))
    if dist <= rig.ball_radius_m:
        return math.inf
    cam_x = rig.cam_from_world(view).inverse().R[:, 0]
    e = cam_x - los * (cam_x @ los) / dist**2
    e /= np.linalg.norm(e)
    # the silhouette's half-angle is asin(r/d); its edge lies r/cos at the centre's depth
    half = math.tan(math.asin(rig.ball_radius_m / dist)) * dist
    a, b = project(rig, np.stack([centre_world - half * e, centre_world + half * e]), view)
    return float(np.linalg.norm(a - b))


def depth_error_mm_per_px(rig: Rig, point_world: FloatArray) -> float:
    """How far (mm) the triangulated point moves for 1 px of error in one view (worst)."""
    pl = project(rig, point_world[None], "left")
    pr = project(rig, point_world[None], "right")
    base = triangulate(rig, pl, pr).points_world[0]
    worst = 0.0
    for dl, dr in (((1, 0), (0, 0)), ((0, 0), (1, 0)), ((0, 1), (0, 0)), ((0, 0), (0, 1))):
        moved = triangulate(rig, pl + dl, pr + dr).points_world[0]
        worst = max(worst, float(np.linalg.norm(moved - base)))
    return 1000.0 * worst


def table_seen(rig: Rig, n_long: int = 56, n_short: int = 32) -> tuple[float, dict[str, float]]:
    """Share of the table surface inside both images, and each quarter's share."""
    W, H = rig.image_size
    xs = (np.arange(n_long) + 0.5) / n_long * TABLE_LENGTH_M
    ys = (np.arange(n_short) + 0.5) / n_short * TABLE_WIDTH_M
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    seen = np.ones(len(pts), bool)
    for view in VIEWS:
        px = project(rig, pts, view)
        z = rig.cam_from_world(view).apply(pts)[:, 2]
        seen &= (z > 0) & np.all(np.isfinite(px), axis=1) & (px[:, 0] >= 0) & \
            (px[:, 0] <= W - 1) & (px[:, 1] >= 0) & (px[:, 1] <= H - 1)
    parts = {
        "near end": pts[:, 0] < TABLE_LENGTH_M / 2,
        "far end": pts[:, 0] >= TABLE_LENGTH_M / 2,
        "side y = 0": pts[:, 1] < TABLE_WIDTH_M / 2,
        f"side y = {TABLE_WIDTH_M}": pts[:, 1] >= TABLE_WIDTH_M / 2,
    }
    return float(seen.mean()), {k: float(seen[m].mean()) for k, m in parts.items()}


def far_end_x(rig: Rig) -> float:
    """The x of the table's end farther from the cameras (world), whichever way the
    rig faces."""
    mid_cam = 0.5 * (rig.camera_center_world("left") + rig.camera_center_world("right"))
    return TABLE_LENGTH_M if mid_cam[0] < TABLE_LENGTH_M / 2 else 0.0


def far_corners_behind_net(rig: Rig, view: View) -> dict[str, float]:
    """The far corners whose line of sight crosses the net (mesh or tape) or passes
    just over its tape, with the height (m) at which it crosses the net's plane."""
    cam = rig.camera_center_world(view)
    out = {}
    far_x = far_end_x(rig)
    for name, y in ((f"({far_x:g}, 0)", 0.0), (f"({far_x:g}, {TABLE_WIDTH_M})", TABLE_WIDTH_M)):
        target = np.array([far_x, y, 0.0])
        d = target - cam
        if abs(d[0]) < 1e-9:
            continue
        s = (TABLE_LENGTH_M / 2 - cam[0]) / d[0]
        if not 0 < s < 1:
            continue
        at = cam + s * d
        if 0.0 <= at[2] <= NET_HEIGHT_M + TAPE_MARGIN_M and -NET_OVERHANG_M <= at[1] <= \
                TABLE_WIDTH_M + NET_OVERHANG_M:
            out[name] = float(at[2])
    return out


def max_rate_at_exposure(exposure_s: float) -> float:
    """Highest spin (rps) at which a marker turns less than 90° during one exposure."""
    return (MAX_TURN_PER_EXPOSURE_DEG / 360.0) / exposure_s


def alias_rates(rate_rps: float, fps: float, max_rate_rps: float
                ) -> dict[str, list[float]]:
    """Spin rates that sampled markers cannot tell from ``rate_rps`` at ``fps``.

    ``full_turn``: the same marker positions every frame (rate ± k·fps, and the
    other sense k·fps − rate). ``half_turn``: the same positions with dot and X
    exchanged on alternate frames (rate ± k·fps/2, and k·fps/2 − rate).
    """
    full, half = set(), set()
    k_max = int(max_rate_rps / (fps / 2)) + 2
    for k in range(-k_max, k_max + 1):
        for r in (rate_rps + k * fps, k * fps - rate_rps):
            if 0 <= abs(r) <= max_rate_rps and not math.isclose(abs(r), rate_rps, abs_tol=0.5):
                full.add(round(abs(r), 1))
        for r in (rate_rps + k * fps / 2, k * fps / 2 - rate_rps):
            if 0 <= abs(r) <= max_rate_rps and not math.isclose(abs(r), rate_rps, abs_tol=0.5):
                half.add(round(abs(r), 1))
    half -= full
    return {"full_turn": sorted(full), "half_turn": sorted(half)}


# ---------------------------------------------------------------------------
# The check


def check_rig(rig: Rig, fps: float = 226.0, exposure_s: float = 1.0e-3,
              max_rate_rps: float = DEFAULT_MAX_RATE_RPS) -> RigCheck:
    """Every figure of the rig check, each with advice where it falls short."""
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    if not 0 < exposure_s <= 1.0 / fps:
        raise ValueError(f"the exposure ({exposure_s * 1000:g} ms) must be positive and no "
                         f"longer than one frame ({1000 / fps:.2f} ms at {fps:g} FPS)")
    items: list[CheckItem] = []
    items += _calibration_items(rig)
    if is_placed(rig):
        items += _geometry_items(rig)
    else:
        items.append(CheckItem(
            "placed", "table corners", "not set: the world frame is the left camera", {},
            ok=False, advice="set the four table corners (spinscope corners, or the rig page) "
            "before the geometry of the rig can be checked"))
    items += _timing_items(fps, exposure_s, max_rate_rps)
    return RigCheck(fps, exposure_s, items)


def _calibration_items(rig: Rig) -> list[CheckItem]:
    out = []
    cal = rig.extra.get("calibration")
    if isinstance(cal, dict) and "rms_stereo_px" in cal:
        rms = float(cal["rms_stereo_px"])
        epi = cal.get("epipolar_rms_px")
        missing = {v: c.get("missing", []) for v, c in (cal.get("coverage") or {}).items()}
        forced = cal.get("warnings") or []
        text = f"stereo RMS {rms:.2f} px" + (f", epipolar RMS {float(epi):.2f} px"
                                              if epi is not None else "")
        text += f", {cal.get('pairs_used', '?')} pairs"
        advice = None
        ok = not forced and rms <= 1.0
        if forced:
            advice = ("the calibration failed its checks and was written with --force: "
                      + "; ".join(forced))
        elif any(missing.values()):
            gaps = "; ".join(f"{v}: {', '.join(m)}" for v, m in missing.items() if m)
            advice = (f"no board reached ({gaps}): the lens distortion there is extrapolated; "
                      "add pairs with the board in those regions if the ball flies there")
        out.append(CheckItem("calibration", "calibration", text,
                             {"rms_stereo_px": rms, "epipolar_rms_px": epi,
                              "coverage_missing": missing}, ok=ok, advice=advice))
    if rig.table_corners_px is not None:
        table = table_warnings(rig)
        try:
            fit = fit_corners(rig, rig.table_corners_px["left"], rig.table_corners_px["right"])
            text = (f"the corners triangulate to a table at {100 * fit.scale:.2f} % of its "
                    f"size, {fit.rms_mm:.1f} mm rms from the rectangle")
            value: dict[str, Any] = {"scale": fit.scale, "rms_mm": fit.rms_mm}
        except Exception as exc:  # a rig this broken is reported, not raised
            text, value = f"cannot be fitted: {exc}", {}
        out.append(CheckItem("table_size", "table size", text, value, ok=not table,
                             advice="; ".join(table) if table else None))
    return out


def _geometry_items(rig: Rig) -> list[CheckItem]:
    out = []
    y_mid = TABLE_WIDTH_M / 2
    far_x = far_end_x(rig)
    ends = {"near": np.array([TABLE_LENGTH_M - far_x, y_mid, BALL_HEIGHT_M]),
            "far": np.array([far_x, y_mid, BALL_HEIGHT_M])}
    sizes = {v: {e: ball_diameter_px(rig, v, p) for e, p in ends.items()} for v in VIEWS}
    smallest_view = min(VIEWS, key=lambda v: sizes[v]["far"])
    small = sizes[smallest_view]["far"]
    text = ", ".join(f"{v} {sizes[v]['near']:.0f} px near / {sizes[v]['far']:.0f} px far"
                     for v in VIEWS)
    advice = None
    ok = small >= MIN_BALL_PX
    if not ok:
        dist = float(np.linalg.norm(ends["far"] - rig.camera_center_world(smallest_view)))
        closer = dist * (1 - small / GOOD_BALL_PX)
        advice = (f"the ball is {small:.0f} px across at the far end of the table in the "
                  f"{smallest_view} camera (its markers {small / 4:.1f} px): move the cameras "
                  f"{closer:.1f} m closer or use a lens of {GOOD_BALL_PX / small:.1f}× the "
                  f"focal length, for a ball of {GOOD_BALL_PX:.0f} px")
    out.append(CheckItem("ball_px", "ball size", text,
                         {v: {e: round(d, 2) for e, d in sizes[v].items()} for v in VIEWS},
                         ok=ok, advice=advice))

    depth = {e: depth_error_mm_per_px(rig, p) for e, p in ends.items()}
    ok = depth["far"] <= MAX_DEPTH_MM_PER_PX
    advice = None
    if not ok:
        wider = rig.baseline_m * depth["far"] / MAX_DEPTH_MM_PER_PX
        advice = (f"1 px of detection error moves the ball {depth['far']:.0f} mm at the far "
                  f"end: widen the baseline from {rig.baseline_m:.2f} m to about {wider:.2f} m "
                  f"(turning the cameras in to keep the table in view) or move them closer")
    out.append(CheckItem("depth_mm_per_px", "depth error",
                         f"{depth['near']:.1f} mm per px near, {depth['far']:.1f} mm per px far",
                         {e: round(v, 2) for e, v in depth.items()}, ok=ok, advice=advice))

    hidden = {v: far_corners_behind_net(rig, v) for v in VIEWS}
    tape = {v: [k for k, z in hidden[v].items() if z >= TAPE_ZONE_LOW_M] for v in VIEWS}
    ok = not any(tape.values())
    advice = None
    if not ok:
        worst = max(VIEWS, key=lambda v: len(tape[v]))
        cam = rig.camera_center_world(worst)
        # height at which the ray to the far edge clears the tape by 2 cm
        run = (TABLE_LENGTH_M - cam[0])
        need = (NET_HEIGHT_M + 0.02) * run / (TABLE_LENGTH_M / 2)
        advice = (f"from the {worst} camera the far corners ({', '.join(tape[worst])}) sit "
                  f"at the net's tape (behind it, or too close above it to tell apart): "
                  f"raise the cameras to about {need:.2f} m above the table (now "
                  f"{cam[2]:.2f} m) so the far end shows above the net")

    def where(z: float) -> str:
        if z > NET_HEIGHT_M:
            return "just over the net's tape"
        return "behind the net's tape" if z >= TAPE_ZONE_LOW_M else "behind the net's mesh"

    text = "; ".join(f"{v}: " + (", ".join(f"{k} {where(z)}" for k, z in hidden[v].items())
                                 or "far end clear of the net") for v in VIEWS)
    out.append(CheckItem("net", "far end behind the net", text,
                         {v: {k: round(z, 4) for k, z in hidden[v].items()} for v in VIEWS},
                         ok=ok, advice=advice))

    share, parts = table_seen(rig)
    ok = share >= MIN_TABLE_SHARE
    advice = None
    if not ok:
        part = min(parts, key=lambda k: parts[k])
        advice = (f"both cameras see only {100 * share:.0f} % of the table; the {part} is "
                  f"the worst seen ({100 * parts[part]:.0f} %): turn or move the cameras "
                  f"until both see the whole table")
    out.append(CheckItem("table_seen", "table in view",
                         f"both cameras see {100 * share:.0f} % of the table",
                         {"share": round(share, 4),
                          "parts": {k: round(v, 4) for k, v in parts.items()}},
                         ok=ok, advice=advice))
    return out


def _timing_items(fps: float, exposure_s: float, max_rate_rps: float) -> list[CheckItem]:
    out = []
    top = max_rate_at_exposure(exposure_s)
    ok = top >= max_rate_rps
    advice = None
    if not ok:
        need = (MAX_TURN_PER_EXPOSURE_DEG / 360.0) / max_rate_rps
        advice = (f"at {exposure_s * 1000:g} ms a marker turns a quarter turn in one exposure "
                  f"at {top:.0f} rps: faster spins smear the markers into rings; for spins up "
                  f"to {max_rate_rps:.0f} rps use an exposure of {need * 1000:.2f} ms or less "
                  f"(and more light)")
    out.append(CheckItem("max_rate_rps", "fastest spin at this exposure",
                         f"{top:.0f} rps (a marker turns < 90° per exposure)",
                         {"max_rate_rps": round(top, 1), "exposure_s": exposure_s},
                         ok=ok, advice=advice))
    examples = {f"{r:g}": alias_rates(r, fps, max_rate_rps)
                for r in (20.0, 40.0, 60.0, 80.0, 100.0, 150.0) if r <= max_rate_rps}
    ex = alias_rates(40.0, fps, max_rate_rps)
    text = (f"markers repeat every {fps:g} rps (a full turn per frame) and, with dot and X "
            f"mistaken, every {fps / 2:g} rps; e.g. 40 rps looks like "
            f"{', '.join(f'{v:g}' for v in ex['full_turn']) or 'nothing else'} rps, and "
            f"with the kinds mistaken {', '.join(f'{v:g}' for v in ex['half_turn'])} rps. "
            f"Near {fps / 2:g} rps a marker turns half a turn per frame and the sense of "
            f"rotation is invisible to the markers")
    out.append(CheckItem(
        "aliases", "rates that alias", text,
        {"fps": fps, "full_turn_period_rps": fps, "half_turn_period_rps": fps / 2,
         "examples": examples}, ok=True,
        advice=("the analysis tells these apart by the marker kinds, the flight's lift and "
                "the smeared images, and flags a reading it cannot decide as alias_ambiguous; "
                f"a higher frame rate moves the first alias beyond {max_rate_rps:.0f} rps at "
                f"{2 * max_rate_rps + 1:.0f} FPS")))
    return out


def capture_warnings(rig: Rig) -> list[str]:
    """The rig check's warnings that apply to every capture made with ``rig``: the
    ball's size, the depth error and the table in view.

    The table-size and forced-calibration warnings are :func:`rig.rig_warnings`'
    and are not repeated here; a spin too fast for the exposure is flagged per
    segment by the analysis (it knows the spin).
    """
    if not is_placed(rig):
        return []
    return [f"rig check: {i.advice}" for i in _geometry_items(rig) if not i.ok and i.advice]
