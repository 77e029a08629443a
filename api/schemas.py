"""Request and response bodies of the API (separate models for what comes in and goes out).

Times go out as ISO 8601 in UTC (``2025-01-31T12:00:00.123456Z``) or ``null``.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from eif_exec.events import JobState

MAX_JOG_MM = 5.0
MAX_JOG_DEG = 10.0


def iso(t_ns: int | None) -> str | None:
    """ns since the epoch as ISO 8601 UTC (``Z``), ``None`` stays ``None``."""
    if t_ns is None:
        return None
    dt = datetime.fromtimestamp(t_ns / 1e9, tz=UTC)
    return dt.isoformat(timespec="microseconds").replace("+00:00", "Z")


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


# -- errors ------------------------------------------------------------------------------------


class ErrorOut(_Out):
    """A failed request: what went wrong, in one line."""

    detail: str


class StateErrorOut(_Out):
    """A request the job's state does not allow (409): the job's state now."""

    detail: str
    state: str | None = None


class IssueOut(_Out):
    """One problem at one place: a plan's file, line and column (1-based), or for a request
    parameter ``file`` names it (``query.limit``) with line and column 0."""

    file: str
    line: int
    column: int
    message: str


class InvalidOut(_Out):
    """422: the plan (or a request parameter) is invalid; every problem with its place."""

    detail: str
    errors: list[IssueOut]


# -- jobs --------------------------------------------------------------------------------------


class ProgressOut(_Out):
    """How far a job is; ``remaining_s`` is estimated from the mean step time so far."""

    steps_done: int
    steps_total: int
    bricks_done: int
    bricks_total: int
    current_step: str | None
    elapsed_s: float | None
    remaining_s: float | None


class DefectCountsOut(_Out):
    loose: int = 0
    misplaced: int = 0
    pick_failed: int = 0
    place_failed: int = 0


class JobPublic(_Out):
    """A job. ``queue_position`` is 0-based while queued, else null; ``reason`` is that of
    the last state change (the error when the job failed)."""

    id: str
    state: JobState
    plan: str
    source_format: str
    cell: str | None = Field(description="the cell that runs (ran) it, once one claimed it")
    for_cell: str | None = Field(
        default=None, description="the cell it was submitted for (null: any cell)"
    )
    created_at: str
    started_at: str | None
    finished_at: str | None
    queue_position: int | None
    progress: ProgressOut
    defects: DefectCountsOut
    reason: str | None
    options: dict[str, Any]
    priority: int = Field(default=0, description="higher runs first (`?priority=` of the submit)")


class JobListOut(_Out):
    items: list[JobPublic]
    limit: int
    offset: int
    total: int


class QueueOut(_Out):
    """The queued jobs in the order they will run."""

    items: list[JobPublic]


class QueueMoveIn(_In):
    """Where to put a queued job: 0 runs next; past the end puts it last."""

    position: Annotated[int, Field(ge=0, le=1_000_000)]


class OffsetOut(_Out):
    x_mm: float
    y_mm: float
    yaw_deg: float


class StepOut(_Out):
    """One finished step (a step run again after a resume has one entry per attempt)."""

    step_id: str
    index: int
    kind: str
    brick: str
    ok: bool
    iterations: int
    duration_s: float
    offset: OffsetOut | None
    measured: dict[str, float]
    error: str | None
    finished_at: str


class StepListOut(_Out):
    items: list[StepOut]


# -- defects -----------------------------------------------------------------------------------


class DefectPublic(_Out):
    """A defect with the measured values that showed it; ``frame_url`` is its JPEG."""

    id: str
    job_id: str
    kind: str
    brick: str
    step_id: str
    values: dict[str, float]
    action: str
    message: str
    plan: str
    t: str
    frame_url: str | None


class DefectListOut(_Out):
    items: list[DefectPublic]


# -- plans -------------------------------------------------------------------------------------


class BrickLoad(_Out):
    """One brick's press as the cell makes it (``Step.load``, ``docs/stability.md``)."""

    brick: str
    load: float = Field(
        description="the highest stud clutch load while the brick is pressed, as a share of "
        "the stud capacity (0 to 1; with the support arm's hold where it needs one)"
    )
    needs_support: bool = Field(description="the press needs the support arm's hold below")


class StepEstimateOut(_Out):
    step: str
    kind: str
    brick: str
    seconds: float
    bound_seconds: float
    phases: dict[str, float] = Field(description="``seconds`` by phase (docs/api.md)")


class KindEstimateOut(_Out):
    seconds: float
    bound_seconds: float


class EstimateOut(_Out):
    """The program's time under the cell's motion limits (``executor.estimate``)."""

    seconds: float = Field(description="the executor's moves, each from rest to rest")
    bound_seconds: float = Field(description="the motion-limited lower bound (blended moves)")
    per_brick_s: float
    bound_per_brick_s: float
    by_kind: dict[str, KindEstimateOut]
    per_step: list[StepEstimateOut]


class ReachProblemOut(_Out):
    step: str
    brick: str
    kind: str
    distance_mm: float
    reach_mm: float
    message: str


class ReachOut(_Out):
    """Whether the arm reaches every pose of the program (``executor.estimate.reach``)."""

    ok: bool
    reach_mm: float
    problems: list[ReachProblemOut]


class ValidateOut(_Out):
    """A plan that compiles: its name, the program's size and each brick's load, its time
    estimate and whether the arm reaches it."""

    ok: Literal[True] = True
    plan: str
    bricks: int
    steps: int
    travel_mm: float
    loads: list[BrickLoad] = Field(
        default_factory=list,
        description="each brick placed, in build order: its stud load and whether its press "
        "needs a hold (empty for a disassembly)",
    )
    estimate: EstimateOut
    reach: ReachOut
    program: dict[str, Any] | None = Field(
        default=None,
        description="with `?program=true`: the compiled program, as `GET /jobs/{id}/program` "
        "would give it (the dashboard's preview)",
    )


