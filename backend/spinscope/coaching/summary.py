"""A practice session summed up: per machine setting and per player, how many
serves, the spin's mean ± SD before and after the bounce, the axis's mean
clock and spread, the consistency, and the share of readings in doubt.

Only *measured* readings (no flag) enter the means: a doubtful number would
pull a mean without anyone seeing it. Calculated ones (from the bounce) and
doubtful ones are counted, and the flagged share says how many there were.
Pure functions over the API's serve dicts (``result`` as ``store._summary``
gives it), so the page, the CSV and the tests read the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from spinscope.derived import clock_face

from . import confidence

PHASES = ("pre_bounce", "post_bounce")


def phase_stats(segments: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Figures of one phase over a group's segments (None where there are none)."""
    levels = [confidence.level(s) for s in segments]
    measured = [s for s, lv in zip(segments, levels, strict=True) if lv == "measured"]
    rates = [float(s["spin_rps"]) for s in measured]
    n = len(rates)
    mean = sum(rates) / n if n else None
    sd = math.sqrt(sum((r - mean) ** 2 for r in rates) / (n - 1)) if n >= 2 and mean is not None \
        else None
    clocks = [float(s["clock_deg"]) for s in measured if s.get("clock_deg") is not None]
    clock_mean = clock_sd = None
    if clocks:
        c = sum(math.cos(math.radians(d)) for d in clocks) / len(clocks)
        s_ = sum(math.sin(math.radians(d)) for d in clocks) / len(clocks)
        r = math.hypot(c, s_)
        clock_mean = math.degrees(math.atan2(s_, c)) % 360.0
        # circular standard deviation, in degrees of the dial (30° = one hour)
        clock_sd = math.degrees(math.sqrt(-2.0 * math.log(max(r, 1e-12)))) \
            if len(clocks) >= 2 else None
    total = len(segments)
    flagged = sum(lv not in ("measured",) for lv in levels)
    return {
        "segments": total, "measured": n,
        "calculated": sum(lv == "calculated" for lv in levels),
        "doubtful": sum(lv in ("doubtful", "no_rotation", "none") for lv in levels),
        "flagged_share": round(flagged / total, 4) if total else None,
        "rps_mean": None if mean is None else round(mean, 3),
        "rps_sd": None if sd is None else round(sd, 3),
        "consistency_cv_pct": None if sd is None or not mean else round(100 * sd / mean, 2),
        "clock_mean_deg": None if clock_mean is None else round(clock_mean, 2),
        "clock_mean": None if clock_mean is None else clock_face(clock_mean),
        "clock_sd_deg": None if clock_sd is None else round(clock_sd, 2),
    }


def _group(serves: Iterable[dict[str, Any]], key: Any) -> dict[Any, list[dict[str, Any]]]:
    out: dict[Any, list[dict[str, Any]]] = {}
    for s in serves:
        out.setdefault(key(s), []).append(s)
    return out


def group_stats(serves: Sequence[dict[str, Any]]) -> dict[str, Any]:
    segs = {ph: [s["result"]["segments"][ph] for s in serves
                 if s.get("result") and ph in s["result"].get("segments", {})]
            for ph in PHASES}
    return {"serves": len(serves),
            "measured_serves": sum(1 for s in serves if s.get("result")),
            **{ph: phase_stats(segs[ph]) for ph in PHASES}}


def session_summary(serves: Sequence[dict[str, Any]], players: dict[int, str]
                    ) -> dict[str, Any]:
    """Per setting (top, bottom, angle) and per player, and over the session."""
    done = [s for s in serves if s.get("status") == "done"]
    settings = []
    for (top, bottom, angle), group in sorted(
            _group(done, lambda s: (s["top"], s["bottom"], s["angle_deg"] or 0.0)).items(),
            key=lambda kv: tuple(x if x is not None else -1e9 for x in kv[0])):
        settings.append({"top": top, "bottom": bottom, "angle_deg": angle,
                         **group_stats(group)})
    per_player = []
    for pid, group in sorted(_group(done, lambda s: s["player_id"]).items(),
                             key=lambda kv: (kv[0] is None, kv[0] or 0)):
        per_player.append({"player_id": pid, "player": players.get(pid, "") if pid else "",
                           **group_stats(group)})
    return {"serves": len(serves), "done": len(done),
            "failed": sum(1 for s in serves if s.get("status") == "failed"),
            "overall": group_stats(done), "settings": settings, "players": per_player}


SUMMARY_CSV_HEADER = ["group", "player", "top level", "bottom level", "angle (deg)", "serves",
                      *[f"{ph} {c}" for ph in ("pre", "post") for c in (
                          "measured", "calculated", "doubtful", "flagged share",
                          "spin mean (rps)", "spin SD (rps)", "consistency CV (%)",
                          "axis mean clock", "axis mean (deg)", "axis SD (deg)")]]


def summary_rows(summary: dict[str, Any]) -> list[list[Any]]:
    """The summary as CSV rows (exactly the page's numbers)."""
    rows = []

    def cells(g: dict[str, Any]) -> list[Any]:
        out: list[Any] = []
        for ph in PHASES:
            p = g[ph]
            out += [p["measured"], p["calculated"], p["doubtful"], p["flagged_share"],
                    p["rps_mean"], p["rps_sd"], p["consistency_cv_pct"], p["clock_mean"],
                    p["clock_mean_deg"], p["clock_sd_deg"]]
        return ["" if v is None else v for v in out]

    rows.append(["session", "", "", "", "", summary["overall"]["serves"],
                 *cells(summary["overall"])])
    for g in summary["settings"]:
        rows.append(["setting", "", g["top"], g["bottom"], g["angle_deg"], g["serves"],
                     *cells(g)])
    for g in summary["players"]:
        rows.append(["player", g["player"], "", "", "", g["serves"], *cells(g)])
    return rows


__all__ = ["SUMMARY_CSV_HEADER", "group_stats", "phase_stats", "session_summary",
           "summary_rows"]
