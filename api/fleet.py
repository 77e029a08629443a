"""The API of a fleet: what an API process without a cell of its own does with jobs.

``eif-exec serve --store postgresql://...`` (no ``--sim``, no ``--cell``) serves the jobs of
a store that workers (``eif-exec worker``) run: it reads the store, queues submitted plans
(for a named cell or any), and streams the events the workers store, heard through the
store's notifications (``JobStore.listen``). ``JobDesk`` is what the job routes need, which
both the embedded ``CellService`` and ``FleetDesk`` provide.

Pause, resume and cancel of a job a worker has are stored as a request for that worker
(``JobStore.request_control``), which it applies on the notification (at the latest at its
next heartbeat); the change itself happens at the job's next safe point, as in the
embedded service. A job a worker left interrupted is resumed by the next worker started
for its cell.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Protocol

from eif_exec.compiler import compile_plan
from eif_exec.core.errors import EifError, PlanError
from eif_exec.executor.cellservice import INCLUDES_OPTION
from eif_exec.plan.expand import ResolvedPlan
from eif_exec.program import Program
from eif_exec.sources import Format, PlanLibrary
from eif_exec.store.base import IllegalTransitionError, JobRecord, JobStore

log = logging.getLogger(__name__)


class JobDesk(Protocol):
    """The job requests of the API (``CellService`` and ``FleetDesk``)."""

    def compile(
        self, text: str, name: str, fmt: Format | None = None
    ) -> tuple[ResolvedPlan, Program]: ...

    def submit_jobs(
        self,
        text: str,
        name: str,
        fmt: Format,
        options: dict[str, object] | None = None,
        for_cell: str | None = None,
        priority: int = 0,
        copies: int = 1,
    ) -> list[JobRecord]: ...

    def pause(self, job_id: str) -> JobRecord: ...

    def resume(self, job_id: str) -> JobRecord: ...

    def cancel(self, job_id: str) -> JobRecord: ...

    def move_in_queue(self, job_id: str, position: int) -> list[JobRecord]: ...

    def remove_queued(self, job_id: str) -> None: ...


def with_includes(
    options: dict[str, object] | None, library: PlanLibrary, rp: ResolvedPlan
) -> dict[str, object]:
    """A job's options with the library files its plan includes (the worker that runs it
    resolves them from there: the includes are loaded here, where the job is submitted)."""
    return {**(options or {}), INCLUDES_OPTION: library.included(rp)}


RESCUE_EVERY_S = 5.0
"""How often a fleet's API looks for jobs whose worker's lease expired."""


def start_rescuer(store: JobStore, every_s: float = RESCUE_EVERY_S) -> Callable[[], None]:
    """A thread that marks the jobs of cells whose lease expired as interrupted (their
    worker is gone or cut off: ``JobStore.rescue_orphans``), as workers also do; the
    function that stops it."""
    stop = threading.Event()

    def run() -> None:
        while not stop.wait(every_s):
            try:
                for job_id in store.rescue_orphans():
                    log.warning("job %s: its worker's lease expired: rescued", job_id)
            except EifError as exc:
                log.debug("rescue not done: %s", exc)

    thread = threading.Thread(target=run, name="orphan-rescuer", daemon=True)
    thread.start()

    def halt() -> None:
        stop.set()
        thread.join(10)

    return halt


class FleetDesk:
    """``JobDesk`` on a shared store, with no cell in this process."""

    def __init__(self, store: JobStore, library: PlanLibrary) -> None:
        self.store, self.library = store, library

    def compile(
        self, text: str, name: str, fmt: Format | None = None
    ) -> tuple[ResolvedPlan, Program]:
        """Load, check and compile against the plan's own poses (the worker that claims the
        job compiles it again against its cell's calibration)."""
        rp = self.library.load(text, name, fmt)
        return rp, compile_plan(rp, support_arm=False)

    def submit_jobs(
        self,
        text: str,
        name: str,
        fmt: Format,
        options: dict[str, object] | None = None,
        for_cell: str | None = None,
        priority: int = 0,
        copies: int = 1,
    ) -> list[JobRecord]:
        cells = {c.name for c in self.store.cells()} if for_cell is not None else set()
        if for_cell is not None and for_cell not in cells:
            known = ", ".join(sorted(cells)) or "none yet"
            raise PlanError.at(
                "query.cell", 0, 0, f"no cell {for_cell!r} has a worker (cells: {known})"
            )
        rp, program = self.compile(text, name, fmt)
        return self.store.create_jobs(
            program=program, source_text=text, source_format=fmt,
            options=with_includes(options, self.library, rp), plan_name=rp.name,
            for_cell=for_cell, priority=priority, copies=copies,
        )  # fmt: skip

    def pause(self, job_id: str) -> JobRecord:
        """Ask the worker running the job to pause it at its next safe point."""
        record = self.store.get_job(job_id)
        if record.state != "running":
            raise IllegalTransitionError(job_id, record.state, "paused")
        self.store.request_control(job_id, "pause")
        return record

    def resume(self, job_id: str) -> JobRecord:
        """Ask the worker of a paused job to resume it, or the worker of an interrupted
        job's cell to run it again (it takes the request on its next look; a worker
        started for the cell later resumes it anyway)."""
        record = self._rescued(job_id)
        if record.state not in ("paused", "interrupted"):
            raise IllegalTransitionError(job_id, record.state, "running")
        self.store.request_control(job_id, "resume")
        return record

    def _rescued(self, job_id: str) -> JobRecord:
        """The job, after its worker's lease was checked (``rescue_orphans``): a job
        whose worker is gone is interrupted, not running."""
        record = self.store.get_job(job_id)
        if record.state in ("running", "paused"):
            self.store.rescue_orphans()
            record = self.store.get_job(job_id)
        return record

    def cancel(self, job_id: str) -> JobRecord:
        """A queued job no worker has claimed, or an interrupted one: at once; a job a
        worker has (claimed, running or paused): asked of that worker."""
        record = self._rescued(job_id)
        if record.state in ("running", "paused") or (
            record.state == "queued" and record.worker is not None
        ):
            self.store.request_control(job_id, "cancel")
            return record
        if record.state not in ("queued", "interrupted"):
            raise IllegalTransitionError(job_id, record.state, "cancelled")
        self.store.set_state(
            job_id, "cancelled", "cancelled by request", only_from=("queued", "interrupted")
        )
        return self.store.get_job(job_id)

    def move_in_queue(self, job_id: str, position: int) -> list[JobRecord]:
        return self.store.move_in_queue(job_id, position)

    def remove_queued(self, job_id: str) -> None:
        self.store.remove_queued(job_id)
