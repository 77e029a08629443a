"""``SqliteStore``: the job store in one SQLite file (stdlib ``sqlite3``, WAL mode). The
queries are ``sql.SqlStore``'s; this module holds the connections, the transactions, the
schema's creation and ``lock_cell``.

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
call that writes is one transaction: it commits whole or not at all. ``BEGIN IMMEDIATE``
holds the whole file, so no row is locked apart (``ROW_LOCK`` and ``CLAIM_LOCK`` are
empty) and the queue needs no lock of its own.

Tables: ``schema.sql`` beside this module (``docs/store.md`` describes them).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Literal

from eif_exec.store.base import SchemaVersionError, StoreBusyError, StoreError
from eif_exec.store.sql import Cursor, SqlStore, sql_file

SCHEMA_VERSION = 4
"""``PRAGMA user_version`` of ``schema.sql``; bump it with a migration (``migrate_<n>.sql``)."""
APPLICATION_ID = 0x45494645  # "EIFE": marks the file as an eif-exec store
BUSY_SLACK_S = 0.01
"""A wait for this process's write lock longer than this shortens SQLite's busy timeout."""
MS_PER_S = 1000


def schema_statements() -> tuple[str, ...]:
    """The statements of ``schema.sql`` (package data, beside this module), which create
    the tables and indexes of a new store at ``SCHEMA_VERSION``."""
    return sql_file("schema.sql") or ()


Durability = Literal["normal", "full"]


class SqliteStore(SqlStore):
    """The job store in the SQLite file at ``path`` (its folder is created if missing;
    the schema on first open). ``SchemaVersionError`` if the file holds a newer schema or
    is not an eif-exec store; ``StoreError`` if it is not a database at all.

    ``busy_timeout_s`` bounds how long a write waits to start, for this process's other
    writers and another process's together (``StoreBusyError`` after it).
    """

    reads_may_block = False
    """A WAL reader reads its snapshot without waiting for any writer: a read is an indexed
    query of a local file (~16 us for a job), fine on an event loop."""

    SCHEMA_VERSION = SCHEMA_VERSION
    NOW_NS = "CAST((julianday('now') - 2440587.5) * 86400000000000.0 AS INTEGER)"
    MIGRATION = "migrate_{}.sql"
    ROW_LOCK = ""
    CLAIM_LOCK = ""
    INSERTION_ORDER = "rowid"
    PLACED_OK = "ok = 1"
    INTEGRITY_ERROR = sqlite3.IntegrityError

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
        self._name = str(self.path)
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
    def _write(self, queue: bool = False) -> Iterator[Cursor]:
        """One write transaction; rolled back if the body raises. sqlite errors come out
        as ``StoreError`` (``StoreBusyError``: not started within ``busy_timeout_s``).
        ``queue`` needs nothing more: one write transaction at a time holds the file."""
        conn = self._conn()
        with self._write_lock_within(conn):
            try:
                conn.execute("BEGIN IMMEDIATE")
                try:
                    yield conn.cursor()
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
    def _read(self, snapshot: bool = False) -> Iterator[Cursor]:
        """A cursor for reading; ``snapshot`` wraps the body in one read transaction so
        that several SELECTs see the same commit."""
        conn = self._conn()
        try:
            if not snapshot:
                yield conn.cursor()
                return
            conn.execute("BEGIN")
            try:
                yield conn.cursor()
            finally:
                if conn.in_transaction:
                    conn.execute("COMMIT")
        except sqlite3.Error as e:
            raise StoreError(f"{self.path}: {e}") from e

    def _is_foreign_key(self, error: Exception) -> bool:
        return "FOREIGN KEY" in str(error)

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
                self._migrate(conn.cursor(), version)
                conn.execute("COMMIT")
            except BaseException:
                if conn.in_transaction:
                    conn.execute("ROLLBACK")
                raise

    def _set_version(self, c: Cursor, version: int) -> None:
        c.execute(f"PRAGMA user_version = {version}")

    def close(self) -> None:
        with self._conns_lock:
            self._closed = True
            conns, self._conns = self._conns, []
        for _, conn in conns:
            conn.close()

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
