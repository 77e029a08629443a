"""The job store's interface: what the executor, the API and the metrics need to keep.

Written against no particular database: record types are frozen dataclasses of plain
Python values (times are ``time.time_ns()`` integers, JSON columns come back as dicts),
and every failure is a ``StoreError``. ``SqliteStore`` (one file: the embedded default)
and ``PostgresStore`` (a server: several cells and API processes on one queue) implement
it; ``open_store`` picks one by URL.

How job state changes reach the store (one rule, two entry points):

- ``persist(JobStateChanged)`` is the path for every change the executor makes: the
  executor publishes the event on the ``EventBus`` and the bus's ``persist`` hook (this
  store) validates it against ``events.TRANSITIONS`` and applies it to the job row in the
  same transaction that appends the event. An illegal change raises
  ``IllegalTransitionError`` and nothing is written, so the bus does not fan it out.
- ``set_state`` is for changes no executor publishes: cancelling a job that is queued or
  interrupted, from the API, while no executor runs it. It validates the same way,
  appends the same ``JobStateChanged`` event (numbered after ``last_seq``) and returns it,
  so the stream shows every change either way. Never call it for a job an executor is
  running: its bus numbers that job's events and the two numberings would collide.
"""

from __future__ import annotations

import secrets
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, ClassVar, Literal, NamedTuple, Self, get_args

from eif_exec.core.errors import EifError
from eif_exec.events import DefectKind, Event, JobState, JobStateChanged, Offset
from eif_exec.program import Program, StepKind
from eif_exec.sources import FORMATS, Format

ControlVerb = Literal["pause", "resume", "cancel"]
"""What an API process may ask of the worker running a job (``request_control``)."""
SourceFormat = Format
"""A stored plan source's format: the plan languages' one vocabulary (``eif_exec.sources``)."""
SOURCE_FORMATS: tuple[SourceFormat, ...] = FORMATS
JOB_STATES: tuple[JobState, ...] = get_args(JobState)
DEFECT_KINDS: tuple[DefectKind, ...] = get_args(DefectKind)


_CROCKFORD = "0123456789abcdefghjkmnpqrstvwxyz"


