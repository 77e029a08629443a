"""``Outbox``: a worker's events kept while the store cannot take them, written in order
when it is back.

It is the ``EventBus.persist`` of a ``CellService``. An event the store takes is stored as
before; one it cannot take for now (``StoreUnavailableError``, even one lost while
committing, and ``StoreBusyError``: see ``store.retry.transient``) is kept, and so is
every event after it (their order is the stream's), and ``on_down(reason)`` tells the
service, which holds its running job at the next safe point. A thread writes the kept
events, oldest first, under the worker's retry policy; an event the store already has (its
commit was lost with the connection: the job's ``last_seq`` has reached it) is not written
twice. When the last is written, ``on_up()``. An error that is not transient (the store
refuses the event) drops the job's kept events, logged: they cannot be written, and the
job's story in the store stops at what it has (a resume runs the unfinished steps again).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from functools import partial

from eif_exec.events import Event
from eif_exec.store.base import JobStore, LeaseLostError, StoreError
from eif_exec.store.retry import WORKER_RETRY, RetryPolicy, transient

log = logging.getLogger(__name__)

MAX_KEPT = 200_000
"""Events kept at most (a job held at its next safe point publishes a few hundred)."""


class Outbox:
    def __init__(
        self,
        store: JobStore,
        *,
        on_down: Callable[[str], None] = lambda _reason: None,
        on_up: Callable[[], None] = lambda: None,
        policy: RetryPolicy = WORKER_RETRY,
        stop: threading.Event | None = None,
    ) -> None:
        self.store, self.on_down, self.on_up, self.policy = store, on_down, on_up, policy
        self.stop = stop or threading.Event()
        self._cond = threading.Condition()
        self._kept: deque[Event] = deque()
        self._flusher: threading.Thread | None = None
        self._writing = threading.Lock()
        """Held through each attempt to write a kept event, and by ``discard``: once it
        returns, no event it dropped is written by an attempt already under way."""
        self.down_reason: str | None = None
        """Why events are being kept (``None``: the store takes them)."""
        self.fenced_off: set[str] = set()
        """Jobs whose events were dropped because the worker had lost its cell's lease."""
        self.written_late = 0
        """Events written after being kept (for tests and the log)."""

    @property
    def pending(self) -> int:
        with self._cond:
            return len(self._kept)

    def persist(self, event: Event) -> None:
        with self._cond:
            if event.job_id in self.fenced_off:
                return  # its story in the store stopped with the lease (see ``discard``)
            if self._kept:
                self._keep(event)
                return
        try:
            self.store.persist(event)
        except LeaseLostError as exc:
            self._fenced_off(event, exc)
            return
        except StoreError as exc:
            if not transient(exc, "persist_kept"):  # a commit lost with its connection
                raise  # is kept too: the flusher writes it only if the store has not got it
            with self._cond:
                self._keep(event)
                first = self.down_reason is None
                self.down_reason = f"the store is unreachable: {exc}"
                reason = self.down_reason
                if self._flusher is None or not self._flusher.is_alive():
                    self._flusher = threading.Thread(
                        target=self._flush, name="store-outbox", daemon=True
                    )
                    self._flusher.start()
            if first:
                log.warning("store down: keeping the events from %s seq %d: %s",
                            event.job_id, event.seq, exc)  # fmt: skip
                self.on_down(reason)

    def _fenced_off(self, event: Event, exc: LeaseLostError) -> None:
        """The worker lost its cell's lease: its events are not the job's story any more
        (whoever rescues the job writes what happened); dropped, logged once per job."""
        if event.job_id not in self.fenced_off:
            self.fenced_off.add(event.job_id)
            log.warning("job %s: events from seq %d not written: %s", event.job_id, event.seq, exc)

    def discard(self) -> int:
        """Drop every kept event (the lease is lost: they may not be written); how many.
        Their jobs' later events are dropped too (until ``fenced_off`` is cleared, when the
        lease is taken again): written after a gap (the interruption of a job whose pause
        was dropped), the store would refuse them, failing the job, when its story must
        stop at what the store has, for the rescue to mark it interrupted."""
        with self._writing, self._cond:
            n = len(self._kept)
            for event in self._kept:
                self.fenced_off.add(event.job_id)
            self._kept.clear()
            self._cond.notify_all()
        if n:
            log.warning("store outbox: %d kept events dropped: the cell's lease is lost", n)
        return n

    def _keep(self, event: Event) -> None:
        if len(self._kept) >= MAX_KEPT:
            raise StoreError(f"the store is unreachable and {MAX_KEPT} events are kept already")
        self._kept.append(event)

    def _flush(self) -> None:
        while not self.stop.is_set():
            with self._cond:
                if not self._kept:
                    self.down_reason = None
                    self._cond.notify_all()
                    break
                event = self._kept[0]
            try:
                self.policy.call(partial(self._write, event), "store: a kept event",
                                 stop=self.stop, call="persist_kept")  # fmt: skip
            except LeaseLostError as exc:
                with self._cond:
                    if self._kept and self._kept[0] is event:
                        self._kept.popleft()
                self._fenced_off(event, exc)
                continue
            except StoreError as exc:
                if self.stop.is_set():
                    return
                log.error("job %s: %d kept events dropped: the store refused seq %d: %s",
                          event.job_id, self._drop(event.job_id), event.seq, exc)  # fmt: skip
                continue
            with self._cond:
                if self._kept and self._kept[0] is event:
                    self._kept.popleft()
                    self.written_late += 1
        else:
            return
        log.warning("store back: every kept event written")
        self.on_up()

    def _write(self, event: Event) -> None:
        with self._writing:
            with self._cond:
                if not (self._kept and self._kept[0] is event):
                    return  # dropped while this retry waited (``discard``, ``_drop``)
            self._write_kept(event)

    def _write_kept(self, event: Event) -> None:
        if self.store.last_seq(event.job_id) >= event.seq:
            stored = self.store.events(event.job_id, after_seq=event.seq - 1, limit=1)
            if stored and (stored[0].kind, stored[0].t_ns) == (event.kind, event.t_ns):
                return  # committed before its connection was lost
            raise StoreError(f"seq {event.seq} of {event.job_id} was written by another")
        self.store.persist(event)

    def _drop(self, job_id: str) -> int:
        with self._cond:
            before = len(self._kept)
            self._kept = deque(e for e in self._kept if e.job_id != job_id)
            return before - len(self._kept)

    def wait_empty(self, timeout_s: float | None = None) -> bool:
        """Block until every kept event is written (True) or ``timeout_s``/stop (False)."""
        with self._cond:
            return (
                self._cond.wait_for(lambda: not self._kept or self.stop.is_set(), timeout_s)
                and not self._kept
            )
