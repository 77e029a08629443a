"""What is PostgreSQL's own in ``PostgresStore`` (a real server, ``pg_url``): notifications
across store instances, claims by several processes at once, the schema version and its
checks, lock waits, an unreachable server. The shared behaviour is test_store.py's."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path
from typing import get_args

import psycopg
import pytest

from eif_exec.events import DefectKind, JobState, JobStateChanged, LogLine
from eif_exec.program import Program, StepKind
from eif_exec.store import SchemaVersionError, StoreBusyError, StoreError, open_store, postgres
from eif_exec.store.base import StoreUnavailableError
from eif_exec.store.postgres import SCHEMA_VERSION, PostgresStore, schema_statements

from ...conftest import REPO
from .test_store import new_job, tower


@pytest.fixture
def program() -> Program:
    return tower()


def _wait_for(predicate: object, what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():  # type: ignore[operator]
        assert time.monotonic() < deadline, f"never: {what}"
        time.sleep(0.02)


def test_open_store_picks_postgresql_by_url(pg_url: str) -> None:
    with open_store(pg_url) as store:
        assert isinstance(store, PostgresStore)
        assert store.reads_may_block
    with pytest.raises(StoreError, match="unknown scheme 'mysql'"):
        open_store("mysql://x/y")


def test_every_stored_event_and_queue_change_is_announced_to_other_instances(
    pg_url: str, program: Program
) -> None:
    """Two instances stand for two processes: what one stores, the other hears about."""
    with PostgresStore(pg_url) as worker, PostgresStore(pg_url) as api:
        heard: list[tuple[str, int]] = []
        queue: list[str] = []
        lock = threading.Lock()

        def on_event(job_id: str, seq: int) -> None:
            with lock:
                heard.append((job_id, seq))

        def on_queue(job_id: str) -> None:
            with lock:
                queue.append(job_id)

        stop = api.listen(on_event, on_queue)
        job = new_job(worker, program)
        worker.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
        for seq in range(2, 6):
            worker.persist(LogLine(job_id=job.id, seq=seq, message=f"line {seq}"))
        with pytest.raises(StoreError):  # a rejected event is not announced
            worker.persist(LogLine(job_id=job.id, seq=3, message="duplicate"))
        cancelled = new_job(worker, program)
        worker.set_state(cancelled.id, "cancelled")
        _wait_for(lambda: len(heard) == 6 and len(queue) >= 3, "the notifications")
        stop()
        assert heard == [(job.id, s) for s in range(1, 6)] + [(cancelled.id, 1)]
        assert queue[:2] == [job.id, job.id]  # created, then left the queue as it started
        assert cancelled.id in queue
        worker.persist(LogLine(job_id=job.id, seq=6, message="after"))
        time.sleep(0.5)  # a stopped listener hears nothing more
        assert len(heard) == 6


CLAIMER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, sys.argv[1])
    from eif_exec.events import JobStateChanged
    from eif_exec.store import open_store

    name = sys.argv[3]
    with open_store(sys.argv[2]) as store:
        print("ready", flush=True)
        sys.stdin.readline()  # all start claiming together
        while (job := store.claim(name, name)) is not None:
            store.persist(JobStateChanged(job_id=job.id, seq=1, state="running"))
            print(job.id, flush=True)
    """
)


