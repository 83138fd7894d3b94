"""A segment's confidence in a coach's words: one source for the dashboard
(``GET /api/flags``), the CSV report and the CLI.

A segment's number is one of:

* **measured** — read from its own images with no doubt;
* **calculated** — worked out from the other part of the flight across the
  bounce (``method`` "bounce"), or from the flight alone: never a measurement,
  shown with its ±;
* **doubtful** — read from its own images, with a flag saying why;
* **no rotation** — the markers did not turn;
* **not measured** — no number.

Each pipeline flag has a *why* (what the evidence showed) and a *fix* (what
the coach or the engineer can do for the next serve).
"""

from __future__ import annotations

from typing import Any

#: flag -> (why, what to do)
FLAGS: dict[str, tuple[str, str]] = {
    "few_markers": ("Few marker sightings: the spin could not be measured reliably.",
                    "Check that both markers are inked and the ball is lit evenly."),
    "ill_conditioned_plane": ("The markers were seen on one side of the ball only: the axis "
                              "is uncertain.", "Move a camera so it sees the ball's other side."),
    "no_rotation": ("No rotation was found between frames.",
                    "If the ball did spin, check the markers are visible in the frames."),
    "axis_uncertain": ("The marker sightings this reading rests on bunch in a few places "
                       "on the ball, so the spin axis is not pinned down (the rate may be "
                       "right).", "Record at another frame rate: a spin near a third of it "
                       "keeps showing the markers at the same places."),
    "rate_not_found": ("No constant spin rate fits the marker positions.",
                       "Record again; a shorter exposure helps."),
    "magnus_ambiguous": ("The images pick this spin, but the flight would need a lift no "
                         "ball has: the direction or rate may be wrong.",
                         "Record again with a shorter exposure."),
    "alias_ambiguous": ("Two spins look alike at this frame rate (e.g. 151 and 38 rps) and "
                        "nothing in the footage tells them apart; the other one is kept in "
                        "the result.", "Use a shorter exposure or a ball whose two markers "
                        "differ more."),
    "high_marker_residual": ("The markers scatter widely around the fitted rotation.",
                             "Record again; check focus and exposure."),
    "low_marker_support": ("Few markers agree with the fitted rotation.",
                           "Record again; check the markers are clearly inked."),
    "faint_markers": ("The spots this reading rests on are ones the detector doubted were "
                      "markers (shadow edges and highlights can look like them).",
                      "Light the ball better, move the cameras closer, or ink larger "
                      "markers."),
    "near_standstill": ("The markers barely moved from frame to frame: a highlight or a "
                        "shadow on the ball would look the same, so this fast reading is "
                        "doubtful.", "Re-ink the ball with the markers turned away from the "
                        "spin axis, or record at another frame rate."),
    "markers_near_axis": ("The markers sit close to the spin axis: they only turn on the "
                          "spot, so the images cannot show the rate.",
                          "Re-ink the ball with the markers turned about a quarter turn."),
    "rate_uncertain": ("A slow spin seen for under a turn or two: the rate may be a few % "
                       "off.", "A longer view of the flight or more spin would pin it."),
    "marker_smear": ("The markers smear during the exposure at this spin.",
                     "Record with a shorter exposure."),
    "smear_ambiguous": ("Another spin explains the smeared markers almost as well.",
                        "Record with a shorter exposure."),
    "bounce_inconsistent": ("The spin before and after the bounce do not fit the bounce "
                            "between them: one of them is wrong.", "Record the serve again."),
    "from_bounce": ("Not measured from this part of the flight: worked out from the other "
                    "part and the bounce.", "More of this part of the flight in view would "
                    "measure it."),
    "flight_disagrees": ("The ball's flight does not curve the way this spin would make it: "
                         "the axis is doubtful.", "Record again; check the rig calibration."),
    "bounce_not_found": ("No bounce was found, yet the flight does not look like one free "
                         "flight: a bounce may hide in it.",
                         "Check that the table is in view of both cameras."),
    "high_reprojection_error": ("The two cameras disagree about the ball beyond noise.",
                                "Check the detections and the camera sync."),
}

LEVEL_WORDS = {"measured": "measured", "calculated": "calculated", "doubtful": "doubtful",
               "no_rotation": "no rotation", "none": "not measured"}


def level(seg: dict[str, Any]) -> str:
    """measured | calculated | doubtful | no_rotation | none, from a segment of
    result.json or of the API (``reading`` where stored, else its method,
    flags and number)."""
    reading = seg.get("reading")
    if reading in LEVEL_WORDS:
        return str(reading)
    if seg.get("spin_rps") is None:
        return "none"
    if seg.get("method") in ("bounce", "flight"):
        return "calculated"
    flags = list(seg.get("flags") or [])
    if flags == ["no_rotation"]:
        return "no_rotation"
    return "doubtful" if flags or not seg.get("confident", True) else "measured"


def why(flag: str) -> str:
    return FLAGS.get(flag, (flag.replace("_", " "), ""))[0]


def words(seg: dict[str, Any]) -> str:
    """One line: "measured", "calculated from the bounce (± 2.1 rps)",
    "doubtful: <why>; <why> — <what to do>"."""
    lv = level(seg)
    u = seg.get("uncertainty_rps")
    pm = f" (± {u:.1f} rps)" if isinstance(u, (int, float)) else ""
    if lv == "measured":
        return "measured" + (pm if "rate_uncertain" in (seg.get("flags") or []) else "")
    if lv == "calculated":
        src = "from the bounce" if seg.get("method") == "bounce" else "from the flight"
        return f"calculated {src}{pm}"
    if lv == "doubtful":
        flags = [f for f in seg.get("flags") or [] if f != "from_bounce"]
        reasons = "; ".join(why(f) for f in flags) or "not confident"
        fix = next((FLAGS[f][1] for f in flags if f in FLAGS and FLAGS[f][1]), "")
        return f"doubtful{pm}: {reasons}" + (f" — {fix}" if fix else "")
    return LEVEL_WORDS[lv]


def flag_table() -> dict[str, dict[str, str]]:
    """Every flag's why and fix (``GET /api/flags``)."""
    return {k: {"why": w, "fix": f} for k, (w, f) in FLAGS.items()}


__all__ = ["FLAGS", "LEVEL_WORDS", "flag_table", "level", "why", "words"]
