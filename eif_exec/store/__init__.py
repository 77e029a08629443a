"""The job store: jobs and their queue, event streams, finished steps, site offsets and
defects. ``JobStore`` is the interface (``base``), ``sql.SqlStore`` its one implementation
in SQL; ``SqliteStore`` the default backend, ``PostgresStore`` (``postgres``, imported on
use) the shared one; ``open_store`` picks by URL."""

from pathlib import Path

from eif_exec.store.base import (
    CellHeldError,
    CellRecord,
    DefectNotFoundError,
    DefectRecord,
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
    StoreBusyError,
    StoreError,
    StoreTotals,
)
from eif_exec.store.sqlite import SqliteStore


def open_store(where: str | Path, *, wait_s: float | None = None) -> JobStore:
    """The store at ``where``: a ``postgresql://`` (or ``postgres://``) URL is a
    ``PostgresStore`` (``wait_s``: the most a call waits for a connection, the API's);
    anything else an SQLite file (a path, or ``sqlite:///path``)."""
    text = str(where)
    if text.startswith(("postgresql://", "postgres://")):
        from eif_exec.store.postgres import PostgresStore

        return PostgresStore(text, wait_s=wait_s)
    if text.startswith("sqlite:///"):
        text = text.removeprefix("sqlite:///")  # SQLAlchemy's form: 4 slashes for /abs
    elif "://" in text:
        scheme = text.split("://", 1)[0]
        raise StoreError(
            f"store {text!r}: unknown scheme {scheme!r} (postgresql://..., sqlite:///PATH or a"
            " file path)"
        )
    return SqliteStore(text)


__all__ = [
    "CellHeldError",
    "CellRecord",
    "DefectNotFoundError",
    "DefectRecord",
    "IllegalTransitionError",
    "JobNotFoundError",
    "JobRecord",
    "JobStore",
    "LeaseLostError",
    "NotFinishedError",
    "NotFoundError",
    "NotQueuedError",
    "PlanSource",
    "ResumePoint",
    "SchemaVersionError",
    "SourceFormat",
    "SqliteStore",
    "StepRecord",
    "StoreBusyError",
    "StoreError",
    "StoreTotals",
    "open_store",
]
