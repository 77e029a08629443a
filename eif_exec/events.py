"""Typed events on one bus: the executor publishes, the store, the recorder and the API
subscribe.

Every ``Event`` belongs to a job and carries ``seq``, its position in that job's stream
(1, 2, ...; assigned by the bus when published, continued from the store after a restart),
which is what Server-Sent Events use as the event id. ``t_ns`` is ``time.time_ns()``.
Events are pydantic models, so one ``model_dump_json()`` gives the JSON that the store
keeps, the SSE stream sends and the recorder writes; ``EVENT_ADAPTER`` reads them back.

``FrameEvent`` is not part of a job's event stream (no ``seq``; not stored): it carries a
camera frame (JPEG) with what perception measured in it, for the recorder and the live
view.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from eif_exec.program import StepKind
from perception.report import MeasurementReport

log = logging.getLogger(__name__)

JobState = Literal["queued", "running", "paused", "completed", "failed", "cancelled", "interrupted"]
TERMINAL_STATES: frozenset[str] = frozenset({"completed", "failed", "cancelled"})
TRANSITIONS: dict[str, frozenset[str]] = {
    "queued": frozenset({"running", "cancelled"}),
    "running": frozenset({"paused", "completed", "failed", "cancelled", "interrupted"}),
    "paused": frozenset({"running", "cancelled", "interrupted"}),
    "interrupted": frozenset({"running", "cancelled"}),
    "completed": frozenset(),
    "failed": frozenset(),
    "cancelled": frozenset(),
}
"""Legal job state changes: pause and cancel act at a safe point; ``interrupted`` is a job
whose service stopped mid-run (resumable)."""

DefectKind = Literal["loose", "misplaced", "pick_failed", "place_failed"]


def now_ns() -> int:
    return time.time_ns()


class _Event(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    job_id: str
    seq: int = 0
    t_ns: int = Field(default_factory=now_ns)


class Offset(BaseModel):
    """A correction in the robot frame: where the tool had to go relative to where the
    program said (mm, degrees)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    x_mm: float = 0.0
    y_mm: float = 0.0
    yaw_deg: float = 0.0


class JobStateChanged(_Event):
    kind: Literal["job_state"] = "job_state"
    state: JobState
    previous: JobState | None = None
    reason: str | None = None


class StepStarted(_Event):
    kind: Literal["step_started"] = "step_started"
    step_id: str
    index: int
    step_kind: StepKind
    brick: str


class StepFinished(_Event):
    """A step ended. ``cursor`` is the index of the next step to run (the store writes it,
    and ``site_offset`` under ``site`` for a peek, in the same transaction as this event)."""

    kind: Literal["step_finished"] = "step_finished"
    step_id: str
    index: int
    step_kind: StepKind
    brick: str
    ok: bool
    iterations: int = 0
    duration_s: float = 0.0
    offset: Offset | None = None
    site: str | None = None
    site_offset: Offset | None = None
    measured: dict[str, float] = Field(default_factory=dict)
    error: str | None = None
    cursor: int
    timing: dict[str, float] = Field(
        default_factory=dict,
        description="the step's wall time by phase, seconds (executor.timing.PHASES)",
    )


class ServoIteration(_Event):
    """One measure-and-move of a servo loop: the offset seen (tool frame, mm; yaw deg)."""

    kind: Literal["servo"] = "servo"
    step_id: str
    iteration: int
    x_mm: float
    y_mm: float
    yaw_deg: float
    frame_t_ns: int


class DefectFound(_Event):
    """A defect, with what showed it. ``frame_jpeg`` is not in the JSON; the store keeps it
    beside the defect (``/defects/{id}/frame.jpg``)."""

    kind: Literal["defect"] = "defect"
    defect_id: str
    defect_kind: DefectKind
    brick: str
    step_id: str
    values: dict[str, float] = Field(default_factory=dict)
    action: Literal["pause", "repress", "continue", "fail"]
    message: str = ""
    frame_jpeg: bytes | None = Field(default=None, exclude=True, repr=False)


