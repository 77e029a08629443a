"""The job store, on both backends (SQLite, and PostgreSQL on a throwaway server): jobs
and the queue, claims, the event stream and what it updates, atomicity, restarts,
SIGKILL, defects, threads; then what is SQLite's own (the file, its schema versions and
migration, the busy timeout). PostgreSQL's own: test_postgres.py."""

from __future__ import annotations

import contextlib
import re
import signal
import sqlite3
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import get_args

import pytest

from eif_exec.compiler import compile_plan
from eif_exec.core.errors import EifError
from eif_exec.core.geometry import Pose
from eif_exec.events import (
    DefectFound,
    DefectKind,
    Event,
    EventBus,
    JobState,
    JobStateChanged,
    LogLine,
    Offset,
    ServoIteration,
    StepFinished,
    StepStarted,
)
from eif_exec.program import Program, StepKind, program_json
from eif_exec.store import (
    CellHeldError,
    DefectNotFoundError,
    IllegalTransitionError,
    JobNotFoundError,
    JobRecord,
    JobStore,
    LeaseLostError,
    NotFinishedError,
    NotFoundError,
    NotQueuedError,
    SchemaVersionError,
    SqliteStore,
    StoreBusyError,
    StoreError,
    open_store,
)
from eif_exec.store.base import AuditRecord, FinishedJob
from eif_exec.store.sqlite import SCHEMA_VERSION, schema_statements

from ...conftest import PLANS, REPO, resolve_text

JPEG = b"\xff\xd8\xff\xe0fake-jpeg\xff\xd9"
TWO_BRICKS = """\
version: 1
name: two
board: {studs: [16, 16]}
bricks:
  - {type: 2x4, at: [6, 5, 1]}
"""
T0 = 1_700_000_000_000_000_000


def tower() -> Program:
    return compile_plan(resolve_text((PLANS / "tower.yaml").read_text(), "tower.yaml"))


def synthetic_events(program: Program, job_id: str, t0: int = T0) -> Iterator[Event]:
    """What an executor would publish running ``program`` (unnumbered; the bus numbers):
    two servo iterations per peek and pick, the peek's site offset, a defect with a frame
    at the third brick's inspect, and a log line per brick."""
    t = iter(range(t0, t0 + 10**9, 1000))
    yield JobStateChanged(job_id=job_id, t_ns=next(t), state="running", previous="queued")
    for s in program.steps:
        yield StepStarted(
            job_id=job_id, t_ns=next(t), step_id=s.id, index=s.index, step_kind=s.kind,
            brick=s.brick,
        )  # fmt: skip
        servo = 2 if s.kind in ("peek", "pick") else 0
        for k in range(servo):
            yield ServoIteration(
                job_id=job_id, t_ns=next(t), step_id=s.id, iteration=k, x_mm=0.1 * k,
                y_mm=-0.05 * k, yaw_deg=0.2, frame_t_ns=next(t),
            )  # fmt: skip
        if s.kind == "inspect" and s.index == 11:
            yield DefectFound(
                job_id=job_id, t_ns=next(t), defect_id=f"{job_id}-d{s.index}",
                defect_kind="loose", brick=s.brick, step_id=s.id, values={"tilt_deg": 3.5},
                action="continue", message="tilted", frame_jpeg=JPEG,
            )  # fmt: skip
        peek = s.kind == "peek"
        yield StepFinished(
            job_id=job_id, t_ns=next(t), step_id=s.id, index=s.index, step_kind=s.kind,
            brick=s.brick, ok=True, iterations=servo, duration_s=0.5 + 0.01 * s.index,
            offset=Offset(x_mm=0.2, y_mm=-0.1) if servo else None,
            site=s.site if peek else None,
            site_offset=Offset(x_mm=0.01 * s.index, y_mm=-0.3, yaw_deg=0.5) if peek else None,
            measured={"tilt_deg": 0.4} if s.kind == "inspect" else {}, cursor=s.index + 1,
        )  # fmt: skip
        if s.kind == "inspect":
            yield LogLine(job_id=job_id, t_ns=next(t), message=f"{s.brick} done")
    yield JobStateChanged(job_id=job_id, t_ns=next(t), state="completed", previous="running")


@pytest.fixture
def program() -> Program:
    return tower()


