"""The embedded default's API side: ``eif-exec serve --sim | --cell`` with the cell in a
worker process of its own (``eif-exec worker --link FD``, started and stopped here).

``start_worker`` starts the process on the app's store with a socket pair
(``eif_exec.executor.link``); ``WorkerCell`` is then both the job desk of the routes
(plans compiled here, against the worker's plates, with this process's plan library, and
stored queued with the library files they include; pause, resume, cancel and queue moves
asked of the worker, which owns the queue) and the cell routes' face (status, live frame,
jog: asked of the worker).
"""

from __future__ import annotations

import dataclasses
import socket
import subprocess
import sys
from pathlib import Path

from api.fleet import with_includes
from api.settings import Settings
from eif_exec.compiler import compile_plan
from eif_exec.core.errors import PlanError
from eif_exec.core.geometry import Pose
from eif_exec.executor.cellservice import LiveFrame
from eif_exec.executor.link import CellInfo, CellStatus, WorkerLink
from eif_exec.plan.expand import ResolvedPlan
from eif_exec.program import Program
from eif_exec.sources import Format, PlanLibrary
from eif_exec.store.base import JobRecord, JobStore

WORKER_START_S = 180.0
"""How long the API waits for its worker's cell to come up (imports, the simulator, the
devices' connections; a loaded machine is slow)."""


def worker_command(settings: Settings, store: str, fd: int) -> list[str]:
    """The ``eif-exec worker`` command line of the app's cell."""
    cmd = [sys.executable, "-m", "eif_exec", "worker", "--store", store, "--link", str(fd)]
    if settings.sim:
        cmd += [
            "--sim", "--time-scale", repr(settings.sim_time_scale),
            "--seed", str(settings.sim_seed),
            "--calibration-error", repr(settings.sim_calibration_error_mm),
            "--calibration-yaw", repr(settings.sim_calibration_yaw_deg),
        ]  # fmt: skip
    else:
        assert settings.cell_config is not None
        cmd += ["--cell", str(settings.cell_config.resolve())]
    cmd += ["--data", str(settings.data_dir.resolve())]
    if not settings.record:
        cmd.append("--no-record")
    return cmd


def start_worker(settings: Settings, store: str) -> WorkerLink:
    """Start the worker process of ``settings``' cell on ``store`` (its hello is awaited
    with ``WorkerLink.wait_hello``)."""
    ours, theirs = socket.socketpair()
    try:
        process = subprocess.Popen(
            worker_command(settings, store, theirs.fileno()),
            pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        )  # fmt: skip
    except BaseException:
        ours.close()
        raise
    finally:
        theirs.close()  # the child has its copy: its death is this end's end of file
    return WorkerLink(ours, process)


class WorkerCell:
    """The job desk and the cell face of an app whose cell runs in its worker process."""

    def __init__(self, store: JobStore, library: PlanLibrary, link: WorkerLink, info: CellInfo):
        self.store, self.library, self.link, self.info = store, library, link, info

    @property
    def name(self) -> str:
        return self.info.name

    # -- the job desk ----------------------------------------------------------------------

    def compile(
        self, text: str, name: str, fmt: Format | None = None
    ) -> tuple[ResolvedPlan, Program]:
        rp = self.library.load(text, name, fmt)
        return rp, compile_plan(rp, self.info.board, self.info.stock, self.info.view)

    def submit(
        self,
        text: str,
        name: str,
        fmt: Format,
        options: dict[str, object] | None = None,
        for_cell: str | None = None,
    ) -> JobRecord:
        if for_cell is not None and for_cell != self.name:
            raise PlanError.at(
                "query.cell", 0, 0, f"no cell {for_cell!r} here (this service runs {self.name!r})"
            )
        rp, program = self.compile(text, name, fmt)
        record = self.store.create_job(
            program=program, source_text=text, source_format=fmt,
            options=with_includes(options, self.library, rp), cell=self.name, plan_name=rp.name,
            for_cell=for_cell,
        )  # fmt: skip
        self.link.queue_changed(record.id)
        return record

    def pause(self, job_id: str) -> JobRecord:
        record: JobRecord = self.link.call("pause", job_id)
        return record

    def resume(self, job_id: str) -> JobRecord:
        record: JobRecord = self.link.call("resume", job_id)
        return record

    def cancel(self, job_id: str) -> JobRecord:
        record: JobRecord = self.link.call("cancel", job_id)
        return record

    def move_in_queue(self, job_id: str, position: int) -> list[JobRecord]:
        queue: list[JobRecord] = self.link.call("move_in_queue", job_id, position)
        return queue

    def remove_queued(self, job_id: str) -> None:
        self.link.call("remove_queued", job_id)

    # -- the cell --------------------------------------------------------------------------

    def status(self) -> CellStatus:
        status: CellStatus = self.link.call("status")
        return status

    def capture(self) -> LiveFrame:
        frame: LiveFrame = self.link.call("capture")
        return frame

    def jog(self, dx_mm: float = 0.0, dy_mm: float = 0.0, dyaw_deg: float = 0.0) -> Pose:
        pose: Pose = self.link.call("jog", dx_mm, dy_mm, dyaw_deg)
        return pose

    def plates(self) -> tuple[Pose, Pose]:
        return self.info.board, self.info.stock

    def set_plates(self, poses: dict[str, Pose]) -> None:
        """The worker's cell takes the poses, then the plans compiled here do."""
        self.link.call("set_plates", poses)
        self.info = dataclasses.replace(self.info, **poses)  # type: ignore[arg-type]


def store_location(settings: Settings, default: Path) -> str:
    """The store the worker opens: the app's URL, or its SQLite file."""
    return settings.store or str(default.resolve())
