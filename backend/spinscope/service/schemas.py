"""The API's request and response models (its OpenAPI schema).

Request bodies refuse what no spinscope client sends: NaN, Infinity or 1e400
(``allow_inf_nan=False``), integers beyond :data:`MAX_INT`, and fields the
model does not name (``extra="forbid"``: a misspelt field is an error, not a
silent default). Response models say exactly what each route returns; open
documents (a result summary, a rig.json, a rig check) are objects whose
contract lives in FORMATS.md and docs/.
"""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from spinscope.machine import ANGLE_MAX_DEG, LEVEL_MAX, LEVEL_MIN

#: the largest integer a request may carry (SQLite's integers are 64-bit)
MAX_INT = 2**62

Level = Annotated[float, Field(ge=LEVEL_MIN, le=LEVEL_MAX,
                                description=f"wheel level {LEVEL_MIN}–{LEVEL_MAX}")]
Angle = Annotated[float, Field(ge=-ANGLE_MAX_DEG, le=ANGLE_MAX_DEG,
                                description="head angle, degrees")]
SpinType = Literal["topspin", "backspin", "sidespin", "mixed", "none"]
Status = Literal["queued", "capturing", "analyzing", "done", "failed"]
JobStatus = Literal["queued", "running", "done", "failed"]


# ---------------------------------------------------------------------------
# Request bodies


class Body(BaseModel):
    """A request body: finite numbers only (no NaN, Infinity or 1e400), no
    integer beyond :data:`MAX_INT`, no field the model does not name."""

    model_config = ConfigDict(allow_inf_nan=False, extra="forbid")

    @field_validator("*", mode="after")
    @classmethod
    def _bounded(cls, v: Any) -> Any:
        items = v if isinstance(v, list) else [v]
        for x in items:
            if isinstance(x, int) and not isinstance(x, bool) and abs(x) > MAX_INT:
                raise ValueError(f"an integer beyond ±2^62 is no id, count or level: {x}")
        return v


class LoginIn(Body):
    username: str = Field(max_length=256)
    password: str = Field(max_length=1024)


class UserIn(Body):
    username: str = Field(min_length=1, max_length=64, description="stored trimmed and "
                          "case-folded: 'Ann' and ' ann' are one user")
    password: str = Field(min_length=10, max_length=256, description="at least 10 "
                          "characters, not blank")
    role: Literal["coach", "player"]
    player_id: int | None = None


def _trimmed_name(v: Any) -> Any:
    """A name without its surrounding spaces; blank is refused."""
    if isinstance(v, str):
        v = " ".join(v.split())
        if not v:
            raise ValueError("must not be blank")
    return v


class PlayerIn(Body):
    name: str = Field(min_length=1, max_length=100, description="trimmed; must be new "
                      "unless allow_duplicate")
    allow_duplicate: bool = Field(default=False, description="add a second player of a "
                                  "name already taken (else 409)")

    _name = field_validator("name", mode="before")(_trimmed_name)
    handedness: Literal["left", "right"] | None = None
    notes: str = Field(default="", max_length=2000)


