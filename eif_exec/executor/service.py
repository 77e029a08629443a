"""A stored job run on a cell: the store persists, the recorder records, the job runs.

``run_stored_job`` is what ``eif-exec run`` and the service do with a job in the store: it
wires the bus (store first, so nothing is fanned out that is not persisted; then the
recorder and any listener), resumes an interrupted job at its cursor with its offsets,
continues its recording in the same file, and returns the job's record when it stops. The
job's options keep the cell's timing basis (``executor.timing_basis``: its bound's limits).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from pathlib import Path

from drivers.errors import DeviceError
from eif_exec.events import Event, EventBus, FrameEvent, JobStateChanged, LogLine
from eif_exec.executor.cell import Cell
from eif_exec.executor.config import ExecutorConfig
from eif_exec.executor.runner import Job, JobControl
from eif_exec.executor.timing_basis import OPTION, TimingBasis
from eif_exec.program import Program
from eif_exec.recorder import McapRecorder, read_any
from eif_exec.store.base import IllegalTransitionError, JobRecord, JobStore
from perception.camera import CameraConfig

log = logging.getLogger(__name__)

RESUMABLE = ("queued", "interrupted", "paused")


def recording_path(recordings: Path, job_id: str) -> Path:
    return recordings / f"{job_id}.mcap"


def run_stored_job(
    store: JobStore,
    job_id: str,
    cell: Cell,
    *,
    recording: Path | None,
    config: ExecutorConfig | None = None,
    listeners: tuple[Callable[[Event | FrameEvent], None], ...] = (),
    control: JobControl | None = None,
    stop_on_pause: bool = True,
    metadata: dict[str, str | dict[str, object]] | None = None,
    bus: EventBus | None = None,
) -> JobRecord:
    """Run (or resume) ``job_id`` on the connected ``cell``; its record at the end.

    With ``stop_on_pause`` a pause (requested, or a defect's policy) ends the call with
    the job paused (resumable later); otherwise the job waits for ``control.resume()``.
    ``bus``: the cell service's one bus (persisting to ``store``); default: a bus for this
    job alone. ``listeners`` and the recorder are subscribed for this job only.
    """
    record = store.get_job(job_id)
    if record.state not in RESUMABLE:
        raise IllegalTransitionError(
            job_id, record.state, "running", f"only {', '.join(RESUMABLE)} jobs run"
        )
    program = store.job_program(job_id)
    cursor, offsets = store.resume_point(job_id)
    basis = TimingBasis(
        (config or cell.executor).motion, cell.perception.config.peek_height_mm, cell.time_scale
    )
    store.set_option(job_id, OPTION, basis.to_option())  # the bound is this cell's
    if bus is None:
        bus = EventBus()
        bus.persist = store.persist
    bus.resume_numbering(job_id, store.last_seq(job_id))
    recorder = (
        _recorder(recording, program, job_id, metadata, store, cell.perception.config)
        if recording
        else None
    )
    guard = _RecordingGuard(recorder, bus, store, job_id) if recorder is not None else None
    unsubscribe = [bus.subscribe(fn) for fn in ((guard,) if guard else ()) + listeners]
    failed = False
    try:
        if record.state == "paused":  # paused by a run that stopped on it: resume it
            bus.publish(JobStateChanged(job_id=job_id, state="interrupted", previous="paused",
                                        reason="resumed by a new run"))  # fmt: skip
            record = store.get_job(job_id)
        cell.tool.set_led(True, 100)
        job = Job(
            job_id, program, cell, bus, config, start=cursor, offsets=offsets,
            state=record.state, control=control, pause_on_pause_policy=not stop_on_pause,
        )  # fmt: skip
        job.run()
    except DeviceError:
        failed = True
        log.exception("job %s: a device failed outside a step", job_id)
        raise
    except BaseException:
        failed = True
        raise
    finally:
        for fn in unsubscribe:
            fn()
        if guard is not None:
            guard.close(failed)
    return store.get_job(job_id)


class _RecordingGuard:
    """The recorder as a bus subscriber that cannot fail silently: the first write error
    (a full disk) is published as an error ``LogLine``, flagged in the job's options
    (``recording_error``, which the summary reports) and ends the recording; the job goes on
    (its store holds everything). A failing close (no footer) is flagged the same way, and
    never hides an error the run is already raising."""

    def __init__(self, recorder: McapRecorder, bus: EventBus, store: JobStore, job_id: str) -> None:
        self.recorder, self.bus, self.store, self.job_id = recorder, bus, store, job_id
        self.lost: str | None = None

    def __call__(self, event: Event | FrameEvent) -> None:
        if self.lost is not None:
            return
        try:
            self.recorder(event)
        except Exception as exc:
            self._lose(f"{type(exc).__name__}: {exc}", publish=True)

    def _lose(self, why: str, *, publish: bool) -> None:
        self.lost = why
        log.error("job %s: recording %s lost: %s", self.job_id, self.recorder.path, why)
        try:
            self.store.set_option(self.job_id, "recording_error", why)
            if publish:
                self.bus.publish(LogLine(
                    job_id=self.job_id, level="error",
                    message=f"recording {self.recorder.path} lost: {why}; the job goes on",
                ))  # fmt: skip
        except Exception:  # the store may be failing too: the run reports that instead
            log.exception("job %s: could not flag the lost recording", self.job_id)

    def close(self, failing: bool) -> None:
        """Close the file; with ``failing`` (an error is on its way out) a close error is
        only logged, so it cannot mask that error."""
        try:
            self.recorder.close()
        except Exception as exc:
            if self.lost is None:
                self._lose(f"closing: {type(exc).__name__}: {exc}", publish=False)
            if not failing:
                log.error("job %s: recording close failed: %s", self.job_id, exc)


def _recorder(
    path: Path,
    program: Program,
    job_id: str,
    metadata: dict[str, str | dict[str, object]] | None,
    store: JobStore,
    camera: CameraConfig,
) -> McapRecorder:
    """A recorder for the job's file (with ``camera``'s calibration); an interrupted run's
    file is carried over into it.

    The earlier file is moved aside first and removed only once its content is in the new
    one, so a run killed while carrying over loses nothing (the next one starts from the
    moved file again).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    aside = path.with_name(path.name + ".interrupted")
    if not aside.exists() and path.exists() and path.stat().st_size > 0:
        os.replace(path, aside)
    earlier = read_any(aside) if aside.exists() else None
    recorder = McapRecorder(path, program, {**(metadata or {})}, camera=camera, job_id=job_id)
    if earlier is not None:
        recorder.carry_over(earlier)
        # what was written to the store around any bus since (a restarted service marking
        # the job interrupted): into the recording too, so it tells the whole story
        recorded = max((e.seq for e in earlier.events() if e.job_id == job_id), default=0)
        for event in store.events(job_id, after_seq=recorded):
            recorder(event)
        os.remove(aside)
    return recorder
