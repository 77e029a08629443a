"""One cell's job queue and worker: what the HTTP service (``api/``) drives.

``CellService`` owns the store, the connected cell and one worker thread that runs the
queued jobs FIFO, one at a time. Every request (submit, pause, resume, cancel, jog) goes
through its lock, so the queue has one owner. Events reach listeners through
``subscribe`` (the SSE streams, metrics) from the service's one ``EventBus``, which
persists every event (the jobs' and the service's own state changes) before it fans them
out; the latest camera frame with its measurement is kept for the live view.

With a simulated cell, ``stage`` (a callable given by the caller) sets the simulated world
up for each job before it runs (a fresh board, the plan's stock): the stand-in for the
operator who fills the stock.

With ``worker`` (a name) the service is one worker of a fleet sharing the store
(``eif-exec worker``): it holds its cell (``JobStore.lock_cell``: one worker per cell),
takes jobs with ``JobStore.claim`` (for its cell or any, exactly once across workers),
resumes by itself the jobs an earlier worker of its cell left running or interrupted, and
reports its state to the store every ``HEARTBEAT_S`` (``JobStore.cell_seen``: the API's
``/cells``). It wakes on the store's queue notifications where the store has them, and
applies the pause, resume and cancel requests API processes store for its running job
(``JobStore.request_control``) on their notification or, at the latest, at the next beat.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from drivers.errors import DeviceError
from eif_exec.compiler import compile_plan
from eif_exec.core.errors import EifError, PlanError
from eif_exec.core.geometry import Pose, wrap_deg
from eif_exec.events import TRANSITIONS, Event, EventBus, FrameEvent, JobState, JobStateChanged
from eif_exec.executor.cell import Cell
from eif_exec.executor.config import ExecutorConfig, stability_model
from eif_exec.executor.fence import FencedArm, fenced
from eif_exec.executor.motion import target_pose
from eif_exec.executor.outbox import Outbox
from eif_exec.executor.runner import JobControl
from eif_exec.executor.service import recording_path, run_stored_job
from eif_exec.plan.expand import ResolvedPlan, resolve
from eif_exec.program import Program, RobotPose
from eif_exec.sources import Format, PlanLibrary, load_source
from eif_exec.stock_sheet import STOCK_WAIT_REASON
from eif_exec.store.base import (
    CellHeldError,
    IllegalTransitionError,
    JobRecord,
    JobStore,
    NotQueuedError,
)
from eif_exec.store.retry import WORKER_RETRY, retrying, transient
from perception.report import MeasurementReport

log = logging.getLogger(__name__)

Listener = Callable[[Event | FrameEvent], None]
PlanLoader = Callable[[str, str, Format | None], ResolvedPlan]
"""Loads and flattens a plan source: (text, name, format or None to detect) -> plan."""

#: seconds the worker waits before the next job after one stopped on an unexpected error
ERROR_BACKOFF_S = 1.0
INCLUDES_OPTION = "includes"
"""The job option holding the library files its plan includes, by name (stored by the API
that took the job: a worker resolves the includes from them, never from its filesystem)."""
HEARTBEAT_S = 1.0
"""How often a fleet worker tells the store it is alive (and what it does)."""
LEASE_S = 30.0
"""A fleet worker's lease on its cell: renewed every beat, it lasts this long after."""
SELF_STOP_FRACTION = 2 / 3
"""A lease not renewed for this share of ``LEASE_S`` (20 s) stops the arm: 10 s before
anyone else may take the cell."""
RESCUE_EVERY_S = 5.0
"""How often a worker looks for jobs whose cell's lease expired (``rescue_orphans``)."""
RECONNECT_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0, 15.0, 30.0)
"""Waits between attempts to reconnect a lost cell: growing, then every 30 s until it is
back (the queue holds meanwhile: jobs wait for the cell, they do not fail)."""


def default_loader(text: str, name: str, fmt: Format | None = None) -> ResolvedPlan:
    """``load_source`` then ``resolve`` with includes read from the filesystem (the CLI's
    behaviour; the HTTP service passes a loader that never touches the filesystem)."""
    return resolve(load_source(text, name, fmt))


class CellBusyError(EifError):
    """The cell is running a job: the request (a jog) must wait until it is idle."""


