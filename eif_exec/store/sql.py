"""``SqlStore``: the ``JobStore`` in SQL, written once for both backends: every query, the
validation of state changes and what each event writes.

A backend (``sqlite.SqliteStore``, ``postgres.PostgresStore``) subclasses it with what is
its own: the connection and its transactions (``_read``, ``_write``), creating the schema
(``_migrate`` here runs the migration files), ``lock_cell``, notifications
(``_queue_changed``, ``_event_stored``; none by default) and the few words its SQL spells
otherwise (the class attributes ``ROW_LOCK`` ... ``INTEGRITY_ERROR``).

The queries take ``?`` placeholders, SQLite's own; PostgreSQL's cursor turns them into
``%s``. Everything else in them is SQL both databases read alike.
"""

from __future__ import annotations

import json
from abc import abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import AbstractContextManager
from functools import cache
from importlib import resources
from typing import Any, ClassVar, Protocol, cast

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
    AuditRecord,
    CellHeldError,
    CellRecord,
    ControlVerb,
    DefectNotFoundError,
    DefectRecord,
    DeliveryRecord,
    DeliveryState,
    FinishedJob,
    IllegalTransitionError,
    JobNotFoundError,
    JobRecord,
    JobStore,
    LeaseLostError,
    NotFinishedError,
    NotFoundError,
    NotQueuedError,
    PlanSource,
    ResumePoint,
    SchemaVersionError,
    SourceFormat,
    StepRecord,
    StoreError,
    StoreTotals,
    new_job_id,
)
from eif_exec.store.rows import (
    AUDIT_COLUMNS,
    DEFECT_COLUMNS,
    DELIVERY_COLUMNS,
    JOB_COLUMNS,
    STEP_COLUMNS,
    defect_record,
    dumps,
    job_record,
    offset_json,
    step_record,
)


class Cursor(Protocol):
    """What the queries need of a DB-API cursor (``sqlite3.Cursor`` is one)."""

    @property
    def rowcount(self) -> int: ...

    def execute(self, sql: str, params: Sequence[Any] = (), /) -> Cursor: ...

    def executemany(self, sql: str, params: Iterable[Sequence[Any]], /) -> Cursor: ...

    def fetchone(self) -> Any: ...

    def fetchall(self) -> list[Any]: ...


@cache
def sql_file(name: str) -> tuple[str, ...] | None:
    """The statements of ``name``, package data beside this module, split on every
    semicolon (so none may stand in a comment or a string literal); ``None`` if there is
    no such file."""
    f = resources.files("eif_exec.store").joinpath(name)
    if not f.is_file():
        return None
    return tuple(s for s in f.read_text(encoding="utf-8").split(";") if s.strip())


def marks(n: int) -> str:
    """``n`` placeholders, for a VALUES or an IN list."""
    return ", ".join("?" * n)


