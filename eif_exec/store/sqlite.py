"""``SqliteStore``: the job store in one SQLite file (stdlib ``sqlite3``, WAL mode).

Durability: WAL journal with ``synchronous=NORMAL`` by default. A transaction is in the
WAL (the OS's page cache) when ``COMMIT`` returns, so killing the process, even with
SIGKILL, never loses a committed event, step or offset; only an OS crash or power loss can
drop the last commits (never corrupting the file). ``durability="full"`` fsyncs the WAL
on every commit as well, for cells where power loss must not lose a step either; it costs
one fsync per event.

Threads: one connection per thread (``threading.local``), so API readers run beside the
executor's writes on WAL snapshots; writes take an in-process lock and ``BEGIN
IMMEDIATE``. One deadline per write, ``busy_timeout_s``, covers both waits: the lock (a
thread of this process writing) and SQLite's busy handler (another process writing); a
write that cannot start by then raises ``StoreBusyError`` and writes nothing. Every public
call that writes is one transaction: it commits whole or not at all.

Tables: ``schema.sql`` beside this module (``docs/store.md`` describes them).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Literal, cast

from eif_exec.events import (
    EVENT_ADAPTER,
    TERMINAL_STATES,
    TRANSITIONS,
    DefectFound,
    DefectKind,
    Event,
    JobState,
    JobStateChanged,
    Offset,
    StepFinished,
    StepStarted,
    now_ns,
)
from eif_exec.program import Program, program_from_json, program_json
from eif_exec.store.base import (
    JOB_STATES,
    CellRecord,
    ControlVerb,
    DefectNotFoundError,
    DefectRecord,
    IllegalTransitionError,
    JobNotFoundError,
    JobRecord,
    JobStore,
    NotQueuedError,
    PlanSource,
    ResumePoint,
    SchemaVersionError,
    SourceFormat,
    StepRecord,
    StoreBusyError,
    StoreError,
    StoreTotals,
    new_job_id,
)
from eif_exec.store.rows import (
    DEFECT_COLUMNS,
    JOB_COLUMNS,
    STEP_COLUMNS,
    defect_record,
    dumps,
    job_record,
    offset_json,
    step_record,
)

SCHEMA_VERSION = 2
"""``PRAGMA user_version`` of ``schema.sql``; bump it with a migration (``migrate_<n>.sql``)."""
APPLICATION_ID = 0x45494645  # "EIFE": marks the file as an eif-exec store
BUSY_SLACK_S = 0.01
"""A wait for this process's write lock longer than this shortens SQLite's busy timeout."""
MS_PER_S = 1000


@cache
def schema_statements() -> tuple[str, ...]:
    """The statements of ``schema.sql`` (package data, beside this module), which create
    the tables and indexes of a new store at ``SCHEMA_VERSION``."""
    text = resources.files("eif_exec.store").joinpath("schema.sql").read_text(encoding="utf-8")
    return tuple(s for s in text.split(";") if s.strip())


def migration_statements(version: int) -> tuple[str, ...] | None:
    """The statements of ``migrate_<version>.sql`` (from ``version - 1``), if it exists."""
    f = resources.files("eif_exec.store").joinpath(f"migrate_{version}.sql")
    if not f.is_file():
        return None
    return tuple(s for s in f.read_text(encoding="utf-8").split(";") if s.strip())


Durability = Literal["normal", "full"]


class SqliteStore(JobStore):
    """The job store in the SQLite file at ``path`` (its folder is created if missing;
    the schema on first open). ``SchemaVersionError`` if the file holds a newer schema or
    is not an eif-exec store; ``StoreError`` if it is not a database at all.

    ``busy_timeout_s`` bounds how long a write waits to start, for this process's other
    writers and another process's together (``StoreBusyError`` after it).
    """

    reads_may_block = False
    """A WAL reader reads its snapshot without waiting for any writer: a read is an indexed
    query of a local file (~16 us for a job), fine on an event loop."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        durability: Durability = "normal",
        busy_timeout_s: float = 10.0,
    ) -> None:
        if durability not in ("normal", "full"):
            raise ValueError(f"durability must be 'normal' or 'full', not {durability!r}")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._synchronous = durability.upper()
        self._busy_timeout_s = busy_timeout_s
        self._local = threading.local()
        self._conns: list[tuple[threading.Thread, sqlite3.Connection]] = []
        self._conns_lock = threading.Lock()
        self._write_lock = threading.Lock()
        self._closed = False
        try:
            self._open_schema()
        except BaseException:
            self.close()
            raise

    def __repr__(self) -> str:
        return f"SqliteStore({str(self.path)!r})"

    # -- connections and transactions ------------------------------------------------------

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(
            self.path,
            timeout=self._busy_timeout_s,
            isolation_level=None,  # autocommit; transactions are explicit BEGIN/COMMIT
            check_same_thread=False,  # close() closes every thread's connection
        )
        try:
            conn.execute("PRAGMA foreign_keys = ON")
            conn.execute(f"PRAGMA synchronous = {self._synchronous}")
            conn.execute("PRAGMA journal_size_limit = 67108864")  # WAL truncated to 64 MiB
        except BaseException:
            conn.close()
            raise
        return conn

    def _conn(self) -> sqlite3.Connection:
        if self._closed:
            raise StoreError(f"{self!r} is closed")
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            conn = self._connect()
            with self._conns_lock:
                if self._closed:
                    conn.close()
                    raise StoreError(f"{self!r} is closed")
                # a thread that ended leaves its connection here: close those
                alive = []
                for thread, other in self._conns:
                    if thread.is_alive():
                        alive.append((thread, other))
                    else:
                        other.close()
                alive.append((threading.current_thread(), conn))
                self._conns = alive
            self._local.conn = conn
        return conn

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        """One write transaction; rolled back if the body raises. sqlite errors come out
        as ``StoreError`` (``StoreBusyError``: not started within ``busy_timeout_s``)."""
        conn = self._conn()
        with self._write_lock_within(conn):
            try:
                conn.execute("BEGIN IMMEDIATE")
                try:
                    yield conn
                    conn.execute("COMMIT")
                except BaseException:
                    if conn.in_transaction:
                        conn.execute("ROLLBACK")
                    raise
            except sqlite3.Error as e:
                if getattr(e, "sqlite_errorcode", None) == sqlite3.SQLITE_BUSY:
                    raise StoreBusyError(
                        f"{self.path}: another process held the write lock for"
                        f" {self._busy_timeout_s:g} s"
                    ) from e
                raise StoreError(f"{self.path}: {e}") from e

    @contextmanager
    def _write_lock_within(self, conn: sqlite3.Connection) -> Iterator[None]:
        """This process's write lock, then ``conn``'s busy timeout shortened to what is
        left of ``busy_timeout_s`` (restored after), so the two waits share one deadline."""
        started = time.monotonic()
        if not self._write_lock.acquire(timeout=self._busy_timeout_s):
            raise StoreBusyError(
                f"{self.path}: another write of this process held the lock for"
                f" {self._busy_timeout_s:g} s"
            )
        try:
            waited = time.monotonic() - started
            shortened = waited > BUSY_SLACK_S
            if shortened:
                left_ms = max(1, round((self._busy_timeout_s - waited) * MS_PER_S))
                conn.execute(f"PRAGMA busy_timeout = {left_ms}")
            try:
                yield
            finally:
                if shortened:
                    conn.execute(f"PRAGMA busy_timeout = {round(self._busy_timeout_s * MS_PER_S)}")
        finally:
            self._write_lock.release()

    @contextmanager
    def _read(self, snapshot: bool = False) -> Iterator[sqlite3.Connection]:
        """A connection for reading; ``snapshot`` wraps the body in one read transaction so
        that several SELECTs see the same commit."""
        conn = self._conn()
        try:
            if not snapshot:
                yield conn
                return
            conn.execute("BEGIN")
            try:
                yield conn
            finally:
                if conn.in_transaction:
                    conn.execute("COMMIT")
        except sqlite3.Error as e:
            raise StoreError(f"{self.path}: {e}") from e

    def _open_schema(self) -> None:
        try:
            conn = self._conn()
            conn.execute("PRAGMA journal_mode = WAL")
            self._check_or_create(conn)
        except sqlite3.Error as e:
            raise StoreError(f"{self.path}: cannot open the store: {e}") from e

    def _check_or_create(self, conn: sqlite3.Connection) -> None:
        with self._write_lock_within(conn):
            conn.execute("BEGIN IMMEDIATE")  # two processes opening a new file: one creates
            try:
                version = conn.execute("PRAGMA user_version").fetchone()[0]
                app_id = conn.execute("PRAGMA application_id").fetchone()[0]
                if version == 0:
                    tables = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
                    if tables or app_id not in (0, APPLICATION_ID):
                        raise SchemaVersionError(
                            f"{self.path}: not an eif-exec store (a database with other tables)"
                        )
                    # one statement at a time: executescript would COMMIT the BEGIN
                    # IMMEDIATE first, and a second process opening the file could then
                    # see tables without a version
                    for statement in schema_statements():
                        conn.execute(statement)
                    conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
                    version = SCHEMA_VERSION
                elif app_id != APPLICATION_ID:
                    raise SchemaVersionError(f"{self.path}: not an eif-exec store")
                elif version > SCHEMA_VERSION:
                    raise SchemaVersionError(
                        f"{self.path}: schema version {version} was written by a newer"
                        f" eif-exec; this one reads version {SCHEMA_VERSION}"
                    )
                while version < SCHEMA_VERSION:
                    steps = migration_statements(version + 1)
                    if steps is None:
                        raise SchemaVersionError(
                            f"{self.path}: schema version {version} has no migration to"
                            f" {version + 1}"
                        )
                    for statement in steps:
                        conn.execute(statement)
                    version += 1
                    conn.execute(f"PRAGMA user_version = {version}")
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise

    def close(self) -> None:
        with self._conns_lock:
            self._closed = True
            conns, self._conns = self._conns, []
        for _, conn in conns:
            conn.close()

    # -- jobs and the queue ----------------------------------------------------------------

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
    ) -> JobRecord:
        try:
            options_json = dumps(dict(options or {}))
        except (TypeError, ValueError) as e:
            raise StoreError(f"job options are not JSON: {e}") from e
        text = program_json(program)
        job_id, t = new_job_id(), now_ns()
        with self._write() as c:
            (pos,) = c.execute("SELECT count(*) FROM jobs WHERE queue_pos IS NOT NULL").fetchone()
            c.execute(
                "INSERT INTO jobs (id, state, plan, source_format, options_json, cell,"
                " created_ns, updated_ns, queue_pos, steps_total, bricks_total, for_cell)"
                " VALUES (?, 'queued', ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    job_id, plan_name or program.plan, source_format, options_json, cell, t, t,
                    pos, len(program.steps), program.bricks, for_cell,
                ),
            )  # fmt: skip
            c.execute(
                "INSERT INTO job_texts (job_id, source_text, program_json) VALUES (?, ?, ?)",
                (job_id, source_text, text),
            )
            return self._job(c, job_id)

    def _job(self, c: sqlite3.Connection, job_id: str) -> JobRecord:
        jobs = self._jobs(c, f"SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?", (job_id,))
        if not jobs:
            raise JobNotFoundError(job_id)
        return jobs[0]

    def _jobs(self, c: sqlite3.Connection, sql: str, params: Sequence[Any]) -> list[JobRecord]:
        return [job_record(r) for r in c.execute(sql, params)]

    def get_job(self, job_id: str) -> JobRecord:
        # one SELECT is its own snapshot: no BEGIN/COMMIT around it (each statement lets go
        # of the GIL, and a busy process's API thread waits to get it back every time)
        with self._read() as c:
            return self._job(c, job_id)

    def job_source(self, job_id: str) -> PlanSource:
        with self._read() as c:
            row = c.execute(
                "SELECT t.source_text, j.source_format FROM jobs AS j"
                " JOIN job_texts AS t ON t.job_id = j.id WHERE j.id = ?",
                (job_id,),
            ).fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        return PlanSource(text=row[0], format=row[1])

    def job_program(self, job_id: str) -> Program:
        with self._read() as c:
            row = c.execute(
                "SELECT program_json FROM job_texts WHERE job_id = ?", (job_id,)
            ).fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        return program_from_json(row[0])

    def set_program(self, job_id: str, program: Program) -> None:
        text = program_json(program)
        with self._write() as c:
            row = c.execute(
                "SELECT state, steps_total FROM jobs WHERE id = ?", (job_id,)
            ).fetchone()
            if row is None:
                raise JobNotFoundError(job_id)
            if row[0] != "queued":
                raise NotQueuedError(job_id, row[0])
            if row[1] != len(program.steps):
                raise StoreError(
                    f"job {job_id}: {len(program.steps)} steps, it was submitted with {row[1]}"
                )
            c.execute("UPDATE job_texts SET program_json = ? WHERE job_id = ?", (text, job_id))

    def list_jobs(
        self, states: Iterable[JobState] | None = None, limit: int = 50, offset: int = 0
    ) -> list[JobRecord]:
        sql, params = f"SELECT {JOB_COLUMNS} FROM jobs", []
        if states is not None:
            wanted = list(states)
            if not wanted:
                return []
            sql += f" WHERE state IN ({', '.join('?' * len(wanted))})"
            params.extend(wanted)
        sql += " ORDER BY created_ns DESC, rowid DESC LIMIT ? OFFSET ?"
        with self._read() as c:
            return self._jobs(c, sql, [*params, limit, offset])

    def queue(self) -> list[JobRecord]:
        with self._read() as c:
            return self._queue(c)

    def _queue(self, c: sqlite3.Connection) -> list[JobRecord]:
        return self._jobs(
            c, f"SELECT {JOB_COLUMNS} FROM jobs WHERE queue_pos IS NOT NULL ORDER BY queue_pos", ()
        )

    def _state(self, c: sqlite3.Connection, job_id: str) -> tuple[JobState, int | None]:
        row = c.execute("SELECT state, queue_pos FROM jobs WHERE id = ?", (job_id,)).fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        return row[0], row[1]

    def _unclaimed(self, c: sqlite3.Connection, job_id: str) -> int:
        """The queue position of a queued job no worker has claimed (``NotQueuedError``)."""
        row = c.execute(
            "SELECT state, queue_pos, worker FROM jobs WHERE id = ?", (job_id,)
        ).fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        if row[0] != "queued":
            raise NotQueuedError(job_id, row[0])
        if row[2] is not None:
            raise NotQueuedError(job_id, f"starting on {row[2]}")
        return int(row[1])

    def move_in_queue(self, job_id: str, position: int) -> list[JobRecord]:
        if position < 0:
            raise ValueError(f"queue position must be >= 0, not {position}")
        with self._write() as c:
            self._unclaimed(c, job_id)
            ids = [
                r[0]
                for r in c.execute(
                    "SELECT id FROM jobs WHERE queue_pos IS NOT NULL ORDER BY queue_pos"
                )
            ]
            ids.remove(job_id)
            ids.insert(min(position, len(ids)), job_id)
            c.executemany(
                "UPDATE jobs SET queue_pos = ? WHERE id = ? AND queue_pos IS NOT ?",
                [(i, j, i) for i, j in enumerate(ids)],
            )
            c.execute("UPDATE jobs SET updated_ns = ? WHERE id = ?", (now_ns(), job_id))
            return self._queue(c)

    def remove_queued(self, job_id: str) -> None:
        with self._write() as c:
            pos = self._unclaimed(c, job_id)
            c.execute("DELETE FROM jobs WHERE id = ?", (job_id,))
            c.execute("UPDATE jobs SET queue_pos = queue_pos - 1 WHERE queue_pos > ?", (pos,))

    def set_option(self, job_id: str, key: str, value: str | float | bool | None) -> None:
        with self._write() as c:
            row = c.execute("SELECT options_json FROM jobs WHERE id = ?", (job_id,)).fetchone()
            if row is None:
                raise JobNotFoundError(job_id)
            options = {**json.loads(row[0]), key: value}
            c.execute("UPDATE jobs SET options_json = ? WHERE id = ?", (dumps(options), job_id))

    def set_state(
        self,
        job_id: str,
        state: JobState,
        reason: str | None = None,
        only_from: Iterable[JobState] | None = None,
    ) -> JobStateChanged:
        with self._write() as c:
            current, pos = self._state(c, job_id)
            if only_from is not None and current not in set(only_from):
                raise IllegalTransitionError(job_id, current, state, "it changed meanwhile")
            event = JobStateChanged(
                job_id=job_id,
                seq=self._last_seq(c, job_id) + 1,
                state=state,
                previous=current,
                reason=reason,
            )
            self._apply_state(c, event, current, pos)
            self._insert_event(c, event)
            return event

    def mark_interrupted(
        self, reason: str = "service stopped", cell: str | None = None
    ) -> list[str]:
        sql, params = "SELECT id, state FROM jobs WHERE state IN ('running', 'paused')", []
        if cell is not None:
            sql, params = sql + " AND cell = ?", [cell]
        with self._write() as c:
            rows = c.execute(sql + " ORDER BY created_ns, rowid", params).fetchall()
            for job_id, current in rows:
                event = JobStateChanged(
                    job_id=job_id,
                    seq=self._last_seq(c, job_id) + 1,
                    state="interrupted",
                    previous=current,
                    reason=reason,
                )
                self._apply_state(c, event, current, None)
                self._insert_event(c, event)
            return [r[0] for r in rows]

    def claim(self, cell: str, worker: str) -> JobRecord | None:
        with self._write() as c:  # BEGIN IMMEDIATE: one claimer at a time, any process
            row = c.execute(
                "SELECT id FROM jobs WHERE state = 'queued' AND ("
                " (worker IS NULL AND (for_cell IS NULL OR for_cell = ?1))"
                " OR (worker IS NOT NULL AND cell = ?1))"
                " ORDER BY worker IS NULL, queue_pos LIMIT 1",
                (cell,),
            ).fetchone()
            if row is None:
                return None
            c.execute(
                "UPDATE jobs SET worker = ?, cell = ?, updated_ns = ? WHERE id = ?",
                (worker, cell, now_ns(), row[0]),
            )
            return self._job(c, row[0])

    def cell_seen(self, name: str, worker: str, state: str, job_id: str | None) -> None:
        t = now_ns()
        with self._write() as c:
            c.execute(
                "INSERT INTO cells (name, worker, state, job_id, started_ns, last_seen_ns)"
                " VALUES (?1, ?2, ?3, ?4, ?5, ?5) ON CONFLICT (name) DO UPDATE SET"
                " started_ns = CASE WHEN worker = excluded.worker THEN started_ns ELSE ?5 END,"
                " worker = excluded.worker, state = excluded.state, job_id = excluded.job_id,"
                " last_seen_ns = ?5",
                (name, worker, state, job_id, t),
            )

    def request_control(self, job_id: str, verb: ControlVerb) -> None:
        with self._write() as c:
            cur = c.execute("UPDATE jobs SET control = ? WHERE id = ?", (verb, job_id))
            if cur.rowcount == 0:
                raise JobNotFoundError(job_id)

    def take_control(self, job_id: str) -> ControlVerb | None:
        with self._write() as c:
            row = c.execute("SELECT control FROM jobs WHERE id = ?", (job_id,)).fetchone()
            if row is None:
                raise JobNotFoundError(job_id)
            if row[0] is not None:
                c.execute("UPDATE jobs SET control = NULL WHERE id = ?", (job_id,))
            return cast(ControlVerb | None, row[0])

    def lock_cell(self, name: str) -> Callable[[], None]:
        safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
        f = self.path.with_name(f"{self.path.name}.cell-{safe}.lock").open("a")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released by the kernel at exit
        except BlockingIOError:
            f.close()
            raise StoreBusyError(f"{self.path}: cell {name!r} has a worker already") from None

        def release() -> None:
            with contextlib.suppress(OSError):
                fcntl.flock(f, fcntl.LOCK_UN)
            f.close()

        return release

    def cells(self) -> list[CellRecord]:
        with self._read() as c:
            rows = c.execute(
                "SELECT name, worker, state, job_id, started_ns, last_seen_ns FROM cells"
                " ORDER BY name"
            ).fetchall()
        return [CellRecord(*r) for r in rows]

    def _apply_state(
        self, c: sqlite3.Connection, event: JobStateChanged, current: JobState, pos: int | None
    ) -> None:
        """Validate ``current -> event.state`` and write it to the job row."""
        if event.previous is not None and event.previous != current:
            raise IllegalTransitionError(
                event.job_id, current, event.state, f"the event says it was {event.previous!r}"
            )
        if event.state not in TRANSITIONS[current]:
            raise IllegalTransitionError(event.job_id, current, event.state)
        t = event.t_ns
        c.execute(
            "UPDATE jobs SET state = ?, reason = ?, updated_ns = ?, queue_pos = NULL,"
            " started_ns = CASE WHEN ? AND started_ns IS NULL THEN ? ELSE started_ns END,"
            " finished_ns = CASE WHEN ? THEN ? ELSE finished_ns END,"
            " error = CASE WHEN ? THEN ? ELSE error END,"
            " current_step = CASE WHEN ? THEN NULL ELSE current_step END"
            " WHERE id = ?",
            (
                event.state, event.reason, t,
                event.state == "running", t,
                event.state in TERMINAL_STATES, t,
                event.state == "failed", event.reason,
                event.state in TERMINAL_STATES,
                event.job_id,
            ),
        )  # fmt: skip
        if pos is not None:  # it left the queue: the jobs behind it move up
            c.execute("UPDATE jobs SET queue_pos = queue_pos - 1 WHERE queue_pos > ?", (pos,))

    # -- the event stream ------------------------------------------------------------------

    def _insert_event(self, c: sqlite3.Connection, event: Event) -> None:
        if event.seq < 1:
            raise StoreError(f"job {event.job_id}: event {event.kind} is not numbered (seq 0)")
        try:
            c.execute(
                "INSERT INTO events (job_id, seq, t_ns, kind, json) VALUES (?, ?, ?, ?, ?)",
                (event.job_id, event.seq, event.t_ns, event.kind, event.model_dump_json()),
            )
        except sqlite3.IntegrityError as e:
            if "FOREIGN KEY" in str(e):
                raise JobNotFoundError(event.job_id) from e
            raise StoreError(f"job {event.job_id}: cannot store event {event.seq}: {e}") from e

    def persist(self, event: Event) -> None:
        with self._write() as c:
            if isinstance(event, JobStateChanged):
                current, pos = self._state(c, event.job_id)
                self._apply_state(c, event, current, pos)
                self._insert_event(c, event)
            elif isinstance(event, StepStarted):
                cur = c.execute(
                    "UPDATE jobs SET updated_ns = ?, current_step = ?, current_step_ns = ?"
                    " WHERE id = ?",
                    (event.t_ns, event.step_id, event.t_ns, event.job_id),
                )
                if cur.rowcount == 0:
                    raise JobNotFoundError(event.job_id)
                self._insert_event(c, event)
            elif isinstance(event, StepFinished):
                self._step_finished(c, event)
            elif isinstance(event, DefectFound):
                self._defect_found(c, event)
            else:  # servo iterations, log lines, device faults: the stream only (the
                # foreign key checks the job); the job row is not rewritten for them
                self._insert_event(c, event)

    def _step_finished(self, c: sqlite3.Connection, ev: StepFinished) -> None:
        row = c.execute(
            "SELECT current_step, current_step_ns FROM jobs WHERE id = ?", (ev.job_id,)
        ).fetchone()
        if row is None:
            raise JobNotFoundError(ev.job_id)
        started_ns = row[1] if row[0] == ev.step_id else None
        c.execute(
            "UPDATE jobs SET cursor = ?, updated_ns = ?, current_step = NULL,"
            " current_step_ns = NULL, servo_iterations = servo_iterations + ? WHERE id = ?",
            (ev.cursor, ev.t_ns, ev.iterations, ev.job_id),
        )
        self._insert_event(c, ev)
        c.execute(
            f"INSERT INTO steps ({STEP_COLUMNS}) VALUES ({', '.join('?' * 16)})",
            (
                ev.job_id, ev.seq, ev.step_id, ev.index, ev.step_kind, ev.brick, ev.ok,
                ev.iterations, ev.duration_s, offset_json(ev.offset), ev.site,
                offset_json(ev.site_offset), dumps(ev.measured), ev.error, started_ns, ev.t_ns,
            ),
        )  # fmt: skip
        if ev.site is not None and ev.site_offset is not None:
            o = ev.site_offset
            c.execute(
                "INSERT INTO offsets (job_id, site, x_mm, y_mm, yaw_deg, step_id, seq, t_ns)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (job_id, site) DO UPDATE SET"
                " x_mm = excluded.x_mm, y_mm = excluded.y_mm, yaw_deg = excluded.yaw_deg,"
                " step_id = excluded.step_id, seq = excluded.seq, t_ns = excluded.t_ns",
                (ev.job_id, ev.site, o.x_mm, o.y_mm, o.yaw_deg, ev.step_id, ev.seq, ev.t_ns),
            )
        if ev.step_kind == "place" and ev.ok:
            c.execute(
                "UPDATE jobs SET bricks_done = (SELECT count(DISTINCT brick) FROM steps"
                " WHERE job_id = ?1 AND kind = 'place' AND ok = 1) WHERE id = ?1",
                (ev.job_id,),
            )

    def _defect_found(self, c: sqlite3.Connection, ev: DefectFound) -> None:
        row = c.execute("SELECT plan, defects_json FROM jobs WHERE id = ?", (ev.job_id,)).fetchone()
        if row is None:
            raise JobNotFoundError(ev.job_id)
        counts = json.loads(row[1])
        counts[ev.defect_kind] = counts.get(ev.defect_kind, 0) + 1
        c.execute(
            "UPDATE jobs SET updated_ns = ?, defects_json = ? WHERE id = ?",
            (ev.t_ns, dumps(counts), ev.job_id),
        )
        self._insert_event(c, ev)
        try:
            c.execute(
                f"INSERT INTO defects ({DEFECT_COLUMNS}) VALUES ({', '.join('?' * 12)})",
                (
                    ev.defect_id, ev.job_id, ev.seq, ev.t_ns, ev.defect_kind, ev.brick,
                    ev.step_id, dumps(ev.values), ev.action, ev.message, row[0],
                    ev.frame_jpeg is not None,
                ),
            )  # fmt: skip
        except sqlite3.IntegrityError as e:
            raise StoreError(f"job {ev.job_id}: cannot store defect {ev.defect_id}: {e}") from e
        if ev.frame_jpeg is not None:
            c.execute(
                "INSERT INTO defect_frames (defect_id, jpeg) VALUES (?, ?)",
                (ev.defect_id, ev.frame_jpeg),
            )

    def _exists(self, c: sqlite3.Connection, job_id: str) -> None:
        if c.execute("SELECT 1 FROM jobs WHERE id = ?", (job_id,)).fetchone() is None:
            raise JobNotFoundError(job_id)

    def events(
        self,
        job_id: str,
        after_seq: int = 0,
        limit: int | None = None,
        kinds: Sequence[str] | None = None,
    ) -> list[Event]:
        only = "" if kinds is None else f" AND kind IN ({', '.join('?' * len(kinds))})"
        with self._read() as c:
            rows = c.execute(
                f"SELECT json FROM events WHERE job_id = ? AND seq > ?{only} ORDER BY seq LIMIT ?",
                (job_id, after_seq, *(kinds or ()), -1 if limit is None else limit),
            ).fetchall()
            if not rows:
                self._exists(c, job_id)
        return [EVENT_ADAPTER.validate_json(r[0]) for r in rows]

    def _last_seq(self, c: sqlite3.Connection, job_id: str) -> int:
        row = c.execute("SELECT max(seq) FROM events WHERE job_id = ?", (job_id,)).fetchone()
        return int(row[0] or 0)

    def last_seq(self, job_id: str) -> int:
        with self._read(snapshot=True) as c:
            self._exists(c, job_id)
            return self._last_seq(c, job_id)

    def resume_point(self, job_id: str) -> ResumePoint:
        with self._read(snapshot=True) as c:
            row = c.execute("SELECT cursor FROM jobs WHERE id = ?", (job_id,)).fetchone()
            if row is None:
                raise JobNotFoundError(job_id)
            offsets = {
                site: Offset(x_mm=x, y_mm=y, yaw_deg=yaw)
                for site, x, y, yaw in c.execute(
                    "SELECT site, x_mm, y_mm, yaw_deg FROM offsets WHERE job_id = ?", (job_id,)
                )
            }
        return ResumePoint(cursor=row[0], offsets=offsets)

    def steps(self, job_id: str) -> list[StepRecord]:
        with self._read(snapshot=True) as c:
            self._exists(c, job_id)
            rows = c.execute(
                f"SELECT {STEP_COLUMNS} FROM steps WHERE job_id = ? ORDER BY seq", (job_id,)
            ).fetchall()
        return [step_record(r) for r in rows]

    # -- defects -----------------------------------------------------------------------------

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
        where, params = [], []
        for clause, value in (
            ("job_id = ?", job_id),
            ("kind = ?", kind),
            ("t_ns >= ?", since_ns),
            ("t_ns < ?", until_ns),
            ("plan = ?", plan),
        ):
            if value is not None:
                where.append(clause)
                params.append(value)
        sql = f"SELECT {DEFECT_COLUMNS} FROM defects"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY t_ns DESC, rowid DESC LIMIT ? OFFSET ?"
        with self._read() as c:
            rows = c.execute(sql, [*params, limit, offset]).fetchall()
        return [defect_record(r) for r in rows]

    def defect(self, defect_id: str) -> DefectRecord:
        with self._read() as c:
            row = c.execute(
                f"SELECT {DEFECT_COLUMNS} FROM defects WHERE id = ?", (defect_id,)
            ).fetchone()
        if row is None:
            raise DefectNotFoundError(defect_id)
        return defect_record(row)

    def defect_frame(self, defect_id: str) -> bytes | None:
        with self._read() as c:
            row = c.execute(
                "SELECT f.jpeg FROM defects AS d LEFT JOIN defect_frames AS f"
                " ON f.defect_id = d.id WHERE d.id = ?",
                (defect_id,),
            ).fetchone()
        if row is None:
            raise DefectNotFoundError(defect_id)
        return None if row[0] is None else bytes(row[0])

    # -- metrics -----------------------------------------------------------------------------

    def count_jobs_by_state(self) -> dict[JobState, int]:
        counts: dict[JobState, int] = dict.fromkeys(JOB_STATES, 0)
        with self._read() as c:
            for state, n in c.execute("SELECT state, count(*) FROM jobs GROUP BY state"):
                counts[state] = n
        return counts

    def totals(self) -> StoreTotals:
        with self._read() as c:
            row = c.execute(
                # events: each job's last seq (streams are numbered 1, 2, ...), one seek per
                # job rather than a scan of every event
                "SELECT (SELECT count(*) FROM jobs),"
                " (SELECT coalesce(sum((SELECT max(seq) FROM events WHERE job_id = j.id)), 0)"
                " FROM jobs AS j),"
                " (SELECT count(*) FROM steps), (SELECT count(*) FROM defects),"
                " (SELECT coalesce(sum(servo_iterations), 0) FROM jobs)"
            ).fetchone()
        return StoreTotals(
            jobs=row[0], events=row[1], steps=row[2], defects=row[3], servo_iterations=row[4]
        )
