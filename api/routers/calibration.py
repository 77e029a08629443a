"""``/api/v1/jobs/{id}/calibration``: what a job's peeks measured of its plates, and the
action that makes it the cell's calibration (``eif_exec.cell.calibrate``)."""

from __future__ import annotations

import time

from api._fastapi import APIRouter
from api.convert import API, pose_out
from api.deps import Guarded, StateDep, StoreDep, app_cell, read
from api.errors import AUTH, CONFLICT, INVALID, NOT_FOUND
from api.schemas import CalibrationAppliedOut, JobCalibrationOut, PlateCalibrationOut
from eif_exec.cell.calibrate import CalibrateError, corrected_poses, write_poses
from eif_exec.core.geometry import Pose
from eif_exec.executor.calibration import job_calibration
from eif_exec.store.base import JobStore

router = APIRouter(prefix=API, tags=["calibration"])


def job_calibration_out(store: JobStore, job_id: str) -> JobCalibrationOut:
    """The job's last estimate of each plate, with the poses it corrects and the result."""
    record = store.get_job(job_id)
    program = store.job_program(job_id)
    estimates = job_calibration(store.events(job_id, kinds=["calibration"]))
    nominal = {"board": program.board_pose, "stock": program.stock_pose}
    corrected = corrected_poses(nominal, estimates)
    return JobCalibrationOut(
        job_id=job_id,
        cell=record.cell,
        board_studs=program.board_studs,
        plates={
            plate: PlateCalibrationOut.model_validate(
                {
                    **est,
                    "nominal": pose_out(nominal[plate]),
                    "corrected": pose_out(corrected[plate]),
                }
            )
            for plate, est in estimates.items()
        },
    )


def cell_calibration(store: JobStore, cell: str, scan: int = 20) -> JobCalibrationOut | None:
    """The estimate of the latest of the cell's last ``scan`` jobs that has one."""
    for record in store.list_jobs(limit=scan):
        if record.cell != cell or record.state == "queued":
            continue
        out = job_calibration_out(store, record.id)
        if out.plates:
            return out
    return None


@router.get(
    "/jobs/{job_id}/calibration",
    summary="A job's calibration estimate",
    description="Each plate's pose error as the job's converged servos measured it so far "
    "(`calibration` events): the shift and yaw correcting the calibrated pose the job ran "
    "with, their standard deviations, the samples, the outliers left out and the restarts "
    "(the plate moved), with the nominal and the corrected pose. Live while the job runs.",
    responses={**NOT_FOUND, **INVALID},
)
async def get_job_calibration(job_id: str, store: StoreDep) -> JobCalibrationOut:
    return await read(store, job_calibration_out, store, job_id)


@router.post(
    "/jobs/{job_id}/calibration/apply",
    dependencies=Guarded,
    summary="Make a job's estimate the cell's calibration",
    description="The plates the job measured get their corrected poses: the next job "
    "submitted compiles against them. A cell run from a config file has the file rewritten "
    "in place (the old lines in a comment, the old file kept as FILE.bak). 409 when the "
    "job ran on another cell, with other plate poses than the cell has now, or measured no "
    "plate; 404 when this process runs no cell (use `eif-exec calibrate` on the worker's "
    "config).",
    responses={**NOT_FOUND, **CONFLICT, **AUTH, **INVALID},
)
def apply_job_calibration(job_id: str, state: StateDep) -> CalibrationAppliedOut:
    cell = app_cell(state)
    out = job_calibration_out(state.store, job_id)
    if out.cell is not None and out.cell != cell.name:
        raise CalibrateError(f"job {job_id} ran on cell {out.cell!r}, not on {cell.name!r}")
    if not out.plates:
        raise CalibrateError(f"job {job_id} has no calibration estimate (no converged peek)")
    program = state.store.job_program(job_id)
    ran_with = {"board": program.board_pose, "stock": program.stock_pose}
    board, stock = cell.plates()
    current = {"board": board, "stock": stock}
    for plate in out.plates:
        if current[plate] != ran_with[plate]:
            raise CalibrateError(
                f"the cell's {plate} pose changed since job {job_id} ran: its estimate "
                "corrects the pose the job ran with"
            )
    poses = {p: Pose(**c.corrected.model_dump()) for p, c in out.plates.items()}
    path = state.settings.cell_config
    backup = None
    if path is not None:
        stamp = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
        backup = write_poses(path, ran_with, poses, f"calibrated from job {job_id} ({stamp} UTC)")
    cell.set_plates(poses)
    return CalibrationAppliedOut(
        job_id=job_id,
        cell=cell.name,
        plates={p: pose_out(pose) for p, pose in poses.items()},
        config_file=str(path) if path else None,
        backup=str(backup) if backup else None,
    )
