"""Calibration curves: spin against a machine's wheel settings, and settings
planned for a wanted spin."""

from __future__ import annotations

import sqlite3
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query

from spinscope.curve import CurveError, Sample, fit_joint, fit_quadratic, plan, reach
from spinscope.curve import reference_samples as thesis_samples
from spinscope.curve import select as select_samples
from spinscope.machine import ANGLE_MAX_DEG

from .. import store
from ..deps import BODY, LOGIN, Db, User, answers
from ..schemas import MAX_INT, CurvesOut, PlanIn, PlanOut

router = APIRouter(tags=["curves"])


Source = Literal["auto", "own", "reference"]


def machine_samples(conn: sqlite3.Connection, machine_id: int, source: Source = "auto"
                    ) -> list[tuple[Sample, float, str]]:
    """(sample, signed rps, source) per point: the machine's own confident serves
    ("own", signed by their topspin component: backspin negative) or the
    thesis's 30 settings ("reference", signed by the wheel difference). "auto"
    is the reference for the reference machine, else its own serves."""
    m = store.get(conn, "machines", machine_id, "machine")
    if source == "reference" or (source == "auto" and m["reference"]):
        return [(s, -s.rps if s.diff < -0.5 else s.rps, "reference") for s in thesis_samples()]
    return [(Sample(r["top"], r["bottom"], r["angle_deg"] or 0.0,
                    "pre" if r["phase"] == "pre_bounce" else "post", r["spin_rps"]),
             -r["spin_rps"] if (r["topspin_rps"] or 0.0) < 0 else r["spin_rps"], "own")
            for r in store.confident_samples(conn, machine_id)]


def _selected(conn: sqlite3.Connection, machine_id: int, phase: str, angle_deg: float | None,
              source: Source) -> list[tuple[Sample, float, str]]:
    pts = machine_samples(conn, machine_id, source)
    keep = set(select_samples([p[0] for p in pts], phase, angle_deg))
    return [p for p in pts if p[0] in keep]


@router.get("/api/curves", response_model=CurvesOut, responses=answers(*LOGIN, 404))
def curves(conn: Db, _u: User, machine_id: Annotated[int, Query(ge=1, le=MAX_INT)],
           phase: Literal["pre", "post"] = "pre",
           angle_deg: Annotated[float | None, Query(ge=-ANGLE_MAX_DEG, le=ANGLE_MAX_DEG)] = None,
           source: Source = "auto") -> dict[str, Any]:
    """Spin against the wheel settings for a machine (confident serves only):
    its own serves, the thesis's reference machine, or (auto) the reference for
    the reference machine and its own serves for any other. Each point has
    ``rps`` and ``signed_rps`` (backspin negative); ``range`` is the span of
    wheel differences measured, where the fit holds."""
    pts = _selected(conn, machine_id, phase, angle_deg, source)
    sel = [p[0] for p in pts]
    out: dict[str, Any] = {"machine_id": machine_id, "phase": phase,
                           "angle_deg": angle_deg, "n": len(sel), "source": source,
                           "points": [{"top": s.top, "bottom": s.bottom, "diff": s.diff,
                                       "angle_deg": s.angle_deg, "rps": s.rps,
                                       "signed_rps": signed, "source": src}
                                      for s, signed, src in pts],
                           "range": {"diff_min": min(s.diff for s in sel),
                                     "diff_max": max(s.diff for s in sel)} if sel else None}
    for name, fit in (("quadratic", fit_quadratic), ("joint", fit_joint)):
        try:
            out[name] = fit(sel).to_dict()
        except CurveError as exc:
            out[name] = {"error": str(exc)}
    return out


@router.post("/api/curves/plan", response_model=PlanOut,
             responses=answers(*LOGIN, *BODY, 404, 409))
def plan_settings(body: PlanIn, conn: Db, _u: User) -> dict[str, Any]:
    """Settings that give a wanted spin type and rate, best first. 409 where the
    machine's serves cannot be fitted yet, or where the target is beyond what
    the machine is measured to reach (the answer names its reach)."""
    sel = [p[0] for p in _selected(conn, body.machine_id, body.phase, body.angle_deg,
                                   body.source)]
    try:
        fit = fit_joint(sel) if body.model == "joint" else fit_quadratic(sel)
        best = reach(fit, body.spin_type)
        if body.spin_type != "no-spin" and best is not None and \
                body.rps > best.rps + 2.0 * best.rps_std:
            phase = "before" if body.phase == "pre" else "after"
            raise HTTPException(409, f"this machine reaches about {best.rps:.0f} rps "
                                     f"{body.spin_type} {phase} the bounce (top {best.top:g} / "
                                     f"bottom {best.bottom:g}, ± {best.rps_std:.0f}); "
                                     f"{body.rps:g} rps is beyond it")
        plans = plan(fit, body.spin_type, body.rps, body.k)
    except CurveError as exc:
        raise HTTPException(409, f"cannot plan for machine {body.machine_id}: {exc}") from exc
    return {"fit": fit.to_dict(), "plans": [p.to_dict() for p in plans],
            "reach": best.to_dict() if best is not None else None}
