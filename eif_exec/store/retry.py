"""The one retry policy for store calls: a store that cannot be reached is waited out.

``RetryPolicy`` says how long to wait between attempts (growing, then steady at
``max_delay_s``) and for how long in all (``budget_s``; ``None``: until the caller stops).
It retries only what is safe to run again: a ``StoreBusyError`` (nothing was written) and
a ``StoreUnavailableError`` raised before the transaction could commit; one lost while
committing (``maybe_committed``) only for the calls in ``IDEMPOTENT``. Every wait is
logged (the first at once, then at most every ``LOG_EVERY_S``), and so is the store's
return.

``retrying(store, policy)`` is the store with every call under the policy: the workers'
(``CellService``: until the service stops) and the API's (a budget well under a second,
so that a request during an outage is answered at once, with a 503, rather than held).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypeVar, cast

from eif_exec.store.base import JobStore, StoreBusyError, StoreError, StoreUnavailableError

log = logging.getLogger(__name__)

T = TypeVar("T")

LOG_EVERY_S = 10.0
"""How often a wait that goes on is logged again."""

IDEMPOTENT = frozenset({
    "cell_seen", "persist_kept", "mark_interrupted", "set_program", "claim", "ping", "renew_cell",
    "rescue_orphans", "set_option", "update_delivery", "prune_logs",
})  # fmt: skip
"""Writes that give the same store when run twice (besides every read). ``persist_kept`` is
the outbox's write of an event, which first checks whether the store has it already."""

READS = frozenset({
    "get_job", "job_source", "job_program", "job_program_text", "list_jobs", "queue",
    "events", "last_seq",
    "resume_point", "steps", "defects", "defect", "defect_frame", "count_jobs_by_state",
    "totals", "cells", "count_jobs", "finished_jobs", "audit", "deliveries",
})  # fmt: skip


def transient(exc: BaseException, call: str = "") -> bool:
    """Whether ``exc`` from the store call ``call`` may be retried."""
    if isinstance(exc, StoreBusyError):
        return True
    if isinstance(exc, StoreUnavailableError):
        return not exc.maybe_committed or call in IDEMPOTENT or call in READS
    return False


@dataclass(frozen=True)
class RetryPolicy:
    """Waits between attempts: ``first_delay_s``, times ``factor`` each time, at most
    ``max_delay_s``; attempts stop after ``budget_s`` (``None``: never by themselves)."""

    first_delay_s: float = 0.1
    factor: float = 2.0
    max_delay_s: float = 5.0
    budget_s: float | None = None

    def delays(self) -> Iterator[float]:
        delay = self.first_delay_s
        while True:
            yield delay
            delay = min(self.max_delay_s, delay * self.factor)

    def call(
        self,
        fn: Callable[[], T],
        what: str,
        *,
        stop: threading.Event | None = None,
        call: str = "",
    ) -> T:
        """``fn()``, again after each transient store error until it succeeds, the budget
        is spent or ``stop`` is set (the last error is then raised)."""
        t0 = time.monotonic()
        logged = 0.0
        attempts = 0
        for delay in self.delays():
            try:
                result = fn()
            except StoreError as exc:
                if not transient(exc, call):
                    raise
                attempts += 1
                now = time.monotonic()
                waited = now - t0
                if self.budget_s is not None and waited + delay > self.budget_s:
                    raise
                if stop is not None and stop.is_set():
                    raise
                if attempts == 1 or now - logged >= LOG_EVERY_S:
                    logged = now
                    log.warning("%s: %s; trying again in %.1f s (waiting %.1f s so far)",
                                what, exc, delay, waited)  # fmt: skip
                if stop is not None:
                    if stop.wait(delay):
                        raise
                else:
                    time.sleep(delay)
                continue
            if attempts:
                log.warning("%s: the store answered again after %.1f s (%d failed attempts)",
                            what, time.monotonic() - t0, attempts)  # fmt: skip
            return result
        raise AssertionError("unreachable")  # pragma: no cover


WORKER_RETRY = RetryPolicy(first_delay_s=0.1, max_delay_s=2.0)
"""A worker's: until the store is back (or the worker stops)."""
API_RETRY = RetryPolicy(first_delay_s=0.05, max_delay_s=0.2, budget_s=0.4)
"""The API's: a cut connection is retried on a fresh one, an outage answered at once."""
API_WAIT_S = 0.5
"""The most an API call waits for a connection (``open_store(wait_s=)``): with the retry
budget, a request during an outage is answered within a second."""


class _Retrying:
    """``store`` with each method call under ``policy`` (see ``retrying``)."""

    def __init__(self, store: JobStore, policy: RetryPolicy, stop: threading.Event | None):
        self._store, self._policy, self._stop = store, policy, stop

    @property
    def inner(self) -> JobStore:
        return self._store

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._store, name)
        if not callable(attr) or name in ("listen", "lock_cell", "close") or name.startswith("_"):
            return attr
        policy, stop = self._policy, self._stop

        def call(*args: Any, **kwargs: Any) -> Any:
            return policy.call(lambda: attr(*args, **kwargs), f"store {name}", stop=stop,
                               call=name)  # fmt: skip

        return call

    def __repr__(self) -> str:
        return f"retrying({self._store!r})"


def retrying(store: JobStore, policy: RetryPolicy, stop: threading.Event | None = None) -> JobStore:
    """``store`` with every call under ``policy`` (``stop``: give up the waits when set)."""
    if isinstance(store, _Retrying):
        store = store.inner
    return cast(JobStore, _Retrying(store, policy, stop))


def unwrapped(store: JobStore) -> JobStore:
    """The store under any ``retrying``."""
    return store.inner if isinstance(store, _Retrying) else store
