"""Rigs: stored rig.json versions, calibration from board pairs, table corners
(proposed and clicked), and the rig check."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.concurrency import run_in_threadpool

from spinscope.rig import RigError, rig_from_dict, rig_warnings

from .. import store
from ..deps import BODY, COACH, LOGIN, Coach, Conf, Db, User, answers, field_error
from ..schemas import CalibrateOut, CornersIn, CornersOut, ProposeIn, RigIn, RigOut, RigSummary
from ..uploads import receive, safe_extract_dir
from .serves import serve_frame_bgr

router = APIRouter(tags=["rigs"])


def rig_out(row: dict[str, Any]) -> dict[str, Any]:
    """A stored rig with its JSON and what its table corners say about it."""
    obj = json.loads(row["rig_json"])
    return {**row, "rig_json": obj, "warnings": rig_warnings(rig_from_dict(obj))}


def _summary(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k != "rig_json"}


@router.get("/api/rigs", response_model=list[RigSummary], responses=answers(*LOGIN))
def rigs(conn: Db, _u: User) -> list[dict[str, Any]]:
    return store.list_rigs(conn)


@router.post("/api/rigs", status_code=201, response_model=RigOut,
             responses=answers(*COACH, *BODY))
def add_rig(body: RigIn, conn: Db, _c: Coach) -> dict[str, Any]:
    """Store a rig.json (a new version of the rig of that name; an identical one
    is not stored twice)."""
    try:
        row = store.add_rig(conn, body.name, body.rig)
    except RigError as exc:
        raise field_error("rig", str(exc)) from exc
    return rig_out(row)


@router.get("/api/rigs/{rig_id}", response_model=RigOut, responses=answers(*LOGIN, 404))
def get_rig(rig_id: int, conn: Db, _u: User) -> dict[str, Any]:
    return rig_out(store.get(conn, "rigs", rig_id, "rig"))


@router.get("/api/rigs/{rig_id}/check", response_model=dict[str, Any],
            responses=answers(*LOGIN, 404))
def rig_check(rig_id: int, conn: Db, _u: User,
              fps: Annotated[float, Query(gt=0, le=100000)] = 226.0,
              exposure_ms: Annotated[float, Query(gt=0, le=1000)] = 1.0) -> dict[str, Any]:
    """The rig check: ball size, depth error, table in view, fastest spin at the
    exposure, aliasing rates, table size and the calibration's report, with advice
    (docs/rig.md)."""
    from spinscope.calibrate.check import check_rig

    rig = rig_from_dict(json.loads(store.get(conn, "rigs", rig_id, "rig")["rig_json"]))
    try:
        return check_rig(rig, fps, exposure_ms / 1000.0).to_dict()
    except ValueError as exc:
        raise field_error("exposure_ms", str(exc), "query") from exc


@router.post("/api/rigs/{rig_id}/corners/propose", response_model=dict[str, Any],
             responses=answers(*LOGIN, *BODY, 403, 404))
async def rig_corners_propose(rig_id: int, body: ProposeIn, conn: Db, settings: Conf,
                              user: User) -> dict[str, Any]:
    """Table corners proposed from a serve's left and right frames, for the user to
    confirm or drag before the world frame is fitted (``POST .../corners``). A 422
    says no table was found: click the corners instead."""
    from spinscope.calibrate.table import CornerProposalError, propose_corners

    rig = rig_from_dict(json.loads(store.get(conn, "rigs", rig_id, "rig")["rig_json"]))
    left = serve_frame_bgr(conn, body.serve_id, "left", user, body.index, settings)
    right = serve_frame_bgr(conn, body.serve_id, "right", user, body.index, settings)
    try:
        prop = await run_in_threadpool(propose_corners, rig, left, right)
    except CornerProposalError as exc:
        raise HTTPException(422, f"no table corners found: {exc}; click them instead"
                            ) from exc
    return prop.to_dict()


@router.post("/api/rigs/{rig_id}/corners", status_code=201, response_model=CornersOut,
             responses=answers(*COACH, *BODY, 404))
def rig_corners(rig_id: int, body: CornersIn, conn: Db, _c: Coach) -> dict[str, Any]:
    """World frame from the four clicked table corners: a new version of the rig."""
    from spinscope.rig import rig_to_dict, with_world_from_left, world_from_corners

    row = store.get(conn, "rigs", rig_id, "rig")
    rig = rig_from_dict(json.loads(row["rig_json"]))
    try:
        fit = world_from_corners(rig, body.left, body.right)
    except RigError as exc:
        raise field_error("left", str(exc)) from exc
    obj = rig_to_dict(with_world_from_left(rig, fit.world_from_left))
    obj["table_corners_px"] = {"left": body.left, "right": body.right}
    new = store.add_rig(conn, row["name"], obj)
    return {"rig": _summary(new),
            "residual_mm": [round(float(r), 2) for r in fit.residual_mm],
            "rms_mm": round(fit.rms_mm, 2),
            "reprojection_px": [round(float(r), 2) for r in fit.reprojection_px],
            "table_scale": round(fit.scale, 5),
            "warnings": rig_warnings(rig_from_dict(obj))}


@router.post("/api/rigs/calibrate", status_code=201, response_model=CalibrateOut,
             responses=answers(*COACH, *BODY),
             openapi_extra={"requestBody": {"content": {"application/zip": {
                 "schema": {"type": "string", "format": "binary"}}}, "required": True}})
async def rig_calibrate(request: Request, conn: Db, settings: Conf, _c: Coach,
                        name: Annotated[str, Query(min_length=1, max_length=100)],
                        board: Annotated[str, Query(max_length=100)] = "9x6",
                        square_mm: Annotated[float, Query(gt=0, le=1000)] = 25.0,
                        force: bool = False) -> dict[str, Any]:
    """Stereo calibration from a zip of board pairs (``left/`` and ``right/``).

    ``board`` is a chessboard's inner corners (``9x6``, with ``square_mm``) or
    ``charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT``. A rig that fails its checks
    (stereo or epipolar RMS over 1 px) is refused (400) with the report, unless
    ``force``: then it is stored with the warning in it.
    """
    from spinscope.calibrate import CalibrationError, calibrate_folders, parse_board
    from spinscope.rig import rig_to_dict

    try:
        spec = parse_board(board, square_mm)
    except (CalibrationError, ValueError) as exc:
        raise field_error("board", str(exc), "query") from exc
    limit = settings.max_upload_mb * 1024 * 1024
    (settings.data / "tmp").mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(dir=settings.data / "tmp") as tmp:
        z = Path(tmp) / "boards.zip"
        await receive(request, z, settings.max_upload_mb)
        root = await run_in_threadpool(safe_extract_dir, z, Path(tmp) / "x", limit * 4)
        left = next((p for p in root.rglob("left") if p.is_dir()), None)
        right = next((p for p in root.rglob("right") if p.is_dir()), None)
        if left is None or right is None:
            raise HTTPException(400, "the zip needs a left/ and a right/ folder of "
                                     "board images, paired by file name")
        try:
            rep = await run_in_threadpool(calibrate_folders, left, right, spec, None,
                                          None, force)
        except CalibrationError as exc:
            raise HTTPException(400, str(exc)) from exc
    row = store.add_rig(conn, name, rig_to_dict(rep.rig))
    return {"rig": _summary(row), **rep.to_dict(), "summary": rep.summary()}