def new_job_id() -> str:
    """A 16-character job id that sorts by creation time: 48 bits of Unix milliseconds and
    32 random bits in lower-case Crockford base32 (ULID-like, shorter)."""
    n = ((time.time_ns() // 1_000_000) << 32) | secrets.randbits(32)
    return "".join(_CROCKFORD[(n >> shift) & 31] for shift in range(75, -1, -5))


class StoreError(EifError):
    """The store could not do what was asked; nothing of that call was written."""


class StoreBusyError(StoreError):
    """A write could not start within the store's busy timeout: another writer (a thread
    of this process, or another process) held the write lock all along."""


class StoreUnavailableError(StoreError):
    """The store cannot be reached now (its server is down or restarting, a connection was
    cut): a wait, not a fault; the same call may succeed once the store is back (the
    ``retry`` policy). ``maybe_committed``: the connection was lost while the transaction
    was committing, so it may have been written (retry only what is idempotent)."""

    def __init__(self, message: str, *, maybe_committed: bool = False) -> None:
        super().__init__(message)
        self.maybe_committed = maybe_committed


class CellHeldError(StoreError):
    """Another worker holds the cell's lease (and renews it): this one may not drive it."""


class LeaseLostError(StoreError):
    """A worker's write of a job's progress refused: its lease on the cell has expired or
    passed to another worker (the fencing token no longer matches). Nothing written."""


class NotFoundError(StoreError):
    """No record with that id."""


class JobNotFoundError(NotFoundError):
    def __init__(self, job_id: str) -> None:
        super().__init__(f"no job {job_id!r}")
        self.job_id = job_id


class DefectNotFoundError(NotFoundError):
    def __init__(self, defect_id: str) -> None:
        super().__init__(f"no defect {defect_id!r}")
        self.defect_id = defect_id


class IllegalTransitionError(StoreError):
    """A job state change that ``events.TRANSITIONS`` does not allow (the API's 409)."""

    def __init__(self, job_id: str, current: str, requested: str, detail: str = "") -> None:
        message = f"job {job_id}: cannot go from {current!r} to {requested!r}"
        super().__init__(message + (f" ({detail})" if detail else ""))
        self.job_id, self.current, self.requested = job_id, current, requested


class NotQueuedError(StoreError):
    """A queue operation on a job that is not (or no longer) queued."""

    def __init__(self, job_id: str, state: str) -> None:
        super().__init__(f"job {job_id} is {state}, not queued")
        self.job_id, self.state = job_id, state


class NotFinishedError(StoreError):
    """A deletion (or a re-run) of a job that is not finished (completed, failed or
    cancelled)."""

    def __init__(self, job_id: str, state: str, what: str = "deleted") -> None:
        super().__init__(f"job {job_id} is {state}: only a finished job can be {what}")
        self.job_id, self.state = job_id, state


class SchemaVersionError(StoreError):
    """The database was written by a different (newer) version of eif-exec."""


@dataclass(frozen=True, slots=True)
class JobRecord:
    """One job as the store has it. Times are ns since the epoch (``None``: not yet).

    ``queue_position`` is the 0-based place in the FIFO queue while ``queued``, else
    ``None``. ``cursor`` is the index of the next step to run; ``bricks_done`` counts the
    distinct bricks whose ``place`` step has finished ok (in assembly the brick is on the
    board, in disassembly it is back in stock). ``defects`` counts defects by kind (only
    kinds seen). ``servo_iterations`` sums ``iterations`` over the finished steps.
    ``reason`` is that of the last state change, ``error`` the reason given when the job
    failed. ``updated_ns`` is the time of the last change to this record (servo, log and
    device events do not count). The plan source and the program are fetched apart
    (``job_source``, ``job_program``): they can be megabytes.
    """

    id: str
    state: JobState
    plan: str
    source_format: SourceFormat
    cell: str | None
    options: Mapping[str, Any] = field(hash=False)
    created_ns: int
    updated_ns: int
    started_ns: int | None
    finished_ns: int | None
    queue_position: int | None
    steps_total: int
    bricks_total: int
    bricks_done: int
    cursor: int
    current_step: str | None
    reason: str | None
    error: str | None
    servo_iterations: int
    defects: Mapping[str, int] = field(hash=False)
    for_cell: str | None = None
    """The cell the job was submitted for (``None``: any cell may run it)."""
    worker: str | None = None
    """The worker that claimed the job (``claim``), ``None`` until one did."""
    priority: int = 0
    """Higher runs first; a job joins the queue after those of its priority or higher."""


@dataclass(frozen=True, slots=True)
class CellRecord:
    """A cell as its worker last reported it (``cell_seen``): ``state`` is the worker's
    word (``idle``, ``running``, ``reconnecting``, ``stopped``), ``job_id`` the job it runs."""

    name: str
    worker: str
    state: str
    job_id: str | None
    started_ns: int
    last_seen_ns: int


@dataclass(frozen=True, slots=True)
class PlanSource:
    """The text a job was submitted as, and its format."""

    text: str
    format: SourceFormat


@dataclass(frozen=True, slots=True)
class StepRecord:
    """One finished step (one row per ``StepFinished``: a step run again after a resume or a
    re-press has one record per attempt). ``started_ns`` is that of the matching
    ``StepStarted`` when it was persisted, else ``None``; ``seq`` is the event's."""

    job_id: str
    seq: int
    step_id: str
    index: int
    kind: StepKind
    brick: str
    ok: bool
    iterations: int
    duration_s: float
    offset: Offset | None
    site: str | None
    site_offset: Offset | None
    measured: Mapping[str, float] = field(hash=False)
    error: str | None
    started_ns: int | None
    finished_ns: int


@dataclass(frozen=True, slots=True)
class DefectRecord:
    """One defect; ``plan`` is the job's plan name, ``has_frame`` whether a JPEG is kept."""

    id: str
    job_id: str
    seq: int
    t_ns: int
    kind: DefectKind
    brick: str
    step_id: str
    values: Mapping[str, float] = field(hash=False)
    action: str
    message: str
    plan: str
    has_frame: bool


@dataclass(frozen=True, slots=True)
class AuditRecord:
    """One state change asked of the API: who (the key's name, ``None`` without keys; its
    role), what (method and path), the answer's status, when, and from which address."""

    t_ns: int
    key_name: str | None
    role: str
    method: str
    path: str
    status: int
    client: str | None


DeliveryState = Literal["pending", "delivered", "failed"]


@dataclass(frozen=True, slots=True)
class DeliveryRecord:
    """One notification of one event to one target (a webhook URL, or an Apprise target
    named without its secrets): ``pending`` while it is being tried, then ``delivered`` or
    ``failed`` (every attempt failed); ``status`` is the last HTTP answer, ``error`` the
    last failure's reason."""

    id: str
    target: str
    topic: str
    job_id: str
    seq: int
    state: DeliveryState
    attempts: int
    status: int | None
    error: str | None
    created_ns: int
    updated_ns: int


class FinishedJob(NamedTuple):
    """A finished job, for the retention: its id and when it finished."""

    id: str
    finished_ns: int


class ResumePoint(NamedTuple):
    """Where a job picks up: the next step's index and the site offsets recorded so far."""

    cursor: int
    offsets: dict[str, Offset]


@dataclass(frozen=True, slots=True)
class StoreTotals:
    """Counts over the whole store, for ``/metrics`` (monotonic unless jobs are removed)."""

    jobs: int
    events: int
    steps: int
    defects: int
    servo_iterations: int


class JobStore(ABC):
    """Jobs, their event streams, finished steps, site offsets and defects.

    Safe to share between threads: the executor's thread persists while API threads read.
    Every method either completes or raises ``StoreError`` having written nothing.
    """

    reads_may_block: ClassVar[bool] = True
    """Whether a read can wait (on a server, a lock): an event loop runs such reads in a
    thread. False only where a read is a short query that never waits."""

    # -- jobs and the queue --------------------------------------------------------------

    def create_job(
        self,
        *,
        program: Program,
        source_text: str,
        source_format: SourceFormat,
        options: Mapping[str, Any] | None = None,
        cell: str | None = None,
        plan_name: str | None = None,
        for_cell: str | None = None,
        priority: int = 0,
    ) -> JobRecord:
        """One new job (``create_jobs`` with one copy)."""
        return self.create_jobs(
            program=program, source_text=source_text, source_format=source_format,
            options=options, cell=cell, plan_name=plan_name, for_cell=for_cell,
            priority=priority,
        )[0]  # fmt: skip

    @abstractmethod
    def create_jobs(
        self,
        *,
        program: Program,
        source_text: str,
        source_format: SourceFormat,
        options: Mapping[str, Any] | None = None,
        cell: str | None = None,
        plan_name: str | None = None,
        for_cell: str | None = None,
        priority: int = 0,
        copies: int = 1,
    ) -> list[JobRecord]:
        """``copies`` new ``queued`` jobs of one plan, in one transaction, one after the
        other in the queue after every queued job of ``priority`` or higher (before those
        of lower priority: higher runs first, equal priorities in submission order).
        ``steps_total`` and ``bricks_total`` come from ``program``; ``plan_name`` defaults
        to ``program.plan``; ``options`` must be JSON-serialisable (``StoreError`` if not);
        ``for_cell``: only that cell's worker may claim it (``None``: any). No event is
        appended. ``ValueError`` for fewer than one copy."""

    @abstractmethod
    def get_job(self, job_id: str) -> JobRecord:
        """The job (``JobNotFoundError`` if none)."""

    @abstractmethod
    def job_source(self, job_id: str) -> PlanSource:
        """The plan text the job was submitted as (``JobNotFoundError`` if none)."""

    @abstractmethod
    def job_program(self, job_id: str) -> Program:
        """The compiled program stored with the job (``JobNotFoundError`` if none)."""

    @abstractmethod
    def job_program_text(self, job_id: str) -> str:
        """The stored program's JSON as stored (``program_json``), not parsed: what a
        reader that only passes it on needs, at the cost of the text alone."""

    @abstractmethod
    def set_program(self, job_id: str, program: Program) -> None:
        """Replace the program of a job that has not started (a worker compiles the job's
        source against its own cell's calibration before it runs it): ``NotQueuedError``
        once it has, ``StoreError`` if the step count differs."""

    @abstractmethod
    def list_jobs(
        self, states: Iterable[JobState] | None = None, limit: int = 50, offset: int = 0
    ) -> list[JobRecord]:
        """Jobs newest first (by creation), optionally only those in ``states``."""

    @abstractmethod
    def queue(self) -> list[JobRecord]:
        """The queued jobs in the order they will run: by priority, then submission,
        unless moved (``create_jobs``, ``move_in_queue``)."""

    @abstractmethod
    def move_in_queue(self, job_id: str, position: int) -> list[JobRecord]:
        """Move a queued job to ``position`` (0 = next to run; past the end = last) and
        return the new queue. ``NotQueuedError`` if the job is not queued, ``ValueError``
        for a negative position."""

    @abstractmethod
    def remove_queued(self, job_id: str) -> None:
        """Delete a job that never ran (state ``queued``) with all it holds; the jobs
        behind it move up. ``NotQueuedError`` in any other state (cancel those instead) and
        for a job a worker has claimed (it is starting)."""

    @abstractmethod
    def delete_job(self, job_id: str) -> None:
        """Delete a finished job (completed, failed or cancelled) with its events, steps,
        offsets and defects (``NotFinishedError`` in any other state): the files kept beside
        the store (its recording) are the caller's to remove."""

    @abstractmethod
    def finished_jobs(self, before_ns: int | None = None, limit: int = 1000) -> list[FinishedJob]:
        """Finished jobs, the longest finished first, only those finished before
        ``before_ns`` if given (the retention)."""

    @abstractmethod
    def set_option(self, job_id: str, key: str, value: str | float | bool | None) -> None:
        """Set one key of a job's ``options`` (a flag a run adds, e.g. ``recording_error``);
        ``JobNotFoundError`` for an unknown job."""

    @abstractmethod
    def set_state(
        self,
        job_id: str,
        state: JobState,
        reason: str | None = None,
        only_from: Iterable[JobState] | None = None,
    ) -> JobStateChanged:
        """Change the state of a job no executor is publishing for (see the module
        docstring), appending the ``JobStateChanged`` event, which is returned (already
        stored: fan it out, do not publish it again). ``IllegalTransitionError`` names both
        states when ``events.TRANSITIONS`` forbids the change, or when the job is in none
        of ``only_from`` (checked in the same transaction: a process apart from the
        executor cancels only what no executor has started)."""

    @abstractmethod
    def mark_interrupted(
        self, reason: str = "service stopped", cell: str | None = None
    ) -> list[str]:
        """At start-up: every job left ``running`` or ``paused`` by a process that died
        becomes ``interrupted``, with a ``JobStateChanged`` event appended; with ``cell``
        only that cell's jobs (a worker starting for it: the other cells' jobs are running
        elsewhere). Returns their ids (oldest first). Call it before the executor starts."""

    @abstractmethod
    def claim(self, cell: str, worker: str) -> JobRecord | None:
        """The next queued job for ``cell``, claimed by ``worker`` exactly once however
        many workers claim at the same time: first one claimed for this cell by a worker
        that did not start it (it died), then the first in queue order submitted for this
        cell or for any. Sets the job's ``cell`` and ``worker``; its state stays ``queued``
        (the executor's ``running`` event starts it). ``None`` when there is none."""

    # -- cells -------------------------------------------------------------------------------

    @abstractmethod
    def cell_seen(self, name: str, worker: str, state: str, job_id: str | None) -> None:
        """Record what ``worker`` says of its cell now (a heartbeat); a new worker for the
        cell takes the row over (its ``started_ns`` is then now)."""

    @abstractmethod
    def cells(self) -> list[CellRecord]:
        """Every cell a worker has reported, by name."""

    @abstractmethod
    def request_control(self, job_id: str, verb: ControlVerb) -> None:
        """Ask the worker running ``job_id`` to ``pause``, ``resume`` or ``cancel`` it (the
        latest request replaces an earlier one not yet taken); announced as a queue change
        (``listen``'s ``on_queue``). ``JobNotFoundError`` for an unknown job."""

    @abstractmethod
    def take_control(self, job_id: str) -> ControlVerb | None:
        """The pending control request of ``job_id``, cleared (``None``: none)."""

    @abstractmethod
    def lock_cell(self, name: str) -> Callable[[], None]:
        """Hold the cell ``name`` for this process's worker until the returned function is
        called (or the process ends, however it ends): ``StoreBusyError`` if another worker
        holds it. One worker per cell is what makes a stale claim safe to take over."""

    @abstractmethod
    def acquire_cell(
        self, name: str, worker: str, lease_s: float, take_from: str | None = None
    ) -> int:
        """Take the lease of cell ``name`` for ``worker`` (until ``lease_s`` from now, by the
        database's clock) and return its new fencing token (one more than the last):
        ``CellHeldError`` while another worker's lease has not expired, unless that worker
        is ``take_from`` (one the caller knows to be dead)."""

    @abstractmethod
    def renew_cell(
        self, name: str, worker: str, token: int, lease_s: float, state: str, job_id: str | None
    ) -> bool:
        """The heartbeat of a lease holder: extend it by ``lease_s`` and record ``state`` and
        ``job_id``; False (nothing written) if the lease has expired or is another's."""

    @abstractmethod
    def release_cell(self, name: str, token: int) -> None:
        """End the lease now (a worker stopping): the cell shows ``stopped``."""

    @abstractmethod
    def rescue_orphans(self) -> list[str]:
        """Jobs whose cell's lease has expired: a running or paused one becomes
        ``interrupted`` (with its event; ``cancelled`` if a cancel was asked of its worker),
        a claimed but unstarted one for any cell goes back to the queue unclaimed. The ids
        changed. Anyone may call it (API processes, workers)."""

    @abstractmethod
    def take_resumes(self, cell: str) -> list[str]:
        """The interrupted jobs of ``cell`` with a ``resume`` request, the requests cleared."""

    def set_fence(self, cell: str | None, token: int = 0) -> None:
        """From now on, ``persist`` writes only while ``cell``'s lease has ``token`` and has
        not expired (``LeaseLostError`` otherwise); ``None``: no check (one process)."""
        raise NotImplementedError

    def listen(
        self, on_event: Callable[[str, int], None], on_queue: Callable[[str], None] | None = None
    ) -> Callable[[], None] | None:
        """Call ``on_event(job_id, seq)`` for every event stored from now on by any process
        (and ``on_queue(job_id)`` for every queue change), from a thread of the store's;
        returns the function that stops it. ``None``: this store announces nothing (SQLite:
        one process serves it, whose bus is the channel)."""
        return None

    # -- the event stream ----------------------------------------------------------------

    @abstractmethod
    def persist(self, event: Event) -> None:
        """The ``EventBus.persist`` hook: append ``event`` (numbered: ``seq`` >= 1, unique
        per job) and apply it, in one transaction. ``JobStateChanged`` updates the job's
        state (validated: ``IllegalTransitionError``); ``StepStarted`` its current step;
        ``StepFinished`` the step record, the cursor, ``bricks_done`` and the site offset;
        ``DefectFound`` a defect record and its frame. Raises ``JobNotFoundError`` for an
        unknown job and ``StoreError`` for a duplicate ``seq`` or a record the store
        rejects; when it raises, nothing of the event is stored. Once it returns the event
        survives the process being killed."""

    @abstractmethod
    def events(
        self,
        job_id: str,
        after_seq: int = 0,
        limit: int | None = None,
        kinds: Sequence[str] | None = None,
    ) -> list[Event]:
        """The job's events with ``seq > after_seq`` in ``seq`` order, at most ``limit``,
        only those of ``kinds`` if given (``Event.kind``). Defects come back without
        ``frame_jpeg`` (see ``defect_frame``)."""

    @abstractmethod
    def last_seq(self, job_id: str) -> int:
        """The highest ``seq`` stored for the job, 0 if none (``EventBus.resume_numbering``)."""

    @abstractmethod
    def resume_point(self, job_id: str) -> ResumePoint:
        """The cursor and the site offsets, read together (one consistent snapshot)."""

    @abstractmethod
    def steps(self, job_id: str) -> list[StepRecord]:
        """The job's finished steps in the order they finished."""

    # -- defects -------------------------------------------------------------------------

    @abstractmethod
    def defects(
        self,
        job_id: str | None = None,
        kind: DefectKind | None = None,
        since_ns: int | None = None,
        until_ns: int | None = None,
        plan: str | None = None,
        limit: int = 100,
        offset: int = 0,
    ) -> list[DefectRecord]:
        """Defects newest first, filtered by every argument given (``since_ns`` inclusive,
        ``until_ns`` exclusive, on the defect's ``t_ns``)."""

    @abstractmethod
    def defect(self, defect_id: str) -> DefectRecord:
        """One defect (``DefectNotFoundError`` if none)."""

    @abstractmethod
    def defect_frame(self, defect_id: str) -> bytes | None:
        """The JPEG the defect was seen in, ``None`` if it came without one
        (``DefectNotFoundError`` if there is no such defect)."""

    # -- the audit log and the notification deliveries ------------------------------------

    @abstractmethod
    def add_audit(self, record: AuditRecord) -> None:
        """Append one entry to the audit log."""

    @abstractmethod
    def audit(self, limit: int = 100, offset: int = 0) -> list[AuditRecord]:
        """The audit log, newest first."""

    @abstractmethod
    def add_delivery(self, target: str, topic: str, job_id: str, seq: int) -> str | None:
        """A new ``pending`` delivery of event ``seq`` of ``job_id`` to ``target``; its id,
        or ``None`` if that event was already given to that target (by another API process
        on the same store: that one delivers it)."""

    @abstractmethod
    def update_delivery(
        self,
        delivery_id: str,
        state: DeliveryState,
        attempts: int,
        status: int | None,
        error: str | None,
    ) -> None:
        """Record an attempt's outcome (``NotFoundError`` for an unknown delivery)."""

    @abstractmethod
    def deliveries(
        self, limit: int = 100, offset: int = 0, state: DeliveryState | None = None
    ) -> list[DeliveryRecord]:
        """The deliveries, newest first, only those in ``state`` if given."""

    @abstractmethod
    def prune_logs(self, before_ns: int) -> int:
        """Delete the audit entries and the finished deliveries older than ``before_ns`` (the
        retention); how many rows went."""

    # -- metrics and lifecycle -------------------------------------------------------------

    def ping(self) -> None:
        """Nothing, if the store answers (``StoreUnavailableError`` if it cannot be reached):
        the API's ``/readyz``."""
        self.count_jobs_by_state()

    @abstractmethod
    def count_jobs_by_state(self) -> dict[JobState, int]:
        """Jobs per state, every state present (0 where none)."""

    @abstractmethod
    def totals(self) -> StoreTotals:
        """Counts of jobs, events, finished steps, defects and servo iterations."""

    @abstractmethod
    def close(self) -> None:
        """Release every connection; the store is unusable afterwards. Idempotent."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
