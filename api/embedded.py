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
import logging
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path

from api.fleet import with_includes
from api.settings import Settings
from eif_exec.compiler import compile_plan
from eif_exec.core.errors import PlanError
from eif_exec.core.geometry import Pose
from eif_exec.executor.cellservice import LiveFrame
from eif_exec.executor.link import CellInfo, CellStatus, Listener, WorkerLink
from eif_exec.plan.expand import ResolvedPlan
from eif_exec.program import Program
from eif_exec.sources import Format, PlanLibrary
from eif_exec.store.base import JobRecord, JobStore

log = logging.getLogger(__name__)

RESTART_DELAYS_S = (1.0, 2.0, 5.0, 10.0, 30.0)
"""How long the API waits before it starts a dead worker again, by restarts so far."""
RESTART_WINDOW_S = 600.0
SUPERVISOR_THREAD = "worker-supervisor"
"""The name of the thread that starts the worker processes (``api_nice`` spares it)."""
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


def start_worker(
    settings: Settings,
    store: str,
    listeners: list[Listener] | None = None,
    on_lost: Callable[[str], None] | None = None,
) -> WorkerLink:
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
    return WorkerLink(ours, process, listeners, on_lost)


class WorkerSupervisor:
    """The app's worker process, started again when it dies, as systemd's
    ``Restart=on-failure`` does: after ``RESTART_DELAYS_S`` (growing with the restarts of
    the last ``RESTART_WINDOW_S``), at most ``limit`` restarts in that window; then it stays
    down and the cell's routes answer 503 naming its exit.

    When the worker dies, its cell's running or paused job becomes ``interrupted`` at once
    (the reason names the exit; the event goes to ``listeners``, so the SSE streams see
    it); the arm is the controller's watchdog's (a press backs off within its period). The
    new worker takes up the queue; the interrupted job waits for ``POST /jobs/{id}/resume``
    (a crash is not resumed behind the user's back), which runs it on from its first step
    not finished."""

    def __init__(
        self,
        start: Callable[[list[Listener], Callable[[str], None]], WorkerLink],
        store: JobStore,
        limit: int,
        listeners: list[Listener] | None = None,
    ) -> None:
        self._start, self.store, self.limit = start, store, limit
        self.listeners: list[Listener] = list(listeners or ())
        """Every event of whichever worker runs (the list is each link's)."""
        self.restarts: list[float] = []
        """When each restart of the last ``RESTART_WINDOW_S`` was started (monotonic)."""
        self._wake = threading.Event()
        self._closing = threading.Event()
        self.link: WorkerLink
        self.info: CellInfo
        """The worker running now and its cell (set by the supervisor thread)."""
        self._first: Future[None] = Future()
        # Every worker is started from this one thread, which outlives them: a worker
        # takes its parent *thread*'s end for the API's death (PR_SET_PDEATHSIG).
        self._thread = threading.Thread(target=self._run, name=SUPERVISOR_THREAD, daemon=True)
        self._thread.start()
        self._first.result()  # the first worker's hello, or why it did not start

    def _launch(self) -> tuple[WorkerLink, CellInfo]:
        link = self._start(self.listeners, lambda _why: self._wake.set())
        try:
            return link, link.wait_hello(WORKER_START_S)
        except BaseException:
            link.close()
            raise

    def _run(self) -> None:
        try:
            self.link, self.info = self._launch()
        except BaseException as exc:
            self._first.set_exception(exc)
            return
        self._first.set_result(None)
        try:
            while self._wake.wait() and not self._closing.is_set():
                self._wake.clear()
                why = self.link.lost
                if why is None:
                    continue  # a worker that died while starting: already replaced
                self._interrupt(why)
                if not self._restart():
                    self._closing.wait()
        finally:
            self.link.close()

    def _interrupt(self, why: str) -> None:
        """The dead worker's job interrupted, its event to the listeners (the SSE streams)."""
        try:
            for job_id in self.store.mark_interrupted(why, cell=self.info.name):
                for event in self.store.events(job_id, self.store.last_seq(job_id) - 1):
                    for fn in list(self.listeners):
                        fn(event)
        except Exception:
            log.exception("marking the dead worker's job interrupted failed")

    def _restart(self) -> bool:
        """Start a new worker (retried after the delays); False once over the limit or
        closing."""
        while not self._closing.is_set():
            now = time.monotonic()
            recent = [t for t in self.restarts if now - t < RESTART_WINDOW_S]
            if len(recent) >= self.limit:
                log.error(
                    "the worker process is not started again: %d restarts in %g s",
                    len(recent), RESTART_WINDOW_S,
                )  # fmt: skip
                return False
            if self._closing.wait(RESTART_DELAYS_S[min(len(recent), len(RESTART_DELAYS_S) - 1)]):
                return False
            self.restarts = [*recent, time.monotonic()]
            try:
                link, info = self._launch()
            except Exception as exc:
                log.error("the worker process did not start again: %s", exc)
                continue
            old, self.link, self.info = self.link, link, info
            old.close()
            log.warning("the worker process was started again (pid %d)", link.process.pid)
            return True
        return False

    def close(self) -> None:
        """Stop restarting and close the link (the worker stops at a safe point)."""
        self._closing.set()
        self._wake.set()
        self._thread.join()


class WorkerCell:
    """The job desk and the cell face of an app whose cell runs in its worker process."""

    def __init__(self, store: JobStore, library: PlanLibrary, worker: WorkerSupervisor):
        self.store, self.library, self.worker = store, library, worker

    @property
    def link(self) -> WorkerLink:
        """The link to the worker running now (a new one after a restart)."""
        return self.worker.link

    @property
    def info(self) -> CellInfo:
        return self.worker.info

    @property
    def name(self) -> str:
        return self.info.name

    # -- the job desk ----------------------------------------------------------------------

    def compile(
        self, text: str, name: str, fmt: Format | None = None
    ) -> tuple[ResolvedPlan, Program]:
        rp = self.library.load(text, name, fmt)
        # the worker's press forces are the defaults' unless its cell config sets others: the
        # worker checks a fleet job again when it claims it (CellService._compile)
        return rp, compile_plan(
            rp, self.info.board, self.info.stock, self.info.view, support_arm=False
        )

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
        if for_cell is not None and for_cell != self.name:
            raise PlanError.at(
                "query.cell", 0, 0, f"no cell {for_cell!r} here (this service runs {self.name!r})"
            )
        rp, program = self.compile(text, name, fmt)
        records = self.store.create_jobs(
            program=program, source_text=text, source_format=fmt,
            options=with_includes(options, self.library, rp), cell=self.name, plan_name=rp.name,
            for_cell=for_cell, priority=priority, copies=copies,
        )  # fmt: skip
        self.link.queue_changed(records[0].id)
        return records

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

    def recover(self) -> list[str]:
        done: list[str] = self.link.call("recover")
        return done

    def jog(self, dx_mm: float = 0.0, dy_mm: float = 0.0, dyaw_deg: float = 0.0) -> Pose:
        pose: Pose = self.link.call("jog", dx_mm, dy_mm, dyaw_deg)
        return pose

    def plates(self) -> tuple[Pose, Pose]:
        return self.info.board, self.info.stock

    def set_plates(self, poses: dict[str, Pose]) -> None:
        """The worker's cell takes the poses, then the plans compiled here do."""
        self.link.call("set_plates", poses)
        self.worker.info = dataclasses.replace(self.info, **poses)  # type: ignore[arg-type]


def store_location(settings: Settings, default: Path) -> str:
    """The store the worker opens: the app's URL, or its SQLite file."""
    return settings.store or str(default.resolve())
