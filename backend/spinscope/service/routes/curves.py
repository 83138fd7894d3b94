"""Calibration curves: spin against a machine's wheel settings, and settings
planned for a wanted spin."""

from __future__ import annotations

import sqlite3
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query

from spinscope.curve import CurveError, Sample, fit_joint, fit_quadratic, plan
from spinscope.curve import reference_samples as thesis_samples
from spinscope.curve import select as select_samples
from spinscope.machine import ANGLE_MAX_DEG

from .. import store
from ..deps import BODY, LOGIN, Db, User, answers
from ..schemas import MAX_INT, CurvesOut, PlanIn, PlanOut

router = APIRouter(tags=["curves"])


def machine_samples(conn: sqlite3.Connection, machine_id: int) -> list[Sample]:
    """The thesis's 30 settings for the reference machine; else the machine's own
    confident serves."""
    m = store.get(conn, "machines", machine_id, "machine")
    if m["reference"]:
        return thesis_samples()
    return [Sample(r["top"], r["bottom"], r["angle_deg"] or 0.0,
                   "pre" if r["phase"] == "pre_bounce" else "post", r["spin_rps"])
            for r in store.confident_samples(conn, machine_id)]


@router.get("/api/curves", response_model=CurvesOut, responses=answers(*LOGIN, 404))
def curves(conn: Db, _u: User, machine_id: Annotated[int, Query(ge=1, le=MAX_INT)],
           phase: Literal["pre", "post"] = "pre",
           angle_deg: Annotated[float | None, Query(ge=-ANGLE_MAX_DEG, le=ANGLE_MAX_DEG)] = None
           ) -> dict[str, Any]:
    """Spin against the wheel settings for a machine (confident serves only)."""
    sel = select_samples(machine_samples(conn, machine_id), phase, angle_deg)
    out: dict[str, Any] = {"machine_id": machine_id, "phase": phase,
                           "angle_deg": angle_deg, "n": len(sel),
                           "points": [{"top": s.top, "bottom": s.bottom, "diff": s.diff,
                                       "angle_deg": s.angle_deg, "rps": s.rps}
                                      for s in sel]}
    for name, fit in (("quadratic", fit_quadratic), ("joint", fit_joint)):
        try:
            out[name] = fit(sel).to_dict()
        except CurveError as exc:
            out[name] = {"error": str(exc)}
    return out


@router.post("/api/curves/plan", response_model=PlanOut,
             responses=answers(*LOGIN, *BODY, 404, 409))
def plan_settings(body: PlanIn, conn: Db, _u: User) -> dict[str, Any]:
    """Settings that give a wanted spin type and rate, best first (409 where the
    machine's serves cannot be fitted yet)."""
    sel = select_samples(machine_samples(conn, body.machine_id), body.phase, body.angle_deg)
    try:
        fit = fit_joint(sel) if body.model == "joint" else fit_quadratic(sel)
        plans = plan(fit, body.spin_type, body.rps, body.k)
    except CurveError as exc:
        raise HTTPException(409, f"cannot plan for machine {body.machine_id}: {exc}") from exc
    return {"fit": fit.to_dict(), "plans": [p.to_dict() for p in plans]}
