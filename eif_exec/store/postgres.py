"""``PostgresStore``: the job store in a PostgreSQL database (psycopg 3), for several cells
and API processes sharing one queue.

The same ``JobStore`` as ``SqliteStore``, table for table (``postgres_schema.sql``), and
the same queries (``sql.SqlStore``'s, their ``?`` placeholders turned into psycopg's
``%s``), with what a server adds:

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

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager
from functools import lru_cache
from typing import Any

import psycopg
import psycopg_pool
from psycopg import errors as pg_errors

from eif_exec.events import Event
from eif_exec.store.base import (
    SchemaVersionError,
    StoreBusyError,
    StoreError,
    StoreUnavailableError,
)
from eif_exec.store.sql import Cursor, SqlStore, sql_file

log = logging.getLogger(__name__)

SCHEMA_VERSION = 3
APPLICATION = "eif-exec"
EVENTS_CHANNEL = "eif_events"
QUEUE_CHANNEL = "eif_queue"
QUEUE_LOCK = 0x45494651  # "EIFQ": the advisory lock of every queue change
SCHEMA_LOCK = 0x45494653  # "EIFS": creating or migrating the schema
LISTEN_POLL_S = 0.25
RECONNECT_S = 1.0
"""A lost LISTEN connection is opened again after this; and the pool's attempts to replace
a lost connection give up after it (the next request starts new ones at once, rather than
waiting out the pool's own doubling backoff)."""
PROBE_AFTER_S = 0.3
"""No pooled connection within this: a connection of its own (``_direct``) tells whether the
server is reachable at all, and serves the call when it is."""
PROBE_CONNECT_S = 2
"""That connection's connect timeout (whole seconds; libpq and psycopg take 2 at least; a
call with less time left gives it up sooner: ``_connect``)."""
DIRECT_MAX = 2
"""Connections of their own open at once at most (beyond the pool's): more calls wait for
the pool, as when it is merely busy."""
DOWN_WAIT_S = 0.2
"""The wait for a pooled connection while the store is known to be unreachable."""
_LOST = (pg_errors.AdminShutdown, pg_errors.CrashShutdown, pg_errors.CannotConnectNow,
         psycopg.OperationalError, psycopg.InterfaceError)  # fmt: skip
MS_PER_S = 1000

EventCallback = Callable[[str, int], None]
QueueCallback = Callable[[str], None]


def is_postgres_url(text: str) -> bool:
    return text.startswith(("postgresql://", "postgres://"))


def schema_statements() -> tuple[str, ...]:
    """The statements of ``postgres_schema.sql``, which create a new store."""
    return sql_file("postgres_schema.sql") or ()


@lru_cache(maxsize=512)
def _pg(sql: str) -> str:
    """A query of ``SqlStore``'s (``?`` placeholders) as psycopg takes it (``%s``)."""
    return sql.replace("%", "%%").replace("?", "%s")


class _Cursor:
    """A psycopg cursor as ``SqlStore``'s queries use it (``sql.Cursor``)."""

    def __init__(self, cursor: psycopg.Cursor[Any]) -> None:
        self._cursor = cursor

    @property
    def rowcount(self) -> int:
        return self._cursor.rowcount

    def execute(self, sql: str, params: Sequence[Any] = (), /) -> _Cursor:
        if params:
            self._cursor.execute(_pg(sql), params)
        else:  # without parameters psycopg reads no placeholders (DDL, migrations)
            self._cursor.execute(sql)
        return self

    def executemany(self, sql: str, params: Iterable[Sequence[Any]], /) -> _Cursor:
        self._cursor.executemany(_pg(sql), params)
        return self

    def fetchone(self) -> Any:
        return self._cursor.fetchone()

    def fetchall(self) -> list[Any]:
        return self._cursor.fetchall()


def _safe_url(url: str) -> str:
    """The URL without a password (for messages)."""
    try:
        info = psycopg.conninfo.conninfo_to_dict(url)
    except psycopg.ProgrammingError:
        return "<an invalid PostgreSQL URL>"
    info.pop("password", None)
    host, port, db = info.get("host", ""), info.get("port", ""), info.get("dbname", "")
    return f"postgresql://{info.get('user', '')}@{host}{':' if port else ''}{port}/{db}"


class PostgresStore(SqlStore):
    """The job store in the PostgreSQL database at ``url`` (the schema is created on first
    use). ``StoreError`` if the server cannot be reached within ``connect_timeout_s``;
    ``SchemaVersionError`` for a newer schema or a database holding other ``jobs``."""

    reads_may_block = True  # a round trip to a server

    SCHEMA_VERSION = SCHEMA_VERSION
    NOW_NS = "CAST(EXTRACT(EPOCH FROM clock_timestamp()) * 1000000000 AS BIGINT)"
    MIGRATION = "postgres_migrate_{}.sql"
    ROW_LOCK = " FOR UPDATE"
    CLAIM_LOCK = " FOR UPDATE SKIP LOCKED"
    INSERTION_ORDER = "ord"
    PLACED_OK = "ok"
    INTEGRITY_ERROR = pg_errors.IntegrityError

    def __init__(
        self,
        url: str,
        *,
        busy_timeout_s: float = 10.0,
        connect_timeout_s: float = 10.0,
        max_connections: int = 8,
        wait_s: float | None = None,
    ) -> None:
        self.url = url
        self._name = _safe_url(url)
        self._wait_s = busy_timeout_s if wait_s is None else min(wait_s, busy_timeout_s)
        """The most a call waits for a connection (``wait_s``: the API's, well under a
        second; the busy timeout otherwise)."""
        self._busy_timeout_s = busy_timeout_s
        self._closed = False
        self._listeners: list[_Listener] = []
        self._down_since: float | None = None
        self._checking = threading.Lock()
        self._direct_slots = threading.BoundedSemaphore(DIRECT_MAX)
        self._direct_conns: set[int] = set()
        lock_ms = round(busy_timeout_s * MS_PER_S)

        def configure(conn: psycopg.Connection[Any]) -> None:
            conn.execute(f"SET lock_timeout = {lock_ms}")
            conn.commit()

        self._configure = configure

        self._pool = psycopg_pool.ConnectionPool(
            url, min_size=1, max_size=max_connections, open=False, configure=configure,
            kwargs={"connect_timeout": max(1, round(connect_timeout_s))}, name="eif-store",
            check=psycopg_pool.ConnectionPool.check_connection, reconnect_timeout=RECONNECT_S,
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
    def _tx(self, *, queue: bool = False, snapshot: bool = False) -> Iterator[_Cursor]:
        """One transaction (committed when the body returns, rolled back if it raises);
        ``queue`` takes the queue lock first, ``snapshot`` reads one snapshot.

        A server that cannot be reached, a connection cut (``pg_terminate_backend``, a
        restart) is a ``StoreUnavailableError`` (``maybe_committed`` if it happened while
        committing); a lock or a connection not free within ``busy_timeout_s`` is a
        ``StoreBusyError``."""
        if self._closed:
            raise StoreError(f"{self!r} is closed")
        conn = self._connection()
        committing = False
        try:
            cur = conn.cursor()
            if snapshot:
                cur.execute("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ READ ONLY")
            if queue:
                cur.execute("SELECT pg_advisory_xact_lock(%s)", (QUEUE_LOCK,))
            yield _Cursor(cur)
            committing = True
            conn.commit()
        except BaseException as e:
            if not conn.closed and not conn.broken:
                with contextlib.suppress(psycopg.Error):
                    conn.rollback()
            if isinstance(e, psycopg.Error):
                raise self._translate(e, conn, committing) from e
            raise
        finally:
            self._give_back(conn)
        self._down_since = None

    def _translate(
        self, e: psycopg.Error, conn: psycopg.Connection[Any], committing: bool
    ) -> StoreError:
        if isinstance(e, pg_errors.LockNotAvailable):
            return StoreBusyError(
                f"{self._name}: another writer held a lock for {self._busy_timeout_s:g} s"
            )
        if isinstance(e, _LOST) or conn.broken or conn.closed:
            self._went_down()
            return StoreUnavailableError(
                f"{self._name}: the store is unreachable: {e}", maybe_committed=committing
            )
        return StoreError(f"{self._name}: {e}")

    def _connection(self) -> psycopg.Connection[Any]:
        """A pooled connection (checked by the pool as it is handed out). While the store is
        known to be down, waits ``DOWN_WAIT_S`` at most; otherwise ``PROBE_AFTER_S`` (half
        of ``wait_s`` at most). None by then: a connection of its own (``_direct``) either
        fails (the server is unreachable: a ``StoreUnavailableError`` at once) or serves
        this call, so that a
        pool still replacing the connections a restart cut (its attempts back off by a
        second and more) does not hold the call. With ``DIRECT_MAX`` of those open already
        (a busy pool), the call waits for the pool. In all, a call waits ``wait_s`` at most
        (then ``StoreBusyError``, or ``StoreUnavailableError`` if the server did not answer
        a connection in that time)."""
        wait = self._wait_s
        first = min(wait / 2, DOWN_WAIT_S if self._down_since is not None else PROBE_AFTER_S)
        deadline = time.monotonic() + wait
        try:
            return self._pool.getconn(timeout=first)
        except psycopg_pool.PoolTimeout:
            pass
        except psycopg.Error as e:
            self._went_down()
            raise StoreUnavailableError(f"{self._name}: the store is unreachable: {e}") from e
        direct = self._direct(deadline)
        if direct is not None:
            return direct
        try:
            return self._pool.getconn(timeout=max(0.0, deadline - time.monotonic()))
        except psycopg_pool.PoolTimeout as e:
            raise StoreBusyError(
                f"{self._name}: the store is busy: no connection free within {wait:g} s"
            ) from e

    def _direct(self, deadline: float) -> psycopg.Connection[Any] | None:
        """A connection of its own, configured as the pool's (``None``: ``DIRECT_MAX`` are
        open, the server answers); ``StoreUnavailableError`` if the server cannot be
        reached (or does not answer by ``deadline``)."""
        if not self._direct_slots.acquire(blocking=False):
            self._connect(deadline).close()  # a probe: is the server there at all?
            return None
        try:
            conn = self._connect(deadline)
        except BaseException:
            self._direct_slots.release()
            raise
        self._direct_conns.add(id(conn))
        return conn

    def _connect(self, deadline: float) -> psycopg.Connection[Any]:
        """A new connection configured as the pool's, by ``deadline`` at the latest:
        psycopg's connect timeout is 2 s at least, and a server starting up may hold a
        connection that long; a connect still going at the deadline is left to finish (and
        close what it made) in its thread. ``StoreUnavailableError`` if there is none."""
        lock = threading.Lock()
        done = threading.Event()
        box: list[psycopg.Connection[Any] | BaseException] = []
        gave_up = False

        def run() -> None:
            out: psycopg.Connection[Any] | BaseException
            try:
                out = psycopg.connect(self.url, connect_timeout=PROBE_CONNECT_S)
                try:
                    self._configure(out)
                except BaseException:
                    out.close()
                    raise
            except BaseException as e:
                out = e
            with lock:
                if gave_up:
                    if isinstance(out, psycopg.Connection):
                        out.close()
                    return
                box.append(out)
            done.set()

        threading.Thread(target=run, name="store-connect", daemon=True).start()
        done.wait(max(0.0, deadline - time.monotonic()))
        with lock:
            if not box:
                gave_up = True
        if not box:
            self._went_down()
            raise StoreUnavailableError(
                f"{self._name}: the store is unreachable: it did not answer a connection "
                f"within {self._wait_s:g} s"
            )
        out = box[0]
        if isinstance(out, psycopg.Error):
            self._went_down()
            problem = str(out).strip() or type(out).__name__
            raise StoreUnavailableError(
                f"{self._name}: the store is unreachable: {problem}"
            ) from out
        if isinstance(out, BaseException):
            raise out
        return out

    def _give_back(self, conn: psycopg.Connection[Any]) -> None:
        """A connection back to the pool, or closed if it was one of its own."""
        if id(conn) in self._direct_conns:
            self._direct_conns.discard(id(conn))
            try:
                conn.close()
            finally:
                self._direct_slots.release()
            return
        self._pool.putconn(conn)

    def _went_down(self) -> None:
        """A connection was lost: the store may be down; the pool's idle connections are
        checked (and replaced) in the background, so no request gets a dead one."""
        if self._down_since is None:
            self._down_since = time.monotonic()
        if not self._checking.acquire(blocking=False):
            return

        def check() -> None:
            try:
                self._pool.check()
            except Exception:  # a closed pool, a server still down: the next request sees it
                log.debug("store pool check failed", exc_info=True)
            finally:
                self._checking.release()

        threading.Thread(target=check, name="store-pool-check", daemon=True).start()

    @property
    def unreachable_since(self) -> float | None:
        """``time.monotonic()`` when the store was last found unreachable, ``None`` once a
        call succeeded since."""
        return self._down_since

    def _check_or_create(self) -> None:
        with self._tx() as c:
            c.execute("SELECT pg_advisory_xact_lock(?)", (SCHEMA_LOCK,))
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
                    "INSERT INTO eif_schema (application, version) VALUES (?, ?)",
                    (APPLICATION, SCHEMA_VERSION),
                )
                return
            c.execute("SELECT application, version FROM eif_schema")
            row = c.fetchone()
            if row is None or row[0] != APPLICATION:
                raise SchemaVersionError(f"{self._name}: not an eif-exec store")
            self._migrate(c, int(row[1]))

    def _set_version(self, c: Cursor, version: int) -> None:
        c.execute("UPDATE eif_schema SET version = ?", (version,))

    def _read(self, snapshot: bool = False) -> AbstractContextManager[Cursor]:
        return self._tx(snapshot=snapshot)

    def _write(self, queue: bool = False) -> AbstractContextManager[Cursor]:
        return self._tx(queue=queue)

    def _is_foreign_key(self, error: Exception) -> bool:
        return isinstance(error, pg_errors.ForeignKeyViolation)

    def _queue_changed(self, c: Cursor, job_id: str) -> None:
        c.execute("SELECT pg_notify(?, ?)", (QUEUE_CHANNEL, job_id))

    def _event_stored(self, c: Cursor, event: Event) -> None:
        c.execute("SELECT pg_notify(?, ?)", (EVENTS_CHANNEL, f"{event.job_id} {event.seq}"))

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for listener in list(self._listeners):
            listener.stop()
        self._pool.close()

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