def test_workers_in_several_processes_claim_each_job_exactly_once(
    pg_url: str, program: Program
) -> None:
    with PostgresStore(pg_url) as store:
        ids = {new_job(store, program).id for _ in range(30)}
        children = [
            subprocess.Popen(
                [sys.executable, "-c", CLAIMER, str(REPO), pg_url, f"cell-{k}"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
                cwd=REPO,
            )
            for k in range(3)
        ]
        try:
            for child in children:
                assert child.stdout is not None
                assert child.stdout.readline() == "ready\n"
            for child in children:
                assert child.stdin is not None
                child.stdin.write("go\n")
                child.stdin.flush()
            claimed = {}
            for k, child in enumerate(children):
                out, _ = child.communicate(timeout=120)
                assert child.returncode == 0
                for job_id in out.split():
                    assert job_id not in claimed, f"{job_id} claimed twice"
                    claimed[job_id] = f"cell-{k}"
        finally:
            for child in children:
                child.kill()
                child.wait()
        assert set(claimed) == ids
        for job_id, cell in claimed.items():
            job = store.get_job(job_id)
            assert (job.state, job.cell, job.worker) == ("running", cell, cell)


def test_schema_version_and_foreign_databases(pg_url: str) -> None:
    PostgresStore(pg_url).close()
    with psycopg.connect(pg_url, autocommit=True) as raw:
        row = raw.execute("SELECT application, version FROM eif_schema").fetchone()
        assert row == ("eif-exec", SCHEMA_VERSION)
        raw.execute("UPDATE eif_schema SET version = 99")
    with pytest.raises(SchemaVersionError, match=f"version 99 .*newer.* version {SCHEMA_VERSION}"):
        PostgresStore(pg_url)
    with psycopg.connect(pg_url, autocommit=True) as raw:
        raw.execute("UPDATE eif_schema SET version = 0")
    with pytest.raises(SchemaVersionError, match="version 0 has no migration to 1"):
        PostgresStore(pg_url)
    with psycopg.connect(pg_url, autocommit=True) as raw:
        raw.execute("DROP TABLE eif_schema")
    with pytest.raises(SchemaVersionError, match="not an eif-exec store"):
        PostgresStore(pg_url)  # a jobs table that is not ours


def test_two_instances_creating_the_schema_at_once_create_it_once(pg_url: str) -> None:
    errors: list[BaseException] = []

    def open_close() -> None:
        try:
            PostgresStore(pg_url).close()
        except BaseException as e:
            errors.append(e)

    threads = [threading.Thread(target=open_close) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    with psycopg.connect(pg_url) as raw:
        assert raw.execute("SELECT count(*) FROM eif_schema").fetchone() == (1,)


def test_a_lock_held_past_the_busy_timeout_is_store_busy(pg_url: str, program: Program) -> None:
    with PostgresStore(pg_url, busy_timeout_s=0.3) as store:
        job = new_job(store, program)
        with psycopg.connect(pg_url) as other:  # another process mid-transaction
            other.execute("SELECT 1 FROM jobs WHERE id = %s FOR UPDATE", (job.id,))
            with pytest.raises(StoreBusyError, match="held a lock"):
                store.set_state(job.id, "running")
            other.rollback()
        store.set_state(job.id, "running")
        assert store.get_job(job.id).state == "running"


def test_an_unreachable_server_is_a_clear_store_error(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"postgresql://eif:secret@127.0.0.1:{port}/nothing"
    with pytest.raises(StoreError, match="cannot connect to the store") as info:
        PostgresStore(url, connect_timeout_s=1.0)
    assert "secret" not in str(info.value)  # no password in messages


def test_the_schema_file_lists_the_states_and_kinds_of_the_events() -> None:
    statements = schema_statements()
    assert all(
        re.fullmatch(r"(\s*--[^\n]*\n)*\s*CREATE (TABLE|INDEX) .*", s, re.S) for s in statements
    )
    assert len([s for s in statements if "CREATE TABLE" in s]) == 11  # eif_schema + SQLite's 10

    def allowed(column: str) -> list[tuple[str, ...]]:
        found = re.findall(rf"CHECK \({column} IN \(([^)]*)\)\)", ";".join(statements))
        return [tuple(v.strip().strip("'") for v in values.split(",")) for values in found]

    assert allowed("state") == [get_args(JobState)]
    assert allowed("kind") == [get_args(StepKind), get_args(DefectKind)]


def test_a_version_2_database_is_migrated_keeping_its_jobs(pg_url: str, program: Program) -> None:
    with PostgresStore(pg_url) as store:
        job = new_job(store, program)
    with psycopg.connect(pg_url, autocommit=True) as raw:
        raw.execute("ALTER TABLE jobs DROP COLUMN priority")  # as version 2 had it
        raw.execute("DROP TABLE audit")
        raw.execute("DROP TABLE deliveries")
        raw.execute("UPDATE eif_schema SET version = 2")
    with PostgresStore(pg_url) as store:
        assert store.get_job(job.id).priority == 0
        urgent = new_job(store, program, priority=3)
        assert [j.id for j in store.queue()] == [urgent.id, job.id]
        assert store.add_delivery("http://a/hook", "job_state", job.id, 1) is not None
    with psycopg.connect(pg_url, autocommit=True) as raw:
        assert raw.execute("SELECT version FROM eif_schema").fetchone() == (SCHEMA_VERSION,)


def test_a_call_the_pool_cannot_serve_at_once_gets_a_connection_of_its_own(pg_url: str) -> None:
    """The pool's only connection taken (as when a restart cut them and the pool is still
    backing off before replacing them): a call is served at once on a connection of its own,
    not held until the pool has one; past ``DIRECT_MAX`` of those, calls wait for the pool
    (a busy pool: ``StoreBusyError`` after the busy timeout), and the extra connections are
    closed after their call."""
    with PostgresStore(pg_url, busy_timeout_s=0.5, max_connections=1) as store:
        job = new_job(store, tower())
        taken = store._pool.getconn()  # the pool has nothing to give now
        try:
            assert store.get_job(job.id).state == "queued"  # served anyway
            assert store._direct_conns == set()  # its own connection closed after the call
            for _ in range(postgres.DIRECT_MAX):
                assert store._direct_slots.acquire(blocking=False)
            try:
                with pytest.raises(StoreBusyError, match="no connection free"):
                    store.get_job(job.id)
            finally:
                for _ in range(postgres.DIRECT_MAX):
                    store._direct_slots.release()
        finally:
            store._pool.putconn(taken)
        assert store.get_job(job.id).state == "queued"


def test_wait_s_bounds_a_calls_wait_for_a_connection(pg_url: str) -> None:
    """The API's store (``wait_s``): with nothing to give, a call gives up after ``wait_s``,
    not after the busy timeout (here 60 s: a hang would fail the test's own timeout)."""
    with PostgresStore(pg_url, busy_timeout_s=60, max_connections=1, wait_s=0.2) as store:
        job = new_job(store, tower())
        taken = store._pool.getconn()
        for _ in range(postgres.DIRECT_MAX):
            assert store._direct_slots.acquire(blocking=False)
        try:
            # busy, or (the probe not answered in the time left) unreachable: a 503 either way
            with pytest.raises((StoreBusyError, StoreUnavailableError), match=r"within 0\.2 s"):
                store.get_job(job.id)
        finally:
            for _ in range(postgres.DIRECT_MAX):
                store._direct_slots.release()
            store._pool.putconn(taken)
