"""Store records to the API's response bodies."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from api.schemas import (
    DefectCountsOut,
    DefectPublic,
    JobPublic,
    OffsetOut,
    PoseOut,
    ProgressOut,
    StepOut,
    iso,
)
from eif_exec.core.geometry import Pose
from eif_exec.events import TERMINAL_STATES
from eif_exec.executor.cellservice import INCLUDES_OPTION
from eif_exec.store.base import DEFECT_KINDS, DefectRecord, JobRecord, StepRecord

API = "/api/v1"


def progress(r: JobRecord, now_ns: int) -> ProgressOut:
    """Steps and bricks done; elapsed time and the remaining time at the mean step time."""
    elapsed = None
    if r.started_ns is not None:
        end = r.finished_ns if r.finished_ns is not None else now_ns
        elapsed = max(0.0, (end - r.started_ns) / 1e9)
    done = min(r.cursor, r.steps_total)
    remaining = None
    if r.state == "completed":
        remaining = 0.0
    elif r.state not in TERMINAL_STATES and elapsed is not None and done > 0:
        remaining = elapsed / done * (r.steps_total - done)
    return ProgressOut(
        steps_done=done, steps_total=r.steps_total, bricks_done=r.bricks_done,
        bricks_total=r.bricks_total, current_step=r.current_step, elapsed_s=elapsed,
        remaining_s=remaining,
    )  # fmt: skip


def job_public(r: JobRecord, now_ns: int | None = None) -> JobPublic:
    """The API's view of a job (``now_ns``: for the elapsed time of a running job)."""
    now = time.time_ns() if now_ns is None else now_ns
    counts = {k: int(r.defects.get(k, 0)) for k in DEFECT_KINDS}
    return JobPublic(
        id=r.id, state=r.state, plan=r.plan, source_format=r.source_format, cell=r.cell,
        for_cell=r.for_cell,
        created_at=iso(r.created_ns) or "", started_at=iso(r.started_ns),
        finished_at=iso(r.finished_ns), queue_position=r.queue_position,
        progress=progress(r, now), defects=DefectCountsOut(**counts), reason=r.reason,
        options=public_options(r.options), priority=r.priority,
    )  # fmt: skip


def public_options(options: Mapping[str, Any]) -> dict[str, Any]:
    """A job's options as the API shows them: the included files by name only."""
    out = dict(options)
    if isinstance(out.get(INCLUDES_OPTION), dict):
        out[INCLUDES_OPTION] = sorted(out[INCLUDES_OPTION])
    return out


def step_out(s: StepRecord) -> StepOut:
    offset = None
    if s.offset is not None:
        offset = OffsetOut(x_mm=s.offset.x_mm, y_mm=s.offset.y_mm, yaw_deg=s.offset.yaw_deg)
    return StepOut(
        step_id=s.step_id, index=s.index, kind=s.kind, brick=s.brick, ok=s.ok,
        iterations=s.iterations, duration_s=s.duration_s, offset=offset,
        measured=dict(s.measured), error=s.error, finished_at=iso(s.finished_ns) or "",
    )  # fmt: skip


def frame_url(d: DefectRecord) -> str | None:
    return f"{API}/defects/{d.id}/frame.jpg" if d.has_frame else None


def defect_public(d: DefectRecord) -> DefectPublic:
    return DefectPublic(
        id=d.id, job_id=d.job_id, kind=d.kind, brick=d.brick, step_id=d.step_id,
        values=dict(d.values), action=d.action, message=d.message, plan=d.plan,
        t=iso(d.t_ns) or "", frame_url=frame_url(d),
    )  # fmt: skip


def pose_out(p: Pose) -> PoseOut:
    return PoseOut(**p.model_dump())