class PlayerPatch(Body):
    name: str | None = Field(default=None, min_length=1, max_length=100,
                             description="leave out to keep; null is refused")
    allow_duplicate: bool = False

    _name = field_validator("name", mode="before")(_trimmed_name)
    handedness: Literal["left", "right"] | None = Field(default=None,
                                                        description="null clears it")
    notes: str | None = Field(default=None, max_length=2000,
                              description="leave out to keep; \"\" clears")

    @model_validator(mode="before")
    @classmethod
    def _no_null_name(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key in ("name", "notes"):
                if key in data and data[key] is None:
                    raise ValueError(f"{key} cannot be null: leave it out to keep it"
                                     + (" or send \"\" to clear it" if key == "notes" else ""))
        return data


class MachineIn(Body):
    name: str = Field(min_length=1, max_length=100, description="trimmed, unique")
    notes: str = Field(default="", max_length=2000)

    _name = field_validator("name", mode="before")(_trimmed_name)


class RigIn(Body):
    name: str = Field(min_length=1, max_length=100)
    rig: dict[str, Any] = Field(description="a rig.json object (FORMATS.md)")


class SessionIn(Body):
    name: str = Field(default="", max_length=100, description="trimmed; e.g. "
                      "\"Tuesday squad\" (blank: date and coach)")
    date: dt.date | None = None

    @field_validator("name", mode="before")
    @classmethod
    def _trim(cls, v: Any) -> Any:
        return " ".join(v.split()) if isinstance(v, str) else v
    coach: str = Field(default="", max_length=100)
    rig_id: int | None = None
    machine_id: int | None = None
    notes: str = Field(default="", max_length=2000)


class CaptureIn(Body):
    session_id: int
    player_id: int | None = None
    top: Level
    bottom: Level
    angle_deg: Angle = 0.0
    label: str = Field(default="", max_length=200)
    frames: int | None = Field(default=None, ge=50, le=2000)
    fps: float = Field(default=226.0, gt=0, le=10000)
    exposure_ms: float = Field(default=1.0, gt=0, le=20)
    seed: int | None = Field(default=None, ge=0, le=2**32 - 1,
                             description="simulated rig only: repeatable serve "
                                 "(default: the sim_seed setting + the serve's id, else the clock)")


class LiveIn(Body):
    """Arm the rig for a session: every ball the machine fires is recorded and
    measured with these settings."""

    player_id: int | None = None
    top: Level
    bottom: Level
    angle_deg: Angle = 0.0
    label: str = Field(default="", max_length=200)
    frames: int | None = Field(default=None, ge=50, le=2000, description="simulated rig: "
                               "frames per fired ball (default: the sim_frames setting)")
    fps: float = Field(default=226.0, gt=0, le=10000)
    exposure_ms: float = Field(default=1.0, gt=0, le=20)
    seed: int | None = Field(default=None, ge=0, le=2**32 - 1,
                             description="simulated rig only: ball k is seeded seed + k")
    interval_s: float = Field(default=2.0, ge=0.5, le=60, description="simulated rig only: "
                              "seconds between two balls the machine fires")
    distinct_balls: int = Field(default=0, ge=0, le=50, description="simulated rig only: "
                                "0 renders every ball anew (slower than the interval); N "
                                "renders N balls once, then fires them in turn in real time")
    window_px: list[int] | None = Field(
        default=None, min_length=4, max_length=4,
        description="the left-view box [x, y, width, height] where motion starts a recording "
                    "(default: around the machine's mouth, 10 cm behind the far end line, "
                    "35 cm up, projected with the rig)")

    @field_validator("window_px")
    @classmethod
    def _window(cls, v: list[int] | None) -> list[int] | None:
        if v is not None and (min(v[:2]) < 0 or min(v[2:]) < 8):
            raise ValueError("window_px is [x, y, width, height] in pixels: x, y ≥ 0 and a "
                             "box at least 8 px wide and high")
        return v


class ImportIn(Body):
    session_id: int
    player_id: int | None = None
    path: str | None = Field(default=None, description="a capture folder, relative to "
                             "DATA/imports")
    left_video: str | None = Field(default=None, description="or: the left camera's video "
                                   "file, relative to DATA/imports")
    right_video: str | None = Field(default=None, description="… and the right one's")
    rig_id: int | None = Field(default=None, description="the rig of the two videos "
                               "(default: the session's)")
    fps: float | None = Field(default=None, gt=0, le=10000, description="the videos' frame "
                              "rate (default: read from the files)")
    top: Level | None = None
    bottom: Level | None = None
    angle_deg: Angle | None = None
    label: str = Field(default="", max_length=200)


class CornersIn(Body):
    left: list[list[float]] = Field(min_length=4, max_length=4,
                                    description="[u, v] of c0..c3 in the raw left image")
    right: list[list[float]] = Field(min_length=4, max_length=4)


class ProposeIn(Body):
    serve_id: int = Field(description="the serve whose first kept frames show the table")
    index: int | None = Field(default=None, ge=0, description="a frame index instead of the "
                              "first kept full frame")


class ViewIn(Body):
    serve_ids: list[int] = Field(max_length=8, description="serves to show, overlaid")


class PlanIn(Body):
    machine_id: int
    spin_type: Literal["topspin", "backspin", "no-spin"]
    rps: float = Field(ge=0, le=300)
    phase: Literal["pre", "post"] = "pre"
    angle_deg: Angle | None = None
    model: Literal["diff", "joint"] = "joint"
    k: int = Field(default=5, ge=1, le=50)
    source: Literal["auto", "own", "reference"] = Field(
        default="auto", description="fit the machine's own serves, the thesis's reference, "
        "or (auto) the reference for the reference machine and its own serves otherwise")


# ---------------------------------------------------------------------------
# Responses


class Out(BaseModel):
    """A response: exactly these fields."""

    model_config = ConfigDict(extra="forbid")


class Problem(Out):
    """Every error answer: ``detail`` says what is wrong and how to fix it (a
    422 lists the fields, as FastAPI does)."""

    detail: str | list[dict[str, Any]]


class DiskOut(Out):
    free_bytes: int
    sessions_bytes: int
    warn: bool
    message: str | None


class HealthOut(Out):
    status: Literal["ok"]
    version: str
    schema_: int = Field(alias="schema", serialization_alias="schema")
    jobs: dict[str, int] = Field(description="job count per status")
    disk: DiskOut

    model_config = ConfigDict(extra="forbid", populate_by_name=True)


class SessionUse(Out):
    session_id: int
    serves: int
    disk_bytes: int


class StorageOut(DiskOut):
    sessions: list[SessionUse]


class LoginOut(Out):
    token: str
    token_type: Literal["bearer"]
    role: Literal["coach", "player"]
    expires_in_s: int


class TokenOut(Out):
    id: int
    user_id: int
    username: str
    role: Literal["coach", "player"]
    expires_at: float


class UserOut(Out):
    id: int
    username: str
    role: Literal["coach", "player"]
    player_id: int | None


class PlayerOut(Out):
    id: int
    name: str
    handedness: Literal["left", "right"] | None
    notes: str
    created_at: float


class MachineOut(Out):
    id: int
    name: str
    notes: str
    reference: int = Field(description="1 for the thesis's reference machine")
    created_at: float


class LimitsOut(Out):
    level_min: float
    level_max: float
    angle_max_deg: float
    limits: dict[str, dict[str, float]]


class RigSummary(Out):
    id: int
    name: str
    version: int
    sha256: str
    created_at: float


class RigOut(RigSummary):
    rig_json: dict[str, Any] = Field(description="the rig.json (FORMATS.md)")
    warnings: list[str]


class CornersOut(Out):
    rig: RigSummary
    residual_mm: list[float]
    rms_mm: float
    reprojection_px: list[float]
    table_scale: float
    warnings: list[str]


class LiveOut(Out):
    session_id: int
    status: Literal["off", "armed", "running", "stopping", "stopped", "failed"] = Field(
        description="off: never armed; armed: waiting for a worker; running: cutting serves; "
                    "stopping: disarmed, finishing; stopped; failed (see error)")
    live_id: int | None = None
    settings: dict[str, Any] | None = None
    detected: int = Field(0, description="serves found in the stream so far")
    dropped: int = Field(0, description="movements too short to be a serve")
    recording: bool = Field(False, description="a ball is in flight and being recorded now")
    frames_seen: int = 0
    waiting: int = Field(0, description="this session's serves queued for measuring")
    measuring: int = Field(0, description="… and being measured now")
    worker: str | None = None
    error: str | None = None
    started_at: float | None = None
    stopped_at: float | None = None


class SessionOut(Out):
    id: int
    name: str
    date: str
    coach: str
    rig_id: int | None
    machine_id: int | None
    notes: str
    created_at: float
    serves: int
    disk_bytes: int


class ServeJob(Out):
    id: int
    status: JobStatus
    stage: str | None
    done: int | None
    total: int | None
    attempts: int
    error: str | None


class ServeOut(Out):
    id: int
    session_id: int
    player_id: int | None
    top: float | None
    bottom: float | None
    angle_deg: float | None
    label: str
    source: str
    capture_dir: str | None
    rig_id: int | None
    station_id: int | None = Field(None, description="the capture station (table) that "
                                   "recorded it; null for the server's own rig and uploads")
    station: str | None = Field(None, description="that station's name (its table)")
    status: Status
    error: str | None
    frames_kept: str
    disk_bytes: int
    created_at: float
    updated_at: float
    result: dict[str, Any] | None = Field(description="the stored result's summary: "
                                          "segments by phase, bounce, warnings")
    job: ServeJob | None = None


class ServeListOut(Out):
    items: list[ServeOut]
    total: int
    limit: int
    offset: int


class JobOut(Out):
    id: int
    serve_id: int
    kind: Literal["capture", "analyze"]
    status: JobStatus
    payload: dict[str, Any]
    attempts: int
    max_attempts: int
    error: str | None
    stage: str | None
    done: int | None
    total: int | None
    worker: str | None
    created_at: float
    started_at: float | None
    finished_at: float | None


class QueuedOut(Out):
    serve: ServeOut
    job: JobOut
    warnings: list[str]


class ServeDeleted(Out):
    deleted: int
    freed_bytes: int


class RecordingDeleted(Out):
    serve: int
    freed_bytes: int


class ViewOut(Out):
    token: str
    url: str


class ViewSet(Out):
    token: str
    serve_ids: list[int]
    clients: int
    colours: list[str] = Field(default_factory=list, description="each serve's colour in the "
                               "view (#rrggbb), in serve_ids' order; empty for one serve "
                               "(coloured by phase: orange before the bounce, blue after)")
    url: str = Field(default="", description="the view's page, its camera framed on these "
                     "serves: embed this in the frame")


class PlanOut(Out):
    fit: dict[str, Any]
    plans: list[dict[str, Any]]
    reach: dict[str, Any] | None = Field(default=None, description="the most spin of that "
                                         "type within the measured settings")


class CurvesOut(Out):
    machine_id: int
    phase: Literal["pre", "post"]
    angle_deg: float | None
    n: int
    source: Literal["auto", "own", "reference"] = "auto"
    points: list[dict[str, float | str]]
    range: dict[str, float] | None = None
    quadratic: dict[str, Any]
    joint: dict[str, Any]


class CalibrateOut(BaseModel):
    """The stored rig and the calibration's report (docs/rig.md)."""

    model_config = ConfigDict(extra="allow")

    rig: RigSummary
    summary: str


# -- capture stations -----------------------------------------------------------------

UPLOAD_ID = r"^[A-Za-z0-9_-]{8,64}$"


class StationIn(Body):
    name: str = Field(min_length=1, max_length=100, description="trimmed, unique: the table "
                      "it stands at, e.g. 'table 3'")
    rig_id: int | None = Field(None, ge=1, le=MAX_INT, description="the stored rig (rig.json "
                               "version) of its cameras")
    notes: str = Field(default="", max_length=2000)

    _name = field_validator("name", mode="before")(_trimmed_name)


class StationOut(Out):
    id: int
    name: str
    rig_id: int | None
    key_hint: str = Field(description="the key's first characters, to tell keys apart")
    notes: str
    created_at: float
    last_seen_at: float | None
    revoked_at: float | None = Field(description="when its key was revoked (null: it works)")
    serves: int
    uploads_open: int = Field(description="uploads announced and not yet finished")


class StationKeyOut(Out):
    station: StationOut
    key: str = Field(description="the station's key, shown only this once: give it to the "
                     "station (spinscope station --key, or SPINSCOPE_STATION_KEY)")


class StationHelloOut(Out):
    station: StationOut
    rig: dict[str, Any] | None = Field(description="rig.json of the station's rig (or of "
                                       "the rig asked with ?rig_id=)")
    rig_id: int | None
    max_chunk_bytes: int
    server_time: float


class UploadIn(Body):
    upload_id: str = Field(pattern=UPLOAD_ID, description="the station's own id for the "
                           "recording (a retry sends the same)")
    size: int = Field(ge=1, le=MAX_INT, description="bytes of the zipped recording")
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")
    session_id: int | None = Field(None, ge=1, le=MAX_INT, description="the practice session; "
                                   "default: the station's session of the day")
    recorded_at: float | None = Field(None, description="when the station recorded it "
                                      "(seconds since 1970): the day of its session")
    label: str = Field(default="", max_length=200)


class UploadOut(Out):
    upload_id: str
    session_id: int
    size: int
    received: int = Field(description="bytes the server holds: send the rest from here")
    serve_id: int | None = Field(description="the serve made of it once finished")
    job_id: int | None = None
