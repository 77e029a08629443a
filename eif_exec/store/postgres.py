"""``PostgresStore``: the job store in a PostgreSQL database (psycopg 3), for several cells
and API processes sharing one queue.

The same ``JobStore`` as ``SqliteStore``, table for table (``postgres_schema.sql``), with
what a server adds:

- **Transactions.** Every public call is one transaction on a connection of a
  ``psycopg_pool.ConnectionPool``: committed whole when it returns, rolled back when it
  raises. Everything that moves the queue (create, move, remove, a job leaving it) first
  takes one transaction-scoped advisory lock, so the dense ``queue_pos`` stays dense with
  several writers; reads of several tables run ``REPEATABLE READ`` (one snapshot).
- **Claims.** ``claim`` takes the next job for a cell with ``SELECT ... FOR UPDATE SKIP
  LOCKED``: two workers claiming at once never wait for each other and never get the same
  job.
- **Notifications.** Every stored event is announced on the channel ``eif_events``
  (payload ``"<job id> <seq>"``) and every queue change on ``eif_queue`` (the job id), by
  ``pg_notify`` in the transaction that stored it (PostgreSQL delivers at commit, never
  for a rollback). ``listen`` calls back on them from a thread of its own.
- **Waits.** ``busy_timeout_s`` bounds the wait for a pooled connection and, as
  ``lock_timeout``, for any lock: ``StoreBusyError`` after it.

Schema versions as SQLite's: ``eif_schema.version`` is ``SCHEMA_VERSION`` for a new
database; an older one is migrated by ``postgres_migrate_<n>.sql`` files in order, a newer
one is a ``SchemaVersionError``. URLs are libpq's (``postgresql://user@host:port/db``).
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from functools import cache
from importlib import resources
from typing import Any, cast

import psycopg
import psycopg_pool
from psycopg import errors as pg_errors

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

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
APPLICATION = "eif-exec"
EVENTS_CHANNEL = "eif_events"
QUEUE_CHANNEL = "eif_queue"
QUEUE_LOCK = 0x45494651  # "EIFQ": the advisory lock of every queue change
SCHEMA_LOCK = 0x45494653  # "EIFS": creating or migrating the schema
LISTEN_POLL_S = 0.25
RECONNECT_S = 1.0
MS_PER_S = 1000

EventCallback = Callable[[str, int], None]
QueueCallback = Callable[[str], None]


def is_postgres_url(text: str) -> bool:
    return text.startswith(("postgresql://", "postgres://"))


@cache
def schema_statements() -> tuple[str, ...]:
    text = (
        resources.files("eif_exec.store")
        .joinpath("postgres_schema.sql")
        .read_text(encoding="utf-8")
    )
    return tuple(s for s in text.split(";") if s.strip())


def _migration(version: int) -> tuple[str, ...] | None:
    """The statements taking a database from ``version - 1`` to ``version``, if any."""
    f = resources.files("eif_exec.store").joinpath(f"postgres_migrate_{version}.sql")
    if not f.is_file():
        return None
    return tuple(s for s in f.read_text(encoding="utf-8").split(";") if s.strip())


def _safe_url(url: str) -> str:
    """The URL without a password (for messages)."""
    try:
        info = psycopg.conninfo.conninfo_to_dict(url)
    except psycopg.ProgrammingError:
        return "<an invalid PostgreSQL URL>"
    info.pop("password", None)
    host, port, db = info.get("host", ""), info.get("port", ""), info.get("dbname", "")
    return f"postgresql://{info.get('user', '')}@{host}{':' if port else ''}{port}/{db}"


class PostgresStore(JobStore):
    """The job store in the PostgreSQL database at ``url`` (the schema is created on first
    use). ``StoreError`` if the server cannot be reached within ``connect_timeout_s``;
    ``SchemaVersionError`` for a newer schema or a database holding other ``jobs``."""

    reads_may_block = True  # a round trip to a server

    def __init__(
        self,
        url: str,
        *,
        busy_timeout_s: float = 10.0,
        connect_timeout_s: float = 10.0,
        max_connections: int = 8,
    ) -> None:
        self.url = url
        self._name = _safe_url(url)
        self._busy_timeout_s = busy_timeout_s
        self._closed = False
        self._listeners: list[_Listener] = []
        lock_ms = round(busy_timeout_s * MS_PER_S)

        def configure(conn: psycopg.Connection[Any]) -> None:
            conn.execute(f"SET lock_timeout = {lock_ms}")
            conn.commit()

        self._pool = psycopg_pool.ConnectionPool(
            url, min_size=1, max_size=max_connections, open=False, configure=configure,
            kwargs={"connect_timeout": max(1, round(connect_timeout_s))}, name="eif-store",
        )  # fmt: skip
        try:
            self._pool.open(wait=True, timeout=connect_timeout_s)
        except (psycopg_pool.PoolTimeout, psycopg.Error) as e:
            self._pool.close()
            raise StoreError(f"{self._name}: cannot connect to the store: {e}") from e
        try:
            self._check_or_create()
        except BaseException:
            self.close()
            raise

    def __repr__(self) -> str:
        return f"PostgresStore({self._name!r})"

    # -- connections and transactions ------------------------------------------------------

    @contextmanager
    def _tx(self, *, queue: bool = False, snapshot: bool = False) -> Iterator[psycopg.Cursor[Any]]:
        """One transaction (committed when the body returns, rolled back if it raises);
        ``queue`` takes the queue lock first, ``snapshot`` reads one snapshot."""
        if self._closed:
            raise StoreError(f"{self!r} is closed")
        try:
            with self._pool.connection(timeout=self._busy_timeout_s) as conn:
                cur = conn.cursor()
                if snapshot:
                    cur.execute("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ READ ONLY")
                if queue:
                    cur.execute("SELECT pg_advisory_xact_lock(%s)", (QUEUE_LOCK,))
                yield cur
        except psycopg_pool.PoolTimeout as e:
            raise StoreBusyError(
                f"{self._name}: no connection free within {self._busy_timeout_s:g} s"
            ) from e
        except pg_errors.LockNotAvailable as e:
            raise StoreBusyError(
                f"{self._name}: another writer held a lock for {self._busy_timeout_s:g} s"
            ) from e
        except psycopg.Error as e:
            raise StoreError(f"{self._name}: {e}") from e

    def _check_or_create(self) -> None:
        with self._tx() as c:
            c.execute("SELECT pg_advisory_xact_lock(%s)", (SCHEMA_LOCK,))
            c.execute("SELECT to_regclass('eif_schema'), to_regclass('jobs')")
            marker, jobs = c.fetchone() or (None, None)
            if marker is None:
                if jobs is not None:
                    raise SchemaVersionError(
                        f"{self._name}: not an eif-exec store (a database with other tables)"
                    )
                for statement in schema_statements():
                    c.execute(statement)
                c.execute(
                    "INSERT INTO eif_schema (application, version) VALUES (%s, %s)",
                    (APPLICATION, SCHEMA_VERSION),
                )
                return
            c.execute("SELECT application, version FROM eif_schema")
            row = c.fetchone()
            if row is None or row[0] != APPLICATION:
                raise SchemaVersionError(f"{self._name}: not an eif-exec store")
            version = int(row[1])
            if version > SCHEMA_VERSION:
                raise SchemaVersionError(
                    f"{self._name}: schema version {version} was written by a newer eif-exec;"
                    f" this one reads version {SCHEMA_VERSION}"
                )
            while version < SCHEMA_VERSION:
                steps = _migration(version + 1)
                if steps is None:
                    raise SchemaVersionError(
                        f"{self._name}: schema version {version} has no migration to {version + 1}"
                    )
                for statement in steps:
                    c.execute(statement)
                version += 1
                c.execute("UPDATE eif_schema SET version = %s", (version,))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for listener in list(self._listeners):
            listener.stop()
        self._pool.close()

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
        with self._tx(queue=True) as c:
            c.execute("SELECT count(*) FROM jobs WHERE queue_pos IS NOT NULL")
            (pos,) = c.fetchone() or (0,)
            c.execute(
                "INSERT INTO jobs (id, state, plan, source_format, options_json, cell,"
                " created_ns, updated_ns, queue_pos, steps_total, bricks_total, for_cell)"
                " VALUES (%s, 'queued', %s, %s, %s, %s, %s, %s, %s, %s, %s, %s)",
                (
                    job_id, plan_name or program.plan, source_format, options_json, cell, t, t,
                    pos, len(program.steps), program.bricks, for_cell,
                ),
            )  # fmt: skip
            c.execute(
                "INSERT INTO job_texts (job_id, source_text, program_json) VALUES (%s, %s, %s)",
                (job_id, source_text, text),
            )
            self._notify_queue(c, job_id)
            return self._job(c, job_id)

    @staticmethod
    def _notify_queue(c: psycopg.Cursor[Any], job_id: str) -> None:
        c.execute("SELECT pg_notify(%s, %s)", (QUEUE_CHANNEL, job_id))

    def _job(self, c: psycopg.Cursor[Any], job_id: str) -> JobRecord:
        jobs = self._jobs(c, f"SELECT {JOB_COLUMNS} FROM jobs WHERE id = %s", (job_id,))
        if not jobs:
            raise JobNotFoundError(job_id)
        return jobs[0]

    @staticmethod
    def _jobs(c: psycopg.Cursor[Any], sql: str, params: Sequence[Any]) -> list[JobRecord]:
        c.execute(sql, params)
        return [job_record(r) for r in c.fetchall()]

    def get_job(self, job_id: str) -> JobRecord:
        with self._tx() as c:
            return self._job(c, job_id)

    def job_source(self, job_id: str) -> PlanSource:
        with self._tx() as c:
            c.execute(
                "SELECT t.source_text, j.source_format FROM jobs AS j"
                " JOIN job_texts AS t ON t.job_id = j.id WHERE j.id = %s",
                (job_id,),
            )
            row = c.fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        return PlanSource(text=row[0], format=row[1])

    def job_program(self, job_id: str) -> Program:
        with self._tx() as c:
            c.execute("SELECT program_json FROM job_texts WHERE job_id = %s", (job_id,))
            row = c.fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        return program_from_json(row[0])

    def set_program(self, job_id: str, program: Program) -> None:
        text = program_json(program)
        with self._tx() as c:
            c.execute("SELECT state, steps_total FROM jobs WHERE id = %s FOR UPDATE", (job_id,))
            row = c.fetchone()
            if row is None:
                raise JobNotFoundError(job_id)
            if row[0] != "queued":
                raise NotQueuedError(job_id, row[0])
            if row[1] != len(program.steps):
                raise StoreError(
                    f"job {job_id}: {len(program.steps)} steps, it was submitted with {row[1]}"
                )
            c.execute("UPDATE job_texts SET program_json = %s WHERE job_id = %s", (text, job_id))

    def list_jobs(
        self, states: Iterable[JobState] | None = None, limit: int = 50, offset: int = 0
    ) -> list[JobRecord]:
        sql, params = f"SELECT {JOB_COLUMNS} FROM jobs", []
        if states is not None:
            wanted = list(states)
            if not wanted:
                return []
            sql += " WHERE state = ANY(%s)"
            params.append(wanted)
        sql += " ORDER BY created_ns DESC, ord DESC LIMIT %s OFFSET %s"
        with self._tx() as c:
            return self._jobs(c, sql, [*params, limit, offset])

    def queue(self) -> list[JobRecord]:
        with self._tx() as c:
            return self._queue(c)

    def _queue(self, c: psycopg.Cursor[Any]) -> list[JobRecord]:
        return self._jobs(
            c, f"SELECT {JOB_COLUMNS} FROM jobs WHERE queue_pos IS NOT NULL ORDER BY queue_pos", ()
        )

    @staticmethod
    def _state(
        c: psycopg.Cursor[Any], job_id: str, lock: bool = True
    ) -> tuple[JobState, int | None, str | None]:
        c.execute(
            "SELECT state, queue_pos, worker FROM jobs WHERE id = %s"
            + (" FOR UPDATE" if lock else ""),
            (job_id,),
        )
        row = c.fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        return row[0], row[1], row[2]

    def _unclaimed(self, c: psycopg.Cursor[Any], job_id: str) -> int:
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
        with self._tx(queue=True) as c:
            self._unclaimed(c, job_id)
            c.execute("SELECT id FROM jobs WHERE queue_pos IS NOT NULL ORDER BY queue_pos")
            ids = [r[0] for r in c.fetchall()]
            ids.remove(job_id)
            ids.insert(min(position, len(ids)), job_id)
            c.executemany(
                "UPDATE jobs SET queue_pos = %s WHERE id = %s AND queue_pos IS DISTINCT FROM %s",
                [(i, j, i) for i, j in enumerate(ids)],
            )
            c.execute("UPDATE jobs SET updated_ns = %s WHERE id = %s", (now_ns(), job_id))
            self._notify_queue(c, job_id)
            return self._queue(c)

    def remove_queued(self, job_id: str) -> None:
        with self._tx(queue=True) as c:
            pos = self._unclaimed(c, job_id)
            c.execute("DELETE FROM jobs WHERE id = %s", (job_id,))
            c.execute("UPDATE jobs SET queue_pos = queue_pos - 1 WHERE queue_pos > %s", (pos,))
            self._notify_queue(c, job_id)

    def set_option(self, job_id: str, key: str, value: str | float | bool | None) -> None:
        with self._tx() as c:
            c.execute("SELECT options_json FROM jobs WHERE id = %s FOR UPDATE", (job_id,))
            row = c.fetchone()
            if row is None:
                raise JobNotFoundError(job_id)
            options = {**json.loads(row[0]), key: value}
            c.execute("UPDATE jobs SET options_json = %s WHERE id = %s", (dumps(options), job_id))

    def set_state(
        self,
        job_id: str,
        state: JobState,
        reason: str | None = None,
        only_from: Iterable[JobState] | None = None,
    ) -> JobStateChanged:
        with self._tx(queue=True) as c:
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
        with self._tx(queue=True) as c:
            sql = "SELECT id, state FROM jobs WHERE state IN ('running', 'paused')"
            params: list[Any] = []
            if cell is not None:
                sql += " AND cell = %s"
                params.append(cell)
            c.execute(sql + " ORDER BY created_ns, ord FOR UPDATE", params)
            rows = c.fetchall()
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
        with self._tx() as c:
            c.execute(
                "SELECT id FROM jobs WHERE state = 'queued' AND ("
                " (worker IS NULL AND (for_cell IS NULL OR for_cell = %(cell)s))"
                " OR (worker IS NOT NULL AND cell = %(cell)s))"
                " ORDER BY worker IS NULL, queue_pos LIMIT 1 FOR UPDATE SKIP LOCKED",
                {"cell": cell},
            )
            row = c.fetchone()
            if row is None:
                return None
            c.execute(
                "UPDATE jobs SET worker = %s, cell = %s, updated_ns = %s WHERE id = %s",
                (worker, cell, now_ns(), row[0]),
            )
            return self._job(c, row[0])

    def cell_seen(self, name: str, worker: str, state: str, job_id: str | None) -> None:
        t = now_ns()
        with self._tx() as c:
            c.execute(
                "INSERT INTO cells AS c (name, worker, state, job_id, started_ns, last_seen_ns)"
                " VALUES (%(n)s, %(w)s, %(s)s, %(j)s, %(t)s, %(t)s) ON CONFLICT (name) DO UPDATE"
                " SET started_ns = CASE WHEN c.worker = excluded.worker THEN c.started_ns"
                " ELSE %(t)s END, worker = excluded.worker, state = excluded.state,"
                " job_id = excluded.job_id, last_seen_ns = %(t)s",
                {"n": name, "w": worker, "s": state, "j": job_id, "t": t},
            )

    def request_control(self, job_id: str, verb: ControlVerb) -> None:
        with self._tx() as c:
            c.execute("UPDATE jobs SET control = %s WHERE id = %s", (verb, job_id))
            if c.rowcount == 0:
                raise JobNotFoundError(job_id)
            self._notify_queue(c, job_id)

    def take_control(self, job_id: str) -> ControlVerb | None:
        with self._tx() as c:
            c.execute(
                "UPDATE jobs AS j SET control = NULL FROM (SELECT id, control FROM jobs"
                " WHERE id = %s FOR UPDATE) AS old WHERE j.id = old.id RETURNING old.control",
                (job_id,),
            )
            row = c.fetchone()
        if row is None:
            raise JobNotFoundError(job_id)
        return cast(ControlVerb | None, row[0])

    def lock_cell(self, name: str) -> Callable[[], None]:
        """A session advisory lock on a connection of its own: the server lets go of it
        when the connection ends, a killed process's too."""
        try:
            conn = psycopg.connect(self.url, autocommit=True)
        except psycopg.Error as e:
            raise StoreError(f"{self._name}: cannot connect to the store: {e}") from e
        try:
            row = conn.execute(
                "SELECT pg_try_advisory_lock(hashtextextended(%s, 0))", (f"eif-cell:{name}",)
            ).fetchone()
        except psycopg.Error as e:
            conn.close()
            raise StoreError(f"{self._name}: {e}") from e
        if not row or not row[0]:
            conn.close()
            raise StoreBusyError(f"{self._name}: cell {name!r} has a worker already")
        return conn.close

    def cells(self) -> list[CellRecord]:
        with self._tx() as c:
            c.execute(
                "SELECT name, worker, state, job_id, started_ns, last_seen_ns FROM cells"
                " ORDER BY name"
            )
            return [CellRecord(*r) for r in c.fetchall()]

    def _apply_state(
        self, c: psycopg.Cursor[Any], event: JobStateChanged, current: JobState, pos: int | None
    ) -> None:
        if event.previous is not None and event.previous != current:
            raise IllegalTransitionError(
                event.job_id, current, event.state, f"the event says it was {event.previous!r}"
            )
        if event.state not in TRANSITIONS[current]:
            raise IllegalTransitionError(event.job_id, current, event.state)
        t = event.t_ns
        c.execute(
            "UPDATE jobs SET state = %s, reason = %s, updated_ns = %s, queue_pos = NULL,"
            " started_ns = CASE WHEN %s AND started_ns IS NULL THEN %s ELSE started_ns END,"
            " finished_ns = CASE WHEN %s THEN %s ELSE finished_ns END,"
            " error = CASE WHEN %s THEN %s ELSE error END,"
            " current_step = CASE WHEN %s THEN NULL ELSE current_step END"
            " WHERE id = %s",
            (
                event.state, event.reason, t,
                event.state == "running", t,
                event.state in TERMINAL_STATES, t,
                event.state == "failed", event.reason,
                event.state in TERMINAL_STATES,
                event.job_id,
            ),
        )  # fmt: skip
        if pos is not None:
            c.execute("UPDATE jobs SET queue_pos = queue_pos - 1 WHERE queue_pos > %s", (pos,))
            self._notify_queue(c, event.job_id)

    # -- the event stream ------------------------------------------------------------------

    def _insert_event(self, c: psycopg.Cursor[Any], event: Event) -> None:
        if event.seq < 1:
            raise StoreError(f"job {event.job_id}: event {event.kind} is not numbered (seq 0)")
        try:
            c.execute(
                "INSERT INTO events (job_id, seq, t_ns, kind, json) VALUES (%s, %s, %s, %s, %s)",
                (event.job_id, event.seq, event.t_ns, event.kind, event.model_dump_json()),
            )
        except pg_errors.ForeignKeyViolation as e:
            raise JobNotFoundError(event.job_id) from e
        except pg_errors.IntegrityError as e:
            raise StoreError(f"job {event.job_id}: cannot store event {event.seq}: {e}") from e
        c.execute("SELECT pg_notify(%s, %s)", (EVENTS_CHANNEL, f"{event.job_id} {event.seq}"))

    def persist(self, event: Event) -> None:
        with self._tx(queue=isinstance(event, JobStateChanged)) as c:
            if isinstance(event, JobStateChanged):
                current, pos, _ = self._state(c, event.job_id)
                self._apply_state(c, event, current, pos)
                self._insert_event(c, event)
            elif isinstance(event, StepStarted):
                c.execute(
                    "UPDATE jobs SET updated_ns = %s, current_step = %s, current_step_ns = %s"
                    " WHERE id = %s",
                    (event.t_ns, event.step_id, event.t_ns, event.job_id),
                )
                if c.rowcount == 0:
                    raise JobNotFoundError(event.job_id)
                self._insert_event(c, event)
            elif isinstance(event, StepFinished):
                self._step_finished(c, event)
            elif isinstance(event, DefectFound):
                self._defect_found(c, event)
            else:
                self._insert_event(c, event)

    def _step_finished(self, c: psycopg.Cursor[Any], ev: StepFinished) -> None:
        c.execute(
            "SELECT current_step, current_step_ns FROM jobs WHERE id = %s FOR UPDATE",
            (ev.job_id,),
        )
        row = c.fetchone()
        if row is None:
            raise JobNotFoundError(ev.job_id)
        started_ns = row[1] if row[0] == ev.step_id else None
        c.execute(
            "UPDATE jobs SET cursor = %s, updated_ns = %s, current_step = NULL,"
            " current_step_ns = NULL, servo_iterations = servo_iterations + %s WHERE id = %s",
            (ev.cursor, ev.t_ns, ev.iterations, ev.job_id),
        )
        self._insert_event(c, ev)
        c.execute(
            f"INSERT INTO steps ({STEP_COLUMNS}) VALUES ({', '.join(['%s'] * 16)})",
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
                " VALUES (%s, %s, %s, %s, %s, %s, %s, %s) ON CONFLICT (job_id, site) DO UPDATE"
                " SET x_mm = excluded.x_mm, y_mm = excluded.y_mm, yaw_deg = excluded.yaw_deg,"
                " step_id = excluded.step_id, seq = excluded.seq, t_ns = excluded.t_ns",
                (ev.job_id, ev.site, o.x_mm, o.y_mm, o.yaw_deg, ev.step_id, ev.seq, ev.t_ns),
            )
        if ev.step_kind == "place" and ev.ok:
            c.execute(
                "UPDATE jobs SET bricks_done = (SELECT count(DISTINCT brick) FROM steps"
                " WHERE job_id = %(j)s AND kind = 'place' AND ok) WHERE id = %(j)s",
                {"j": ev.job_id},
            )

    def _defect_found(self, c: psycopg.Cursor[Any], ev: DefectFound) -> None:
        c.execute("SELECT plan, defects_json FROM jobs WHERE id = %s FOR UPDATE", (ev.job_id,))
        row = c.fetchone()
        if row is None:
            raise JobNotFoundError(ev.job_id)
        counts = json.loads(row[1])
        counts[ev.defect_kind] = counts.get(ev.defect_kind, 0) + 1
        c.execute(
            "UPDATE jobs SET updated_ns = %s, defects_json = %s WHERE id = %s",
            (ev.t_ns, dumps(counts), ev.job_id),
        )
        self._insert_event(c, ev)
        try:
            c.execute(
                f"INSERT INTO defects ({DEFECT_COLUMNS}) VALUES ({', '.join(['%s'] * 12)})",
                (
                    ev.defect_id, ev.job_id, ev.seq, ev.t_ns, ev.defect_kind, ev.brick,
                    ev.step_id, dumps(ev.values), ev.action, ev.message, row[0],
                    ev.frame_jpeg is not None,
                ),
            )  # fmt: skip
        except pg_errors.IntegrityError as e:
            raise StoreError(f"job {ev.job_id}: cannot store defect {ev.defect_id}: {e}") from e
        if ev.frame_jpeg is not None:
            c.execute(
                "INSERT INTO defect_frames (defect_id, jpeg) VALUES (%s, %s)",
                (ev.defect_id, ev.frame_jpeg),
            )

    @staticmethod
    def _exists(c: psycopg.Cursor[Any], job_id: str) -> None:
        c.execute("SELECT 1 FROM jobs WHERE id = %s", (job_id,))
        if c.fetchone() is None:
            raise JobNotFoundError(job_id)

    def events(
        self,
        job_id: str,
        after_seq: int = 0,
        limit: int | None = None,
        kinds: Sequence[str] | None = None,
    ) -> list[Event]:
        only = "" if kinds is None else " AND kind = ANY(%s)"
        args = (job_id, after_seq, *(() if kinds is None else (list(kinds),)), limit)
        with self._tx() as c:
            c.execute(
                f"SELECT json FROM events WHERE job_id = %s AND seq > %s{only}"
                " ORDER BY seq LIMIT %s",
                args,
            )
            rows = c.fetchall()
            if not rows:
                self._exists(c, job_id)
        return [EVENT_ADAPTER.validate_json(r[0]) for r in rows]

    @staticmethod
    def _last_seq(c: psycopg.Cursor[Any], job_id: str) -> int:
        c.execute("SELECT max(seq) FROM events WHERE job_id = %s", (job_id,))
        row = c.fetchone()
        return int(row[0] or 0) if row else 0

    def last_seq(self, job_id: str) -> int:
        with self._tx(snapshot=True) as c:
            self._exists(c, job_id)
            return self._last_seq(c, job_id)

    def resume_point(self, job_id: str) -> ResumePoint:
        with self._tx(snapshot=True) as c:
            c.execute("SELECT cursor FROM jobs WHERE id = %s", (job_id,))
            row = c.fetchone()
            if row is None:
                raise JobNotFoundError(job_id)
            c.execute("SELECT site, x_mm, y_mm, yaw_deg FROM offsets WHERE job_id = %s", (job_id,))
            offsets = {
                site: Offset(x_mm=x, y_mm=y, yaw_deg=yaw) for site, x, y, yaw in c.fetchall()
            }
        return ResumePoint(cursor=row[0], offsets=offsets)

    def steps(self, job_id: str) -> list[StepRecord]:
        with self._tx(snapshot=True) as c:
            self._exists(c, job_id)
            c.execute(f"SELECT {STEP_COLUMNS} FROM steps WHERE job_id = %s ORDER BY seq", (job_id,))
            rows = c.fetchall()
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
            ("job_id = %s", job_id),
            ("kind = %s", kind),
            ("t_ns >= %s", since_ns),
            ("t_ns < %s", until_ns),
            ("plan = %s", plan),
        ):
            if value is not None:
                where.append(clause)
                params.append(value)
        sql = f"SELECT {DEFECT_COLUMNS} FROM defects"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY t_ns DESC, ord DESC LIMIT %s OFFSET %s"
        with self._tx() as c:
            c.execute(sql, [*params, limit, offset])
            rows = c.fetchall()
        return [defect_record(r) for r in rows]

    def defect(self, defect_id: str) -> DefectRecord:
        with self._tx() as c:
            c.execute(f"SELECT {DEFECT_COLUMNS} FROM defects WHERE id = %s", (defect_id,))
            row = c.fetchone()
        if row is None:
            raise DefectNotFoundError(defect_id)
        return defect_record(row)

    def defect_frame(self, defect_id: str) -> bytes | None:
        with self._tx() as c:
            c.execute(
                "SELECT f.jpeg FROM defects AS d LEFT JOIN defect_frames AS f"
                " ON f.defect_id = d.id WHERE d.id = %s",
                (defect_id,),
            )
            row = c.fetchone()
        if row is None:
            raise DefectNotFoundError(defect_id)
        return None if row[0] is None else bytes(row[0])

    # -- metrics -----------------------------------------------------------------------------

    def count_jobs_by_state(self) -> dict[JobState, int]:
        counts: dict[JobState, int] = dict.fromkeys(JOB_STATES, 0)
        with self._tx() as c:
            c.execute("SELECT state, count(*) FROM jobs GROUP BY state")
            for state, n in c.fetchall():
                counts[state] = n
        return counts

    def totals(self) -> StoreTotals:
        with self._tx(snapshot=True) as c:
            c.execute(
                "SELECT (SELECT count(*) FROM jobs),"
                " (SELECT coalesce(sum((SELECT max(seq) FROM events WHERE job_id = j.id)), 0)"
                " FROM jobs AS j),"
                " (SELECT count(*) FROM steps), (SELECT count(*) FROM defects),"
                " (SELECT coalesce(sum(servo_iterations), 0) FROM jobs)"
            )
            row = c.fetchone()
        assert row is not None
        return StoreTotals(
            jobs=row[0], events=int(row[1]), steps=row[2], defects=row[3],
            servo_iterations=int(row[4]),
        )  # fmt: skip

    # -- notifications -----------------------------------------------------------------------

    def listen(
        self, on_event: EventCallback, on_queue: QueueCallback | None = None
    ) -> Callable[[], None]:
        """Call ``on_event(job_id, seq)`` for every event any process stores from now on
        (and ``on_queue(job_id)`` for every queue change), from a thread of its own, until
        the returned function (or ``close``) stops it. A lost connection is reopened; what
        was announced meanwhile is not repeated (the store has it: read from the last seq
        seen)."""
        listener = _Listener(self, on_event, on_queue)
        self._listeners.append(listener)
        listener.start()
        return listener.stop