@dataclass
class LiveFrame:
    """The latest camera frame seen by the executor (or captured for the live view)."""

    jpeg: bytes
    t_ns: int
    measurement: MeasurementReport | None = None
    job_id: str | None = None


class CellService:
    """The queue and the worker of one cell (see the module docstring)."""

    def __init__(
        self,
        store: JobStore,
        cell: Cell,
        data_dir: Path,
        *,
        executor: ExecutorConfig | None = None,
        stage: Callable[[ResolvedPlan, set[str]], None] | None = None,
        record: bool = True,
        loader: PlanLoader = default_loader,
        worker: str | None = None,
        resume_left: bool = True,
        lease_s: float | None = None,
    ) -> None:
        lease_s = LEASE_S if lease_s is None else lease_s
        self.store, self.cell, self.data_dir = store, cell, data_dir
        self.executor = executor or cell.executor
        self.stage = stage
        self.record = record
        self.loader = loader
        self.worker = worker
        """This worker's name in a fleet (``None``: the one service of its store)."""
        self.resume_left = resume_left
        self.lease_s = lease_s
        """A fleet worker's lease on its cell (renewed every ``HEARTBEAT_S``)."""
        self.self_stop_s = lease_s * SELF_STOP_FRACTION
        """Not renewed for this long: the worker stops its arm (before the lease expires)."""
        self._token = 0
        self._renewed_at = time.monotonic()
        self._lease_lost: str | None = None
        self._fence: FencedArm | None = None
        if worker is not None:
            cell.arm, self._fence = fenced(cell.arm)
        """A fleet worker: resume its cell's interrupted jobs at start (the embedded
        default's worker leaves them to the user: ``POST /jobs/{id}/resume``)."""
        self._release_cell: Callable[[], None] | None = None
        self._stop_listening: Callable[[], None] | None = None
        self._heartbeat: threading.Thread | None = None
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._listeners: list[Listener] = []
        self._controls: dict[str, JobControl] = {}
        self._resume: list[str] = []
        self.running: str | None = None
        self.live: LiveFrame | None = None
        self._stopping = False
        self._thread: threading.Thread | None = None
        self.connection: Literal["connected", "reconnecting"] = (
            "connected" if cell.is_connected else "reconnecting"
        )
        """The cell's connection as the worker last found it (``GET /cell`` shows it)."""
        self.connection_error: str | None = None
        self.reconnect_attempts = 0
        """Failed attempts since the cell was last connected."""
        self._lost = not cell.is_connected
        self._claim_failures = 0
        self._stopped = threading.Event()
        self._ws = retrying(store, WORKER_RETRY, self._stopped)
        """The store as the worker's own calls use it: waited out while unreachable (the
        request methods, the API's, use ``store`` and answer at once)."""
        self.store_problem: str | None = None
        """Why the worker waits for the store (``None``: it does not)."""
        self.outbox = Outbox(store, on_down=self._store_down, on_up=self._store_up,
                             stop=self._stopped)  # fmt: skip
        self.bus = EventBus()
        """The one bus of this cell's jobs: persisted to the store (kept by the outbox
        while the store is unreachable), then fanned out."""
        self.bus.persist = self.outbox.persist
        self.bus.subscribe(self._fan_out)

    # -- lifecycle ---------------------------------------------------------------------------

    def start(self) -> None:
        """Mark jobs a dead process left running as interrupted, and start the worker.

        A fleet worker first holds its cell (``StoreBusyError`` if another worker does),
        marks only its cell's jobs and queues every interrupted job of its cell to resume."""
        if self.worker is None:
            self._ws.mark_interrupted()
        else:
            name = self.cell.name
            self._release_cell = self.store.lock_cell(name)  # refused at once while it lives
            try:
                self._take_lease()
            except BaseException:
                self._release_cell()
                raise
            self._ws.mark_interrupted(f"worker of {name} restarted", cell=name)
            self._ws.take_resumes(name)  # resumed below in any case
            if self.resume_left:
                left = self._ws.list_jobs(["interrupted"], limit=500)
                self._resume = [j.id for j in reversed(left) if j.cell == name]
            self._stop_listening = self.store.listen(lambda _job, _seq: None, self.queue_changed)
        self._thread = threading.Thread(target=self._work, name="cell-worker", daemon=True)
        self._thread.start()
        if self.worker is not None:
            self._heartbeat = threading.Thread(
                target=self._beat, name="cell-heartbeat", daemon=True
            )
            self._heartbeat.start()

    def queue_changed(self, job_id: str) -> None:
        """A job was queued, or a control request stored for one (the store's notification,
        or the embedded API's word over its link): claim, or apply the request."""
        with self._lock:
            self._wake.notify_all()
        self._take_control(job_id)

    def _take_control(self, job_id: str | None) -> None:
        """Apply a control request an API process stored for a job this worker runs."""
        with self._lock:
            if job_id is None or job_id not in self._controls:
                return
        try:
            verb = self.store.take_control(job_id)
            if verb == "pause":
                self.pause(job_id)
            elif verb == "resume":
                self.resume(job_id)
            elif verb == "cancel":
                self.cancel(job_id)
        except EifError as exc:
            log.warning("job %s: control request not applied: %s", job_id, exc)

    def cell_state(self) -> str:
        """What the worker does: ``running`` (a job), ``reconnecting``, ``idle``."""
        if self.running is not None:
            return "running"
        return "reconnecting" if self.connection == "reconnecting" else "idle"

    def _beat(self) -> None:
        """The heartbeat, on the job loop's word: the lease renewed only while the loop
        lives (a loop that died is a dead cell, however well this thread fares). A lease
        that could not be renewed for ``self_stop_s`` (or was found lost) stops the arm
        before it can expire; once the store answers again the lease is taken anew."""
        assert self.worker is not None
        name = self.cell.name
        rescued_at = 0.0
        while True:
            with self._lock:
                stopping = self._stopping
                state, job = ("stopping", None) if stopping else (self.cell_state(), self.running)
            loop = self._thread
            loop_alive = loop is not None and loop.is_alive()
            if not stopping and not loop_alive:
                log.error("cell %s: the job loop is not running: no heartbeat", name)
                return
            if stopping and not loop_alive:
                self._release_lease()
                return
            if self._lease_lost is None:
                self._renew(state, job)
            else:
                self._retake()
            self._take_control(job)  # a request whose notification was missed
            if time.monotonic() - rescued_at >= RESCUE_EVERY_S and self._lease_lost is None:
                rescued_at = time.monotonic()
                try:
                    for job_id in self.store.rescue_orphans():
                        log.warning("job %s: orphaned (its worker's lease expired): "
                                    "marked interrupted", job_id)  # fmt: skip
                except EifError as exc:
                    log.debug("rescue not done: %s", exc)
            with self._lock:
                if self._stopping and not stopping:
                    continue  # the loop is stopping now: renew until it has
                self._wake.wait(HEARTBEAT_S)

    def _renew(self, state: str, job: str | None) -> None:
        assert self.worker is not None
        t0 = time.monotonic()
        try:
            ok = self.store.renew_cell(
                self.cell.name, self.worker, self._token, self.lease_s, state, job
            )
        except EifError as exc:
            unrenewed = t0 - self._renewed_at
            if unrenewed > self.self_stop_s:
                self._lose_lease(f"not renewed for {unrenewed:.1f} s ({exc})")
            else:
                log.warning("cell %s: lease not renewed (%.1f s since): %s",
                            self.cell.name, unrenewed, exc)  # fmt: skip
            return
        if ok:
            self._renewed_at = t0
        else:
            self._lose_lease("it expired or passed to another worker")

    def _lose_lease(self, why: str) -> None:
        """Stop the arm (the controller's stop path) and every motion after it, interrupt
        the running job where it stands, drop the events kept for the store: this worker
        may not drive the cell until it holds the lease again."""
        reason = f"the cell's lease is lost: {why}"
        self._lease_lost = reason
        self.store_problem = reason
        log.error("cell %s: %s; stopping the arm", self.cell.name, reason)
        if self._fence is not None:
            self._fence.lose(reason)
        with self._lock:
            controls = list(self._controls.values())
        for control in controls:
            control.interrupt(reason, still=True)
        self.outbox.discard()

    def _retake(self) -> None:
        """Take the lease again once the store answers and the interrupted job has ended;
        the cell's jobs left running are marked interrupted and queued to resume."""
        assert self.worker is not None
        if self.running is not None:
            return
        name = self.cell.name
        t0 = time.monotonic()
        try:
            token = self.store.acquire_cell(name, self.worker, self.lease_s)
        except EifError as exc:
            log.warning("cell %s: lease not taken again yet: %s", name, exc)
            return
        self._token, self._renewed_at = token, t0
        self.store.set_fence(name, token)
        try:
            self._mark_and_queue_left(f"worker of {name} lost its cell's lease")
        except EifError as exc:
            log.warning("cell %s: its jobs left running not marked yet: %s", name, exc)
        if self._fence is not None:
            self._fence.regain()
        self.outbox.fenced_off.clear()
        self._lease_lost = self.store_problem = None
        log.warning("cell %s: the lease is taken again (token %d)", name, token)
        with self._lock:
            self._wake.notify_all()

    def _mark_and_queue_left(self, reason: str) -> None:
        name = self.cell.name
        self.store.mark_interrupted(reason, cell=name)
        if self.resume_left:
            self.store.take_resumes(name)  # resumed here in any case
            left = self.store.list_jobs(["interrupted"], limit=500)
            with self._lock:
                for j in reversed(left):
                    if j.cell == name and j.id not in self._resume:
                        self._resume.append(j.id)

    def _take_lease(self) -> None:
        """At start: the lease, waiting out one that a dead worker left (it expires within
        ``lease_s``); ``CellHeldError`` if its holder goes on renewing it (it lives)."""
        assert self.worker is not None
        name = self.cell.name
        deadline = time.monotonic() + self.lease_s + 2 * HEARTBEAT_S
        logged = False
        while True:
            t0 = time.monotonic()
            try:
                self._token = self._ws.acquire_cell(
                    name, self.worker, self.lease_s, take_from=self._dead_holder(name)
                )
            except CellHeldError as exc:
                if time.monotonic() > deadline:
                    raise
                if not logged:
                    logged = True
                    log.warning("cell %s: %s; waiting up to %.0f s for it to expire",
                                name, exc, deadline - t0)  # fmt: skip
                if self._stopped.wait(0.5):
                    raise
                continue
            self._renewed_at = t0
            self.store.set_fence(name, self._token)
            return

    def _dead_holder(self, name: str) -> str | None:
        """The worker holding the cell's lease, if it is a process of this host that no
        longer exists (``name@host:pid``, the pid gone): its lease need not be waited out.
        ``None`` when it may live (another host, a live pid, a pid reused: then the lease
        expires by itself)."""
        holder = next((c.worker for c in self._ws.cells() if c.name == name), None)
        if holder is None or holder == self.worker:
            return None
        _, _, where = holder.rpartition("@")
        host, _, pid = where.rpartition(":")
        if host != socket.gethostname() or not pid.isdigit() or int(pid) == os.getpid():
            return None
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            log.warning("cell %s: its lease's holder %s is gone: taken over", name, holder)
            return holder
        except OSError:
            return None
        return None

    def _release_lease(self) -> None:
        try:
            self.store.release_cell(self.cell.name, self._token)
        except EifError as exc:
            log.warning("cell %s: lease not released (it expires by itself): %s",
                        self.cell.name, exc)  # fmt: skip
        self.store.set_fence(None)

    def stop(self, timeout_s: float = 60.0) -> None:
        """Stop the running job at its next safe point, left ``interrupted`` (a later start
        resumes it), and join the worker."""
        with self._lock:
            self._stopping = True
            self._stopped.set()
            if self.running is not None:
                self._controls[self.running].interrupt()
            self._wake.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
        if self._heartbeat is not None:
            self._heartbeat.join(timeout_s)  # its last word: "stopped"
        for undo in (self._stop_listening, self._release_cell):
            if undo is not None:
                undo()
        self._stop_listening = self._release_cell = None

    # -- listeners ---------------------------------------------------------------------------

    def subscribe(self, fn: Listener) -> Callable[[], None]:
        """Call ``fn`` with every event and frame (in the worker's thread; keep it short);
        returns the function that unsubscribes it."""
        with self._lock:
            self._listeners.append(fn)

        def unsubscribe() -> None:
            with self._lock:
                if fn in self._listeners:
                    self._listeners.remove(fn)

        return unsubscribe

    def _set_state(
        self, job_id: str, state: JobState, reason: str, store: JobStore | None = None
    ) -> None:
        """A state change the service makes itself (not a job's step), through the bus."""
        store = store or self.store
        current = store.get_job(job_id).state
        self.bus.resume_numbering(job_id, store.last_seq(job_id))
        self.bus.publish(
            JobStateChanged(job_id=job_id, state=state, previous=current, reason=reason)
        )

    def _fan_out(self, event: Event | FrameEvent) -> None:
        if isinstance(event, FrameEvent):
            self.live = LiveFrame(event.jpeg, event.t_ns, event.measurement, event.job_id)
        with self._lock:
            listeners = list(self._listeners)
        for fn in listeners:
            try:
                fn(event)
            except Exception:
                log.exception("listener %r failed", fn)

    # -- requests ------------------------------------------------------------------------------

    def compile(
        self, text: str, name: str, fmt: Format | None = None
    ) -> tuple[ResolvedPlan, Program]:
        """Load, validate and compile a plan for this cell (``PlanError`` with positions)."""
        rp = self.loader(text, name, fmt)
        return rp, self._compile(rp)

    def _compile(self, rp: ResolvedPlan) -> Program:
        """``rp`` for this cell: its calibration, its camera's view, every press analysed at
        its press force (without a support arm a press that needs a hold below is rejected,
        as ``eif-exec validate`` and ``run`` do; with one it gets the hold)."""
        view = self.cell.perception.config.peek_view()
        return compile_plan(
            rp, self.cell.board, self.cell.stock, view, support_arm=self.cell.support is not None,
            stability=stability_model(self.executor.motion),
        )  # fmt: skip

    def submit(
        self,
        text: str,
        name: str,
        fmt: Format,
        options: dict[str, object] | None = None,
        for_cell: str | None = None,
    ) -> JobRecord:
        """Validate, compile and queue a plan; the queued job (``submit_jobs``, one copy)."""
        return self.submit_jobs(text, name, fmt, options, for_cell)[0]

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
        """Validate, compile and queue ``copies`` jobs of a plan at ``priority``
        (``JobStore.create_jobs``). ``for_cell`` must be this cell's name (or ``None``): a
        ``PlanError`` at ``query.cell`` otherwise."""
        if for_cell is not None and for_cell != self.cell.name:
            raise PlanError.at(
                "query.cell",
                0,
                0,
                f"no cell {for_cell!r} here (this service runs {self.cell.name!r})",
            )
        rp, program = self.compile(text, name, fmt)
        with self._lock:
            records = self.store.create_jobs(
                program=program, source_text=text, source_format=fmt, options=options or {},
                cell=self.cell.name, plan_name=rp.name, for_cell=for_cell, priority=priority,
                copies=copies,
            )  # fmt: skip
            self._wake.notify_all()
        return records

    def pause(self, job_id: str) -> JobRecord:
        """Ask the running job to pause at its next safe point (its record as it is now)."""
        with self._lock:
            record = self.store.get_job(job_id)
            if record.state != "running" or job_id not in self._controls:
                raise IllegalTransitionError(job_id, record.state, "paused")
            self._controls[job_id].pause()
            return record

    def resume(self, job_id: str) -> JobRecord:
        """Resume a paused job (or an interrupted one: it is queued to run first); a running
        job whose pause is still pending keeps running."""
        with self._lock:
            record = self.store.get_job(job_id)
            control = self._controls.get(job_id)
            if record.state == "paused" and control is not None:
                control.resume()
            elif record.state == "running" and control is not None and control.pause_requested:
                control.resume()  # the pause had not reached its safe point yet
            elif record.state in ("interrupted", "paused"):
                if job_id not in self._resume:
                    self._resume.append(job_id)
                self._wake.notify_all()
            else:
                raise IllegalTransitionError(job_id, record.state, "running")
            return record

    def cancel(self, job_id: str) -> JobRecord:
        """Cancel a job: a queued or interrupted one at once, a running or paused one at its
        next safe point."""
        with self._lock:
            record = self.store.get_job(job_id)
            if job_id in self._controls:  # running, paused, or starting (still "queued")
                self._controls[job_id].cancel()
                return record
            if "cancelled" not in TRANSITIONS[record.state]:
                raise IllegalTransitionError(job_id, record.state, "cancelled")
            self._set_state(job_id, "cancelled", "cancelled by request")
            if job_id in self._resume:
                self._resume.remove(job_id)
            return self.store.get_job(job_id)

    def move_in_queue(self, job_id: str, position: int) -> list[JobRecord]:
        """Move a queued job (not the one starting now) to ``position``; the new queue."""
        with self._lock:
            if job_id == self.running:
                raise NotQueuedError(job_id, "running")
            queue = self.store.move_in_queue(job_id, position)
            self._wake.notify_all()
            return queue

    def remove_queued(self, job_id: str) -> None:
        """Delete a queued job that has not started (``NotQueuedError`` otherwise)."""
        with self._lock:
            if job_id == self.running:
                raise NotQueuedError(job_id, "running")
            self.store.remove_queued(job_id)

    def _paused_at_safe_point(self) -> bool:
        """The running job waits, paused, at a safe point: between steps, lifted to its
        travel height, its thread idle until resumed (a resume or cancel takes ``_lock``,
        so it waits for a jog or a capture holding it). Under ``_lock``."""
        job_id = self.running
        control = self._controls.get(job_id) if job_id is not None else None
        if job_id is None or control is None:
            return False
        if not control.pause_requested or control.cancel_requested:
            return False
        if control.interrupt_requested or control.hold_reason is not None:
            return False
        return self.store.get_job(job_id).state == "paused"

    def jog(self, dx_mm: float = 0.0, dy_mm: float = 0.0, dyaw_deg: float = 0.0) -> Pose:
        """Move the arm by a small step (teleoperation) in x, y and yaw at its height, by
        the arm's own linear move (the driver's watched motion, as every job move); allowed
        while idle and while the running job is paused at a safe point (lifted to its
        travel height: a jog stays there, and the next step travels to its target from
        wherever the jog left the arm), ``CellBusyError`` while a job moves."""
        with self._lock:
            if self.running is not None and not self._paused_at_safe_point():
                raise CellBusyError(
                    f"job {self.running} is running: jog refused (pause it first: a paused "
                    "job's arm can be jogged)"
                )
            here = self.cell.arm.tcp_pose()
            pose = here.model_copy(update={
                "x_mm": here.x_mm + dx_mm, "y_mm": here.y_mm + dy_mm,
                "yaw_deg": wrap_deg(here.yaw_deg + dyaw_deg),
            })  # fmt: skip
            self.cell.arm.move_linear(pose)
            return self.cell.arm.tcp_pose()

    def move_to(self, target: RobotPose, height_mm: float) -> Pose:
        """Move over a program target (teleoperation), refused while a job runs."""
        with self._lock:
            if self.running is not None:
                raise CellBusyError(f"job {self.running} is running: move refused")
            self.cell.arm.move_linear(target_pose(target, height_mm))
            return self.cell.arm.tcp_pose()

    def capture(self) -> LiveFrame:
        """A frame for the live view: the executor's latest while a job runs, else a fresh
        capture (measured, so the overlay shows the offset)."""
        with self._lock:
            # paused, the camera is idle and a jog may have moved it: a fresh frame then
            if (
                self.running is not None
                and self.live is not None
                and not self._paused_at_safe_point()
            ):
                return self.live
            import cv2

            frame = self.cell.camera.capture()
            m = self.cell.perception.measure(frame.image, "live", tilt=True)
            ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, 85])
            report = m.report(self.cell.perception.config)
            self.live = LiveFrame(buf.tobytes() if ok else b"", frame.t_ns, report, None)
            return self.live

    # -- the worker ------------------------------------------------------------------------------

    def _next(self) -> tuple[str, bool, JobControl] | None:
        """The next job to run (resumed ones first), already marked running (in the same
        hold of the lock, so a request cannot remove it from the queue as it starts), or
        None when stopping."""
        with self._lock:
            while not self._stopping:
                job_id, resumed = None, False
                if self._lease_lost is not None:
                    self._wake.wait(HEARTBEAT_S)  # no job until the lease is held again
                    continue
                if self.worker is not None:
                    try:
                        for left in self.store.take_resumes(self.cell.name):
                            if left not in self._resume:
                                self._resume.append(left)
                    except EifError as exc:
                        self._waiting_for_store(exc)
                        continue
                if self._resume:
                    job_id, resumed = self._resume.pop(0), True
                else:
                    try:
                        job_id = self._claim()
                    except EifError as exc:  # the loop waits the store out, never dies
                        if not transient(exc, "claim"):
                            log.exception("cell %s: claiming failed", self.cell.name)
                        self._waiting_for_store(exc, claiming=True)
                        continue
                    if self._claim_failures and self.outbox.down_reason is None:
                        log.warning("cell %s: the store answers again", self.cell.name)
                        self.store_problem = None
                    self._claim_failures = 0
                if job_id is not None:
                    control = JobControl()
                    self.running = job_id
                    self._controls[job_id] = control
                    return job_id, resumed, control
                self._wake.wait(1.0)
            return None

    def _claim(self) -> str | None:
        if self.worker is not None:
            claimed = self.store.claim(self.cell.name, self.worker)
            return claimed.id if claimed is not None else None
        queue = self.store.queue()
        return queue[0].id if queue else None

    def _waiting_for_store(self, exc: EifError, *, claiming: bool = False) -> None:
        """Log, and wait the policy's next delay (the lock released meanwhile: requests go
        on, and answer for themselves)."""
        self.store_problem = str(exc)
        delays = WORKER_RETRY.delays()
        delay = next(delays)
        for _ in range(min(self._claim_failures, 30)):
            delay = next(delays)
        self._claim_failures += 1
        if self._claim_failures == 1 or self._claim_failures % 10 == 0:
            log.warning("cell %s: %s failed (%d times): %s; trying again in %.1f s",
                        self.cell.name, "claiming" if claiming else "the store",
                        self._claim_failures, exc, delay)  # fmt: skip
        self._wake.wait(delay)

    def _store_down(self, reason: str) -> None:
        """The outbox keeps events: hold the running job at its next safe point."""
        self.store_problem = reason
        with self._lock:
            controls = list(self._controls.values())
        for control in controls:
            control.hold(reason)

    def _store_up(self) -> None:
        self.store_problem = None
        with self._lock:
            controls = list(self._controls.values())
            self._wake.notify_all()
        for control in controls:
            control.release()

    def _wait_for_cell(self) -> bool:
        """Reconnect a lost cell, with growing waits, until it is back (True) or the service
        stops (False). Each failed attempt is logged and counted in ``reconnect_attempts``."""
        while self._lost:
            with self._lock:
                if self._stopping:
                    return False
            try:
                self.cell.reconnect()
            except DeviceError as exc:
                self.reconnect_attempts += 1
                self.connection, self.connection_error = "reconnecting", str(exc)
                delay = RECONNECT_BACKOFF_S[
                    min(self.reconnect_attempts, len(RECONNECT_BACKOFF_S)) - 1
                ]
                log.warning(
                    "cell %s: reconnect attempt %d failed (%s); next in %g s",
                    self.cell.name,
                    self.reconnect_attempts,
                    exc,
                    delay,
                )
                with self._lock:
                    if not self._stopping:
                        self._wake.wait(delay)
                continue
            log.info("cell %s: connected again after %d failed attempts",
                     self.cell.name, self.reconnect_attempts)  # fmt: skip
            self._lost = False
            self.connection, self.connection_error, self.reconnect_attempts = "connected", None, 0
        return True

    def _work(self) -> None:
        """The job loop: never ends on an error (only when the service stops)."""
        while True:
            try:
                if not self._wait_for_cell() or not self._outbox_written():
                    return
                nxt = self._next()
            except Exception:
                log.exception("cell %s: the job loop's wait failed; going on", self.cell.name)
                with self._lock:
                    if not self._stopping:
                        self._wake.wait(ERROR_BACKOFF_S)
                continue
            if nxt is None:
                return
            job_id, resumed, control = nxt
            if self.outbox.down_reason is not None:
                control.hold(self.outbox.down_reason)
            try:
                self._run(job_id, control, resumed)
            except DeviceError as exc:
                # outside the job's steps (before it started): the job stays where it is
                # (queued, or interrupted for a resume) and waits for the cell
                log.warning("job %s: the cell was lost before it started: %s", job_id, exc)
                self._cell_lost(exc)
                if resumed:
                    with self._lock:
                        self._resume.insert(0, job_id)
            except Exception as exc:
                if self._stopping and transient(exc):
                    log.warning("job %s: left as it is, the store unreachable at stop: %s",
                                job_id, exc)  # fmt: skip
                    continue
                log.exception("job %s stopped on an unexpected error", job_id)
                self._fail(job_id, f"{type(exc).__name__}: {exc}")
                with self._lock:  # a cell that fails every job must not spin the worker
                    if not self._stopping:
                        self._wake.wait(ERROR_BACKOFF_S)
            finally:
                with self._lock:
                    self.running = None
                    self._controls.pop(job_id, None)

    def _outbox_written(self) -> bool:
        """Wait until the events kept while the store was down are written (no new job
        starts before its predecessor's story is stored); False when stopping."""
        while not self.outbox.wait_empty(1.0):
            with self._lock:
                if self._stopping:
                    return False
        return True

    def _cell_lost(self, exc: DeviceError | None) -> None:
        """A device failed: reconnect the whole cell before the next job (a device may still
        say it is connected to a peer that restarted)."""
        self._lost = True
        self.connection = "reconnecting"
        if exc is not None:
            self.connection_error = str(exc)

    def _fail(self, job_id: str, reason: str) -> None:
        """A job the executor left queued or running after an error outside its steps
        failed: record that, or the worker would pick it up again at once."""
        try:
            state = self._ws.get_job(job_id).state
            if state == "queued":
                self._set_state(job_id, "running", "starting", self._ws)
                state = "running"
            if state == "running":
                self._set_state(job_id, "failed", reason, self._ws)
        except EifError:
            log.exception("job %s: could not record its failure", job_id)

    def _run(self, job_id: str, control: JobControl, resumed: bool) -> None:
        store = self._ws
        record = store.get_job(job_id)
        loader = self._loader_of(record)
        if self.worker is not None and not resumed:
            # submitted to the fleet (compiled against the plan's own poses, or another
            # cell's): this cell's calibration decides where the steps go
            source = store.job_source(job_id)
            rp = loader(source.text, record.plan, source.format)
            store.set_program(job_id, self._compile(rp))
        if self.stage is not None:
            # a fresh stage for a new job; for a resumed one (after a restart, the simulated
            # world started over) the stage with the job's finished steps done
            source = store.job_source(job_id)
            done = {s.step_id for s in store.steps(job_id) if s.ok} if resumed else set()
            self.stage(loader(source.text, record.plan, source.format), done)
        if self.executor.confirm_stock:
            # before its first step, until confirmed; and again before an interrupted job goes
            # on (a restart, a lost device or lease: the stock may have been touched meanwhile)
            control.pause(STOCK_WAIT_REASON)
        recording = recording_path(self.data_dir / "recordings", job_id) if self.record else None
        t0 = time.monotonic()
        run_stored_job(
            store, job_id, self.cell, recording=recording, config=self.executor,
            control=control, stop_on_pause=False, bus=self.bus,
        )  # fmt: skip
        self._outbox_written()  # the job's last events, if they were kept
        final = store.get_job(job_id)
        if final.state == "interrupted" and (final.reason or "").startswith("device lost"):
            self._cell_lost(None)
        log.info("job %s %s after %.1f s", job_id, final.state, time.monotonic() - t0)

    def _loader_of(self, record: JobRecord) -> PlanLoader:
        """The loader of a job: from the files it was submitted with, if the API that took
        it stored them (``INCLUDES_OPTION``), else this service's."""
        files = record.options.get(INCLUDES_OPTION)
        return self.loader if files is None else PlanLibrary(dict(files)).load

    def state_of(self, job_id: str) -> JobState:
        return self.store.get_job(job_id).state