class CalibrationUpdated(_Event):
    """A plate's pose error as the job's peeks measured it so far (``executor.calibration``):
    the correction of its calibrated pose (mm, deg) with standard deviations, after
    ``step_id``'s sample. ``verdict``: the sample was ``accepted``, left out as an
    ``outlier`` (``miss_mm`` from the prediction; the estimate is unchanged), or the
    estimate ``restarted`` (two peeks in a row disagreed with it and agreed with each
    other: the plate moved)."""

    kind: Literal["calibration"] = "calibration"
    plate: Literal["board", "stock"]
    step_id: str
    verdict: Literal["accepted", "outlier", "restarted"]
    miss_mm: float = 0.0
    dx_mm: float
    dy_mm: float
    yaw_deg: float
    sd_x_mm: float
    sd_y_mm: float
    sd_yaw_deg: float
    dz_mm: float | None = None
    sd_z_mm: float | None = None
    peeks: int
    outliers: int = 0
    restarts: int = 0


class DeviceFaulted(_Event):
    kind: Literal["device_error"] = "device_error"
    device: str
    error: str
    message: str
    step_id: str | None = None


class LogLine(_Event):
    kind: Literal["log"] = "log"
    level: Literal["debug", "info", "warning", "error"] = "info"
    message: str


Event = Annotated[
    JobStateChanged
    | StepStarted
    | StepFinished
    | ServoIteration
    | DefectFound
    | CalibrationUpdated
    | DeviceFaulted
    | LogLine,
    Field(discriminator="kind"),
]
EVENT_ADAPTER: TypeAdapter[Event] = TypeAdapter(Event)


class FrameEvent(BaseModel):
    """A camera frame and what was measured in it (``perception.report``; None: nothing
    was measured)."""

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)

    job_id: str
    step_id: str | None
    t_ns: int
    jpeg: bytes = Field(repr=False)
    width: int
    height: int
    measurement: MeasurementReport | None = None


Subscriber = Callable[[Event | FrameEvent], None]


class EventBus:
    """Synchronous fan-out: ``publish`` numbers a job's events and calls every subscriber
    in order, in the publisher's thread. A subscriber that raises is logged and skipped (one
    broken listener must not stop a build); the store, whose failure must stop it, is
    called through ``persist`` first and may raise."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._publish_lock = threading.Lock()
        self._subscribers: list[Subscriber] = []
        self._seq: dict[str, int] = {}
        self.persist: Callable[[Event], None] | None = None

    def subscribe(self, fn: Subscriber) -> Callable[[], None]:
        """Add ``fn``; returns a function that removes it."""
        with self._lock:
            self._subscribers.append(fn)

        def unsubscribe() -> None:
            with self._lock:
                if fn in self._subscribers:
                    self._subscribers.remove(fn)

        return unsubscribe

    def resume_numbering(self, job_id: str, last_seq: int) -> None:
        """Continue ``job_id``'s numbering after ``last_seq`` (a job resumed from the store)."""
        with self._lock:
            self._seq[job_id] = max(self._seq.get(job_id, 0), last_seq)

    def publish(self, event: Event | FrameEvent) -> Event | FrameEvent:
        """Number (a job event), persist, then fan out; returns the numbered event."""
        if not isinstance(event, FrameEvent):
            with self._publish_lock:  # numbered and persisted in one order
                with self._lock:
                    seq = self._seq.get(event.job_id, 0) + 1
                    self._seq[event.job_id] = seq
                event = event.model_copy(update={"seq": seq})
                if self.persist is not None:
                    self.persist(event)
        with self._lock:
            subscribers = list(self._subscribers)
        for fn in subscribers:
            try:
                fn(event)
            except Exception:
                log.exception("event subscriber %r failed", fn)
        return event