class _Listener:
    """One ``LISTEN`` connection and the thread that reads its notifications."""

    def __init__(
        self, store: PostgresStore, on_event: EventCallback, on_queue: QueueCallback | None
    ) -> None:
        self.store, self.on_event, self.on_queue = store, on_event, on_queue
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="store-listen", daemon=True)

    def start(self) -> None:
        self._thread.start()
        self._ready.wait(self.store._busy_timeout_s)  # LISTEN is in place (or it failed)

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(10)
        if self in self.store._listeners:
            self.store._listeners.remove(self)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                with psycopg.connect(self.store.url, autocommit=True) as conn:
                    conn.execute(f"LISTEN {EVENTS_CHANNEL}")
                    if self.on_queue is not None:
                        conn.execute(f"LISTEN {QUEUE_CHANNEL}")
                    self._ready.set()
                    while not self._stop.is_set():
                        for n in conn.notifies(timeout=LISTEN_POLL_S):
                            self._deliver(n.channel, n.payload)
            except psycopg.Error as exc:
                log.warning("store notifications: %s; listening again in %g s", exc, RECONNECT_S)
                self._ready.set()
                self._stop.wait(RECONNECT_S)

    def _deliver(self, channel: str, payload: str) -> None:
        try:
            if channel == EVENTS_CHANNEL:
                job_id, _, seq = payload.partition(" ")
                self.on_event(job_id, int(seq))
            elif self.on_queue is not None:
                self.on_queue(payload)
        except Exception:
            log.exception("store notification %s %r: the callback failed", channel, payload)