class SqlStore(JobStore):
    """The ``JobStore`` methods, on the transactions a backend gives (see the module
    docstring). Every public call is one ``_read`` or ``_write``."""

    SCHEMA_VERSION: ClassVar[int]
    """The version of the backend's schema file; an older database is migrated."""
    MIGRATION: ClassVar[str]
    """The name of the file that takes a database from ``version - 1`` to ``version``, a
    ``str.format`` pattern (``"migrate_{}.sql"``)."""
    ROW_LOCK: ClassVar[str]
    """Appended to a SELECT of rows the transaction then writes (``" FOR UPDATE"``, or
    ``""`` where a write transaction holds the whole database)."""
    CLAIM_LOCK: ClassVar[str]
    """Appended to ``claim``'s SELECT of the next job."""
    INSERTION_ORDER: ClassVar[str]
    """The column that orders rows as they were inserted (ties of ``created_ns``, ``t_ns``)."""
    PLACED_OK: ClassVar[str]
    """``steps.ok`` is true, spelled as the ``steps_placed`` index's WHERE has it."""
    NOW_NS: ClassVar[str]
    """The database's clock in ns since the epoch, as an SQL expression (leases)."""
    INTEGRITY_ERROR: ClassVar[type[Exception]]
    """What the driver raises for a violated constraint."""

    _name: str
    """The database, as messages name it."""

    # -- what a backend provides -------------------------------------------------------------

    @abstractmethod
    def _read(self, snapshot: bool = False) -> AbstractContextManager[Cursor]:
        """A cursor for reading; ``snapshot``: every SELECT in the body sees one commit.
        Driver errors come out as ``StoreError``."""

    @abstractmethod
    def _write(self, queue: bool = False) -> AbstractContextManager[Cursor]:
        """One write transaction, committed when the body returns and rolled back if it
        raises; ``queue``: the body moves ``queue_pos`` (writers doing so take turns).
        Driver errors come out as ``StoreError`` (``StoreBusyError``: it could not start,
        or wait for a lock, within the busy timeout)."""

    @abstractmethod
    def _is_foreign_key(self, error: Exception) -> bool:
        """Whether ``error`` (an ``INTEGRITY_ERROR``) is a violated foreign key."""

    @abstractmethod
    def _set_version(self, c: Cursor, version: int) -> None:
        """Record that the schema is now at ``version``."""

    def _queue_changed(self, c: Cursor, job_id: str) -> None:
        """The transaction of ``c`` changes the queue (by ``job_id``): announce it."""

    def _event_stored(self, c: Cursor, event: Event) -> None:
        """The transaction of ``c`` stores ``event``: announce it."""

    def _migrate(self, c: Cursor, version: int) -> None:
        """Take a database at schema ``version`` to ``SCHEMA_VERSION``, a migration file
        after another: ``SchemaVersionError`` for a newer version or a missing step."""
        if version > self.SCHEMA_VERSION:
            raise SchemaVersionError(
                f"{self._name}: schema version {version} was written by a newer eif-exec;"
                f" this one reads version {self.SCHEMA_VERSION}"
            )
        while version < self.SCHEMA_VERSION:
            steps = sql_file(self.MIGRATION.format(version + 1))
            if steps is None:
                raise SchemaVersionError(
                    f"{self._name}: schema version {version} has no migration to {version + 1}"
                )
            for statement in steps:
                c.execute(statement)
            version += 1
            self._set_version(c, version)

    # -- jobs and the queue ----------------------------------------------------------------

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
        if copies < 1:
            raise ValueError(f"copies must be >= 1, not {copies}")
        try:
            options_json = dumps(dict(options or {}))
        except (TypeError, ValueError) as e:
            raise StoreError(f"job options are not JSON: {e}") from e
        text = program_json(program)
        ids = [new_job_id() for _ in range(copies)]
        t = now_ns()
        with self._write(queue=True) as c:
            # after the last queued job of this priority or higher (a job moved by hand
            # stays where it was put); the jobs behind move down
            (pos,) = c.execute(
                "SELECT coalesce(max(queue_pos) + 1, 0) FROM jobs WHERE queue_pos IS NOT NULL"
                " AND priority >= ?",
                (priority,),
            ).fetchone()
            c.execute(
                "UPDATE jobs SET queue_pos = queue_pos + ? WHERE queue_pos >= ?", (copies, pos)
            )
            for i, job_id in enumerate(ids):
                c.execute(
                    "INSERT INTO jobs (id, state, plan, source_format, options_json, cell,"
                    " created_ns, updated_ns, queue_pos, steps_total, bricks_total, for_cell,"
                    f" priority) VALUES (?, 'queued', {marks(11)})",
                    (
                        job_id, plan_name or program.plan, source_format, options_json, cell,
                        t + i, t + i, pos + i, len(program.steps), program.bricks, for_cell,
                        priority,
                    ),
                )  # fmt: skip
                c.execute(
                    "INSERT INTO job_texts (job_id, source_text, program_json) VALUES (?, ?, ?)",
                    (job_id, source_text, text),
                )
            self._queue_changed(c, ids[0])
            return [self._job(c, job_id) for job_id in ids]

    def _job(self, c: Cursor, job_id: str) -> JobRecord:
        jobs = self._jobs(c, f"SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?", (job_id,))
        if not jobs:
            raise JobNotFoundError(job_id)
        return jobs[0]

    @staticmethod
    def _jobs(c: Cursor, sql: str, params: Sequence[Any]) -> list[JobRecord]:
        return [job_record(r) for r in c.execute(sql, params).fetchall()]

    def get_job(self, job_id: str) -> JobRecord:
        # one SELECT is its own snapshot: no BEGIN/COMMIT around it (on SQLite each
        # statement lets go of the GIL, and a busy process's API thread waits to get it
        # back every time)
        with self._read() as c:
            return self._job(c, job_id)

    def _row(self, sql: str, key: str, missing: Callable[[str], StoreError]) -> Any:
        """The row ``sql`` reads for ``key`` (its one parameter): ``missing(key)`` if none."""
        with self._read() as c:
            row = c.execute(sql, (key,)).fetchone()
        if row is None:
            raise missing(key)
        return row

    def job_source(self, job_id: str) -> PlanSource:
        row = self._row(
            "SELECT t.source_text, j.source_format FROM jobs AS j"
            " JOIN job_texts AS t ON t.job_id = j.id WHERE j.id = ?",
            job_id,
            JobNotFoundError,
        )
        return PlanSource(text=row[0], format=row[1])

    def job_program(self, job_id: str) -> Program:
        row = self._row(
            "SELECT program_json FROM job_texts WHERE job_id = ?", job_id, JobNotFoundError
        )
        return program_from_json(row[0])

    def job_program_text(self, job_id: str) -> str:
        row = self._row(
            "SELECT program_json FROM job_texts WHERE job_id = ?", job_id, JobNotFoundError
        )
        return str(row[0])

    def set_program(self, job_id: str, program: Program) -> None:
        text = program_json(program)
        with self._write() as c:
            row = self._job_row(c, job_id, "state, steps_total")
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
        sql = f"SELECT {JOB_COLUMNS} FROM jobs"
        params: list[str | int] = []
        if states is not None:
            wanted = list(states)
            if not wanted:
                return []
            sql += f" WHERE state IN ({marks(len(wanted))})"
            params.extend(wanted)
        sql += f" ORDER BY created_ns DESC, {self.INSERTION_ORDER} DESC LIMIT ? OFFSET ?"
        with self._read() as c:
            return self._jobs(c, sql, [*params, limit, offset])

    def queue(self) -> list[JobRecord]:
        with self._read() as c:
            return self._queue(c)

    def _queue(self, c: Cursor) -> list[JobRecord]:
        return self._jobs(
            c, f"SELECT {JOB_COLUMNS} FROM jobs WHERE queue_pos IS NOT NULL ORDER BY queue_pos", ()
        )

    def _job_row(self, c: Cursor, job_id: str, columns: str) -> Any:
        """``columns`` of the job's row, which the transaction then writes (``ROW_LOCK``):
        ``JobNotFoundError`` if there is none."""
        row = c.execute(
            f"SELECT {columns} FROM jobs WHERE id = ?{self.ROW_LOCK}", (job_id,)
        ).fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        return row

    def _state(self, c: Cursor, job_id: str) -> tuple[JobState, int | None, str | None]:
        """The job's state, queue position and worker (``JobNotFoundError``)."""
        row = self._job_row(c, job_id, "state, queue_pos, worker")
        return row[0], row[1], row[2]

    def _unclaimed(self, c: Cursor, job_id: str) -> int:
        """The queue position of a queued job no worker has claimed (``NotQueuedError``)."""
        state, pos, worker = self._state(c, job_id)
        if state != "queued" or pos is None:
            raise NotQueuedError(job_id, state)
        if worker is not None:
            raise NotQueuedError(job_id, f"starting on {worker}")
        return pos

    def move_in_queue(self, job_id: str, position: int) -> list[JobRecord]:
        if position < 0:
            raise ValueError(f"queue position must be >= 0, not {position}")
        with self._write(queue=True) as c:
            self._unclaimed(c, job_id)
            rows = c.execute(
                "SELECT id FROM jobs WHERE queue_pos IS NOT NULL ORDER BY queue_pos"
            ).fetchall()
            ids = [r[0] for r in rows]
            ids.remove(job_id)
            ids.insert(min(position, len(ids)), job_id)
            c.executemany(  # every row is queued (queue_pos not NULL): only those that move
                "UPDATE jobs SET queue_pos = ? WHERE id = ? AND queue_pos <> ?",
                [(i, j, i) for i, j in enumerate(ids)],
            )
            c.execute("UPDATE jobs SET updated_ns = ? WHERE id = ?", (now_ns(), job_id))
            self._queue_changed(c, job_id)
            return self._queue(c)

    def remove_queued(self, job_id: str) -> None:
        with self._write(queue=True) as c:
            pos = self._unclaimed(c, job_id)
            c.execute("DELETE FROM jobs WHERE id = ?", (job_id,))
            c.execute("UPDATE jobs SET queue_pos = queue_pos - 1 WHERE queue_pos > ?", (pos,))
            self._queue_changed(c, job_id)

    def delete_job(self, job_id: str) -> None:
        with self._write() as c:
            state = self._job_row(c, job_id, "state")[0]
            if state not in TERMINAL_STATES:
                raise NotFinishedError(job_id, state)
            c.execute("DELETE FROM jobs WHERE id = ?", (job_id,))

    def finished_jobs(self, before_ns: int | None = None, limit: int = 1000) -> list[FinishedJob]:
        sql = (
            "SELECT id, finished_ns FROM jobs WHERE state IN ('completed', 'failed',"
            " 'cancelled') AND finished_ns IS NOT NULL"
        )
        params: list[int] = []
        if before_ns is not None:
            sql += " AND finished_ns < ?"
            params.append(before_ns)
        sql += f" ORDER BY finished_ns, {self.INSERTION_ORDER} LIMIT ?"
        with self._read() as c:
            rows = c.execute(sql, [*params, limit]).fetchall()
        return [FinishedJob(r[0], r[1]) for r in rows]

    def set_option(self, job_id: str, key: str, value: str | float | bool | None) -> None:
        with self._write() as c:
            row = self._job_row(c, job_id, "options_json")
            options = {**json.loads(row[0]), key: value}
            c.execute("UPDATE jobs SET options_json = ? WHERE id = ?", (dumps(options), job_id))

    def set_state(
        self,
        job_id: str,
        state: JobState,
        reason: str | None = None,
        only_from: Iterable[JobState] | None = None,
    ) -> JobStateChanged:
        with self._write(queue=True) as c:
            current, pos, _ = self._state(c, job_id)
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
        sql += f" ORDER BY created_ns, {self.INSERTION_ORDER}{self.ROW_LOCK}"
        with self._write(queue=True) as c:
            rows = c.execute(sql, params).fetchall()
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
        # exactly once: SQLite's write transaction is one claimer at a time in any process,
        # PostgreSQL's CLAIM_LOCK skips the rows another claimer holds
        with self._write() as c:
            row = c.execute(
                "SELECT id FROM jobs WHERE state = 'queued' AND ("
                " (worker IS NULL AND (for_cell IS NULL OR for_cell = ?))"
                " OR (worker IS NOT NULL AND cell = ?))"
                f" ORDER BY worker IS NULL, queue_pos LIMIT 1{self.CLAIM_LOCK}",
                (cell, cell),
            ).fetchone()
            if row is None:
                return None
            c.execute(
                "UPDATE jobs SET worker = ?, cell = ?, updated_ns = ? WHERE id = ?",
                (worker, cell, now_ns(), row[0]),
            )
            return self._job(c, row[0])

    # -- cells -------------------------------------------------------------------------------

    def cell_seen(self, name: str, worker: str, state: str, job_id: str | None) -> None:
        t = now_ns()
        with self._write() as c:
            c.execute(
                "INSERT INTO cells (name, worker, state, job_id, started_ns, last_seen_ns)"
                " VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT (name) DO UPDATE SET started_ns ="
                " CASE WHEN cells.worker = excluded.worker THEN cells.started_ns"
                " ELSE excluded.started_ns END, worker = excluded.worker,"
                " state = excluded.state, job_id = excluded.job_id,"
                " last_seen_ns = excluded.last_seen_ns",
                (name, worker, state, job_id, t, t),
            )

    def acquire_cell(
        self, name: str, worker: str, lease_s: float, take_from: str | None = None
    ) -> int:
        t = now_ns()
        with self._write() as c:
            c.execute(
                "INSERT INTO cells (name, worker, state, job_id, started_ns, last_seen_ns)"
                " VALUES (?, ?, 'stopped', NULL, ?, ?) ON CONFLICT (name) DO NOTHING",
                (name, worker, t, t),
            )
            holder, token, live, until = c.execute(
                f"SELECT worker, token, lease_until_ns >= {self.NOW_NS}, lease_until_ns"
                f" FROM cells WHERE name = ?{self.ROW_LOCK}",
                (name,),
            ).fetchone()
            if live and holder not in (worker, take_from):
                raise CellHeldError(
                    f"{self._name}: cell {name!r} has a worker already ({holder}, its lease"
                    f" renewed until {until})"
                )
            c.execute(
                f"UPDATE cells SET worker = ?, state = 'idle', job_id = NULL, started_ns = ?,"
                f" last_seen_ns = ?, lease_until_ns = {self.NOW_NS} + ?, token = ?"
                " WHERE name = ?",
                (worker, t, t, round(lease_s * 1e9), int(token) + 1, name),
            )
            return int(token) + 1

    def renew_cell(
        self, name: str, worker: str, token: int, lease_s: float, state: str, job_id: str | None
    ) -> bool:
        with self._write() as c:
            cur = c.execute(
                f"UPDATE cells SET lease_until_ns = {self.NOW_NS} + ?, last_seen_ns = ?,"
                " state = ?, job_id = ? WHERE name = ? AND worker = ? AND token = ?"
                f" AND lease_until_ns >= {self.NOW_NS}",
                (round(lease_s * 1e9), now_ns(), state, job_id, name, worker, token),
            )
            return cur.rowcount == 1

    def release_cell(self, name: str, token: int) -> None:
        with self._write() as c:
            c.execute(
                "UPDATE cells SET lease_until_ns = 0, state = 'stopped', job_id = NULL,"
                " last_seen_ns = ? WHERE name = ? AND token = ?",
                (now_ns(), name, token),
            )

    def rescue_orphans(self) -> list[str]:
        with self._write(queue=True) as c:
            expired = f"SELECT name FROM cells WHERE lease_until_ns < {self.NOW_NS}"
            rows = c.execute(
                "SELECT j.id, j.state, j.cell, c.worker, j.control FROM jobs j JOIN cells c ON"
                f" c.name = j.cell WHERE j.state IN ('running', 'paused') AND j.cell IN"
                f" ({expired}) ORDER BY j.created_ns{self.ROW_LOCK}"
            ).fetchall()
            for job_id, current, cell, worker, control in rows:
                why = f"the lease of {worker} on cell {cell} expired"
                cancel = control == "cancel"  # asked of a worker that was gone
                event = JobStateChanged(
                    job_id=job_id, seq=self._last_seq(c, job_id) + 1,
                    state="cancelled" if cancel else "interrupted", previous=current,
                    reason=f"cancelled by request ({why})" if cancel else f"orphaned: {why}",
                )  # fmt: skip
                if cancel:
                    c.execute("UPDATE jobs SET control = NULL WHERE id = ?", (job_id,))
                self._apply_state(c, event, current, None)
                self._insert_event(c, event)
            c.execute(
                "UPDATE jobs SET worker = NULL, cell = NULL, updated_ns = ? WHERE state ="
                f" 'queued' AND worker IS NOT NULL AND for_cell IS NULL AND cell IN ({expired})",
                (now_ns(),),
            )
            return [r[0] for r in rows]

    def take_resumes(self, cell: str) -> list[str]:
        with self._write() as c:
            rows = c.execute(
                "SELECT id FROM jobs WHERE state = 'interrupted' AND cell = ? AND control ="
                f" 'resume' ORDER BY created_ns{self.ROW_LOCK}",
                (cell,),
            ).fetchall()
            for (job_id,) in rows:
                c.execute("UPDATE jobs SET control = NULL WHERE id = ?", (job_id,))
            return [r[0] for r in rows]

    def cells(self) -> list[CellRecord]:
        with self._read() as c:
            rows = c.execute(
                "SELECT name, worker, state, job_id, started_ns, last_seen_ns FROM cells"
                " ORDER BY name"
            ).fetchall()
        return [CellRecord(*r) for r in rows]

    def request_control(self, job_id: str, verb: ControlVerb) -> None:
        with self._write() as c:
            if c.execute("UPDATE jobs SET control = ? WHERE id = ?", (verb, job_id)).rowcount == 0:
                raise JobNotFoundError(job_id)
            self._queue_changed(c, job_id)

    def take_control(self, job_id: str) -> ControlVerb | None:
        with self._write() as c:
            row = self._job_row(c, job_id, "control")
            if row[0] is not None:
                c.execute("UPDATE jobs SET control = NULL WHERE id = ?", (job_id,))
            return cast(ControlVerb | None, row[0])

    # -- the event stream ------------------------------------------------------------------

    def _apply_state(
        self, c: Cursor, event: JobStateChanged, current: JobState, pos: int | None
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
            self._queue_changed(c, event.job_id)

    def _insert_event(self, c: Cursor, event: Event) -> None:
        if event.seq < 1:
            raise StoreError(f"job {event.job_id}: event {event.kind} is not numbered (seq 0)")
        try:
            c.execute(
                "INSERT INTO events (job_id, seq, t_ns, kind, json) VALUES (?, ?, ?, ?, ?)",
                (event.job_id, event.seq, event.t_ns, event.kind, event.model_dump_json()),
            )
        except self.INTEGRITY_ERROR as e:
            if self._is_foreign_key(e):
                raise JobNotFoundError(event.job_id) from e
            raise StoreError(f"job {event.job_id}: cannot store event {event.seq}: {e}") from e
        self._event_stored(c, event)

    _fence: tuple[str, int] | None = None

    def set_fence(self, cell: str | None, token: int = 0) -> None:
        self._fence = None if cell is None else (cell, token)

    def _check_fence(self, c: Cursor) -> None:
        fence = self._fence
        if fence is None:
            return
        row = c.execute(
            f"SELECT token, lease_until_ns >= {self.NOW_NS} FROM cells WHERE name = ?",
            (fence[0],),
        ).fetchone()
        if row is None or row[0] != fence[1] or not row[1]:
            why = "passed to another worker" if row and row[0] != fence[1] else "expired"
            raise LeaseLostError(
                f"{self._name}: the lease of cell {fence[0]!r} (token {fence[1]}) has {why}:"
                " not written"
            )

    def persist(self, event: Event) -> None:
        with self._write(queue=isinstance(event, JobStateChanged)) as c:
            self._check_fence(c)
            if isinstance(event, JobStateChanged):
                current, pos, _ = self._state(c, event.job_id)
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

    def _step_finished(self, c: Cursor, ev: StepFinished) -> None:
        row = self._job_row(c, ev.job_id, "current_step, current_step_ns")
        started_ns = row[1] if row[0] == ev.step_id else None
        c.execute(
            "UPDATE jobs SET cursor = ?, updated_ns = ?, current_step = NULL,"
            " current_step_ns = NULL, servo_iterations = servo_iterations + ? WHERE id = ?",
            (ev.cursor, ev.t_ns, ev.iterations, ev.job_id),
        )
        self._insert_event(c, ev)
        c.execute(
            f"INSERT INTO steps ({STEP_COLUMNS}) VALUES ({marks(16)})",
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
                f" VALUES ({marks(8)}) ON CONFLICT (job_id, site) DO UPDATE SET"
                " x_mm = excluded.x_mm, y_mm = excluded.y_mm, yaw_deg = excluded.yaw_deg,"
                " step_id = excluded.step_id, seq = excluded.seq, t_ns = excluded.t_ns",
                (ev.job_id, ev.site, o.x_mm, o.y_mm, o.yaw_deg, ev.step_id, ev.seq, ev.t_ns),
            )
        if ev.step_kind == "place" and ev.ok:
            c.execute(
                "UPDATE jobs SET bricks_done = (SELECT count(DISTINCT brick) FROM steps"
                f" WHERE job_id = ? AND kind = 'place' AND {self.PLACED_OK}) WHERE id = ?",
                (ev.job_id, ev.job_id),
            )

    def _defect_found(self, c: Cursor, ev: DefectFound) -> None:
        row = self._job_row(c, ev.job_id, "plan, defects_json")
        counts = json.loads(row[1])
        counts[ev.defect_kind] = counts.get(ev.defect_kind, 0) + 1
        c.execute(
            "UPDATE jobs SET updated_ns = ?, defects_json = ? WHERE id = ?",
            (ev.t_ns, dumps(counts), ev.job_id),
        )
        self._insert_event(c, ev)
        try:
            c.execute(
                f"INSERT INTO defects ({DEFECT_COLUMNS}) VALUES ({marks(12)})",
                (
                    ev.defect_id, ev.job_id, ev.seq, ev.t_ns, ev.defect_kind, ev.brick,
                    ev.step_id, dumps(ev.values), ev.action, ev.message, row[0],
                    ev.frame_jpeg is not None,
                ),
            )  # fmt: skip
        except self.INTEGRITY_ERROR as e:
            raise StoreError(f"job {ev.job_id}: cannot store defect {ev.defect_id}: {e}") from e
        if ev.frame_jpeg is not None:
            c.execute(
                "INSERT INTO defect_frames (defect_id, jpeg) VALUES (?, ?)",
                (ev.defect_id, ev.frame_jpeg),
            )

    @staticmethod
    def _exists(c: Cursor, job_id: str) -> None:
        if c.execute("SELECT 1 FROM jobs WHERE id = ?", (job_id,)).fetchone() is None:
            raise JobNotFoundError(job_id)

    def events(
        self,
        job_id: str,
        after_seq: int = 0,
        limit: int | None = None,
        kinds: Sequence[str] | None = None,
    ) -> list[Event]:
        sql, params = "SELECT json FROM events WHERE job_id = ? AND seq > ?", [job_id, after_seq]
        if kinds is not None:  # none of no kinds (PostgreSQL has no empty IN list)
            sql += f" AND kind IN ({marks(len(kinds))})" if kinds else " AND 1 = 0"
            params.extend(kinds)
        sql += " ORDER BY seq"
        if limit is not None:
            sql += " LIMIT ?"
            params.append(limit)
        with self._read() as c:
            rows = c.execute(sql, params).fetchall()
            if not rows:
                self._exists(c, job_id)
        return [EVENT_ADAPTER.validate_json(r[0]) for r in rows]

    @staticmethod
    def _last_seq(c: Cursor, job_id: str) -> int:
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
            rows = c.execute(
                "SELECT site, x_mm, y_mm, yaw_deg FROM offsets WHERE job_id = ?", (job_id,)
            ).fetchall()
        offsets = {site: Offset(x_mm=x, y_mm=y, yaw_deg=yaw) for site, x, y, yaw in rows}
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
        where: list[str] = []
        params: list[str | int] = []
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
        sql += f" ORDER BY t_ns DESC, {self.INSERTION_ORDER} DESC LIMIT ? OFFSET ?"
        with self._read() as c:
            rows = c.execute(sql, [*params, limit, offset]).fetchall()
        return [defect_record(r) for r in rows]

    def defect(self, defect_id: str) -> DefectRecord:
        return defect_record(
            self._row(
                f"SELECT {DEFECT_COLUMNS} FROM defects WHERE id = ?", defect_id, DefectNotFoundError
            )
        )

    def defect_frame(self, defect_id: str) -> bytes | None:
        row = self._row(
            "SELECT f.jpeg FROM defects AS d LEFT JOIN defect_frames AS f"
            " ON f.defect_id = d.id WHERE d.id = ?",
            defect_id,
            DefectNotFoundError,
        )
        return None if row[0] is None else bytes(row[0])

    # -- the audit log and the notification deliveries --------------------------------------

    def add_audit(self, record: AuditRecord) -> None:
        with self._write() as c:
            c.execute(
                f"INSERT INTO audit ({AUDIT_COLUMNS}) VALUES ({marks(7)})",
                (
                    record.t_ns, record.key_name, record.role, record.method, record.path,
                    record.status, record.client,
                ),
            )  # fmt: skip

    def audit(self, limit: int = 100, offset: int = 0) -> list[AuditRecord]:
        with self._read() as c:
            rows = c.execute(
                f"SELECT {AUDIT_COLUMNS} FROM audit ORDER BY t_ns DESC,"
                f" {self.INSERTION_ORDER} DESC LIMIT ? OFFSET ?",
                (limit, offset),
            ).fetchall()
        return [AuditRecord(*r) for r in rows]

    def add_delivery(self, target: str, topic: str, job_id: str, seq: int) -> str | None:
        delivery_id, t = new_job_id(), now_ns()
        with self._write() as c:
            cur = c.execute(
                f"INSERT INTO deliveries ({DELIVERY_COLUMNS}) VALUES"
                f" ({marks(11)}) ON CONFLICT (target, topic, job_id, seq) DO NOTHING",
                (delivery_id, target, topic, job_id, seq, "pending", 0, None, None, t, t),
            )
            return delivery_id if cur.rowcount == 1 else None

    def update_delivery(
        self,
        delivery_id: str,
        state: DeliveryState,
        attempts: int,
        status: int | None,
        error: str | None,
    ) -> None:
        with self._write() as c:
            cur = c.execute(
                "UPDATE deliveries SET outcome = ?, attempts = ?, status = ?, error = ?,"
                " updated_ns = ? WHERE id = ?",
                (state, attempts, status, error, now_ns(), delivery_id),
            )
            if cur.rowcount == 0:
                raise NotFoundError(f"no delivery {delivery_id!r}")

    def deliveries(
        self, limit: int = 100, offset: int = 0, state: DeliveryState | None = None
    ) -> list[DeliveryRecord]:
        sql, params = f"SELECT {DELIVERY_COLUMNS} FROM deliveries", []
        if state is not None:
            sql, params = sql + " WHERE outcome = ?", [state]
        sql += f" ORDER BY created_ns DESC, {self.INSERTION_ORDER} DESC LIMIT ? OFFSET ?"
        with self._read() as c:
            rows = c.execute(sql, [*params, limit, offset]).fetchall()
        return [DeliveryRecord(*r) for r in rows]

    def prune_logs(self, before_ns: int) -> int:
        with self._write() as c:
            n = c.execute("DELETE FROM audit WHERE t_ns < ?", (before_ns,)).rowcount
            n += c.execute(
                "DELETE FROM deliveries WHERE updated_ns < ? AND outcome <> 'pending'",
                (before_ns,),
            ).rowcount
            return n

    # -- metrics -----------------------------------------------------------------------------

    def ping(self) -> None:
        with self._read() as c:
            c.execute("SELECT 1").fetchone()

    def count_jobs_by_state(self) -> dict[JobState, int]:
        counts: dict[JobState, int] = dict.fromkeys(JOB_STATES, 0)
        with self._read() as c:
            for state, n in c.execute("SELECT state, count(*) FROM jobs GROUP BY state").fetchall():
                counts[state] = n
        return counts

    def totals(self) -> StoreTotals:
        with self._read() as c:  # one SELECT: one snapshot
            row = c.execute(
                # events: each job's last seq (streams are numbered 1, 2, ...), one seek per
                # job rather than a scan of every event
                "SELECT (SELECT count(*) FROM jobs),"
                " (SELECT coalesce(sum((SELECT max(seq) FROM events WHERE job_id = j.id)), 0)"
                " FROM jobs AS j),"
                " (SELECT count(*) FROM steps), (SELECT count(*) FROM defects),"
                " (SELECT coalesce(sum(servo_iterations), 0) FROM jobs)"
            ).fetchone()
        return StoreTotals(  # int(): PostgreSQL's sums are NUMERIC
            jobs=row[0], events=int(row[1]), steps=row[2], defects=row[3],
            servo_iterations=int(row[4]),
        )  # fmt: skip
