"""Work that stops when its asker goes: a cancel flag checked between the bricks of a plan.

The service checks and compiles a submitted plan in a worker thread; a plan near
``max_bricks`` takes that thread (and a core) for seconds. ``Cancel`` is its flag:
``cancellable(cancel)`` makes it the current one (a context variable, so it follows the
call into the thread: Starlette's ``run_in_threadpool`` runs the call in a copy of the
request's context), and ``checkpoint()``, called by the plan's expansion, checks and
compiler once a brick, raises ``CancelledError`` once it is set (the client went) or once
the thread has spent ``cpu_budget_s`` of CPU time on it (CPU time, not the wall clock: a
loaded machine does not refuse a plan the same machine checks idle). Outside
``cancellable``, ``checkpoint()`` does nothing.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from contextvars import ContextVar

from eif_exec.core.errors import EifError

CLOCK_EVERY = 64
"""Checkpoints between two looks at the thread's CPU clock (a system call)."""


class CancelledError(EifError):
    """The work was given up: its asker went, or it spent its CPU budget."""


class Cancel:
    """A flag (``cancel(reason)``) and a CPU budget (``cpu_budget_s``: ``None``, none) for
    one piece of work; ``limit_name`` names the setting in the message."""

    def __init__(self, cpu_budget_s: float | None = None, limit_name: str = "") -> None:
        self.cpu_budget_s = cpu_budget_s
        self.limit_name = limit_name
        self.reason: str | None = None
        self._calls = 0
        self._spent: dict[int, float] = {}
        """Thread CPU time at the first checkpoint of each thread doing the work."""

    def cancel(self, reason: str) -> None:
        self.reason = reason

    def check(self) -> None:
        if self.reason is not None:
            raise CancelledError(self.reason)
        self._calls += 1
        if self.cpu_budget_s is None or self._calls % CLOCK_EVERY != 1:
            return
        now = time.thread_time()
        started = self._spent.setdefault(threading.get_ident(), now)
        if now - started > self.cpu_budget_s:
            setting = f" (setting {self.limit_name})" if self.limit_name else ""
            self.reason = (
                f"checking the plan took more than {self.cpu_budget_s:g} s of CPU time"
                f"{setting}: make it smaller"
            )
            raise CancelledError(self.reason)


_current: ContextVar[Cancel | None] = ContextVar("eif_cancel", default=None)


@contextlib.contextmanager
def cancellable(cancel: Cancel) -> Iterator[Cancel]:
    """``cancel`` is the current flag within the block (``checkpoint`` checks it)."""
    token = _current.set(cancel)
    try:
        cancel.check()  # starts the CPU clock of this thread
        yield cancel
    finally:
        _current.reset(token)


def checkpoint() -> None:
    """``CancelledError`` if the current work was cancelled or spent its budget."""
    cancel = _current.get()
    if cancel is not None:
        cancel.check()
