"""SIGINT and SIGTERM as a stop request, without a lock in the signal handler.

A Python signal handler runs in the main thread between two bytecodes, possibly while that
thread holds a lock: the ``threading.Event`` lock inside ``Event.wait``, re-taken as
another thread's ``set`` wakes it. ``Event.set`` in the handler then waits for a lock its
own thread holds, for ever. A worker whose API process was killed did exactly that: its
link's end of file set the stop event as the parent-death SIGTERM arrived, and it hung,
its simulated cell still running. Here the handler only records the signal; the main
thread's wait sets the event (``wait``, ``pending``).
"""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator
from types import FrameType

POLL_S = 0.25
"""How often the main thread looks for a recorded signal."""


class StopSignals:
    """The signals received since ``install`` (``received``), as a stop request."""

    def __init__(self) -> None:
        self.received: list[int] = []

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.received.append(signum)  # no lock: see the module docstring

    @contextlib.contextmanager
    def install(self, *signums: signal.Signals) -> Iterator[StopSignals]:
        """Handle ``signums`` (default SIGINT and SIGTERM) while in the block, in the main
        thread only (elsewhere nothing is installed); the previous handlers after it."""
        previous = {}
        if threading.current_thread() is threading.main_thread():
            for s in signums or (signal.SIGINT, signal.SIGTERM):
                previous[s] = signal.signal(s, self._on_signal)
        try:
            yield self
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)

    def pending(self, stop: threading.Event) -> bool:
        """Whether to stop: ``stop`` set, or a signal received (``stop`` is set then)."""
        if self.received and not stop.is_set():
            stop.set()
        return stop.is_set()

    def wait(self, stop: threading.Event, timeout_s: float | None = None) -> bool:
        """Block until ``pending(stop)`` (True) or ``timeout_s`` has passed (False)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self.pending(stop):
            left = POLL_S if deadline is None else min(POLL_S, deadline - time.monotonic())
            if left <= 0:
                return False
            stop.wait(left)
        return True
