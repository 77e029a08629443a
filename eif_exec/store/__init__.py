"""The job store: jobs and their queue, event streams, finished steps, site offsets and
defects. ``JobStore`` is the interface (``base``); ``SqliteStore`` the default backend."""

from eif_exec.store.base import (
    DefectNotFoundError,
    DefectRecord,
    IllegalTransitionError,
    JobNotFoundError,
    JobRecord,
    JobStore,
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

__all__ = [
    "DefectNotFoundError",
    "DefectRecord",
    "IllegalTransitionError",
    "JobNotFoundError",
    "JobRecord",
    "JobStore",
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
]
