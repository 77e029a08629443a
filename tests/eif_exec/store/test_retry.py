"""The retry policy and the worker's outbox on a real store made busy: another connection
holds SQLite's write lock (``BEGIN IMMEDIATE``), so every write gets ``StoreBusyError``
until it lets go. The events published meanwhile are kept in order and written, once, when
the lock is released; the policy retries only what is safe and stops when told."""

from __future__ import annotations

import contextlib
import sqlite3
import threading
import time
from pathlib import Path

import pytest

from eif_exec.events import JobStateChanged, LogLine
from eif_exec.executor.outbox import Outbox
from eif_exec.store import SqliteStore, StoreBusyError, StoreError
from eif_exec.store.base import StoreUnavailableError
from eif_exec.store.retry import RetryPolicy, transient

from .test_store import new_job, tower

HANG_GUARD_S = 30.0


def test_what_is_retried() -> None:
    assert transient(StoreBusyError("busy"), "create_job")
    assert transient(StoreUnavailableError("down"), "create_job")
    lost_at_commit = StoreUnavailableError("down", maybe_committed=True)
    assert not transient(lost_at_commit, "create_job")  # it may have been written
    assert transient(lost_at_commit, "get_job")  # a read
    assert transient(lost_at_commit, "cell_seen")  # idempotent
    assert not transient(StoreError("refused"), "get_job")


def test_the_policy_waits_out_a_busy_store_and_gives_up_when_told(tmp_path: Path) -> None:
    calls: list[int] = []

    def flaky() -> str:
        calls.append(1)
        if len(calls) < 4:
            raise StoreBusyError("busy")
        return "ok"

    assert RetryPolicy(first_delay_s=0.001, max_delay_s=0.002).call(flaky, "t") == "ok"
    assert len(calls) == 4
    stop = threading.Event()
    stop.set()
    with pytest.raises(StoreBusyError):  # stopping: the last error, at once
        RetryPolicy(first_delay_s=10).call(lambda: (_ for _ in ()).throw(StoreBusyError("b")),
                                           "t", stop=stop)  # fmt: skip
    with pytest.raises(StoreError, match="refused"):  # not transient: never retried
        RetryPolicy().call(lambda: (_ for _ in ()).throw(StoreError("refused")), "t")


def test_the_outbox_keeps_events_while_the_store_is_busy_and_writes_them_once(
    tmp_path: Path,
) -> None:
    path = tmp_path / "eif.sqlite"
    with SqliteStore(path, busy_timeout_s=0.05) as store:
        job = new_job(store, tower())
        downs: list[str] = []
        ups: list[int] = []
        box = Outbox(
            store, on_down=downs.append, on_up=lambda: ups.append(1),
            policy=RetryPolicy(first_delay_s=0.01, max_delay_s=0.05),
        )  # fmt: skip
        box.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
        with contextlib.closing(sqlite3.connect(path, isolation_level=None)) as other:
            other.execute("BEGIN IMMEDIATE")  # the write lock, held
            for seq in range(2, 12):
                box.persist(LogLine(job_id=job.id, seq=seq, message=f"line {seq}"))
            assert downs, "the service was not told"
            assert "the store is unreachable" in downs[0]
            assert box.pending == 10
            time.sleep(0.2)  # the flusher tries meanwhile, and fails
            assert box.pending == 10
            assert store.last_seq(job.id) == 1
            other.execute("ROLLBACK")
        assert box.wait_empty(HANG_GUARD_S)
        deadline = time.monotonic() + HANG_GUARD_S
        while not ups:  # told right after the last one is written
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert ups == [1]
        assert [e.seq for e in store.events(job.id)] == list(range(1, 12))
        assert box.written_late == 10
        box.persist(LogLine(job_id=job.id, seq=12, message="straight in"))
        assert store.last_seq(job.id) == 12
        box.stop.set()


def test_after_the_lease_is_lost_a_jobs_later_events_are_not_written(tmp_path: Path) -> None:
    """The kept events dropped (``discard``: the lease lost while the store was down, the
    job's pause among them): the job's interruption, published after, is dropped too (its
    story in the store stops at ``running``, for the rescue), not refused by the store
    ("the event says it was 'paused'"), which would fail the job."""
    path = tmp_path / "eif.sqlite"
    with SqliteStore(path, busy_timeout_s=0.05) as store:
        job, other_job = new_job(store, tower()), new_job(store, tower())
        box = Outbox(store, policy=RetryPolicy(first_delay_s=0.01, max_delay_s=0.05))
        box.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
        with contextlib.closing(sqlite3.connect(path, isolation_level=None)) as other:
            other.execute("BEGIN IMMEDIATE")
            box.persist(JobStateChanged(job_id=job.id, seq=2, state="paused", previous="running"))
            assert box.pending == 1
            assert box.discard() == 1
            other.execute("ROLLBACK")
        box.persist(JobStateChanged(job_id=job.id, seq=3, state="interrupted", previous="paused"))
        assert store.get_job(job.id).state == "running"
        assert store.last_seq(job.id) == 1
        box.persist(JobStateChanged(job_id=other_job.id, seq=1, state="running"))
        assert store.get_job(other_job.id).state == "running"  # another job's: written
        box.fenced_off.clear()  # the lease taken again: the job's events are written again
        box.persist(LogLine(job_id=job.id, seq=2, message="resumed"))
        assert store.last_seq(job.id) == 2
        box.stop.set()


class _LostAtCommit:
    """``store`` whose next ``persist`` calls lose their connection while committing: the
    first after its transaction committed (the event is in), the second before (it is not);
    both raise ``StoreUnavailableError(maybe_committed=True)``, as a server restarted or a
    backend terminated mid-commit does."""

    def __init__(self, store: SqliteStore) -> None:
        self.inner, self.faults = store, ["after", "before"]

    def persist(self, event: JobStateChanged | LogLine) -> None:
        fault = self.faults.pop(0) if self.faults else None
        if fault == "after":
            self.inner.persist(event)
        if fault is not None:
            raise StoreUnavailableError("terminating connection", maybe_committed=True)
        self.inner.persist(event)

    def __getattr__(self, name: str) -> object:
        return getattr(self.inner, name)


def test_an_event_whose_commit_was_lost_is_kept_and_written_once(tmp_path: Path) -> None:
    """A commit lost with its connection (CI: a fast PostgreSQL restart mid-job) is not the
    job's failure: the event is kept like any other, and the flusher writes it only if the
    store has not got it (``last_seq``), so each event is stored once, in order."""
    with SqliteStore(tmp_path / "eif.sqlite") as store:
        job = new_job(store, tower())
        downs: list[str] = []
        box = Outbox(
            _LostAtCommit(store),  # type: ignore[arg-type]
            on_down=downs.append, policy=RetryPolicy(first_delay_s=0.01, max_delay_s=0.05),
        )  # fmt: skip
        box.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))  # in, then lost
        box.persist(LogLine(job_id=job.id, seq=2, message="kept behind the first"))
        assert downs
        assert "terminating connection" in downs[0]
        assert box.wait_empty(HANG_GUARD_S)
        box.persist(LogLine(job_id=job.id, seq=3, message="straight in"))
        assert [e.seq for e in store.events(job.id)] == [1, 2, 3]
        assert store.get_job(job.id).state == "running"
        box.stop.set()