# -- the cell ----------------------------------------------------------------------------------


class DeviceOut(_Out):
    type: str
    connected: bool


class DevicesOut(_Out):
    arm: DeviceOut
    tool: DeviceOut
    camera: DeviceOut
    support_arm: DeviceOut | None = Field(
        default=None, description="the support arm, where the cell has one (docs/stability.md)"
    )


class PoseOut(_Out):
    x_mm: float
    y_mm: float
    z_mm: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


class CellSummaryOut(_Out):
    """One cell of the fleet, as its worker last reported it."""

    name: str
    state: str = Field(description="idle, running, reconnecting or stopped")
    current_job: str | None
    worker: str = Field(description="the worker process (name@host:pid)")
    last_seen: str
    alive: bool = Field(description="heard of within the last five heartbeats")


class CellsOut(_Out):
    items: list[CellSummaryOut]


class CheckOut(_Out):
    """One pre-job check of the cell (``docs/faults.md``, "Before a job")."""

    name: str = Field(description="what was checked: remote control, robot mode, ...")
    ok: bool
    detail: str = Field(description="what was found")
    action: str | None = Field(description="what the operator must do (null when ok)")


class PerceptionModelOut(_Out):
    """The knob model the cell's perception reads with (``perception.model_info``)."""

    backend: str = Field(description="onnx (the knob model), yolo or classical (no file)")
    model: str | None = Field(description="the model file's name")
    sha256: str | None = Field(description="the model file's sha256")
    shipped: bool = Field(description="the model shipped with eif-exec")
    adapted: bool = Field(description="made for this cell by eif-exec adapt")
    adapted_from: str | None = Field(description="the sha256 of the model it was adapted from")
    adapt_mode: str | None = Field(description="labels, robot-labels or robot-labels (sim)")
    min_confidence: float = Field(description="the confidence a reading is accepted at")


class CellOut(_Out):
    """The cell: its devices, the arm's pose, the tool's status, the last fault seen."""

    name: str
    simulated: bool
    devices: DevicesOut
    tcp_pose: PoseOut | None
    tool_status: dict[str, Any] | None
    last_fault: str | None
    running_job: str | None
    connection: Literal["connected", "reconnecting"] = Field(
        description="reconnecting: a device was lost; the queue waits until the cell is back"
    )
    reconnect_attempts: int = Field(description="failed reconnect attempts since it was lost")
    calibration: JobCalibrationOut | None = Field(
        default=None,
        description="the plates' pose error as the cell's latest job with a converged peek "
        "measured it (GET /jobs/{id}/calibration)",
    )
    checks: list[CheckOut] = Field(
        default_factory=list,
        description="the pre-job checks, run now while no job runs (the payload only read "
        "back); a job runs them again before it moves and stops with their actions",
    )
    perception: PerceptionModelOut | None = Field(
        default=None, description="the knob model the cell's perception reads with"
    )


class JogIn(_In):
    """A small relative move of the arm (tool frame axes of the robot base: mm, degrees)."""

    dx_mm: Annotated[float, Field(ge=-MAX_JOG_MM, le=MAX_JOG_MM, allow_inf_nan=False)] = 0.0
    dy_mm: Annotated[float, Field(ge=-MAX_JOG_MM, le=MAX_JOG_MM, allow_inf_nan=False)] = 0.0
    dyaw_deg: Annotated[float, Field(ge=-MAX_JOG_DEG, le=MAX_JOG_DEG, allow_inf_nan=False)] = 0.0


class JogOut(_Out):
    tcp_pose: PoseOut


class RecoverIn(_In):
    """``POST /cell/recover``: the job to resume once the cell is back (optional)."""

    job_id: str | None = Field(
        default=None, max_length=200, description="an interrupted job to resume afterwards"
    )


class RecoverOut(_Out):
    done: list[str] = Field(description="what the recovery did, in order (may be empty)")
    resumed: str | None = Field(description="the job queued to resume, if one was given")


class HealthOut(_Out):
    status: Literal["ok"] = "ok"


class PlateCalibrationOut(_Out):
    """A plate's pose error as a job's peeks measured it (``executor.calibration``): the
    correction of its calibrated pose (``nominal``, what the job ran with) to ``corrected``."""

    dx_mm: float
    dy_mm: float
    yaw_deg: float
    sd_x_mm: float
    sd_y_mm: float
    sd_yaw_deg: float
    dz_mm: float | None = Field(
        description="the plate's height error from the knob heights (up; reported, not "
        "applied: it carries the height measurement's bias)"
    )
    sd_z_mm: float | None
    peeks: int = Field(description="servo samples in the estimate")
    outliers: int = Field(description="samples left out (far from the estimate)")
    restarts: int = Field(description="times the estimate restarted (the plate moved)")
    nominal: PoseOut
    corrected: PoseOut


class JobCalibrationOut(_Out):
    job_id: str
    cell: str | None
    board_studs: tuple[int, int]
    plates: dict[str, PlateCalibrationOut] = Field(
        description="by plate (board, stock); a plate without a converged servo is absent"
    )


class CalibrationAppliedOut(_Out):
    job_id: str
    cell: str
    plates: dict[str, PoseOut] = Field(description="the plates' new calibrated poses")
    config_file: str | None = Field(
        description="the cell config rewritten (None: a simulated cell, changed in memory)"
    )
    backup: str | None = Field(description="the old config file, kept")


CellOut.model_rebuild()