@pytest.fixture(params=["sqlite", "postgresql"])
def location(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """Where a store is: an SQLite file, or a new database on the session's PostgreSQL."""
    if request.param == "sqlite":
        return str(tmp_path / "data" / "eif.sqlite")
    url: str = request.getfixturevalue("pg_url")
    return url


@pytest.fixture
def store(location: str) -> Iterator[JobStore]:
    with open_store(location) as s:
        yield s


def new_job(store: JobStore, program: Program, **kw: object) -> JobRecord:
    args: dict[str, object] = {
        "source_text": (PLANS / "tower.yaml").read_text(),
        "source_format": "yaml",
        "options": {"calibration_error_mm": 1.5, "seed": 3},
        "cell": "sim",
    }
    return store.create_job(program=program, **{**args, **kw})  # type: ignore[arg-type]


def events_before(program: Program, step_id: str) -> int:
    """How many events the synthetic stream has before ``step_id`` starts."""
    for k, event in enumerate(synthetic_events(program, "j")):
        if isinstance(event, StepStarted) and event.step_id == step_id:
            return k
    raise AssertionError(step_id)


def bus_for(store: JobStore) -> EventBus:
    bus = EventBus()
    bus.persist = store.persist
    return bus


def run(
    store: JobStore, program: Program, job_id: str, stop_after: int | None = None
) -> list[Event]:
    """Publish the synthetic stream through a bus persisting into ``store``."""
    bus, published = bus_for(store), []
    bus.resume_numbering(job_id, store.last_seq(job_id))
    for k, event in enumerate(synthetic_events(program, job_id)):
        if stop_after is not None and k >= stop_after:
            break
        published.append(bus.publish(event))
    return published  # type: ignore[return-value]


def dumps(events: list[Event]) -> list[str]:
    return [e.model_dump_json() for e in events]


# -- jobs and the queue ----------------------------------------------------------------------


def test_create_job_records_the_plan_program_and_options(store: JobStore, program: Program) -> None:
    job = new_job(store, program)
    if isinstance(store, SqliteStore):
        assert store.path.parent.is_dir()
    assert len(job.id) == 16
    assert (job.state, job.plan, job.cell, job.source_format) == ("queued", "tower", "sim", "yaml")
    assert job.options == {"calibration_error_mm": 1.5, "seed": 3}
    assert (job.steps_total, job.bricks_total, job.bricks_done, job.cursor) == (24, 6, 0, 0)
    assert job.queue_position == 0
    assert job.started_ns is None
    assert job.finished_ns is None
    assert job.created_ns == job.updated_ns
    assert store.get_job(job.id) == job
    assert store.job_source(job.id).text == (PLANS / "tower.yaml").read_text()
    assert program_json(store.job_program(job.id)) == program_json(program)
    assert store.last_seq(job.id) == 0
    assert store.events(job.id) == []
    with pytest.raises(JobNotFoundError, match="nope"):
        store.get_job("nope")
    with pytest.raises(StoreError, match="not JSON"):
        new_job(store, program, options={"x": object()})


def test_job_lifecycle_through_events(store: JobStore, program: Program) -> None:
    job = new_job(store, program)
    bus = bus_for(store)

    def change(state: JobState, previous: JobState) -> None:
        bus.publish(JobStateChanged(job_id=job.id, state=state, previous=previous))

    change("running", "queued")
    running = store.get_job(job.id)
    assert running.state == "running"
    assert running.queue_position is None
    assert running.started_ns is not None
    assert running.finished_ns is None
    change("paused", "running")
    change("running", "paused")
    assert store.get_job(job.id).started_ns == running.started_ns  # the first start stays
    bus.publish(JobStateChanged(job_id=job.id, state="failed", reason="arm fault"))
    failed = store.get_job(job.id)
    assert (failed.state, failed.error, failed.reason) == ("failed", "arm fault", "arm fault")
    assert failed.finished_ns is not None
    assert [e.state for e in store.events(job.id) if isinstance(e, JobStateChanged)] == [
        "running", "paused", "running", "failed",
    ]  # fmt: skip


def test_illegal_transitions_name_both_states_and_write_nothing(
    store: JobStore, program: Program
) -> None:
    job = new_job(store, program)
    with pytest.raises(IllegalTransitionError, match=r"'queued' to 'completed'") as info:
        store.set_state(job.id, "completed")
    assert isinstance(info.value, EifError)
    assert (info.value.current, info.value.requested) == ("queued", "completed")
    with pytest.raises(IllegalTransitionError, match="'queued' to 'paused'"):
        store.persist(JobStateChanged(job_id=job.id, seq=1, state="paused"))
    with pytest.raises(IllegalTransitionError, match="the event says it was 'paused'"):
        store.persist(JobStateChanged(job_id=job.id, seq=1, state="running", previous="paused"))
    assert store.last_seq(job.id) == 0
    assert store.get_job(job.id) == job
    store.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
    store.persist(JobStateChanged(job_id=job.id, seq=2, state="completed"))
    with pytest.raises(IllegalTransitionError, match="'completed' to 'running'"):
        store.set_state(job.id, "running")
    with pytest.raises(JobNotFoundError):
        store.set_state("nope", "running")


def test_set_state_appends_the_event_and_leaves_the_queue(
    store: JobStore, program: Program
) -> None:
    a, b, c = (new_job(store, program) for _ in range(3))
    event = store.set_state(a.id, "cancelled", reason="user")
    assert (event.seq, event.state, event.previous, event.reason) == (
        1,
        "cancelled",
        "queued",
        "user",
    )
    assert dumps(store.events(a.id)) == dumps([event])
    cancelled = store.get_job(a.id)
    assert cancelled.state == "cancelled"
    assert cancelled.finished_ns is not None
    assert cancelled.queue_position is None
    assert [(j.id, j.queue_position) for j in store.queue()] == [(b.id, 0), (c.id, 1)]


def test_queue_is_fifo_and_jobs_can_be_moved_and_removed(store: JobStore, program: Program) -> None:
    ids = [new_job(store, program).id for _ in range(4)]
    assert [j.id for j in store.queue()] == ids
    assert [j.queue_position for j in store.queue()] == [0, 1, 2, 3]
    moved = store.move_in_queue(ids[3], 0)
    assert [j.id for j in moved] == [ids[3], ids[0], ids[1], ids[2]]
    assert [j.queue_position for j in moved] == [0, 1, 2, 3]
    assert [j.id for j in store.move_in_queue(ids[3], 99)] == ids  # past the end: last
    assert [j.id for j in store.move_in_queue(ids[0], 2)] == [ids[1], ids[2], ids[0], ids[3]]
    with pytest.raises(ValueError, match=">= 0"):
        store.move_in_queue(ids[0], -1)

    store.remove_queued(ids[2])
    with pytest.raises(JobNotFoundError):
        store.get_job(ids[2])
    assert [(j.id, j.queue_position) for j in store.queue()] == [
        (ids[1], 0), (ids[0], 1), (ids[3], 2),
    ]  # fmt: skip

    store.persist(JobStateChanged(job_id=ids[1], seq=1, state="running"))  # the head starts
    assert [(j.id, j.queue_position) for j in store.queue()] == [(ids[0], 0), (ids[3], 1)]
    with pytest.raises(NotQueuedError, match=f"job {ids[1]} is running, not queued"):
        store.remove_queued(ids[1])
    with pytest.raises(NotQueuedError):
        store.move_in_queue(ids[1], 0)
    with pytest.raises(JobNotFoundError):
        store.remove_queued("nope")
    new = new_job(store, program)
    assert new.queue_position == 2


def test_claims_take_the_cells_jobs_and_any_cells_in_queue_order_once(
    store: JobStore, program: Program
) -> None:
    a = new_job(store, program, for_cell="left")
    b = new_job(store, program)  # any cell
    c = new_job(store, program, for_cell="right")
    d = new_job(store, program, for_cell="left")
    assert (a.for_cell, b.for_cell, a.worker) == ("left", None, None)

    first = store.claim("right", "w-right")
    assert first is not None
    assert (first.id, first.cell, first.worker, first.state) == (b.id, "right", "w-right", "queued")
    claimed = store.claim("right", "w-right")
    assert claimed is not None
    assert claimed.id == b.id
    store.persist(JobStateChanged(job_id=b.id, seq=1, state="running"))  # the executor starts
    again = store.claim("right", "w-right")
    assert again is not None
    assert again.id == c.id
    store.persist(JobStateChanged(job_id=c.id, seq=1, state="running"))
    assert store.claim("right", "w-right") is None  # left's jobs are not for it

    left = store.claim("left", "w-left")
    assert left is not None
    assert left.id == a.id
    with pytest.raises(NotQueuedError, match="starting on w-left"):
        store.remove_queued(a.id)  # claimed: it is starting
    with pytest.raises(NotQueuedError, match="starting on w-left"):
        store.move_in_queue(a.id, 1)
    store.move_in_queue(d.id, 0)  # the unclaimed ones still move
    # the worker died before starting it: the next worker of that cell takes it over
    restarted = store.claim("left", "w-left-2")
    assert restarted is not None
    assert (restarted.id, restarted.worker) == (a.id, "w-left-2")
    assert store.get_job(b.id).cell == "right"


def test_priority_places_a_job_after_its_equals_and_before_lower_ones(
    store: JobStore, program: Program
) -> None:
    a = new_job(store, program)  # priority 0
    b = new_job(store, program, priority=5)
    c = new_job(store, program, priority=1)
    d = new_job(store, program, priority=5)
    e = new_job(store, program, priority=-2)
    assert (a.priority, b.priority, e.priority) == (0, 5, -2)
    order = [b.id, d.id, c.id, a.id, e.id]  # higher first, equal in submission order
    assert [(j.id, j.queue_position) for j in store.queue()] == [
        (i, k) for k, i in enumerate(order)
    ]
    # a job moved by hand stays where it was put; a later submission goes after its equals
    store.move_in_queue(e.id, 0)
    f = new_job(store, program, priority=1)
    assert [j.id for j in store.queue()] == [e.id, b.id, d.id, c.id, f.id, a.id]
    # claims (the fleet's, FOR UPDATE SKIP LOCKED on PostgreSQL) follow that order
    claimed = []
    while (job := store.claim("sim", "w")) is not None:
        claimed.append(job.id)
        store.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
    assert claimed == [e.id, b.id, d.id, c.id, f.id, a.id]


def test_copies_are_queued_together_in_one_transaction(store: JobStore, program: Program) -> None:
    first = new_job(store, program)
    copies = store.create_jobs(
        program=program, source_text="x", source_format="yaml", copies=3, priority=2
    )
    last = new_job(store, program, priority=2)
    assert len({j.id for j in copies}) == 3
    assert [j.id for j in store.queue()] == [*(j.id for j in copies), last.id, first.id]
    assert [j.id for j in store.list_jobs()][:4] == [last.id, *(j.id for j in reversed(copies))]
    with pytest.raises(ValueError, match="copies must be >= 1"):
        store.create_jobs(program=program, source_text="x", source_format="yaml", copies=0)
    assert store.count_jobs_by_state()["queued"] == 5


def test_a_finished_job_is_deleted_with_all_it_holds(store: JobStore, program: Program) -> None:
    done, other, queued = new_job(store, program), new_job(store, program), new_job(store, program)
    run(store, program, done.id)  # completed, with steps, offsets and a defect
    assert store.get_job(done.id).state == "completed"
    assert store.defects(job_id=done.id)
    with pytest.raises(NotFinishedError, match=f"job {queued.id} is queued: only a finished"):
        store.delete_job(queued.id)
    store.persist(JobStateChanged(job_id=other.id, seq=1, state="running"))
    with pytest.raises(NotFinishedError, match="is running"):
        store.delete_job(other.id)
    assert store.finished_jobs() == [FinishedJob(done.id, store.get_job(done.id).finished_ns or 0)]
    assert store.finished_jobs(before_ns=store.get_job(done.id).finished_ns) == []
    store.delete_job(done.id)
    with pytest.raises(JobNotFoundError):
        store.get_job(done.id)
    with pytest.raises(JobNotFoundError):
        store.delete_job(done.id)
    assert store.defects(job_id=done.id) == []
    assert store.finished_jobs() == []
    assert store.get_job(other.id).state == "running"
    assert [j.id for j in store.queue()] == [queued.id]


def test_the_audit_log_and_the_deliveries(store: JobStore, program: Program) -> None:
    t = time.time_ns()
    for k in range(3):
        store.add_audit(AuditRecord(t + k, f"key{k}", "operator", "POST", f"/p/{k}", 201, "h"))
    store.add_audit(AuditRecord(t + 5, None, "admin", "DELETE", "/q", 204, None))
    log = store.audit()
    assert [(a.key_name, a.path) for a in log] == [
        (None, "/q"),
        ("key2", "/p/2"),
        ("key1", "/p/1"),
        ("key0", "/p/0"),
    ]
    assert store.audit(limit=1, offset=1)[0].key_name == "key2"

    job = new_job(store, program)
    first = store.add_delivery("http://a/hook", "job_state", job.id, 1)
    assert first is not None
    assert store.add_delivery("http://a/hook", "job_state", job.id, 1) is None  # once
    second = store.add_delivery("http://b/hook", "job_state", job.id, 1)
    assert second is not None
    store.update_delivery(first, "failed", 3, 500, "500 Internal Server Error")
    store.update_delivery(second, "delivered", 1, 200, None)
    got = {d.id: d for d in store.deliveries()}
    assert (got[first].state, got[first].attempts, got[first].status) == ("failed", 3, 500)
    assert (got[second].target, got[second].topic, got[second].seq) == (
        "http://b/hook",
        "job_state",
        1,
    )
    assert [d.id for d in store.deliveries(state="delivered")] == [second]
    with pytest.raises(NotFoundError):
        store.update_delivery("nope", "delivered", 1, 200, None)
    pending = store.add_delivery("http://a/hook", "defect", job.id, 2)
    assert store.prune_logs(time.time_ns() + 10**9) == 4 + 2  # the pending one stays
    assert store.audit() == []
    assert [d.id for d in store.deliveries()] == [pending]


def test_concurrent_claims_never_share_a_job(store: JobStore, program: Program) -> None:
    ids = {new_job(store, program).id for _ in range(12)}
    got: list[tuple[str, str]] = []
    failures: list[BaseException] = []
    lock = threading.Lock()

    def worker(name: str) -> None:
        try:
            while (job := store.claim(name, name)) is not None:
                store.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
                with lock:
                    got.append((job.id, name))
        except BaseException as e:
            failures.append(e)

    threads = [threading.Thread(target=worker, args=(f"cell-{k}",)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures
    assert sorted(j for j, _ in got) == sorted(ids)  # every job once
    assert {store.get_job(j).cell for j, _ in got} <= {f"cell-{k}" for k in range(4)}
    assert all(store.get_job(j).cell == name for j, name in got)


def test_mark_interrupted_for_one_cell_leaves_the_others(store: JobStore, program: Program) -> None:
    mine, theirs = new_job(store, program), new_job(store, program)
    for job, cell in ((mine, "left"), (theirs, "right")):
        claimed = store.claim(cell, cell)
        assert claimed is not None
        assert claimed.id == job.id
        store.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
    assert store.mark_interrupted("worker restarted", cell="left") == [mine.id]
    assert store.get_job(mine.id).state == "interrupted"
    assert store.get_job(theirs.id).state == "running"


def test_cells_report_their_worker_state_and_job(store: JobStore, program: Program) -> None:
    assert store.cells() == []
    job = new_job(store, program)
    store.cell_seen("left", "w1", "idle", None)
    first = store.cells()[0]
    store.cell_seen("left", "w1", "running", job.id)
    store.cell_seen("right", "w2", "idle", None)
    left, right = store.cells()
    assert (left.name, left.worker, left.state, left.job_id) == ("left", "w1", "running", job.id)
    assert left.started_ns == first.started_ns  # the same worker
    assert left.last_seen_ns >= first.last_seen_ns
    assert (right.name, right.state, right.job_id) == ("right", "idle", None)
    store.cell_seen("left", "w3", "idle", None)  # a new worker for the cell
    assert store.cells()[0].worker == "w3"
    assert store.cells()[0].started_ns >= left.last_seen_ns


def test_one_worker_holds_a_cell(location: str) -> None:
    with open_store(location) as a, open_store(location) as b:
        release = a.lock_cell("left")
        with pytest.raises(StoreBusyError, match="cell 'left' has a worker already"):
            b.lock_cell("left")
        b.lock_cell("right")()  # another cell is free
        release()
        b.lock_cell("left")()  # free again once released


def test_a_cell_lease_is_one_workers_and_fences_its_writes(location: str, program: Program) -> None:
    """The lease: refused to a second worker while live, taken over once expired (a new
    token); the old holder's renewals and job writes are refused from then on."""
    with open_store(location) as a, open_store(location) as b:
        token = a.acquire_cell("left", "w1", lease_s=0.5)
        with pytest.raises(CellHeldError, match="cell 'left' has a worker already"):
            b.acquire_cell("left", "w2", lease_s=0.5)
        assert a.renew_cell("left", "w1", token, 0.5, "idle", None)
        with pytest.raises(CellHeldError):  # taking over needs the holder's name
            b.acquire_cell("left", "w2", lease_s=0.5, take_from="w9")
        job = new_job(a, program)
        assert a.claim("left", "w1") is not None
        a.set_fence("left", token)
        a.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
        assert b.rescue_orphans() == []  # the lease is live
        deadline = time.monotonic() + 30
        while True:  # the holder stops renewing: the lease expires
            try:
                taken = b.acquire_cell("left", "w2", lease_s=30)
                break
            except CellHeldError:
                assert time.monotonic() < deadline, "the lease never expired"
                time.sleep(0.05)
        assert taken == token + 1
        dead = b.acquire_cell("left", "w3", lease_s=30, take_from="w2")  # w2 known dead
        assert dead == token + 2
        taken = b.acquire_cell("left", "w2", lease_s=30, take_from="w3")
        assert taken == token + 3
        assert not a.renew_cell("left", "w1", token, 0.5, "idle", None)
        assert not b.renew_cell("left", "w3", dead, 30, "idle", None)  # passed on again
        with pytest.raises(LeaseLostError, match="passed to another worker"):
            a.persist(LogLine(job_id=job.id, seq=2, message="too late"))
        assert a.last_seq(job.id) == 1
        assert b.get_job(job.id).state == "running"  # its cell's lease is w2's now, live
        a.set_fence(None)


def test_orphaned_jobs_are_rescued_once_their_cells_lease_expires(
    location: str, program: Program
) -> None:
    with open_store(location) as worker, open_store(location) as api:
        worker.acquire_cell("left", "w1", lease_s=0.3)
        running, claimed, waiting = (new_job(worker, program) for _ in range(3))
        worker.claim("left", "w1")
        worker.persist(JobStateChanged(job_id=running.id, seq=1, state="running"))
        worker.claim("left", "w1")
        assert worker.get_job(claimed.id).worker == "w1"
        deadline = time.monotonic() + 30
        while not (rescued := api.rescue_orphans()):
            assert time.monotonic() < deadline, "never rescued"
            time.sleep(0.05)
        assert rescued == [running.id]
        job = api.get_job(running.id)
        assert job.state == "interrupted"
        assert "lease of w1 on cell left expired" in (job.reason or "")
        assert api.get_job(claimed.id).worker is None  # back to the queue, for any cell
        assert api.rescue_orphans() == []  # once
        api.request_control(running.id, "resume")
        assert api.take_resumes("right") == []
        assert api.take_resumes("left") == [running.id]
        assert api.take_resumes("left") == []
        assert waiting.id in {j.id for j in api.queue()}


def test_a_job_not_started_takes_a_program_compiled_for_its_cell(
    store: JobStore, program: Program
) -> None:
    job = new_job(store, program)
    shifted = compile_plan(
        resolve_text((PLANS / "tower.yaml").read_text(), "tower.yaml"), Pose(x_mm=100.0)
    )
    store.set_program(job.id, shifted)
    assert store.job_program(job.id) == shifted != program
    with pytest.raises(StoreError, match="steps"):
        store.set_program(job.id, compile_plan(resolve_text(TWO_BRICKS)))
    store.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
    with pytest.raises(NotQueuedError):
        store.set_program(job.id, program)
    with pytest.raises(JobNotFoundError):
        store.set_program("nope", program)


def test_control_requests_are_taken_once_the_latest_winning(
    store: JobStore, program: Program
) -> None:
    job = new_job(store, program)
    assert store.take_control(job.id) is None
    store.request_control(job.id, "pause")
    store.request_control(job.id, "cancel")
    assert store.take_control(job.id) == "cancel"
    assert store.take_control(job.id) is None
    with pytest.raises(JobNotFoundError):
        store.request_control("nope", "pause")


def test_list_jobs_newest_first_by_state(store: JobStore, program: Program) -> None:
    ids = [new_job(store, program).id for _ in range(5)]
    store.set_state(ids[1], "cancelled")
    assert [j.id for j in store.list_jobs()] == ids[::-1]
    assert [j.id for j in store.list_jobs(limit=2, offset=1)] == [ids[3], ids[2]]
    assert [j.id for j in store.list_jobs(states=["cancelled"])] == [ids[1]]
    assert len(store.list_jobs(states=["queued", "cancelled"])) == 5
    assert store.list_jobs(states=[]) == []
    counts = store.count_jobs_by_state()
    assert counts["queued"] == 4
    assert counts["cancelled"] == 1
    assert counts["running"] == 0
    assert set(counts) == {
        "queued", "running", "paused", "completed", "failed", "cancelled", "interrupted",
    }  # fmt: skip


# -- the event stream ------------------------------------------------------------------------


def test_a_run_reads_back_identical_and_updates_the_job(store: JobStore, program: Program) -> None:
    job = new_job(store, program)
    published = run(store, program, job.id)
    assert [e.seq for e in published] == list(range(1, len(published) + 1))
    stored = store.events(job.id)
    assert dumps(stored) == dumps(published)
    assert [type(e) for e in stored] == [type(e) for e in published]
    assert store.last_seq(job.id) == len(published)

    pages, after = [], 0
    while page := store.events(job.id, after_seq=after, limit=7):
        assert len(page) <= 7
        pages.extend(page)
        after = page[-1].seq
    assert dumps(pages) == dumps(published)
    assert dumps(store.events(job.id, after_seq=len(published) - 2)) == dumps(published[-2:])

    done = store.get_job(job.id)
    assert (done.state, done.cursor, done.bricks_done, done.current_step) == (
        "completed", 24, 6, None,
    )  # fmt: skip
    assert done.servo_iterations == 2 * 12
    assert done.defects == {"loose": 1}
    steps = store.steps(job.id)
    assert [s.step_id for s in steps] == [s.id for s in program.steps]
    first = steps[0]
    assert (first.kind, first.ok, first.iterations, first.site) == ("peek", True, 2, "1:6,5:0")
    assert first.site_offset == Offset(x_mm=0.0, y_mm=-0.3, yaw_deg=0.5)
    assert first.started_ns is not None
    assert first.started_ns < first.finished_ns
    assert steps[3].measured == {"tilt_deg": 0.4}
    assert steps[3].offset is None

    cursor, offsets = store.resume_point(job.id)
    assert cursor == 24
    peeks = [s for s in program.steps if s.kind == "peek"]
    assert offsets == {s.site: Offset(x_mm=0.01 * s.index, y_mm=-0.3, yaw_deg=0.5) for s in peeks}

    totals = store.totals()
    assert (totals.jobs, totals.events, totals.steps, totals.defects) == (
        1, len(published), 24, 1,
    )  # fmt: skip
    assert totals.servo_iterations == 24


def test_current_step_and_bricks_done_as_steps_finish(store: JobStore, program: Program) -> None:
    job = new_job(store, program)
    published = run(store, program, job.id, stop_after=events_before(program, "b1/place") + 1)
    assert isinstance(published[-1], StepStarted)
    midway = store.get_job(job.id)
    assert (midway.current_step, midway.cursor, midway.bricks_done) == ("b1/place", 2, 0)
    place = next(s for s in program.steps if s.id == "b1/place")
    finished = StepFinished(
        job_id=job.id, seq=len(published) + 1, step_id=place.id, index=place.index,
        step_kind="place", brick=place.brick, ok=True, cursor=3,
    )  # fmt: skip
    store.persist(finished)
    after = store.get_job(job.id)
    assert (after.current_step, after.cursor, after.bricks_done) == (None, 3, 1)
    # the same brick placed again (a retry after a resume) still counts once
    store.persist(finished.model_copy(update={"seq": finished.seq + 1}))
    assert store.get_job(job.id).bricks_done == 1
    assert [s.seq for s in store.steps(job.id)][-2:] == [finished.seq, finished.seq + 1]
    # a failed place does not count
    store.persist(finished.model_copy(update={"seq": finished.seq + 2, "brick": "b2", "ok": False}))
    assert store.get_job(job.id).bricks_done == 1


def test_step_finished_is_one_transaction(store: JobStore, program: Program) -> None:
    job = new_job(store, program)
    published = run(store, program, job.id, stop_after=events_before(program, "b2/peek"))
    before, steps_before = store.get_job(job.id), store.steps(job.id)
    _, offsets_before = store.resume_point(job.id)
    step = program.steps[before.cursor]
    assert step.kind == "peek"
    bad = StepFinished(
        job_id=job.id, seq=len(published) + 1, step_id=step.id, index=step.index,
        step_kind=step.kind, brick=step.brick, ok=True, iterations=-1,  # CHECK rejects
        site=step.site, site_offset=Offset(x_mm=9.0), cursor=step.index + 1,
    )  # fmt: skip
    with pytest.raises(StoreError, match=r"(?i)check constraint"):
        store.persist(bad)
    # the job row and the event were written before the step insert failed: rolled back
    assert store.get_job(job.id) == before
    assert store.last_seq(job.id) == len(published)
    assert store.steps(job.id) == steps_before
    assert store.resume_point(job.id) == (before.cursor, offsets_before)
    assert step.site not in offsets_before

    with pytest.raises(StoreError, match="cannot store event"):  # a seq already taken
        store.persist(bad.model_copy(update={"seq": 3, "iterations": 1}))
    assert store.get_job(job.id) == before
    with pytest.raises(StoreError, match="not numbered"):
        store.persist(LogLine(job_id=job.id, message="no seq"))
    with pytest.raises(JobNotFoundError):
        store.persist(LogLine(job_id="nope", seq=1, message="x"))
    with pytest.raises(JobNotFoundError):
        store.persist(bad.model_copy(update={"job_id": "nope", "iterations": 1}))
    store.persist(bad.model_copy(update={"iterations": 1}))
    assert store.resume_point(job.id) == (
        step.index + 1, {**offsets_before, step.site: Offset(x_mm=9.0)},
    )  # fmt: skip


def test_reopening_the_store_is_a_restart(location: str, program: Program) -> None:
    path = location
    with open_store(path) as first:
        job = new_job(first, program)
        published = run(first, program, job.id, stop_after=40)
        state = (first.get_job(job.id), first.steps(job.id), first.resume_point(job.id))
    with open_store(path) as second:
        assert (second.get_job(job.id), second.steps(job.id), second.resume_point(job.id)) == state
        assert dumps(second.events(job.id)) == dumps(published)
        assert second.mark_interrupted() == [job.id]
        interrupted = second.get_job(job.id)
        assert interrupted.state == "interrupted"
        assert interrupted.cursor == state[0].cursor
        # the executor resumes: numbering continues after the stored stream
        bus = bus_for(second)
        bus.resume_numbering(job.id, second.last_seq(job.id))
        resumed = bus.publish(JobStateChanged(job_id=job.id, state="running"))
        assert isinstance(resumed, JobStateChanged)
        assert resumed.seq == len(published) + 2  # after the "interrupted" event


def test_mark_interrupted_marks_running_and_paused_jobs(store: JobStore, program: Program) -> None:
    running, paused, queued, done = (new_job(store, program) for _ in range(4))
    store.persist(JobStateChanged(job_id=running.id, seq=1, state="running"))
    store.persist(
        StepStarted(
            job_id=running.id, seq=2, step_id="b1/peek", index=0, step_kind="peek", brick="b1"
        )
    )
    store.persist(JobStateChanged(job_id=paused.id, seq=1, state="running"))
    store.persist(JobStateChanged(job_id=paused.id, seq=2, state="paused"))
    store.persist(JobStateChanged(job_id=done.id, seq=1, state="running"))
    store.persist(JobStateChanged(job_id=done.id, seq=2, state="completed"))

    assert store.mark_interrupted() == [running.id, paused.id]
    assert store.mark_interrupted() == []
    for job, previous, seq in ((running, "running", 3), (paused, "paused", 3)):
        last = store.events(job.id)[-1]
        assert isinstance(last, JobStateChanged)
        assert (last.seq, last.state, last.previous, last.reason) == (
            seq, "interrupted", previous, "service stopped",
        )  # fmt: skip
        assert store.get_job(job.id).state == "interrupted"
    assert store.get_job(queued.id).state == "queued"
    assert store.get_job(done.id).state == "completed"
    store.persist(
        JobStateChanged(job_id=running.id, seq=4, state="running", previous="interrupted")
    )
    assert store.get_job(running.id).state == "running"


# -- defects ---------------------------------------------------------------------------------


def test_defects_filter_by_job_kind_time_and_plan(store: JobStore, program: Program) -> None:
    tower_job = new_job(store, program)
    wall_job = new_job(store, program, plan_name="wall")
    kinds: list[DefectKind] = [
        "loose",
        "misplaced",
        "pick_failed",
        "loose",
        "place_failed",
        "loose",
    ]
    for k, kind in enumerate(kinds):
        job = tower_job if k % 2 == 0 else wall_job
        store.persist(
            DefectFound(
                job_id=job.id, seq=k + 1, t_ns=T0 + k * 1000, defect_id=f"d{k}",
                defect_kind=kind, brick=f"b{k}", step_id=f"b{k}/inspect",
                values={"tilt_deg": float(k)}, action="pause", message=f"defect {k}",
                frame_jpeg=JPEG if k != 4 else None,
            )
        )  # fmt: skip

    def ids(**kw: object) -> list[str]:
        return [d.id for d in store.defects(**kw)]  # type: ignore[arg-type]

    assert ids() == ["d5", "d4", "d3", "d2", "d1", "d0"]
    assert ids(kind="loose") == ["d5", "d3", "d0"]
    assert ids(job_id=tower_job.id) == ["d4", "d2", "d0"]
    assert ids(plan="wall") == ["d5", "d3", "d1"]
    assert ids(since_ns=T0 + 2000, until_ns=T0 + 5000) == ["d4", "d3", "d2"]
    assert ids(kind="loose", plan="tower") == ["d0"]
    assert ids(limit=2, offset=1) == ["d4", "d3"]

    d3 = store.defect("d3")
    assert (d3.job_id, d3.seq, d3.t_ns, d3.kind, d3.brick, d3.plan) == (
        wall_job.id, 4, T0 + 3000, "loose", "b3", "wall",
    )  # fmt: skip
    assert (d3.values, d3.action, d3.message, d3.has_frame) == (
        {"tilt_deg": 3.0}, "pause", "defect 3", True,
    )  # fmt: skip
    assert store.defect_frame("d3") == JPEG
    assert store.defect_frame("d4") is None
    assert not store.defect("d4").has_frame
    with pytest.raises(DefectNotFoundError):
        store.defect("nope")
    with pytest.raises(DefectNotFoundError):
        store.defect_frame("nope")
    stored = store.events(tower_job.id)[0]
    assert isinstance(stored, DefectFound)
    assert stored.frame_jpeg is None
    assert store.get_job(wall_job.id).defects == {"misplaced": 1, "loose": 2}
    with pytest.raises(StoreError, match="cannot store defect"):  # a defect id taken
        store.persist(stored.model_copy(update={"seq": 10}))
    assert store.last_seq(tower_job.id) == 5

    store.set_state(wall_job.id, "cancelled")
    store.set_state(tower_job.id, "cancelled")
    assert store.totals().defects == 6


def test_removing_a_queued_job_removes_what_it_holds(store: JobStore, program: Program) -> None:
    job = new_job(store, program)
    store.persist(
        DefectFound(
            job_id=job.id, seq=1, defect_id="d", defect_kind="loose", brick="b1",
            step_id="b1/inspect", action="pause", frame_jpeg=JPEG,
        )
    )  # fmt: skip
    store.remove_queued(job.id)
    assert store.defects() == []
    assert store.totals().events == 0


# -- threads, files, crashes -------------------------------------------------------------------


def test_readers_see_consistent_snapshots_while_a_thread_persists(
    store: JobStore, program: Program
) -> None:
    jobs = [new_job(store, program).id for _ in range(3)]
    failures: list[BaseException] = []

    def executor() -> None:
        try:
            for job_id in jobs:
                run(store, program, job_id)
        except BaseException as e:
            failures.append(e)

    writer = threading.Thread(target=executor, name="store-writer")
    writer.start()
    reads = 0
    try:
        while writer.is_alive() or reads == 0:
            for job_id in jobs:
                seqs = [e.seq for e in store.events(job_id)]
                assert seqs == list(range(1, len(seqs) + 1))
                cursor, offsets = store.resume_point(job_id)
                assert len(offsets) == (cursor + 3) // 4  # one peek per brick of four steps
                job = store.get_job(job_id)
                assert job.cursor >= cursor
            reads += 1
    finally:
        writer.join()
    assert not failures
    assert all(store.get_job(j).state == "completed" for j in jobs)


def test_a_closed_store_refuses_calls(location: str) -> None:
    store = open_store(location)
    store.close()
    store.close()
    with pytest.raises(StoreError, match="closed"):
        store.queue()


def test_file_settings_and_schema_version(tmp_path: Path) -> None:
    path = tmp_path / "nested" / "deeper" / "eif.sqlite"
    SqliteStore(path).close()
    with contextlib.closing(sqlite3.connect(path)) as raw:
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        raw.execute("PRAGMA user_version = 99")
    with pytest.raises(SchemaVersionError, match=f"version 99 .*newer.* version {SCHEMA_VERSION}"):
        SqliteStore(path)

    other = tmp_path / "other.sqlite"
    with contextlib.closing(sqlite3.connect(other)) as raw:
        raw.execute("CREATE TABLE notes (x)")
    with pytest.raises(SchemaVersionError, match="not an eif-exec store"):
        SqliteStore(other)
    garbage = tmp_path / "garbage.sqlite"
    garbage.write_bytes(b"not a database at all" * 100)
    with pytest.raises(StoreError, match="cannot open"):
        SqliteStore(garbage)


def test_a_version_1_file_is_migrated_keeping_its_jobs(tmp_path: Path, program: Program) -> None:
    path = tmp_path / "eif.sqlite"
    with SqliteStore(path) as store:
        job = new_job(store, program)
        run(store, program, job.id, stop_after=10)
        before = store.get_job(job.id)
    with contextlib.closing(sqlite3.connect(path, isolation_level=None)) as raw:
        raw.execute("ALTER TABLE jobs DROP COLUMN for_cell")  # as version 1 had it
        raw.execute("ALTER TABLE jobs DROP COLUMN worker")
        raw.execute("ALTER TABLE jobs DROP COLUMN control")
        raw.execute("DROP TABLE cells")
        raw.execute("ALTER TABLE jobs DROP COLUMN priority")  # version 4's
        raw.execute("DROP TABLE audit")
        raw.execute("DROP TABLE deliveries")
        raw.execute("PRAGMA user_version = 1")
    with SqliteStore(path) as store:
        again = store.get_job(job.id)
        assert again == before
        assert (again.for_cell, again.worker) == (None, None)
        assert len(store.events(job.id)) == 10
        claimed = store.claim("sim", "w")
        assert claimed is None  # it is running: nothing queued
    with contextlib.closing(sqlite3.connect(path)) as raw:
        assert raw.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 4


def test_the_schema_file_lists_the_states_and_kinds_of_the_events() -> None:
    statements = schema_statements()
    # every piece between semicolons is one CREATE (a semicolon in a comment would show)
    assert all(
        re.fullmatch(r"(\s*--[^\n]*\n)*\s*CREATE (TABLE|INDEX) IF NOT EXISTS .*", s, re.S)
        for s in statements
    )
    assert len([s for s in statements if "CREATE TABLE" in s]) == 10

    def allowed(column: str) -> list[tuple[str, ...]]:
        """The value lists of every ``CHECK (column IN (...))``, in file order."""
        found = re.findall(rf"CHECK \({column} IN \(([^)]*)\)\)", ";".join(statements))
        return [tuple(v.strip().strip("'") for v in values.split(",")) for values in found]

    assert allowed("state") == [get_args(JobState)]
    assert allowed("kind") == [get_args(StepKind), get_args(DefectKind)]  # steps, defects


CHILD = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, sys.argv[1])
    from eif_exec.events import EventBus
    from eif_exec.program import program_from_json
    from eif_exec.store import open_store
    from tests.eif_exec.store.test_store import synthetic_events

    store = open_store(sys.argv[2])
    program = program_from_json(open(sys.argv[3]).read())
    bus = EventBus()
    bus.persist = store.persist
    for round in range(1000):  # killed long before the end
        job = store.create_job(program=program, source_text="", source_format="yaml")
        for event in synthetic_events(program, job.id):
            event = bus.publish(event)
            if event.kind == "step_finished":
                print(job.id, event.seq, flush=True)
    """
)


def test_sigkill_mid_run_loses_no_committed_step_and_leaves_nothing_half_written(
    location: str, tmp_path: Path, program: Program
) -> None:
    path, program_file = location, tmp_path / "program.json"
    program_file.write_text(program_json(program))
    reported: list[tuple[str, int]] = []
    with subprocess.Popen(
        [sys.executable, "-c", CHILD, str(REPO), str(path), str(program_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    ) as child:
        assert child.stdout is not None
        assert child.stderr is not None
        while len(reported) < 150:  # several jobs in, then kill it wherever it is
            line = child.stdout.readline()
            if not line:
                pytest.fail(f"the child stopped early: {child.stderr.read()}")
            job_id, seq_text = line.split()
            reported.append((job_id, int(seq_text)))
        child.send_signal(signal.SIGKILL)
        rest, _ = child.communicate()
    assert child.returncode == -signal.SIGKILL
    for line in rest.splitlines():
        job_id, seq_text = line.split()
        reported.append((job_id, int(seq_text)))

    if not path.startswith("postgresql://"):
        with contextlib.closing(sqlite3.connect(path)) as raw:
            assert raw.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    with open_store(path) as store:
        last_reported: dict[str, int] = {}
        for job_id, seq in reported:
            last_reported[job_id] = seq
        jobs = store.list_jobs(limit=1000)
        assert len(jobs) >= len(last_reported) >= 2
        for job in jobs:
            events = store.events(job.id)
            assert [e.seq for e in events] == list(range(1, len(events) + 1))
            assert store.last_seq(job.id) >= last_reported.get(job.id, 0)  # nothing lost
            finished = [e for e in events if isinstance(e, StepFinished)]
            steps = store.steps(job.id)
            assert [s.seq for s in steps] == [e.seq for e in finished]
            cursor, offsets = store.resume_point(job.id)
            assert cursor == (finished[-1].cursor if finished else 0)
            assert offsets == {e.site: e.site_offset for e in finished if e.site and e.site_offset}
            placed = {e.brick for e in finished if e.step_kind == "place" and e.ok}
            assert job.bricks_done == len(placed)
            assert job.servo_iterations == sum(e.iterations for e in finished)
            found = sum(isinstance(e, DefectFound) for e in events)
            assert len(store.defects(job_id=job.id)) == sum(job.defects.values()) == found
            if events and isinstance(events[-1], StepStarted):
                assert job.current_step == events[-1].step_id
        assert store.mark_interrupted() == [j.id for j in jobs if j.state == "running"][::-1]


# -- the busy timeout: one deadline per write ----------------------------------------------

BUSY_TIMEOUT_S = 0.3


def returned_in_time(elapsed_s: float, timeout_s: float) -> bool:
    """Generous for a loaded machine: the point is that the write returns at all."""
    return elapsed_s <= 3 * timeout_s + 1.0


def test_a_write_stuck_in_this_process_bounds_the_next(tmp_path: Path, program: Program) -> None:
    with SqliteStore(tmp_path / "eif.sqlite", busy_timeout_s=BUSY_TIMEOUT_S) as store:
        job = new_job(store, program)
        outcome: list[BaseException | None] = []

        def write() -> None:
            try:
                store.set_state(job.id, "running")
                outcome.append(None)
            except BaseException as e:
                outcome.append(e)

        # a writer of this process stuck inside its transaction (an I/O stall) holds the
        # process's write lock; the next write gives up at its deadline instead of queueing
        stuck = store._write_lock
        stuck.acquire()
        writer = threading.Thread(target=write, name="store-writer")
        try:
            started = time.monotonic()
            writer.start()
            writer.join(3 * BUSY_TIMEOUT_S + 1.0)
            elapsed = time.monotonic() - started
            assert not writer.is_alive(), "the write waited past its busy timeout"
        finally:
            stuck.release()
            writer.join()
        assert returned_in_time(elapsed, BUSY_TIMEOUT_S)
        assert len(outcome) == 1
        assert isinstance(outcome[0], StoreBusyError)
        assert "another write of this process" in str(outcome[0])
        assert store.get_job(job.id).state == "queued"  # nothing written
        store.set_state(job.id, "running")  # and the next write, unblocked, works
        assert store.get_job(job.id).state == "running"


def test_another_process_holding_the_lock_is_store_busy(tmp_path: Path, program: Program) -> None:
    path = tmp_path / "eif.sqlite"
    with SqliteStore(path, busy_timeout_s=BUSY_TIMEOUT_S) as store:
        job = new_job(store, program)
        other = sqlite3.connect(path, isolation_level=None)  # as another process would
        try:
            other.execute("BEGIN IMMEDIATE")
            started = time.monotonic()
            with pytest.raises(StoreBusyError, match="another process held the write lock"):
                store.set_state(job.id, "running")
            assert returned_in_time(time.monotonic() - started, BUSY_TIMEOUT_S)
            other.execute("ROLLBACK")
        finally:
            other.close()
        store.set_state(job.id, "running")
        assert store.get_job(job.id).state == "running"
