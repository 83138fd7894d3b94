"""The CSV report: one row per serve, pre- and post-bounce columns, units in
the header; text a spreadsheet would run as a formula is neutralised."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

SEG_COLS = [("spin (rps)", "spin_rps"), ("spin (rpm)", "rpm"), ("axis x", "axis_x"),
            ("axis y", "axis_y"), ("axis z", "axis_z"), ("spin type", "spin_type"),
            ("topspin (rps)", "topspin_rps"), ("sidespin (rps)", "sidespin_rps"),
            ("gyro (rps)", "gyro_rps"), ("axis clock", "clock"), ("speed (m/s)", "speed_mps"),
            ("spin ratio wr/v", "spin_ratio"), ("markers used", "markers_used"),
            ("residual (deg)", "residual_deg"), ("confident", "confident"), ("flags", "flags"),
            ("method", "method"), ("reading", "reading"), ("uncertainty (rps)", "uncertainty_rps"),
            ("confidence", "confidence")]
CSV_HEADER = ["serve id", "time (UTC)", "session id", "player", "top level", "bottom level",
              "angle (deg)", "label", "status",
              *[f"{ph} {name}" for ph in ("pre", "post") for name, _ in SEG_COLS],
              "bounce x (m)", "bounce y (m)", "bounce frame", "warnings"]


#: a text cell starting with one of these is a formula to a spreadsheet (OWASP's
#: CSV-injection rule); it goes out with a leading apostrophe, which spreadsheets
#: show as text
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(v: Any) -> Any:
    """A value as a CSV cell: text that a spreadsheet would run is neutralised;
    numbers stay numbers (a negative axis component is not a formula)."""
    if isinstance(v, str) and v.startswith(FORMULA_STARTS):
        return "'" + v
    return v


def csv_row(s: dict[str, Any], res: dict[str, Any] | None, player: str) -> list[Any]:
    return [csv_cell(v) for v in _csv_values(s, res, player)]


def _csv_values(s: dict[str, Any], res: dict[str, Any] | None, player: str) -> list[Any]:
    row: list[Any] = [s["id"], datetime.fromtimestamp(s["created_at"], UTC).isoformat(
        timespec="seconds"), s["session_id"], player, s["top"], s["bottom"], s["angle_deg"],
        s["label"], s["status"]]
    segs = (res or {}).get("segments", {})
    for ph in ("pre_bounce", "post_bounce"):
        seg = segs.get(ph) or {}
        for _name, key in SEG_COLS:
            if key.startswith("axis_"):
                ax = seg.get("axis")
                v = ax["xyz".index(key[-1])] if ax else None
            else:
                v = seg.get(key)
            if isinstance(v, list):
                v = ";".join(v)
            if isinstance(v, float):
                v = round(v, 4)
            row.append("" if v is None else v)
    b = (res or {}).get("bounce")
    row += [round(b["xyz"][0], 4) if b else "", round(b["xyz"][1], 4) if b else "",
            b["frame"] if b else "", " | ".join((res or {}).get("warnings", []))]
    return row
