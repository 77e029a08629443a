"""``/api/v1/jobs/{id}/timing``: where a job's time went, beside its program's bound
(``eif_exec.executor.timing``, ``eif_exec.executor.estimate``; docs/api.md)."""

from __future__ import annotations

from typing import Any

from starlette.concurrency import run_in_threadpool

from api._fastapi import APIRouter
from api.deps import StoreDep
from api.errors import INVALID, NOT_FOUND
from eif_exec.events import StepFinished
from eif_exec.executor.config import MotionConfig
from eif_exec.executor.estimate import estimate
from eif_exec.executor.timing import job_timing
from eif_exec.store.base import JobStore
from perception.camera import CameraConfig

router = APIRouter(tags=["jobs"])


def timing_out(store: JobStore, job_id: str) -> dict[str, Any]:
    """The job's timing from its finished steps; the bound under the default motion limits
    and peek height (a cell config's own limits are its worker's)."""
    record = store.get_job(job_id)
    finished = [
        e for e in store.events(job_id, kinds=["step_finished"]) if isinstance(e, StepFinished)
    ]
    timed = estimate(store.job_program(job_id), MotionConfig(), CameraConfig().peek_height_mm)
    bound = {s.step_id: s.bound_seconds for s in timed.per_step}
    return {"job_id": job_id, "state": record.state, **job_timing(finished, bound)}


@router.get(
    "/jobs/{job_id}/timing",
    summary="Where a job's time went",
    description="The finished steps' wall time by phase (travel, approach, lift, press, "
    "twist, inspect, frames, perception, controller, other), by step kind and by brick, the "
    "share of perception on the steps' path, and the measured time over the program's "
    "motion-limited bound for the steps finished (`eif-exec compile --estimate`). Live "
    "while the job runs.",
    responses={**NOT_FOUND, **INVALID},
)
async def get_job_timing(job_id: str, store: StoreDep) -> dict[str, Any]:
    return await run_in_threadpool(timing_out, store, job_id)
