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
from eif_exec.executor.timing_basis import TimingBasis, timing_with_bound
from eif_exec.store.base import JobStore
from perception.camera import CameraConfig

router = APIRouter(tags=["jobs"])

DEFAULT_BASIS = TimingBasis(MotionConfig(), CameraConfig().peek_height_mm)


def timing_out(store: JobStore, job_id: str) -> dict[str, Any]:
    """The job's timing from its finished steps; the bound under the limits of the cell that
    ran it (kept by its run: ``timing_basis``), the defaults for a job not run yet."""
    record = store.get_job(job_id)
    finished = [
        e for e in store.events(job_id, kinds=["step_finished"]) if isinstance(e, StepFinished)
    ]
    basis = TimingBasis.from_options(record.options) or DEFAULT_BASIS
    timing = timing_with_bound(finished, store.job_program(job_id), basis)
    return {"job_id": job_id, "state": record.state, **timing}


@router.get(
    "/jobs/{job_id}/timing",
    summary="Where a job's time went",
    description="The finished steps' wall time by phase (travel, approach, lift, press, "
    "twist, inspect, frames, perception, controller, other), by step kind and by brick, the "
    "share of perception on the steps' path, and the measured time over the program's "
    "motion-limited bound for the steps finished (`eif-exec compile --estimate`), under the "
    "limits of the cell that ran the job. A simulated cell at another time scale gives "
    "`time_scale` and no `ratio`. Live while the job runs.",
    responses={**NOT_FOUND, **INVALID},
)
async def get_job_timing(job_id: str, store: StoreDep) -> dict[str, Any]:
    return await run_in_threadpool(timing_out, store, job_id)
